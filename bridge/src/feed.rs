//! Reading one drive's `observers/estimates` and `observers/status` (never the protection
//! clients' `estimates`/`status`, never an event listener): the bridge is an observer with
//! a slot of its own (`[limits] observers` of the daemon), so it can never take a
//! protection client's place, and with safe overflow on the daemon's side it can never
//! hold the daemon back.
//!
//! `pmtemp_client::Client` does the same for protection clients but on their services
//! (and with a listener on `estimates/events`); the bridge uses the client crate's
//! freshness ([`pmtemp_client::Reading::classify`]), protection and registry check.

use iceoryx2::port::subscriber::{Subscriber, SubscriberCreateError};
use iceoryx2::prelude::*;
use iceoryx2::service::builder::publish_subscribe::PublishSubscribeOpenError;
use pmtemp_shared::{DriveStatus, ServiceNames, ServicePayload, TemperatureEstimate, qos};
use std::time::{Duration, Instant};

/// The bridge wants the newest value each poll, nothing older (the daemon overwrites the
/// older one: safe overflow); one slot is one receive per poll.
const SUBSCRIBER_BUFFER: usize = 1;

/// How often an absent service is looked for again.
const REOPEN_INTERVAL: Duration = Duration::from_millis(200);

type Port<T> = (
    pmtemp_shared::PubSubFactory<T>,
    Subscriber<ipc::Service, T, ()>,
);

/// One observer service of one drive.
pub struct Feed<T: ServicePayload + ?Sized> {
    name: ServiceName,
    history: usize,
    port: Option<Port<T>>,
    next_open: Instant,
    next_check: Instant,
    /// Whether a publisher was registered when last looked (looked at only while nothing
    /// arrives: reading the port table on every poll cost more than the rest).
    present: bool,
    /// Why it cannot be opened (other than "not there yet"); reported once per change.
    pub error: Option<String>,
}

impl<T: ServicePayload + ?Sized> Feed<T> {
    pub fn new(name: &str, history: usize) -> anyhow::Result<Self> {
        Ok(Self {
            name: ServiceName::new(name)
                .map_err(|e| anyhow::anyhow!("invalid iceoryx2 service name {name:?}: {e:?}; check `namespace` in bridge.toml"))?,
            history,
            port: None,
            next_open: Instant::now(),
            next_check: Instant::now(),
            present: false,
            error: None,
        })
    }

    /// The newest sample that arrived since the last call, if any. Opens the service when
    /// it appears and lets go of one nobody publishes on (so that a daemon that creates
    /// it anew is found).
    pub fn newest(&mut self, node: &Node<ipc::Service>, now: Instant) -> Option<T::Message> {
        if self.port.is_none() {
            if now < self.next_open {
                return None;
            }
            self.next_open = now + REOPEN_INTERVAL;
            self.next_check = now + REOPEN_INTERVAL;
            self.open(node);
        }
        let Some((factory, sub)) = self.port.as_ref() else {
            self.present = false;
            return None;
        };
        let newest = match T::drain_newest(sub) {
            Ok(newest) => newest,
            Err(e) => {
                self.error = Some(format!("receive on {}: {e:?}", self.name.as_str()));
                None
            }
        };
        // The publisher count is read at most once per reopen interval, and only while
        // nothing arrives.
        if newest.is_some() {
            self.present = true;
        } else if now >= self.next_check {
            self.next_check = now + REOPEN_INTERVAL;
            self.present = factory.dynamic_config().number_of_publishers() > 0;
            if !self.present {
                self.port = None;
            }
        }
        newest
    }

    /// Whether a publisher (the daemon) is registered, as of the last look (at most a
    /// reopen interval old).
    pub fn publisher_present(&self) -> bool {
        self.port.is_some() && self.present
    }

    /// Subscribes; when every observer slot is taken, first removes the ports of dead
    /// nodes of this service (a `kill -9`ed bridge or watcher keeps its slot until then)
    /// and tries once more. Only nodes iceoryx2 verified dead, of this one service: a
    /// blanket delete of shared memory would pull the services from under the daemon.
    fn subscribe(
        &self,
        factory: &pmtemp_shared::PubSubFactory<T>,
    ) -> Result<Subscriber<ipc::Service, T, ()>, SubscriberCreateError> {
        let create = || {
            factory
                .subscriber_builder()
                .buffer_size(SUBSCRIBER_BUFFER.max(self.history))
                .history_request(self.history)
                .create()
        };
        match create() {
            Err(SubscriberCreateError::ExceedsMaxSupportedSubscribers) => {
                let cleaned = factory.try_cleanup_dead_nodes();
                if cleaned.cleanups == 0 {
                    return Err(SubscriberCreateError::ExceedsMaxSupportedSubscribers);
                }
                tracing::info!(
                    "removed the ports of {} dead node(s) holding observer slots of {}",
                    cleaned.cleanups,
                    self.name.as_str()
                );
                create()
            }
            other => other,
        }
    }

    fn open(&mut self, node: &Node<ipc::Service>) {
        let builder = node
            .service_builder(&self.name)
            .publish_subscribe::<T>()
            .history_size(self.history)
            .enable_safe_overflow(true);
        match T::open(builder) {
            Ok(factory) => match self.subscribe(&factory) {
                Ok(sub) => {
                    self.present = factory.dynamic_config().number_of_publishers() > 0;
                    self.port = Some((factory, sub));
                    self.error = None;
                }
                Err(SubscriberCreateError::ExceedsMaxSupportedSubscribers) => {
                    self.error = Some(format!(
                        "all {} observer slots of {} are taken (watchers, recorders, other \
                         bridges); stop one, or raise `[limits] observers` in the daemon's \
                         pmtemp.toml (protection clients are not affected)",
                        factory.static_config().max_subscribers(),
                        self.name.as_str()
                    ))
                }
                Err(e) => {
                    self.error = Some(format!("cannot subscribe to {}: {e:?}", self.name.as_str()))
                }
            },
            Err(
                PublishSubscribeOpenError::DoesNotExist
                | PublishSubscribeOpenError::IsMarkedForDestruction
                | PublishSubscribeOpenError::HangsInCreation
                | PublishSubscribeOpenError::Interrupt,
            ) => self.error = None,
            Err(PublishSubscribeOpenError::IncompatibleTypes) => {
                self.error = Some(format!(
                    "{} carries another message layout than this bridge's (LAYOUT_VERSION {}); \
                     run bridge and daemon from the same pmtemp release",
                    self.name.as_str(),
                    pmtemp_shared::LAYOUT_VERSION
                ))
            }
            Err(e) => self.error = Some(format!("cannot open {}: {e:?}", self.name.as_str())),
        }
    }
}

/// Both observer services of one drive.
pub struct DriveFeeds {
    pub estimates: Feed<[TemperatureEstimate]>,
    pub status: Feed<DriveStatus>,
}

impl DriveFeeds {
    pub fn new(namespace: &str, drive: u32) -> anyhow::Result<Self> {
        let names = ServiceNames::new(namespace, drive);
        Ok(Self {
            estimates: Feed::new(&names.observer_estimates, qos::ESTIMATE_HISTORY)?,
            status: Feed::new(&names.observer_status, qos::STATUS_HISTORY)?,
        })
    }
}

/// The bridge's iceoryx2 node, after the registry check every pmtemp consumer makes (a
/// registry another user controls could carry planted services, and so planted alarms).
pub fn create_node(
    iceoryx2_config_file: Option<&std::path::Path>,
) -> anyhow::Result<Node<ipc::Service>> {
    set_log_level_from_env_or(LogLevel::Error);
    let config = match iceoryx2_config_file {
        Some(path) => {
            let text = path.to_string_lossy();
            let file = FilePath::new(text.as_bytes()).map_err(|e| {
                anyhow::anyhow!("`iceoryx2_config_file` {text}: not a valid path ({e:?})")
            })?;
            Config::from_file(&file).map_err(|e| {
                anyhow::anyhow!(
                    "`iceoryx2_config_file` {text}: cannot load it ({e:?}); give the file the \
                     daemon uses"
                )
            })?
        }
        None => Config::global_config().clone(),
    };
    let mut config = config;
    // No machine-wide scans for dead nodes (on creation and destruction of the node, and
    // of every node of a service on each opening): each parses every node's details file,
    // on the thread that polls for alarms, and dead nodes of other programs are not the
    // bridge's to remove. It removes dead ports where they stand in its way, a full
    // observer table (`Feed::subscribe`); the daemon cleans up at its start.
    config.global.node.cleanup_dead_nodes_on_creation = false;
    config.global.node.cleanup_dead_nodes_on_destruction = false;
    config.global.service.cleanup_dead_nodes_on_open = false;
    pmtemp_client::registry::check_registry(&config).map_err(|e| anyhow::anyhow!("{e}"))?;
    let name = NodeName::new("pmtemp-bridge").map_err(|e| anyhow::anyhow!("{e:?}"))?;
    NodeBuilder::new()
        .name(&name)
        // SIGTERM/SIGINT are the bridge's own (signal-hook), for a clean Zenoh close.
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .config(&config)
        .create::<ipc::Service>()
        .map_err(|e| {
            anyhow::anyhow!(
                "cannot create the iceoryx2 node: {e:?}; run the bridge as the daemon's user \
                 (iceoryx2 resources are owner-only)"
            )
        })
}
