//! iceoryx2 plumbing shared by the daemon, the producer and the tools.
//!
//! Every pmtemp service is opened here with the settings of [`pmtemp_shared::qos`], so that
//! whichever process creates a service first (daemon, producer or a client) creates it the
//! way every other process expects; iceoryx2 refuses to open a service whose settings are
//! smaller than what the opener asks for. Nodes are created with iceoryx2's own signal
//! handling disabled: the programs install their own SIGINT/SIGTERM/SIGHUP handlers
//! (signal-hook) and must see those signals themselves.
//!
//! Time is `CLOCK_MONOTONIC` in nanoseconds everywhere ([`now_ns`]), the clock the message
//! timestamps are defined on.

use anyhow::{Context, Result};
use iceoryx2::node::NodeView;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::event::PortFactory as EventFactory;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory as PubSubFactory;
use pmtemp_shared::{DriveStatus, InverterSample, TemperatureEstimate, qos};

pub mod sem;
pub use sem::EventTrigger;

/// The iceoryx2 service flavour every pmtemp process uses: inter-process, shared memory.
pub type Svc = ipc::Service;

pub type SamplePublisher = Publisher<Svc, InverterSample, ()>;
pub type SampleSubscriber = Subscriber<Svc, InverterSample, ()>;
/// Estimates travel as slices: what one wake-up produced for a drive, oldest first
/// ([`qos::ESTIMATE_SLICE_MAX`]).
pub type EstimatePublisher = Publisher<Svc, [TemperatureEstimate], ()>;
pub type EstimateSubscriber = Subscriber<Svc, [TemperatureEstimate], ()>;
pub type EstimateFactory = PubSubFactory<Svc, [TemperatureEstimate], ()>;
pub type StatusPublisher = Publisher<Svc, DriveStatus, ()>;
pub type StatusSubscriber = Subscriber<Svc, DriveStatus, ()>;
pub type EventNotifier = Notifier<Svc>;
pub type EventListener = Listener<Svc>;

/// `CLOCK_MONOTONIC` now, in nanoseconds.
pub fn now_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec; CLOCK_MONOTONIC always exists on Linux,
    // so the call cannot fail.
    unsafe {
        libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts);
    }
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// Sleeps until `CLOCK_MONOTONIC` reaches `deadline_ns` (absolute, so repeated sleeps do
/// not accumulate drift). Returns early only on a signal; callers re-check their flags.
pub fn sleep_until_ns(deadline_ns: u64) {
    let ts = libc::timespec {
        tv_sec: (deadline_ns / 1_000_000_000) as libc::time_t,
        tv_nsec: (deadline_ns % 1_000_000_000) as libc::c_long,
    };
    // SAFETY: `ts` is a valid timespec and the remainder pointer may be null with
    // TIMER_ABSTIME. EINTR simply returns early, which is what we want.
    unsafe {
        libc::clock_nanosleep(
            libc::CLOCK_MONOTONIC,
            libc::TIMER_ABSTIME,
            &ts,
            std::ptr::null_mut(),
        );
    }
}

/// Sets this thread's timer slack to 1 ns. The default slack of 50 µs lets the kernel
/// delay every timed wake-up by up to a whole 20 kHz period.
pub fn minimise_timer_slack() {
    // SAFETY: PR_SET_TIMERSLACK takes one integer argument and has no memory effects.
    unsafe {
        libc::prctl(libc::PR_SET_TIMERSLACK, 1 as libc::c_ulong, 0, 0, 0);
    }
}

/// Quiets iceoryx2's own console logger down to errors unless `IOX2_LOG_LEVEL` says
/// otherwise; our programs log through `tracing`.
pub fn init_iceoryx2_logging() {
    set_log_level_from_env_or(LogLevel::Error);
}

/// Removes the shared-memory resources that dead nodes (processes killed without cleanup,
/// on this machine and iceoryx2 configuration) left behind. Only nodes that iceoryx2 has
/// verified dead are touched; live nodes of other programs are never affected. Returns the
/// number of nodes cleaned.
pub fn cleanup_dead_nodes() -> usize {
    let mut dead = Vec::new();
    let listed = Node::<Svc>::list(Config::global_config(), |state| {
        if let NodeState::Dead(view) = state {
            dead.push(view);
        }
        CallbackProgression::Continue
    });
    if let Err(e) = listed {
        tracing::warn!("cannot list iceoryx2 nodes to clean up dead ones: {e}");
        return 0;
    }
    let mut cleaned = 0;
    for view in dead {
        let who = view
            .details()
            .as_ref()
            .map(|d| format!("`{}` (pid {})", d.name().as_str(), d.process_id().value()))
            .unwrap_or_else(|| "<unknown>".to_string());
        match view.try_remove_stale_resources() {
            Ok(()) => {
                cleaned += 1;
                tracing::info!("removed stale iceoryx2 resources of dead node {who}");
            }
            Err(e) => tracing::warn!("cannot remove resources of dead node {who}: {e}"),
        }
    }
    cleaned
}

/// Creates an iceoryx2 node called `name` (shown by `iox2 node list`), after cleaning up
/// resources of dead nodes so that a restart never fails on leftovers.
pub fn create_node(name: &str) -> Result<Node<Svc>> {
    check_registry_owner(Config::global_config())?;
    cleanup_dead_nodes();
    let node_name = NodeName::new(name)
        .map_err(|e| anyhow::anyhow!("invalid iceoryx2 node name `{name}`: {e:?}"))?;
    NodeBuilder::new()
        .name(&node_name)
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<Svc>()
        .with_context(|| {
            format!(
                "cannot create iceoryx2 node `{name}` (is /dev/shm writable and \
                 {} accessible?)",
                Config::global_config().global.root_path().as_str()
            )
        })
}

/// Refuses an iceoryx2 registry (root, service and node directories) that another user
/// controls. Whoever owns those directories, or may write to them, can plant service
/// records and shared-memory segments that pmtemp processes would open and trust: fake
/// samples for the daemon, fake estimates for protection. With the default root in
/// `/tmp`, another user could create it before pmtemp first runs; the deployment creates
/// it at boot (`deploy/pmtemp.tmpfiles`), and this check makes a planted one an error.
pub fn check_registry_owner(config: &Config) -> Result<()> {
    use std::os::unix::fs::MetadataExt;
    let global = &config.global;
    // SAFETY: geteuid has no preconditions.
    let euid = unsafe { libc::geteuid() };
    for dir in [*global.root_path(), global.service_dir(), global.node_dir()] {
        let dir = dir.as_str().to_string();
        let meta = match std::fs::metadata(&dir) {
            Ok(m) => m,
            // Created by the first node, with iceoryx2's owner-only modes.
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => continue,
            Err(e) => {
                return Err(anyhow::anyhow!(
                    "cannot check the iceoryx2 directory {dir}: {e}"
                ));
            }
        };
        let (uid, mode) = (meta.uid(), meta.mode() & 0o7777);
        if uid != euid && uid != 0 {
            anyhow::bail!(
                "the iceoryx2 directory {dir} belongs to uid {uid}, not to this user (uid \
                 {euid}) or root: that user could plant fake pmtemp services (fake samples or \
                 estimates); remove it, or create it for the pmtemp user before anything runs \
                 (deploy/pmtemp.tmpfiles)"
            );
        }
        if mode & 0o022 != 0 {
            anyhow::bail!(
                "the iceoryx2 directory {dir} has mode {mode:o}: users other than its owner \
                 may write to it and could plant fake pmtemp services; make it 0750 \
                 (`chmod 0750 {dir}`, see deploy/pmtemp.tmpfiles)"
            );
        }
    }
    Ok(())
}

fn service_name(name: &str) -> Result<ServiceName> {
    ServiceName::new(name).map_err(|e| anyhow::anyhow!("invalid service name `{name}`: {e:?}"))
}

/// Opens (or creates) the sample service of a drive.
pub fn sample_service(
    node: &Node<Svc>,
    name: &str,
) -> Result<PubSubFactory<Svc, InverterSample, ()>> {
    node.service_builder(&service_name(name)?)
        .publish_subscribe::<InverterSample>()
        .enable_safe_overflow(true)
        .max_publishers(qos::SAMPLE_MAX_PUBLISHERS)
        .max_subscribers(qos::SAMPLE_MAX_SUBSCRIBERS)
        .subscriber_max_buffer_size(qos::SAMPLE_BUFFER)
        .history_size(0)
        .max_nodes(qos::MAX_NODES)
        .open_or_create()
        .map_err(|e| pubsub_open_error(name, type_name_of::<InverterSample>(), e))
}

/// Opens (or creates) the estimate service of a drive.
pub fn estimate_service(node: &Node<Svc>, name: &str) -> Result<EstimateFactory> {
    node.service_builder(&service_name(name)?)
        .publish_subscribe::<[TemperatureEstimate]>()
        .enable_safe_overflow(true)
        .max_publishers(qos::ESTIMATE_MAX_PUBLISHERS)
        .max_subscribers(qos::ESTIMATE_MAX_SUBSCRIBERS)
        .subscriber_max_buffer_size(qos::ESTIMATE_BUFFER)
        .history_size(qos::ESTIMATE_HISTORY)
        .max_nodes(qos::MAX_NODES)
        .open_or_create()
        .map_err(|e| pubsub_open_error(name, type_name_of::<TemperatureEstimate>(), e))
}

/// Opens (or creates) the status service of a drive.
pub fn status_service(node: &Node<Svc>, name: &str) -> Result<PubSubFactory<Svc, DriveStatus, ()>> {
    node.service_builder(&service_name(name)?)
        .publish_subscribe::<DriveStatus>()
        .enable_safe_overflow(true)
        .max_publishers(qos::ESTIMATE_MAX_PUBLISHERS)
        .max_subscribers(qos::ESTIMATE_MAX_SUBSCRIBERS)
        .subscriber_max_buffer_size(qos::STATUS_BUFFER)
        .history_size(qos::STATUS_HISTORY)
        .max_nodes(qos::MAX_NODES)
        .open_or_create()
        .map_err(|e| pubsub_open_error(name, type_name_of::<DriveStatus>(), e))
}

/// Opens (or creates) an event service (`sample_events` or `estimate_events`).
pub fn event_service(node: &Node<Svc>, name: &str) -> Result<EventFactory<Svc>> {
    node.service_builder(&service_name(name)?)
        .event()
        .max_notifiers(qos::EVENT_MAX_NOTIFIERS)
        .max_listeners(qos::EVENT_MAX_LISTENERS)
        .max_nodes(qos::EVENT_MAX_NODES)
        .open_or_create()
        .map_err(|e| event_open_error(name, e))
}

/// An event service that exists with settings unlike the requested ones is
/// [`ServiceBlocked`] (its holders named); anything else says what may have happened.
pub fn event_open_error(
    name: &str,
    e: iceoryx2::service::builder::event::EventOpenOrCreateError,
) -> anyhow::Error {
    use iceoryx2::service::builder::event::{
        EventOpenError as Open, EventOpenOrCreateError as OpenOrCreate,
    };
    match e {
        OpenOrCreate::EventOpenError(
            Open::IncompatibleAttributes
            | Open::DoesNotSupportRequestedAmountOfNotifiers
            | Open::DoesNotSupportRequestedAmountOfListeners
            | Open::DoesNotSupportRequestedMaxEventId
            | Open::DoesNotSupportRequestedAmountOfNodes
            | Open::ExceedsMaxNumberOfNodes,
        ) => ServiceBlocked::settings(name, MessagingPattern::Event, &e).into(),
        e => anyhow::Error::new(e).context(open_hint(name)),
    }
}

/// A pmtemp service exists in a form pmtemp cannot use: with settings that do not fit
/// pmtemp's (`qos`; another program created it first, a consumer calling
/// `open_or_create()` with iceoryx2's defaults, say, or it has no room left for this
/// process), or carrying another message type (a process of another pmtemp release, or
/// another program that chose the name). It stays so while the processes holding it run;
/// once they are gone iceoryx2 removes it (or the dead-node cleanup does) and pmtemp
/// creates it properly, so the daemon waits and retries that drive instead of exiting.
#[derive(Debug)]
pub struct ServiceBlocked {
    pub service: String,
    /// What iceoryx2 said.
    pub detail: String,
    /// The nodes registered at the service, `` `name` pid N `` each.
    pub holders: String,
    pub cause: BlockedCause,
}

/// Why a [`ServiceBlocked`] service cannot be used.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum BlockedCause {
    /// Its settings (slots, buffers, history, overflow) do not fit.
    Settings,
    /// It carries another payload type than this build's.
    MessageType {
        /// This build's payload type name.
        ours: String,
        /// The existing service's payload type name, as iceoryx2 records it (`?` when
        /// its static details cannot be read).
        theirs: String,
    },
}

impl std::fmt::Display for ServiceBlocked {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let Self {
            service,
            detail,
            holders,
            cause,
        } = self;
        match cause {
            BlockedCause::Settings => write!(
                f,
                "iceoryx2 service `{service}` exists with settings pmtemp cannot use \
                 ({detail}); held by {holders}. Stop that process or make it open the service \
                 instead of creating it (settings in pmtemp_shared::qos); pmtemp takes the \
                 service over once it is gone"
            ),
            BlockedCause::MessageType { ours, theirs } => write!(
                f,
                "iceoryx2 service `{service}` carries another message type than this build's \
                 `{ours}` (pmtemp message layout version {}): it carries `{theirs}`; held by \
                 {holders}. It was created by a pmtemp process of another release, or by \
                 another program; stop it and run every pmtemp process (producer, daemon, \
                 clients) from the same release ({detail}); pmtemp takes the service over \
                 once it is gone",
                pmtemp_shared::LAYOUT_VERSION
            ),
        }
    }
}

impl std::error::Error for ServiceBlocked {}

impl ServiceBlocked {
    /// A service whose settings do not fit.
    pub fn settings(
        service: &str,
        pattern: MessagingPattern,
        detail: &dyn std::fmt::Debug,
    ) -> Self {
        Self {
            service: service.to_string(),
            detail: format!("{detail:?}"),
            holders: service_holders(service, pattern),
            cause: BlockedCause::Settings,
        }
    }

    /// A publish-subscribe service carrying another payload type than `ours`.
    pub fn message_type(service: &str, ours: &str, detail: &dyn std::fmt::Debug) -> Self {
        Self {
            service: service.to_string(),
            detail: format!("{detail:?}"),
            holders: service_holders(service, MessagingPattern::PublishSubscribe),
            cause: BlockedCause::MessageType {
                ours: ours.to_string(),
                theirs: payload_type_of(service).unwrap_or_else(|| "?".into()),
            },
        }
    }

    /// The gist for `DriveStatus::last_error` (96 bytes): which of the drive's services
    /// (the name after the drive's prefix), why, and the first holder.
    pub fn status_text(&self) -> String {
        let short = self
            .service
            .split_once("/drive-")
            .and_then(|(_, rest)| rest.split_once('/'))
            .map_or(self.service.as_str(), |(_, tail)| tail);
        let why = match self.cause {
            BlockedCause::Settings => "other settings",
            BlockedCause::MessageType { .. } => "other message type",
        };
        let holder = self.holders.split(", ").next().unwrap_or_default();
        format!("{short} blocked ({why}) by {holder}")
    }
}

/// The payload type name iceoryx2 recorded for the publish-subscribe service `service`.
fn payload_type_of(service: &str) -> Option<String> {
    use iceoryx2::service::static_config::messaging_pattern::MessagingPattern as Static;
    let name = ServiceName::new(service).ok()?;
    let details = Svc::details(
        &name,
        Config::global_config(),
        MessagingPattern::PublishSubscribe,
    )
    .ok()??;
    match details.static_details.messaging_pattern() {
        Static::PublishSubscribe(ps) => {
            Some(ps.message_type_details().payload.type_name().to_string())
        }
        _ => None,
    }
}

/// The nodes registered at a service, from iceoryx2's service details.
pub fn service_holders(service: &str, pattern: MessagingPattern) -> String {
    let Ok(name) = ServiceName::new(service) else {
        return "?".into();
    };
    match Svc::details(&name, Config::global_config(), pattern) {
        Ok(Some(details)) => {
            let nodes: Vec<String> = details
                .dynamic_details
                .map(|d| d.nodes.iter().map(|n| describe_node(n.node_id())).collect())
                .unwrap_or_default();
            if nodes.is_empty() {
                "no node any more (it is being removed)".into()
            } else {
                nodes.join(", ")
            }
        }
        Ok(None) => "nobody (it was removed meanwhile)".into(),
        Err(e) => format!("unknown nodes ({e:?})"),
    }
}

/// The name iceoryx2 gives pmtemp's payload type `T` (the layout version is part of it).
pub fn type_name_of<T: ZeroCopySend>() -> &'static str {
    // SAFETY: `type_name` is unsafe to implement, not to call.
    unsafe { <T as ZeroCopySend>::type_name() }
}

/// A publish-subscribe service that cannot be opened. One that exists with unusable
/// settings or another message type (`ours` is this build's payload type name) is
/// [`ServiceBlocked`]; a different message type is named as such, since it is what a
/// process built with another message layout meets (the layout version is part of every
/// pmtemp type name), and the generic hint would hide it.
pub fn pubsub_open_error(
    name: &str,
    ours: &str,
    e: iceoryx2::service::builder::publish_subscribe::PublishSubscribeOpenOrCreateError,
) -> anyhow::Error {
    use iceoryx2::service::builder::publish_subscribe::{
        PublishSubscribeOpenError as Open, PublishSubscribeOpenOrCreateError as OpenOrCreate,
    };
    match e {
        OpenOrCreate::PublishSubscribeOpenError(
            Open::IncompatibleAttributes
            | Open::DoesNotSupportRequestedMinBufferSize
            | Open::DoesNotSupportRequestedMinHistorySize
            | Open::DoesNotSupportRequestedMinSubscriberBorrowedSamples
            | Open::DoesNotSupportRequestedAmountOfPublishers
            | Open::DoesNotSupportRequestedAmountOfSubscribers
            | Open::DoesNotSupportRequestedAmountOfNodes
            | Open::IncompatibleOverflowBehavior
            | Open::ExceedsMaxNumberOfNodes,
        ) => ServiceBlocked::settings(name, MessagingPattern::PublishSubscribe, &e).into(),
        OpenOrCreate::PublishSubscribeOpenError(Open::IncompatibleTypes) => {
            ServiceBlocked::message_type(name, ours, &e).into()
        }
        e => anyhow::Error::new(e).context(open_hint(name)),
    }
}

fn open_hint(name: &str) -> String {
    format!(
        "cannot open iceoryx2 service `{name}`: another process may have created it with \
         other settings or message layout (mixed pmtemp versions?), or it was left behind \
         by a process of another user"
    )
}

/// The sample publisher of a drive. The samples service allows one publisher
/// (`qos::SAMPLE_MAX_PUBLISHERS`); when it is taken, the error names the node holding it.
pub fn sample_publisher(
    factory: &PubSubFactory<Svc, InverterSample, ()>,
) -> Result<SamplePublisher> {
    use iceoryx2::port::publisher::PublisherCreateError;
    match factory.publisher_builder().create() {
        Ok(p) => Ok(p),
        Err(PublisherCreateError::ExceedsMaxSupportedPublishers) => {
            let holders = publisher_nodes(factory);
            anyhow::bail!(
                "another producer already publishes on `{}`: {}; only one producer per \
                 drive may run, a second one's samples would mix with the first one's. Stop \
                 that process first, or give this producer another --drive (and the daemon \
                 a matching [[drives]] entry)",
                factory.name().as_str(),
                if holders.is_empty() {
                    "its node is not listed any more (retry)".to_string()
                } else {
                    holders.join(", ")
                }
            )
        }
        Err(e) => Err(anyhow::Error::new(e).context(format!(
            "cannot create the sample publisher on `{}`",
            factory.name().as_str()
        ))),
    }
}

/// The nodes holding a publisher on `factory`'s service, described by [`describe_node`].
pub fn publisher_nodes<T: std::fmt::Debug + ZeroCopySend>(
    factory: &PubSubFactory<Svc, T, ()>,
) -> Vec<String> {
    let mut ids = Vec::new();
    factory.dynamic_config().list_publishers(|d| {
        ids.push(d.node_id);
        CallbackProgression::Continue
    });
    ids.iter().map(describe_node).collect()
}

/// `` `name` pid N `` for a node, from iceoryx2's node list (the pid is part of the node
/// id, so it is known even for a node that is not listed), with its state unless alive.
pub fn describe_node(id: &iceoryx2::identifiers::UniqueNodeId) -> String {
    let pid = id
        .pid::<Svc>()
        .map_or_else(|_| "?".to_string(), |p| p.value().to_string());
    let mut found: Option<String> = None;
    let _ = Node::<Svc>::list(Config::global_config(), |state| {
        if state.node_id() != id {
            return CallbackProgression::Continue;
        }
        let name = |d: &Option<iceoryx2::node::NodeDetails>| {
            d.as_ref()
                .map_or_else(|| "?".to_string(), |d| d.name().as_str().to_string())
        };
        found = Some(match &state {
            NodeState::Alive(v) => format!("`{}` pid {pid}", name(v.details())),
            NodeState::Dead(v) => format!("`{}` pid {pid} (dead)", name(v.details())),
            NodeState::Inaccessible(_) => format!("pid {pid} (node not accessible)"),
            NodeState::Undefined(_) => format!("pid {pid} (node state unknown)"),
        });
        CallbackProgression::Stop
    });
    found.unwrap_or_else(|| format!("pid {pid}"))
}

pub fn sample_subscriber(
    factory: &PubSubFactory<Svc, InverterSample, ()>,
) -> Result<SampleSubscriber> {
    factory
        .subscriber_builder()
        .buffer_size(qos::SAMPLE_BUFFER)
        .create()
        .context("cannot create a sample subscriber (too many subscribers?)")
}

pub fn estimate_publisher(factory: &EstimateFactory) -> Result<EstimatePublisher> {
    factory
        .publisher_builder()
        .initial_max_slice_len(qos::ESTIMATE_SLICE_MAX)
        .create()
        .context("cannot create the estimate publisher (is another daemon serving this drive?)")
}

pub fn estimate_subscriber(factory: &EstimateFactory) -> Result<EstimateSubscriber> {
    factory
        .subscriber_builder()
        .buffer_size(qos::ESTIMATE_BUFFER)
        .create()
        .context("cannot create an estimate subscriber (too many subscribers?)")
}

/// Takes the estimates of an [`EstimateSubscriber`] one by one, in order, across the
/// slices they arrive in. Holds at most one received slice (one borrowed sample).
pub struct EstimateReader {
    subscriber: EstimateSubscriber,
    slice: Option<iceoryx2::sample::Sample<Svc, [TemperatureEstimate], ()>>,
    next: usize,
    slices: u64,
    estimates: u64,
}

impl EstimateReader {
    pub fn new(subscriber: EstimateSubscriber) -> Self {
        Self {
            subscriber,
            slice: None,
            next: 0,
            slices: 0,
            estimates: 0,
        }
    }

    /// The next estimate, or `None` when none is waiting.
    pub fn receive(&mut self) -> Result<Option<TemperatureEstimate>> {
        loop {
            if let Some(s) = &self.slice {
                if let Some(&e) = s.payload().get(self.next) {
                    self.next += 1;
                    self.estimates += 1;
                    return Ok(Some(e));
                }
                self.slice = None;
            }
            match self.subscriber.receive() {
                Ok(Some(s)) => {
                    self.slice = Some(s);
                    self.next = 0;
                    self.slices += 1;
                }
                Ok(None) => return Ok(None),
                Err(e) => anyhow::bail!("cannot receive estimates: {e:?}"),
            }
        }
    }

    /// Slices received so far.
    pub fn slices(&self) -> u64 {
        self.slices
    }

    /// Estimates taken so far.
    pub fn estimates(&self) -> u64 {
        self.estimates
    }
}

pub fn status_publisher(factory: &PubSubFactory<Svc, DriveStatus, ()>) -> Result<StatusPublisher> {
    factory
        .publisher_builder()
        .create()
        .context("cannot create the status publisher (is another daemon serving this drive?)")
}

pub fn status_subscriber(
    factory: &PubSubFactory<Svc, DriveStatus, ()>,
) -> Result<StatusSubscriber> {
    factory
        .subscriber_builder()
        .buffer_size(qos::STATUS_BUFFER)
        .create()
        .context("cannot create a status subscriber (too many subscribers?)")
}

pub fn notifier(factory: &EventFactory<Svc>) -> Result<EventNotifier> {
    factory
        .notifier_builder()
        .create()
        .context("cannot create an event notifier")
}

pub fn listener(factory: &EventFactory<Svc>) -> Result<EventListener> {
    factory
        .listener_builder()
        .create()
        .context("cannot create an event listener")
}

/// Publishes one value zero-copy: loans a slot in shared memory, writes it in place, sends.
pub fn publish<T: std::fmt::Debug + ZeroCopySend + Copy>(
    publisher: &Publisher<Svc, T, ()>,
    value: T,
) -> Result<()> {
    let slot = publisher
        .loan_uninit()
        .context("cannot loan a shared-memory slot")?;
    slot.write_payload(value)
        .send()
        .context("cannot send a sample")?;
    Ok(())
}

/// Publishes `values` (at most [`qos::ESTIMATE_SLICE_MAX`]) as one slice.
pub fn publish_slice<T: std::fmt::Debug + ZeroCopySend + Copy>(
    publisher: &Publisher<Svc, [T], ()>,
    values: &[T],
) -> Result<()> {
    let slot = publisher
        .loan_slice_uninit(values.len())
        .context("cannot loan a shared-memory slot")?;
    slot.write_from_slice(values)
        .send()
        .context("cannot send a sample")?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn monotonic_clock_advances_and_sleep_until_waits() {
        let a = now_ns();
        sleep_until_ns(a + 2_000_000);
        let b = now_ns();
        assert!(b >= a + 2_000_000, "slept {} ns", b - a);
    }

    #[test]
    fn sample_round_trip_through_shared_memory() {
        let names =
            pmtemp_shared::ServiceNames::new(&format!("pmtemp-unit-{}", std::process::id()), 3);
        let node = create_node("pmtemp-ipc-unit-test").unwrap();
        let svc = sample_service(&node, &names.samples).unwrap();
        let sub = sample_subscriber(&svc).unwrap();
        let publisher = sample_publisher(&svc).unwrap();
        let sample = InverterSample {
            drive_id: 3,
            sequence: 42,
            vq_ref_v: 12.5,
            ..Default::default()
        };
        publish(&publisher, sample).unwrap();
        let got = sub.receive().unwrap().expect("a sample");
        assert_eq!(*got.payload(), sample);
        assert!(sub.receive().unwrap().is_none());
    }
}
