//! The iceoryx2 subscriber side: [`Client`].
//!
//! # Connection life cycle
//!
//! The client only ever *opens* the daemon's services, it never creates them: the daemon
//! is the one place that decides their settings ([`pmtemp_shared::qos`]) and owns their
//! files (and so their permissions). When they do not exist yet, [`Client::connect`]
//! still succeeds and the client reads [`Reading::NoEstimator`]; it retries opening them
//! once per [`ClientConfig::retry_interval`] from inside [`Client::latest`],
//! [`Client::wait_next`] and [`Client::status`].
//!
//! While connected, the client notices by itself that the estimator went away and came
//! back:
//!
//! * A daemon that stops (cleanly or by `kill -9`) stops sending: readings turn
//!   [`Reading::Stale`] once the newest estimate is older than [`ClientConfig::max_age`].
//! * A daemon that restarts opens the same services again (the client keeps them alive),
//!   and its new publisher is picked up on the next receive.
//! * When the estimates service has no publisher and nothing arrived for a retry
//!   interval, the client drops its ports and opens the services again, so that a service
//!   that was removed underneath it and created anew is found.
//! * When a publisher is registered but nothing arrives for longer than `max_age`, the
//!   client checks (at most once per [`DEAD_NODE_CLEANUP_INTERVAL`]) whether the
//!   publisher's process still exists (`kill(pid, 0)`), and only if it is gone asks
//!   iceoryx2 to clean up dead nodes of the service, which removes the port of a `kill
//!   -9`ed daemon.
//!
//! # Consumer limit
//!
//! When every subscriber (or listener) slot is taken, [`Client::connect`] fails with
//! [`ClientError::PortLimit`] as soon as the opened services' port counts show it, before
//! any port is built. A client that was already waiting (connected before the daemon ran,
//! or after a restart) keeps the opened services, reports the refusal in
//! [`Client::last_error`] and, once per retry interval, only reads the port counts and
//! checks that the holders' processes live; it subscribes when a slot frees (or a holder
//! died: then iceoryx2's cleanup runs once first). The client's node runs without
//! iceoryx2's automatic dead-node scans (on node creation, destruction and every service
//! opening), which read and parse every node's details file: about a millisecond per node,
//! tens of milliseconds with a full table.
//!
//! # Hot path
//!
//! Once connected and receiving, `latest()` and `wait_next()` do not allocate and do not
//! panic: they read `CLOCK_MONOTONIC`, drain the subscriber (copying each 104-byte
//! estimate out of shared memory) and classify the newest one. Opening services again
//! (only while no estimate arrives) allocates.

use crate::clock::monotonic_now_ns;
use crate::reading::Reading;
use crate::registry::{RegistryProblem, RegistryRefusal, check_registry};
use iceoryx2::node::{NodeCreationFailure, NodeView};
use iceoryx2::port::listener::{Listener, ListenerWaitError};
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::{event, publish_subscribe};
use pmtemp_shared::wake::WakeGuard;
use pmtemp_shared::{
    DEFAULT_NAMESPACE, DriveStatus, LAYOUT_VERSION, ServiceNames, TemperatureEstimate, qos,
};
use std::path::PathBuf;
use std::time::Duration;

/// How often, at most, a client asks iceoryx2 to remove the ports of dead nodes.
pub const DEAD_NODE_CLEANUP_INTERVAL: Duration = Duration::from_secs(1);

/// Samples the client's estimate subscriber buffers. It only wants the newest, and the
/// service overwrites the oldest when full (safe overflow), so a slow client never holds
/// the daemon back.
const ESTIMATE_SUBSCRIBER_BUFFER: usize = 4;
const STATUS_SUBSCRIBER_BUFFER: usize = 2;

/// How a [`Client`] finds and judges estimates.
#[derive(Debug, Clone, PartialEq)]
pub struct ClientConfig {
    /// iceoryx2 service namespace; must match the daemon's (default
    /// [`DEFAULT_NAMESPACE`]).
    pub namespace: String,
    /// An estimate whose data is older than this is [`Reading::Stale`]: age is
    /// `CLOCK_MONOTONIC` now − `sample_timestamp_ns`, so a backlog the daemon publishes
    /// after a freeze is stale however recently it was published
    /// ([`crate::reading::data_age_at`]).
    pub max_age: Duration,
    /// How often to retry opening the services while no estimator is reachable; also
    /// the longest single sleep inside [`Client::wait_next`].
    pub retry_interval: Duration,
    /// iceoryx2 configuration file (TOML) the daemon also uses; `None` uses iceoryx2's
    /// default lookup (`IOX2_CONFIG`-style project, user and global files, else built-in
    /// defaults).
    pub iceoryx2_config_file: Option<PathBuf>,
    /// iceoryx2's own console log level, set by [`Client::connect`] before anything of
    /// iceoryx2 runs. Default [`LogLevel::Error`]: a normal connect prints nothing (iceoryx2
    /// would otherwise warn on stderr that no config file was loaded, inside the host
    /// program's output). `IOX2_LOG_LEVEL` in the environment wins when set, so an
    /// operator can turn it up without a rebuild. `None` leaves the level alone, for a
    /// host program that manages iceoryx2 logging itself (the level is process-wide).
    pub iceoryx2_log_level: Option<LogLevel>,
    /// `true` (default): [`Client::latest`], [`Client::wait_next`] and [`Client::status`]
    /// reconnect by themselves, once per `retry_interval` while nothing arrives. Cheap
    /// while the services are absent (one failed lookup, about 0.1 ms) or every slot is
    /// taken (port counts only, microseconds), but the retry that finds a daemon's
    /// services opens them and builds the ports: a few milliseconds, once per daemon
    /// (re)start. `false`: those calls never do connection work beyond a comparison; the
    /// host calls [`Client::maintain_connection`] where a few milliseconds do no harm
    /// (C: `PMTEMP_OPT_EXPLICIT_RECONNECT`, `pmtemp_client_maintain`).
    pub inline_reconnect: bool,
}

impl Default for ClientConfig {
    fn default() -> Self {
        Self {
            namespace: DEFAULT_NAMESPACE.to_string(),
            max_age: Duration::from_millis(100),
            retry_interval: Duration::from_millis(100),
            iceoryx2_config_file: None,
            iceoryx2_log_level: Some(LogLevel::Error),
            inline_reconnect: true,
        }
    }
}

/// Why a client could not be set up (or, through [`Client::last_error`], why it cannot
/// reconnect).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ClientError {
    #[error("client config: `{field}` {problem}")]
    InvalidConfig {
        field: &'static str,
        problem: String,
    },
    #[error(
        "namespace {namespace:?} gives the invalid iceoryx2 service name {name:?} ({detail}); \
         use letters, digits, '-', '_' and '/' only"
    )]
    InvalidServiceName {
        namespace: String,
        name: String,
        detail: String,
    },
    #[error(
        "cannot load the iceoryx2 config file {path}: {detail}; check that it exists and is \
         readable TOML"
    )]
    Iceoryx2Config { path: String, detail: String },
    #[error("cannot create the iceoryx2 node: {detail}")]
    Node { detail: String },
    /// The service exists but refuses this client; `cause` says why (another message
    /// layout, other service settings, another iceoryx2 version). `holders` names the
    /// nodes registered at the service (name and pid): without a `pmtemp-serve` among
    /// them, another program created it, not the daemon.
    #[error("{}", incompatible_message(.service, .cause, .detail, .holders))]
    Incompatible {
        service: String,
        cause: Incompatibility,
        detail: String,
        holders: String,
    },
    /// The operating system refused access: iceoryx2 0.10 makes every resource
    /// owner-only, so only the daemon's user (and root) can consume.
    #[error(
        "no permission for {resource} ({detail}): iceoryx2 gives access to the daemon's user \
         only (owner-only files, no group access); run this program as the daemon's user \
         (`pmtemp` in the shipped units) or as root"
    )]
    Permission { resource: String, detail: String },
    /// The service has no room for this client's port: every subscriber (or listener)
    /// slot is taken. Retrying does not help while they are held; `holders` names the
    /// nodes (name and pid) that hold them.
    #[error(
        "service {service} already has its maximum of {max} {what} ({holders}); this client \
         is refused. Stop a client that is not needed (listed above by node and pid), or \
         raise the daemon's `[limits] clients` (pmtemp.toml; observers such as `pmtemp watch` \
         have slots of their own)"
    )]
    PortLimit {
        service: String,
        what: &'static str,
        max: usize,
        holders: String,
    },
    #[error("cannot open service {service}: {detail}")]
    Open { service: String, detail: String },
    /// The iceoryx2 registry directory `dir` (root, service or node directory of the
    /// iceoryx2 config in use) is controlled by someone who could plant fake services,
    /// and so fake estimates (see [`crate::registry`]). `uid` and `mode` are what was
    /// found (`None` when the directory could not be inspected, then `detail` says why).
    #[error("{}", unsafe_registry_message(.dir, .uid, .mode, .problem, .detail))]
    UnsafeRegistry {
        dir: String,
        uid: Option<u32>,
        mode: Option<u32>,
        problem: RegistryProblem,
        detail: String,
    },
}

/// Why a service that exists refuses this client.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Incompatibility {
    /// Another payload type name: the daemon was built with another message layout
    /// (the type names carry [`LAYOUT_VERSION`]).
    LayoutVersion,
    /// Same types, but settings (history, overflow, limits) this client cannot use: the
    /// service was created by another program, or by a daemon of another release.
    Settings,
    /// Created with another iceoryx2 version.
    Iceoryx2Version,
}

fn incompatible_message(
    service: &str,
    cause: &Incompatibility,
    detail: &str,
    holders: &str,
) -> String {
    match cause {
        Incompatibility::LayoutVersion => format!(
            "service {service} carries another message type than this client's (LAYOUT_VERSION \
             {LAYOUT_VERSION}; {detail}); it is held by {holders}: the daemon was built with \
             another message layout. Run daemon and client from the same pmtemp release"
        ),
        Incompatibility::Settings => format!(
            "service {service} exists with settings this client cannot use ({detail}); it is \
             held by {holders}. Without `pmtemp-serve` among them another program created \
             it with its own settings (a consumer must only open, never create): stop it, \
             and the daemon takes the service over; otherwise the daemon is of another \
             release with other service settings: run daemon and client from the same \
             pmtemp release"
        ),
        Incompatibility::Iceoryx2Version => format!(
            "service {service} was created with another iceoryx2 version ({detail}); it is \
             held by {holders}. Build every pmtemp program against the same iceoryx2"
        ),
    }
}

impl From<RegistryRefusal> for ClientError {
    fn from(r: RegistryRefusal) -> Self {
        if r.problem == RegistryProblem::PermissionDenied {
            // Another user's registry: a permission problem, not a planted registry.
            return ClientError::Permission {
                resource: format!("the iceoryx2 registry directory {}", r.dir),
                detail: r.detail,
            };
        }
        ClientError::UnsafeRegistry {
            dir: r.dir,
            uid: r.uid,
            mode: r.mode,
            problem: r.problem,
            detail: r.detail,
        }
    }
}

fn unsafe_registry_message(
    dir: &str,
    uid: &Option<u32>,
    mode: &Option<u32>,
    problem: &RegistryProblem,
    detail: &str,
) -> String {
    RegistryRefusal {
        dir: dir.to_string(),
        uid: *uid,
        mode: *mode,
        problem: *problem,
        detail: detail.to_string(),
    }
    .to_string()
}

/// Counters of one client, for diagnostics.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ClientStats {
    /// Estimates accepted (for this drive, not older than the newest held).
    pub received: u64,
    /// Estimates on this drive's service that named another drive: ignored.
    pub wrong_drive: u64,
    /// Estimates not newer than the newest held (e.g. the same one replayed from history
    /// on reconnect): ignored.
    pub out_of_order: u64,
    /// Estimates the client never saw between two accepted ones (sequence gaps), because
    /// it drained less often than the daemon published. Harmless: only the newest counts.
    pub skipped: u64,
    /// Successful openings of the services (first connection and every reconnection).
    pub connects: u64,
    /// Receive or wait calls that failed inside iceoryx2.
    pub ipc_errors: u64,
    /// Dead-node cleanups this client performed.
    pub dead_nodes_cleaned: u64,
    /// `wait_next` waits that lasted their whole bound and then found an estimate
    /// waiting: wake-ups iceoryx2 lost, or that the scheduler delayed past the bound
    /// ([`pmtemp_shared::wake`]).
    pub late_wakeups: u64,
}

type EstimateFactory = publish_subscribe::PortFactory<ipc::Service, [TemperatureEstimate], ()>;
type StatusFactory = publish_subscribe::PortFactory<ipc::Service, DriveStatus, ()>;

/// The opened services of one drive. Ports keep their service alive on their own, so the
/// field order does not matter for dropping.
struct Ports {
    estimates: EstimateFactory,
    estimate_sub: Subscriber<ipc::Service, [TemperatureEstimate], ()>,
    _events: event::PortFactory<ipc::Service>,
    listener: Listener<ipc::Service>,
    _status: StatusFactory,
    status_sub: Subscriber<ipc::Service, DriveStatus, ()>,
}

/// The opened services of one drive before this client's ports exist: kept while every
/// subscriber (or listener) slot is taken, so that waiting for a free slot costs a look at
/// the port counts in shared memory, not an opening of three services.
struct Services {
    estimates: EstimateFactory,
    events: event::PortFactory<ipc::Service>,
    status: StatusFactory,
    /// A dead-node cleanup found nothing to remove although a holder's pid looked gone
    /// (a process in another pid namespace, say): not tried again on these services.
    cleanup_futile: bool,
}

/// Which port table of a drive is full.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Full {
    Estimates,
    Events,
    Status,
}

struct ServiceNamesIox {
    estimates: ServiceName,
    estimate_events: ServiceName,
    status: ServiceName,
}

/// What the client knows about the drive, kept across reconnections.
#[derive(Default)]
struct Held {
    newest: Option<TemperatureEstimate>,
    /// `CLOCK_MONOTONIC` when the newest estimate was received.
    newest_rx_ns: Option<u64>,
    status: Option<DriveStatus>,
    stats: ClientStats,
}

impl Held {
    /// Takes `est` as the newest estimate unless it belongs to another drive or is not
    /// newer than the one held; returns whether it was taken.
    fn accept(&mut self, est: &TemperatureEstimate, drive_id: u32, now_ns: u64) -> bool {
        if est.drive_id != drive_id {
            self.stats.wrong_drive += 1;
            return false;
        }
        if let Some(prev) = &self.newest {
            // Monotonic timestamps order estimates across daemon restarts, where
            // sequence numbers start over; an equal one is the same estimate again.
            // A held timestamp from the future is a fault and must not block newer
            // estimates forever.
            let prev_trusted = prev.publish_timestamp_ns <= now_ns;
            if prev_trusted && est.publish_timestamp_ns <= prev.publish_timestamp_ns {
                self.stats.out_of_order += 1;
                return false;
            }
            // Saturating: sequence numbers come from another process.
            self.stats.skipped = self
                .stats
                .skipped
                .saturating_add(est.sequence.saturating_sub(prev.sequence).saturating_sub(1));
        }
        self.newest = Some(*est);
        self.newest_rx_ns = Some(now_ns);
        self.stats.received += 1;
        true
    }
}

/// Subscription to one drive's estimates and status.
///
/// Not `Send`: iceoryx2's `ipc::Service` ports are single-threaded; create the client on
/// the thread that reads it.
pub struct Client {
    drive_id: u32,
    max_age: Duration,
    retry_ns: u64,
    /// Bounds each `wait_next` slice, so that a lost wake-up costs ~1 ms, not `retry_ns`.
    wake: WakeGuard,
    names: ServiceNamesIox,
    node: Node<ipc::Service>,
    ports: Option<Ports>,
    /// Services opened while their port tables are full (see [`Services`]).
    waiting: Option<Services>,
    held: Held,
    next_maintenance_ns: u64,
    next_cleanup_ns: u64,
    /// When the holders of a full table were last checked for dead processes.
    next_holder_check_ns: u64,
    inline_reconnect: bool,
    last_error: Option<ClientError>,
}

impl std::fmt::Debug for Client {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Client")
            .field("drive_id", &self.drive_id)
            .field("service", &self.names.estimates.as_str())
            .field("connected", &self.ports.is_some())
            .field("stats", &self.held.stats)
            .finish()
    }
}

fn service_name(namespace: &str, name: &str) -> Result<ServiceName, ClientError> {
    ServiceName::new(name).map_err(|e| ClientError::InvalidServiceName {
        namespace: namespace.to_string(),
        name: name.to_string(),
        detail: e.to_string(),
    })
}

fn duration_ns(d: Duration) -> u64 {
    u64::try_from(d.as_nanos()).unwrap_or(u64::MAX)
}

/// How an open failure is treated: absent services are waited for (retried); everything
/// else is a refusal that retrying will not cure by itself.
enum ServiceOpenKind {
    Absent,
    Incompatible(Incompatibility),
    Permission,
    Other,
}

fn pubsub_open_kind(
    e: iceoryx2::service::builder::publish_subscribe::PublishSubscribeOpenError,
) -> ServiceOpenKind {
    use iceoryx2::service::builder::publish_subscribe::PublishSubscribeOpenError as E;
    match e {
        E::DoesNotExist | E::IsMarkedForDestruction | E::HangsInCreation | E::Interrupt => {
            ServiceOpenKind::Absent
        }
        E::IncompatibleTypes | E::UnableToAcquireTypeDefinition | E::InvalidTypeDefinition => {
            ServiceOpenKind::Incompatible(Incompatibility::LayoutVersion)
        }
        E::IncompatibleMessagingPattern
        | E::IncompatibleAttributes
        | E::DoesNotSupportRequestedMinBufferSize
        | E::DoesNotSupportRequestedMinHistorySize
        | E::DoesNotSupportRequestedMinSubscriberBorrowedSamples
        | E::DoesNotSupportRequestedAmountOfPublishers
        | E::DoesNotSupportRequestedAmountOfSubscribers
        | E::DoesNotSupportRequestedAmountOfNodes
        | E::IncompatibleOverflowBehavior => {
            ServiceOpenKind::Incompatible(Incompatibility::Settings)
        }
        E::VersionMismatch => ServiceOpenKind::Incompatible(Incompatibility::Iceoryx2Version),
        E::InsufficientPermissions => ServiceOpenKind::Permission,
        E::InternalFailure
        | E::ServiceInCorruptedState
        | E::ExceedsMaxNumberOfNodes
        | E::UnableToCreateServiceTag => ServiceOpenKind::Other,
    }
}

fn event_open_kind(e: iceoryx2::service::builder::event::EventOpenError) -> ServiceOpenKind {
    use iceoryx2::service::builder::event::EventOpenError as E;
    match e {
        E::DoesNotExist | E::IsMarkedForDestruction | E::HangsInCreation | E::Interrupt => {
            ServiceOpenKind::Absent
        }
        E::IncompatibleMessagingPattern
        | E::IncompatibleAttributes
        | E::IncompatibleDeadline
        | E::IncompatibleNotifierCreatedEvent
        | E::IncompatibleNotifierDroppedEvent
        | E::IncompatibleNotifierDeadEvent
        | E::DoesNotSupportRequestedAmountOfNotifiers
        | E::DoesNotSupportRequestedAmountOfListeners
        | E::DoesNotSupportRequestedMaxEventId
        | E::DoesNotSupportRequestedAmountOfNodes => {
            ServiceOpenKind::Incompatible(Incompatibility::Settings)
        }
        E::VersionMismatch => ServiceOpenKind::Incompatible(Incompatibility::Iceoryx2Version),
        E::InsufficientPermissions => ServiceOpenKind::Permission,
        E::ServiceInCorruptedState
        | E::InternalFailure
        | E::ExceedsMaxNumberOfNodes
        | E::UnableToCreateServiceTag => ServiceOpenKind::Other,
    }
}

impl Client {
    /// Sets up the subscription of drive `drive_id`.
    ///
    /// Succeeds when no daemon runs yet (readings are then [`Reading::NoEstimator`] until
    /// one starts). Fails on a bad config, when the iceoryx2 node cannot be created, and
    /// when the services exist but refuse this client (different message layout or
    /// settings, no permission), because waiting would not cure those; and with
    /// [`ClientError::UnsafeRegistry`] when the iceoryx2 registry directories belong to
    /// another user (not root) or are writable by group or others.
    pub fn connect(drive_id: u32, config: &ClientConfig) -> Result<Client, ClientError> {
        if config.max_age.is_zero() {
            return Err(ClientError::InvalidConfig {
                field: "max_age",
                problem: "must be greater than zero".into(),
            });
        }
        if config.retry_interval.is_zero() {
            return Err(ClientError::InvalidConfig {
                field: "retry_interval",
                problem: "must be greater than zero".into(),
            });
        }
        if config.namespace.is_empty() {
            return Err(ClientError::InvalidConfig {
                field: "namespace",
                problem: format!(
                    "must not be empty (the daemon's default is {DEFAULT_NAMESPACE:?})"
                ),
            });
        }
        if let Some(level) = config.iceoryx2_log_level {
            // Before the first iceoryx2 call: loading iceoryx2's global config is what
            // warns about a missing config file.
            set_log_level_from_env_or(level);
        }
        let ns = &config.namespace;
        let names = ServiceNames::new(ns, drive_id);
        let names = ServiceNamesIox {
            estimates: service_name(ns, &names.estimates)?,
            estimate_events: service_name(ns, &names.estimate_events)?,
            status: service_name(ns, &names.status)?,
        };

        let node_name = NodeName::new("pmtemp-client").map_err(|e| ClientError::Node {
            detail: format!("invalid node name: {e:?}"),
        })?;
        // The client lives inside protection software that has its own signal handling:
        // it must not take SIGINT/SIGTERM away from it.
        let builder = NodeBuilder::new()
            .name(&node_name)
            .signal_handling_mode(SignalHandlingMode::Disabled);
        let registry_root;
        let node = match &config.iceoryx2_config_file {
            Some(path) => {
                let text = path.to_string_lossy();
                let file =
                    FilePath::new(text.as_bytes()).map_err(|e| ClientError::Iceoryx2Config {
                        path: text.to_string(),
                        detail: format!("not a valid file path ({e:?})"),
                    })?;
                let iox_config =
                    Config::from_file(&file).map_err(|e| ClientError::Iceoryx2Config {
                        path: text.to_string(),
                        detail: format!("{e:?}"),
                    })?;
                // Checked before the node exists: creating it already writes into the
                // registry, and a planted one must not see this client at all.
                check_registry(&iox_config)?;
                registry_root = iox_config.global.root_path().as_str().to_string();
                builder
                    .config(&without_dead_node_scans(iox_config))
                    .create::<ipc::Service>()
            }
            None => {
                check_registry(Config::global_config())?;
                registry_root = Config::global_config()
                    .global
                    .root_path()
                    .as_str()
                    .to_string();
                builder
                    .config(&without_dead_node_scans(Config::global_config().clone()))
                    .create::<ipc::Service>()
            }
        }
        .map_err(|e| match e {
            NodeCreationFailure::InsufficientPermissions => ClientError::Permission {
                resource: format!("the iceoryx2 registry {registry_root}"),
                detail: format!("{e:?} creating the node"),
            },
            other => ClientError::Node {
                detail: format!("{other:?}"),
            },
        })?;

        let mut client = Client {
            drive_id,
            max_age: config.max_age,
            retry_ns: duration_ns(config.retry_interval),
            wake: WakeGuard::new(duration_ns(config.retry_interval)),
            names,
            node,
            ports: None,
            waiting: None,
            held: Held::default(),
            next_maintenance_ns: 0,
            next_cleanup_ns: 0,
            next_holder_check_ns: 0,
            inline_reconnect: config.inline_reconnect,
            last_error: None,
        };
        if let Some(services) = client.open_services(true)? {
            match client.subscribe(services) {
                Ok(ports) => {
                    client.ports = Some(ports);
                    client.held.stats.connects += 1;
                }
                Err((_, e)) => return Err(e),
            }
        }
        client.next_maintenance_ns = monotonic_now_ns().saturating_add(client.retry_ns);
        Ok(client)
    }

    /// The drive this client follows.
    pub fn drive_id(&self) -> u32 {
        self.drive_id
    }

    /// The newest reading, after draining every estimate that arrived. Never blocks.
    pub fn latest(&mut self) -> Reading {
        let now_ns = monotonic_now_ns();
        self.maintain(now_ns);
        self.drain_estimates(now_ns);
        self.reading_at(monotonic_now_ns())
    }

    /// Waits, without spinning, until an estimate arrives that no earlier `latest()` or
    /// `wait_next()` call returned, or until `timeout` passes; then returns the newest
    /// reading (which is [`Reading::Stale`] if the wait timed out on an old estimate).
    ///
    /// Blocks on the daemon's `estimate_events` service (iceoryx2 listener). While no
    /// estimator is reachable it sleeps in steps of [`ClientConfig::retry_interval`] and
    /// retries opening the services. Returns early, with the current reading, when a
    /// signal interrupts the wait, so a caller can check its shutdown flag.
    pub fn wait_next(&mut self, timeout: Duration) -> Reading {
        let start_ns = monotonic_now_ns();
        let deadline_ns = start_ns.saturating_add(duration_ns(timeout));
        let mut now_ns = start_ns;
        // Whether the last wait reported a notification; `None` before the first wait.
        let mut notified: Option<bool> = None;
        loop {
            self.maintain(now_ns);
            let got = self.drain_estimates(now_ns);
            if let Some(notified) = notified {
                self.wake.after_wait(now_ns, got, notified);
                self.held.stats.late_wakeups = self.wake.late_wakeups();
            } else if got > 0 {
                self.wake.after_wait(now_ns, got, true);
            }
            if got > 0 || now_ns >= deadline_ns {
                return self.reading_at(monotonic_now_ns());
            }
            let slice = Duration::from_nanos((deadline_ns - now_ns).min(self.wake.slice_ns()));
            notified = Some(false);
            let wait_start_ns = monotonic_now_ns();
            match &self.ports {
                Some(p) => match p.listener.timed_wait(|_| {}, slice) {
                    // By the time, not the count: a lost wake-up leaves its event bits
                    // set, and the wait that ends on its timeout reports them.
                    Ok(_) => {
                        notified = Some(
                            monotonic_now_ns().saturating_sub(wait_start_ns) < duration_ns(slice),
                        )
                    }
                    Err(ListenerWaitError::InterruptSignal) => {
                        return self.reading_at(monotonic_now_ns());
                    }
                    Err(_) => {
                        // A broken listener must not turn the wait into a busy loop.
                        self.held.stats.ipc_errors += 1;
                        std::thread::sleep(slice);
                    }
                },
                None => std::thread::sleep(slice),
            }
            now_ns = monotonic_now_ns();
        }
    }

    /// The newest [`DriveStatus`] received (kept across reconnections); `None` before the
    /// first. Its age is `clock::age_of(status.publish_timestamp_ns)`.
    pub fn status(&mut self) -> Option<DriveStatus> {
        let now_ns = monotonic_now_ns();
        self.maintain(now_ns);
        if let Some(p) = &self.ports {
            loop {
                match p.status_sub.receive() {
                    Ok(Some(sample)) => {
                        let s = *sample.payload();
                        if s.drive_id == self.drive_id {
                            self.held.status = Some(s);
                        } else {
                            self.held.stats.wrong_drive += 1;
                        }
                    }
                    Ok(None) => break,
                    Err(_) => {
                        self.held.stats.ipc_errors += 1;
                        break;
                    }
                }
            }
        }
        self.held.status
    }

    /// Whether the daemon's services are open right now.
    pub fn is_connected(&self) -> bool {
        self.ports.is_some()
    }

    /// Whether a publisher is registered on the estimates service (a `kill -9`ed daemon
    /// stays registered until dead-node cleanup removes it).
    pub fn estimator_present(&self) -> bool {
        self.ports
            .as_ref()
            .is_some_and(|p| p.estimates.dynamic_config().number_of_publishers() > 0)
    }

    pub fn stats(&self) -> ClientStats {
        self.held.stats
    }

    /// Why the last attempt to (re)open the services was refused, if it was. Cleared by
    /// the next successful connection.
    pub fn last_error(&self) -> Option<&ClientError> {
        self.last_error.as_ref()
    }

    fn reading_at(&self, now_ns: u64) -> Reading {
        // Publisher presence only matters (and is only looked up) without any estimate.
        let present = self.held.newest.is_none() && self.estimator_present();
        Reading::classify(self.held.newest.as_ref(), now_ns, self.max_age, present)
    }

    /// Copies every pending estimate out (each slice holds one wake-up of the daemon,
    /// oldest first); returns how many were accepted.
    fn drain_estimates(&mut self, now_ns: u64) -> usize {
        let Some(p) = &self.ports else {
            return 0;
        };
        let mut accepted = 0;
        loop {
            match p.estimate_sub.receive() {
                Ok(Some(slice)) => {
                    for est in slice.payload() {
                        accepted += usize::from(self.held.accept(est, self.drive_id, now_ns));
                    }
                }
                Ok(None) => break,
                Err(_) => {
                    self.held.stats.ipc_errors += 1;
                    break;
                }
            }
        }
        accepted
    }

    /// Reopens or cleans up when nothing arrives; does nothing more than a comparison
    /// while estimates flow. While every slot is taken (see [`Services`]) a retry only
    /// reads the port counts in shared memory and checks that the holders' processes
    /// live (a `kill(pid, 0)` each), so it stays in the microseconds; the expensive work
    /// (opening services, iceoryx2's dead-node scans, creating ports) runs only when it
    /// can succeed: no service yet, a free slot, or a holder that died.
    fn maintain(&mut self, now_ns: u64) {
        if !self.inline_reconnect || now_ns < self.next_maintenance_ns {
            return;
        }
        self.next_maintenance_ns = now_ns.saturating_add(self.retry_ns);
        self.maintenance(now_ns);
    }

    /// The connection work that [`Client::latest`], [`Client::wait_next`] and
    /// [`Client::status`] otherwise do once per retry interval, now: reopen absent
    /// services, subscribe when a slot freed, drop a publisher-less service, clean up
    /// after a dead daemon. Does nothing while estimates arrive. For a client configured
    /// with `inline_reconnect: false`, call it regularly (every `retry_interval`, say)
    /// outside the time-critical path; it may take a few milliseconds.
    pub fn maintain_connection(&mut self) {
        let now_ns = monotonic_now_ns();
        self.next_maintenance_ns = now_ns.saturating_add(self.retry_ns);
        self.maintenance(now_ns);
    }

    fn maintenance(&mut self, now_ns: u64) {
        let quiet_ns = self
            .held
            .newest_rx_ns
            .map_or(u64::MAX, |t| now_ns.saturating_sub(t));
        if quiet_ns < self.retry_ns {
            return;
        }
        let Some(p) = &self.ports else {
            match self.waiting.take() {
                Some(services) => self.retry_waiting(services, now_ns),
                None => self.reopen(now_ns),
            }
            return;
        };
        if p.estimates.dynamic_config().number_of_publishers() == 0 {
            // Nobody publishes: the service may be an orphan that the daemon cannot see
            // any more (removed and created anew). Let go of it and look again; if we
            // were its last user, iceoryx2 removes it now.
            self.ports = None;
            self.reopen(now_ns);
            return;
        }
        if quiet_ns > duration_ns(self.max_age) && now_ns >= self.next_cleanup_ns {
            self.next_cleanup_ns = now_ns.saturating_add(duration_ns(DEAD_NODE_CLEANUP_INTERVAL));
            // A publisher registered but silent: a `kill -9`ed daemon, whose port only
            // iceoryx2's dead-node cleanup removes. That scan reads every node's details
            // (milliseconds), so it runs only when a publisher's process is gone.
            let mut dead = false;
            p.estimates.dynamic_config().list_publishers(|d| {
                dead |= process_gone(&d.node_id);
                CallbackProgression::Continue
            });
            if dead {
                let state = p.estimates.try_cleanup_dead_nodes();
                self.held.stats.dead_nodes_cleaned += state.cleanups;
            }
        }
    }

    /// Opens the services and subscribes.
    fn reopen(&mut self, now_ns: u64) {
        match self.open_services(false) {
            Ok(Some(services)) => self.retry_waiting(services, now_ns),
            Ok(None) => {}
            Err(e) => self.last_error = Some(e),
        }
    }

    /// Subscribes to opened services, or keeps them to look again later when their port
    /// tables are full.
    fn retry_waiting(&mut self, services: Services, now_ns: u64) {
        if services.estimates.dynamic_config().number_of_publishers() == 0 {
            // The daemon went while we waited: its successor may create the services
            // anew, which only a fresh opening finds.
            drop(services);
            if let Ok(Some(services)) = self.open_services(false) {
                self.waiting = Some(services);
            }
            return;
        }
        let known_full = matches!(self.last_error, Some(ClientError::PortLimit { .. }));
        // Whether a holder died is looked at once per cleanup interval (a `kill(pid, 0)`
        // per slot), the port counts on every retry.
        let check_holders = !services.cleanup_futile && now_ns >= self.next_holder_check_ns;
        if check_holders {
            self.next_holder_check_ns =
                now_ns.saturating_add(duration_ns(DEAD_NODE_CLEANUP_INTERVAL));
        }
        if known_full
            && self.full_table(&services).is_some()
            && !(check_holders && holder_gone(&services))
        {
            // Still full of live clients: nothing to do but look again later (the
            // refusal reported stays as it is).
            self.waiting = Some(services);
            return;
        }
        match self.subscribe(services) {
            Ok(ports) => {
                self.ports = Some(ports);
                self.held.stats.connects += 1;
                self.last_error = None;
            }
            Err((services, e)) => {
                self.waiting = Some(services);
                self.last_error = Some(e);
            }
        }
    }

    /// The port table of `s` that has no room for this client, if one is full.
    fn full_table(&self, s: &Services) -> Option<Full> {
        let e = s.estimates.dynamic_config().number_of_subscribers();
        if e >= s.estimates.static_config().max_subscribers() {
            return Some(Full::Estimates);
        }
        let l = s.events.dynamic_config().number_of_listeners();
        if l >= s.events.static_config().max_listeners() {
            return Some(Full::Events);
        }
        let st = s.status.dynamic_config().number_of_subscribers();
        if st >= s.status.static_config().max_subscribers() {
            return Some(Full::Status);
        }
        None
    }

    /// The refusal for a full table, naming its holders.
    fn limit_error(&self, s: &Services, full: Full) -> ClientError {
        let (service, what, max, holders) = match full {
            Full::Estimates => {
                let (nodes, max) = subscriber_nodes(&s.estimates);
                let holders = describe_service_nodes(&nodes, &s.estimates);
                (&self.names.estimates, "subscribers", max, holders)
            }
            Full::Status => {
                let (nodes, max) = subscriber_nodes(&s.status);
                let holders = describe_service_nodes(&nodes, &s.status);
                (&self.names.status, "subscribers", max, holders)
            }
            Full::Events => {
                let mut nodes = Vec::new();
                s.events.dynamic_config().list_listeners(|d| {
                    nodes.push(d.node_id);
                    CallbackProgression::Continue
                });
                let holders = describe_service_nodes(&nodes, &s.events);
                let max = s.events.static_config().max_listeners();
                (&self.names.estimate_events, "listeners", max, holders)
            }
        };
        ClientError::PortLimit {
            service: service.as_str().to_string(),
            what,
            max,
            holders,
        }
    }

    /// Creates this client's ports on opened services. A full table is seen from the port
    /// counts before any port is built (iceoryx2 only finds it out after connecting to
    /// every publisher, milliseconds later); when a holder of a full table died, its
    /// resources are removed first (iceoryx2's dead-node cleanup), which frees its slot.
    fn subscribe(&mut self, mut s: Services) -> Result<Ports, (Services, ClientError)> {
        if self.full_table(&s).is_some() && !s.cleanup_futile && holder_gone(&s) {
            let mut cleaned = s.estimates.try_cleanup_dead_nodes().cleanups;
            cleaned += s.events.try_cleanup_dead_nodes().cleanups;
            cleaned += s.status.try_cleanup_dead_nodes().cleanups;
            self.held.stats.dead_nodes_cleaned += cleaned;
            s.cleanup_futile = cleaned == 0;
        }
        if let Some(full) = self.full_table(&s) {
            let e = self.limit_error(&s, full);
            return Err((s, e));
        }
        let port_err = |service: &ServiceName, detail: String| ClientError::Open {
            service: service.as_str().to_string(),
            detail,
        };
        use iceoryx2::port::listener::ListenerCreateError;
        use iceoryx2::port::subscriber::SubscriberCreateError;
        let estimate_sub = match s
            .estimates
            .subscriber_builder()
            .buffer_size(ESTIMATE_SUBSCRIBER_BUFFER.max(qos::ESTIMATE_HISTORY))
            .history_request(qos::ESTIMATE_HISTORY)
            .create()
        {
            Ok(sub) => sub,
            Err(SubscriberCreateError::ExceedsMaxSupportedSubscribers) => {
                let e = self.limit_error(&s, Full::Estimates);
                return Err((s, e));
            }
            Err(other) => {
                let e = port_err(&self.names.estimates, format!("subscriber: {other:?}"));
                return Err((s, e));
            }
        };
        let listener = match s.events.listener_builder().create() {
            Ok(l) => l,
            Err(ListenerCreateError::ExceedsMaxSupportedListeners) => {
                drop(estimate_sub);
                let e = self.limit_error(&s, Full::Events);
                return Err((s, e));
            }
            Err(other) => {
                drop(estimate_sub);
                let e = port_err(&self.names.estimate_events, format!("listener: {other:?}"));
                return Err((s, e));
            }
        };
        let status_sub = match s
            .status
            .subscriber_builder()
            .buffer_size(STATUS_SUBSCRIBER_BUFFER.max(qos::STATUS_HISTORY))
            .history_request(qos::STATUS_HISTORY)
            .create()
        {
            Ok(sub) => sub,
            Err(SubscriberCreateError::ExceedsMaxSupportedSubscribers) => {
                drop((estimate_sub, listener));
                let e = self.limit_error(&s, Full::Status);
                return Err((s, e));
            }
            Err(other) => {
                drop((estimate_sub, listener));
                let e = port_err(&self.names.status, format!("subscriber: {other:?}"));
                return Err((s, e));
            }
        };
        Ok(Ports {
            estimates: s.estimates,
            estimate_sub,
            _events: s.events,
            listener,
            _status: s.status,
            status_sub,
        })
    }

    /// Opens the three services of the drive; `Ok(None)` when they are not there yet.
    /// With `refuse_full` (a connect, which fails rather than waits), a full subscriber
    /// table of `estimates` is refused before the other two services are opened (each
    /// opening costs about a millisecond), after removing the resources of a holder
    /// whose process is gone.
    fn open_services(&self, refuse_full: bool) -> Result<Option<Services>, ClientError> {
        let estimates = match self
            .node
            .service_builder(&self.names.estimates)
            .publish_subscribe::<[TemperatureEstimate]>()
            .history_size(qos::ESTIMATE_HISTORY)
            .enable_safe_overflow(true)
            .open()
        {
            Ok(f) => f,
            Err(e) => {
                return self.refused_or_absent(
                    &self.names.estimates,
                    MessagingPattern::PublishSubscribe,
                    pubsub_open_kind(e),
                    e,
                );
            }
        };
        if refuse_full {
            let full = |f: &EstimateFactory| {
                f.dynamic_config().number_of_subscribers() >= f.static_config().max_subscribers()
            };
            if full(&estimates) {
                let mut gone = false;
                estimates.dynamic_config().list_subscribers(|d| {
                    gone |= process_gone(&d.node_id);
                    CallbackProgression::Continue
                });
                if gone {
                    estimates.try_cleanup_dead_nodes();
                }
                if full(&estimates) {
                    let (nodes, max) = subscriber_nodes(&estimates);
                    return Err(ClientError::PortLimit {
                        service: self.names.estimates.as_str().to_string(),
                        what: "subscribers",
                        max,
                        holders: describe_service_nodes(&nodes, &estimates),
                    });
                }
            }
        }
        let events = match self
            .node
            .service_builder(&self.names.estimate_events)
            .event()
            .open()
        {
            Ok(f) => f,
            Err(e) => {
                return self.refused_or_absent(
                    &self.names.estimate_events,
                    MessagingPattern::Event,
                    event_open_kind(e),
                    e,
                );
            }
        };
        let status = match self
            .node
            .service_builder(&self.names.status)
            .publish_subscribe::<DriveStatus>()
            .history_size(qos::STATUS_HISTORY)
            .enable_safe_overflow(true)
            .open()
        {
            Ok(f) => f,
            Err(e) => {
                return self.refused_or_absent(
                    &self.names.status,
                    MessagingPattern::PublishSubscribe,
                    pubsub_open_kind(e),
                    e,
                );
            }
        };
        Ok(Some(Services {
            estimates,
            events,
            status,
            cleanup_futile: false,
        }))
    }
}

/// `config` without iceoryx2's automatic dead-node scans (on node creation and
/// destruction: every node of the machine; on each service opening: every node of the
/// service). Each scan reads and parses every node's details file, about a millisecond
/// per node: with 16 clients connected that made a refused connect take 31-72 ms and a
/// retry block `latest()` for 15-53 ms. The client cleans up where it matters instead: a
/// full port table whose holder's process is gone, a silent publisher whose process is
/// gone ([`Client`]'s maintenance), and the daemon cleans up at its start.
fn without_dead_node_scans(mut config: Config) -> Config {
    config.global.node.cleanup_dead_nodes_on_creation = false;
    config.global.node.cleanup_dead_nodes_on_destruction = false;
    config.global.service.cleanup_dead_nodes_on_open = false;
    config
}

/// Whether the process of node `id` is gone, by `kill(pid, 0)`: a cheap hint (no file is
/// read), confirmed by iceoryx2's own dead-node check before anything is removed. A
/// process of another user answers `EPERM`, and so counts as alive.
fn process_gone(id: &iceoryx2::identifiers::UniqueNodeId) -> bool {
    let Ok(pid) = id.pid::<ipc::Service>() else {
        return false;
    };
    // SAFETY: signal 0 only checks that the process exists; nothing is sent.
    let r = unsafe { libc::kill(pid.value(), 0) };
    r == -1 && std::io::Error::last_os_error().raw_os_error() == Some(libc::ESRCH)
}

/// Whether a process holding a port of `s`'s services is gone (see [`process_gone`]).
fn holder_gone(s: &Services) -> bool {
    // A client holds one slot in each table: its estimates subscriber stands for all.
    let mut gone = false;
    let mut last = None;
    s.estimates.dynamic_config().list_subscribers(|d| {
        if last != Some(d.node_id) {
            last = Some(d.node_id);
            gone |= process_gone(&d.node_id);
        }
        CallbackProgression::Continue
    });
    if !gone {
        s.events.dynamic_config().list_listeners(|d| {
            if last != Some(d.node_id) {
                last = Some(d.node_id);
                gone |= process_gone(&d.node_id);
            }
            CallbackProgression::Continue
        });
    }
    gone
}

impl Client {
    fn refused_or_absent<E: std::fmt::Debug>(
        &self,
        service: &ServiceName,
        pattern: MessagingPattern,
        kind: ServiceOpenKind,
        e: E,
    ) -> Result<Option<Services>, ClientError> {
        let detail = format!("{e:?}");
        Err(match kind {
            ServiceOpenKind::Absent => return Ok(None),
            ServiceOpenKind::Incompatible(cause) => ClientError::Incompatible {
                service: service.as_str().to_string(),
                cause,
                detail,
                holders: self.service_holders(service, pattern),
            },
            ServiceOpenKind::Permission => ClientError::Permission {
                resource: format!("service {}", service.as_str()),
                detail,
            },
            ServiceOpenKind::Other => ClientError::Open {
                service: service.as_str().to_string(),
                detail,
            },
        })
    }

    /// The nodes registered at a service (see [`describe_nodes`]).
    fn service_holders(&self, service: &ServiceName, pattern: MessagingPattern) -> String {
        match ipc::Service::details(service, self.node.config(), pattern) {
            Ok(Some(details)) => {
                let ids: Vec<_> = details
                    .dynamic_details
                    .map(|d| d.nodes.iter().map(|n| *n.node_id()).collect())
                    .unwrap_or_default();
                if ids.is_empty() {
                    "no node".into()
                } else {
                    describe_nodes(&ids, self.node.config())
                }
            }
            Ok(None) => "nobody (removed meanwhile)".into(),
            Err(e) => format!("unknown nodes ({e:?})"),
        }
    }
}

/// The nodes of a service's subscribers (one entry per subscriber), and the service's
/// limit.
fn subscriber_nodes<T: std::fmt::Debug + IceoryxSend + ?Sized>(
    factory: &publish_subscribe::PortFactory<ipc::Service, T, ()>,
) -> (Vec<iceoryx2::identifiers::UniqueNodeId>, usize) {
    let mut nodes = Vec::new();
    factory.dynamic_config().list_subscribers(|d| {
        nodes.push(d.node_id);
        CallbackProgression::Continue
    });
    (nodes, factory.static_config().max_subscribers())
}

/// `` `name` pid N ×k, ... `` from iceoryx2's node list (the pid is part of the node id,
/// so it is known even for a node that is no longer listed).
fn describe_nodes(ids: &[iceoryx2::identifiers::UniqueNodeId], config: &Config) -> String {
    describe_nodes_listed(ids, |f| {
        let _ = Node::<ipc::Service>::list(config, f);
    })
}

/// [`describe_nodes`] with the names looked up among the nodes of one service only (a
/// few), not every node of the machine (each costs a read of its details file: with many
/// drives and clients, milliseconds).
fn describe_service_nodes<F: PortFactory<Service = ipc::Service>>(
    ids: &[iceoryx2::identifiers::UniqueNodeId],
    factory: &F,
) -> String {
    describe_nodes_listed(ids, |f| {
        let _ = factory.nodes(f);
    })
}

type NodeVisitor<'a> = &'a mut dyn FnMut(NodeState<ipc::Service>) -> CallbackProgression;

fn describe_nodes_listed(
    ids: &[iceoryx2::identifiers::UniqueNodeId],
    list: impl FnOnce(NodeVisitor<'_>),
) -> String {
    let mut names: Vec<(iceoryx2::identifiers::UniqueNodeId, String)> = Vec::new();
    list(&mut |state| {
        let id = *state.node_id();
        if ids.contains(&id) {
            let name = match &state {
                NodeState::Alive(v) => v.details().as_ref().map(|d| d.name().to_string()),
                NodeState::Dead(v) => v.details().as_ref().map(|d| format!("{} (dead)", d.name())),
                _ => None,
            };
            names.push((id, name.unwrap_or_else(|| "?".into())));
        }
        CallbackProgression::Continue
    });
    let mut out: Vec<(String, usize)> = Vec::new();
    for id in ids {
        let pid = id
            .pid::<ipc::Service>()
            .map_or_else(|_| "?".to_string(), |p| p.value().to_string());
        let name = names
            .iter()
            .find(|(n, _)| n == id)
            .map_or("?", |(_, name)| name.as_str());
        let text = format!("`{name}` pid {pid}");
        match out.iter_mut().find(|(t, _)| *t == text) {
            Some((_, count)) => *count += 1,
            None => out.push((text, 1)),
        }
    }
    out.iter()
        .map(|(t, n)| {
            if *n > 1 {
                format!("{t} ×{n}")
            } else {
                t.clone()
            }
        })
        .collect::<Vec<_>>()
        .join(", ")
}
