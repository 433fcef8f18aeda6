//! The estimator daemon (`pmtemp serve`): one process serving one or more drives.
//!
//! Per drive it subscribes to the samples, runs the drive's [`drive::DrivePipeline`]
//! (sequence checks, staleness, estimator, decimation), publishes the estimates and
//! notifies `estimate_events`, and publishes a `DriveStatus` every status period. The
//! runtime is one thread: each wake-up drains every subscriber completely (bounded per
//! pass, so housekeeping still runs under overload), then does the time-driven work
//! (staleness, status), then waits according to the configured [`config::WaitStrategy`].
//!
//! With [`Transport::Uds`] (`pmtemp serve --transport uds`, the load test's baseline) the
//! samples arrive on, and the estimates leave through, Unix domain sockets the daemon
//! binds ([`crate::transport::uds`]); the event strategy then waits in `ppoll` on them.
//! Everything else (pipeline, status on iceoryx2, wait strategies) is the same code.
//!
//! `wait = { strategy = "semaphore" }` is the event strategy woken through iceoryx2's
//! semaphore trigger ([`ipc::sem`]) instead of its default Unix datagram: one listener
//! on the namespace's semaphore wake-up service, which every producer (`--event
//! semaphore`) notifies, and a blocking wait on it; an alarm thread notifies the same
//! service at the next staleness or status deadline, since the semaphore offers no
//! usable timed wait. Estimates are also notified on each drive's semaphore estimate
//! events.
//!
//! Signals: SIGINT/SIGTERM end the loop, every port and the node are dropped, which
//! removes this daemon's iceoryx2 resources. SIGHUP re-reads the configuration and the
//! tables; if anything in them is wrong the running ones stay and the error is logged
//! and reported in every drive's `last_error`. At start, resources left by dead nodes are
//! removed (only nodes iceoryx2 verified dead).

mod blocked;
mod board;
pub mod builtin;
pub mod config;
pub mod drive;
pub mod limits;
pub mod logging;
pub mod wait;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use anyhow::{Context, Result};
use iceoryx2::prelude::{
    CallbackProgression, PayloadHeader, PortFactory, SignalHandlingMode, WaitSetBuilder,
};
use pmtemp_shared::wake::WakeGuard;
use pmtemp_shared::{ServiceNames, TemperatureEstimate, qos};

use crate::ipc::{self, Svc, now_ns};
use crate::transport::{Transport, uds};
use blocked::BlockedDrives;
use config::{Config, LoadedDrive, WaitStrategy};
use drive::{DrivePipeline, DriveSettings, ProducerId};

/// Flags set by the signal handlers.
#[derive(Debug, Clone)]
pub struct Signals {
    pub stop: Arc<AtomicBool>,
    pub reload: Arc<AtomicBool>,
}

impl Signals {
    /// SIGINT and SIGTERM set `stop`, SIGHUP sets `reload`.
    pub fn install() -> Result<Self> {
        use signal_hook::consts::{SIGHUP, SIGINT, SIGTERM};
        let s = Self {
            stop: Arc::new(AtomicBool::new(false)),
            reload: Arc::new(AtomicBool::new(false)),
        };
        for sig in [SIGINT, SIGTERM] {
            signal_hook::flag::register(sig, Arc::clone(&s.stop))
                .context("cannot install the SIGINT/SIGTERM handler")?;
        }
        signal_hook::flag::register(SIGHUP, Arc::clone(&s.reload))
            .context("cannot install the SIGHUP handler")?;
        Ok(s)
    }

    fn stopping(&self) -> bool {
        self.stop.load(Ordering::Relaxed)
    }
}

type Pipeline = DrivePipeline<pmtemp_tables::Estimator>;

/// Samples taken from one drive per pass before the time-driven work (staleness, status)
/// runs again; a backlog is worked off over several passes without waiting in between.
const DRAIN_BATCH: usize = 1024;
/// The longest wait of one pass: signals, reloads and status are looked at once per pass.
const MAX_WAIT_NS: u64 = 100_000_000;

/// How many samples of one drain share a clock read (their arrival time and their
/// estimates' publish stamp). At ≈ 1 µs of work per sample the shared reading is at most
/// ≈ 16 µs old: estimates look that much older to clients (never younger), and a
/// sample's lateness is judged that much early — both far below the millisecond limits
/// they are held to. Two `clock_gettime` per sample were ≈ 6 % of the daemon's CPU.
const CLOCK_REUSE: usize = 16;

/// Adaptive wait: a sleep shorter than this is not worth a system call; poll instead.
const MIN_SLEEP_NS: u64 = 2_000;

/// How often the uds hubs accept new connections outside event waits (which wake up for
/// them at once).
const UDS_ACCEPT_PERIOD_NS: u64 = 10_000_000;

/// Where one drive's samples come from.
// One per drive, built once; boxing the iceoryx2 ports would only add an indirection on
// the hot path.
#[allow(clippy::large_enum_variant)]
enum SampleInput {
    Iceoryx2 {
        subscriber: ipc::SampleSubscriber,
        listener: Option<ipc::EventListener>,
    },
    /// Producers connect to this hub.
    Uds(uds::Hub),
}

/// Where one drive's estimates go.
#[allow(clippy::large_enum_variant)] // as SampleInput
enum EstimateOutput {
    Iceoryx2 {
        publisher: ipc::EstimatePublisher,
        events: ipc::EventNotifier,
        /// After `events` (drop order); its listener count decides whether a
        /// notification is sent at all.
        event_service: iceoryx2::service::port_factory::event::PortFactory<Svc>,
        /// `wait = semaphore`: the drive's semaphore estimate events, notified after
        /// `events` ([`ipc::sem`]).
        sem_events: Option<ipc::sem::SemNotifier>,
        /// The same estimates for observers (`pmtemp watch`, bridges).
        observer: ipc::EstimatePublisher,
        /// After the ports that belong to it (drop order); watched for a full subscriber
        /// table, which refuses further clients.
        service: ipc::EstimateFactory,
    },
    /// Subscribers connect to this hub.
    Uds(uds::Hub),
}

/// A drive's status publishers (protection clients' and observers'), opened before the
/// drive's other services so that a drive whose other services are blocked
/// ([`ipc::ServiceBlocked`]) still says why it has no estimate. Field order is drop
/// order: ports before the services they belong to.
struct StatusPorts {
    status: ipc::StatusPublisher,
    observer_status: ipc::StatusPublisher,
    _services: [Box<dyn std::any::Any>; 2],
}

impl StatusPorts {
    fn open(opener: &PortOpener<'_>, id: u32) -> Result<Self> {
        let names = ServiceNames::new(&opener.namespace, id);
        let status = limits::status_service(opener.node, &names.status, &opener.limits)?;
        let status_publisher = ipc::status_publisher(&status)?;
        let observer_status =
            limits::observer_status_service(opener.node, &names.observer_status, &opener.limits)?;
        let observer_status_publisher = ipc::status_publisher(&observer_status)?;
        Ok(Self {
            status: status_publisher,
            observer_status: observer_status_publisher,
            _services: [Box::new(status), Box::new(observer_status)],
        })
    }

    fn publish(&self, id: u32, status: pmtemp_shared::DriveStatus) {
        if let Err(err) = ipc::publish(&self.status, status) {
            tracing::error!("drive {id}: cannot publish status: {err:#}");
        }
        if let Err(err) = ipc::publish(&self.observer_status, status) {
            tracing::warn!("drive {id}: cannot publish status to observers: {err:#}");
        }
    }
}

/// What opening a drive's ports needs: the nodes and the settings that shape the ports.
struct PortOpener<'n> {
    node: &'n iceoryx2::node::Node<Svc>,
    sem_node: Option<&'n iceoryx2::node::Node<ipc::sem::SemService>>,
    namespace: String,
    /// Sample listeners for the event strategy.
    event: bool,
    transport: Transport,
    limits: limits::Limits,
}

/// The ports of one drive. Field order is drop order: ports before the services they
/// belong to.
struct DrivePorts {
    id: u32,
    input: SampleInput,
    output: EstimateOutput,
    status: StatusPorts,
    /// Watched for a full subscriber table, as `EstimateOutput::Iceoryx2::service`.
    observer_estimates: Option<ipc::EstimateFactory>,
    /// Estimates not yet published, oldest first: what the current wake-up produced,
    /// published as one slice ([`qos::ESTIMATE_SLICE_MAX`]; allocated once, never grown).
    pending: Vec<TemperatureEstimate>,
    _services: Vec<Box<dyn std::any::Any>>,
    publish_errors: u64,
    observer_errors: u64,
    /// The producer's schedule, followed for the adaptive wait strategy.
    cadence: Option<wait::Cadence>,
    estimates_full: bool,
    observers_full: bool,
    /// Every estimate and status also goes to the consumer group's board.
    board: Option<std::sync::Arc<board::GroupBoard>>,
}

impl DrivePorts {
    /// Opens drive `id`'s ports. Its status ports are opened first into `status` (unless
    /// they are there already) and stay there when a later service fails, so that a
    /// blocked drive still reports.
    fn open(opener: &PortOpener<'_>, id: u32, status: &mut Option<StatusPorts>) -> Result<Self> {
        if status.is_none() {
            *status = Some(StatusPorts::open(opener, id)?);
        }
        let (input, output, observer_estimates, services) = Self::open_streams(opener, id)?;
        Ok(Self {
            id,
            input,
            output,
            status: status.take().expect("status ports opened above"),
            observer_estimates,
            _services: services,
            publish_errors: 0,
            observer_errors: 0,
            cadence: None,
            estimates_full: false,
            observers_full: false,
            board: None,
            pending: Vec::with_capacity(qos::ESTIMATE_SLICE_MAX),
        })
    }

    /// The sample input and estimate output of drive `id`, with the services the ports
    /// belong to.
    #[allow(clippy::type_complexity)] // one use, just above
    fn open_streams(
        opener: &PortOpener<'_>,
        id: u32,
    ) -> Result<(
        SampleInput,
        EstimateOutput,
        Option<ipc::EstimateFactory>,
        Vec<Box<dyn std::any::Any>>,
    )> {
        let (node, namespace, limits) = (opener.node, opener.namespace.as_str(), &opener.limits);
        let names = ServiceNames::new(namespace, id);
        let mut services: Vec<Box<dyn std::any::Any>> = Vec::new();
        if opener.transport == Transport::Uds {
            let hub = |stream| {
                let name = uds::socket_name(namespace, id, stream);
                uds::Hub::bind(&name).with_context(|| format!("drive {id}: uds transport"))
            };
            let input = SampleInput::Uds(hub(uds::Stream::Samples)?);
            let output = EstimateOutput::Uds(hub(uds::Stream::Estimates)?);
            return Ok((input, output, None, services));
        }
        let samples = ipc::sample_service(node, &names.samples)?;
        let sample_events = ipc::event_service(node, &names.sample_events)?;
        let estimates = limits::estimate_service(node, &names.estimates, limits)?;
        let estimate_events = limits::estimate_event_service(node, &names.estimate_events, limits)?;
        let observers = limits::observer_estimate_service(node, &names.observer_estimates, limits)?;
        let input = SampleInput::Iceoryx2 {
            subscriber: ipc::sample_subscriber(&samples)?,
            listener: if opener.event {
                Some(ipc::listener(&sample_events)?)
            } else {
                None
            },
        };
        let sem_events = match opener.sem_node {
            Some(n) => {
                let svc = ipc::sem::estimate_wake_service(n, namespace, id)?;
                let notifier = ipc::sem::notifier(&svc)?;
                services.push(Box::new(svc));
                Some(notifier)
            }
            None => None,
        };
        let output = EstimateOutput::Iceoryx2 {
            publisher: ipc::estimate_publisher(&estimates)?,
            events: ipc::notifier(&estimate_events)?,
            event_service: estimate_events,
            sem_events,
            observer: ipc::estimate_publisher(&observers)?,
            service: estimates,
        };
        services.push(Box::new(samples));
        services.push(Box::new(sample_events));
        Ok((input, output, Some(observers), services))
    }

    /// Logs when the estimates service's subscriber table fills up (from then on every
    /// further client is refused, and only the client learns it otherwise) and when it
    /// has room again; the same for the observers' service.
    fn watch_subscriber_limit(&mut self) {
        if let EstimateOutput::Iceoryx2 { service, .. } = &self.output {
            self.estimates_full =
                log_subscriber_limit(self.id, service, "clients", self.estimates_full);
        }
        if let Some(service) = &self.observer_estimates {
            self.observers_full =
                log_subscriber_limit(self.id, service, "observers", self.observers_full);
        }
    }

    /// Queues `e` stamped with `now_ns` (a clock read of the caller's, at most
    /// [`CLOCK_REUSE`] samples old; never earlier than the estimate's sample, which the
    /// clients would refuse as a fault) for the next [`Self::flush_estimates`], which
    /// runs by itself once a slice is full (then `true`: estimates went out).
    fn queue_estimate(
        &mut self,
        pipeline: &mut Pipeline,
        mut e: TemperatureEstimate,
        now_ns: u64,
    ) -> bool {
        e.publish_timestamp_ns = if e.sample_timestamp_ns > now_ns {
            self::now_ns()
        } else {
            now_ns
        };
        self.pending.push(e);
        self.pending.len() == qos::ESTIMATE_SLICE_MAX && self.flush_estimates(pipeline)
    }

    /// Publishes the queued estimates as one slice; `true` when there were any.
    fn flush_estimates(&mut self, pipeline: &mut Pipeline) -> bool {
        let Some(&newest) = self.pending.last() else {
            return false;
        };
        let result = match &mut self.output {
            EstimateOutput::Iceoryx2 {
                publisher,
                observer,
                ..
            } => {
                // Observers after the protection clients; an observer problem is only
                // logged (it must not make the protection output look failed). Nobody
                // watching costs one load of the subscriber count instead of a publish.
                let result = ipc::publish_slice(publisher, &self.pending);
                let watched = self
                    .observer_estimates
                    .as_ref()
                    .is_some_and(|s| s.dynamic_config().number_of_subscribers() > 0);
                if watched && let Err(err) = ipc::publish_slice(observer, &self.pending) {
                    self.observer_errors += 1;
                    if self.observer_errors == 1 || self.observer_errors.is_multiple_of(10_000) {
                        tracing::warn!(
                            "drive {}: cannot publish estimates to observers ({} failures): \
                             {err:#}",
                            self.id,
                            self.observer_errors
                        );
                    }
                }
                result
            }
            // A subscriber whose buffer is full misses these estimates and sees the gap in
            // the sequence numbers, as with iceoryx2's safe overflow.
            EstimateOutput::Uds(hub) => hub
                .publish_all(&self.pending)
                .map(|_| ())
                .map_err(Into::into),
        };
        self.pending.clear();
        if let Some(b) = &self.board {
            b.publish_estimate(self.id, &newest);
        }
        if let Err(err) = result {
            self.publish_errors += 1;
            if self.publish_errors == 1 || self.publish_errors.is_multiple_of(10_000) {
                tracing::error!(
                    "drive {}: cannot publish estimates ({} failures): {err:#}",
                    self.id,
                    self.publish_errors
                );
            }
            pipeline.set_last_error(format!("estimate publish failed: {err}"));
        }
        true
    }

    /// [`Self::queue_estimate`], published and notified at once (ticks and shutdown,
    /// which produce one estimate outside a drain).
    fn publish_estimate_now(
        &mut self,
        pipeline: &mut Pipeline,
        e: TemperatureEstimate,
        now_ns: u64,
    ) {
        self.queue_estimate(pipeline, e, now_ns);
        self.flush_estimates(pipeline);
        self.notify_estimates();
    }

    /// Wakes event-driven iceoryx2 clients (uds subscribers wake on their socket).
    fn notify_estimates(&self) {
        if let EstimateOutput::Iceoryx2 {
            events,
            event_service,
            sem_events,
            ..
        } = &self.output
        {
            // Cyclic clients (and the timer and batch layouts' subscribers) attach no
            // listener: then a notification is work for nobody. A listener attached
            // between this load and the next batch misses at most this one; clients
            // look for samples after attaching, before they wait.
            if event_service.dynamic_config().number_of_listeners() > 0 {
                let _ = events.notify();
            }
            if let Some(n) = sem_events {
                let _ = n.notify();
            }
        }
    }

    /// The next sample, with who published it. A publisher seen for the first time is
    /// named in `pipeline` (node name and pid, looked up once per publisher).
    fn next_sample(
        &mut self,
        pipeline: &mut Pipeline,
    ) -> Result<Option<(pmtemp_shared::InverterSample, ProducerId)>, String> {
        match &mut self.input {
            SampleInput::Iceoryx2 { subscriber, .. } => match subscriber.receive() {
                Ok(Some(received)) => {
                    let header = received.header();
                    let id = ProducerId(header.publisher_id().value());
                    if !pipeline.knows_producer(id) {
                        pipeline.name_producer(id, ipc::describe_node(&header.node_id()));
                    }
                    Ok(Some((*received.payload(), id)))
                }
                Ok(None) => Ok(None),
                Err(e) => Err(format!("{e:?}")),
            },
            SampleInput::Uds(hub) => match hub.receive_from() {
                Ok(Some((sample, peer))) => {
                    // Serial numbers start at 1: never UNKNOWN.
                    let id = ProducerId(u128::from(peer.serial));
                    if !pipeline.knows_producer(id) {
                        let pid = peer.pid.map_or_else(|| "?".to_string(), |p| p.to_string());
                        pipeline.name_producer(id, format!("uds peer {} pid {pid}", peer.serial));
                    }
                    Ok(Some((sample, id)))
                }
                Ok(None) => Ok(None),
                Err(e) => Err(e.to_string()),
            },
        }
    }

    /// Receives the pending samples (at most [`DRAIN_BATCH`] per call); returns how
    /// many were received and whether more may be pending.
    fn drain(&mut self, pipeline: &mut Pipeline) -> (usize, bool) {
        if let SampleInput::Iceoryx2 {
            listener: Some(l), ..
        } = &self.input
        {
            // Consume notifications before reading samples: a sample that arrives after
            // this point leaves its notification pending and wakes the next wait.
            let _ = l.try_wait(|_| {});
        }
        let mut n = 0;
        let mut published = false;
        // One clock read serves up to CLOCK_REUSE samples (arrival time and publish
        // stamp); read again as soon as a sample is newer than it, so that no sample looks
        // older than it is on arrival and no estimate is stamped before its sample.
        let mut now = 0u64;
        let mut reads_left = 0usize;
        while n < DRAIN_BATCH {
            match self.next_sample(pipeline) {
                Ok(Some((sample, producer))) => {
                    n += 1;
                    if reads_left == 0 || sample.timestamp_ns > now {
                        now = now_ns();
                        reads_left = CLOCK_REUSE;
                    }
                    reads_left -= 1;
                    if let Some(c) = &mut self.cadence {
                        c.observe(sample.sequence, sample.timestamp_ns);
                    }
                    if let Some(e) = pipeline.on_sample(&sample, producer, now) {
                        published |= self.queue_estimate(pipeline, e, now);
                    }
                }
                Ok(None) => break,
                Err(err) => {
                    tracing::error!("drive {}: cannot receive samples: {err}", self.id);
                    pipeline.set_last_error(format!("receive failed: {err}"));
                    break;
                }
            }
        }
        // One notification for every slice of this drain.
        published |= self.flush_estimates(pipeline);
        if published {
            self.notify_estimates();
        }
        (n, n == DRAIN_BATCH)
    }

    /// uds only: accepts producers and subscribers that connected since the last call.
    fn accept_uds(&mut self) {
        let hubs = [
            match &mut self.input {
                SampleInput::Uds(h) => Some(h),
                SampleInput::Iceoryx2 { .. } => None,
            },
            match &mut self.output {
                EstimateOutput::Uds(h) => Some(h),
                EstimateOutput::Iceoryx2 { .. } => None,
            },
        ];
        for hub in hubs.into_iter().flatten() {
            if let Err(e) = hub.accept_pending() {
                tracing::warn!("drive {}: cannot accept on @{}: {e}", self.id, hub.name());
            }
        }
    }

    /// uds only: the descriptors an event wait watches, with whether each is a listener
    /// (subscribers never send, so of the estimates hub only the listener is watched).
    fn uds_fds(&self, polls: &mut Vec<libc::pollfd>, is_listener: &mut Vec<bool>) {
        if let SampleInput::Uds(h) = &self.input {
            polls.push(pollfd(h.listener_fd()));
            is_listener.push(true);
            for fd in h.peer_fds() {
                polls.push(pollfd(fd));
                is_listener.push(false);
            }
        }
        if let EstimateOutput::Uds(h) = &self.output {
            polls.push(pollfd(h.listener_fd()));
            is_listener.push(true);
        }
    }

    fn publish_status(&mut self, pipeline: &Pipeline, now: u64) {
        let status = pipeline.status(now);
        if let Some(b) = &self.board {
            b.publish_status(self.id, &status);
        }
        self.status.publish(self.id, status);
    }
}

/// `wait = semaphore`: the namespace's sample wake-up listener and the alarm that wakes
/// it for the time-driven work. Field order is drop order (the alarm thread holds a
/// notifier on the service).
struct SemWait {
    alarm: ipc::sem::Alarm,
    listener: ipc::sem::SemListener,
    _service: ipc::sem::SemEventFactory,
}

impl SemWait {
    fn open(node: &iceoryx2::node::Node<ipc::sem::SemService>, namespace: &str) -> Result<Self> {
        let service = ipc::sem::sample_wake_service(node, namespace)?;
        let listener = ipc::sem::listener(&service)?;
        let alarm = ipc::sem::Alarm::start(
            "pmtemp-serve-alarm",
            ipc::sem::AlarmTarget::SampleWake {
                namespace: namespace.to_string(),
            },
        )?;
        Ok(Self {
            alarm,
            listener,
            _service: service,
        })
    }
}

/// Logs a subscriber table of `service` (whose consumers are `who`) that filled up
/// (`was_full` false, now full) or has room again; returns whether it is full.
fn log_subscriber_limit(
    drive: u32,
    service: &ipc::EstimateFactory,
    who: &str,
    was_full: bool,
) -> bool {
    let dynamic = service.dynamic_config();
    let max = service.static_config().max_subscribers();
    let n = dynamic.number_of_subscribers();
    let full = n >= max;
    if full && !was_full {
        let mut nodes = Vec::new();
        dynamic.list_subscribers(|d| {
            nodes.push(d.node_id);
            CallbackProgression::Continue
        });
        let holders: Vec<String> = nodes.iter().map(ipc::describe_node).collect();
        tracing::warn!(
            "drive {drive}: {} has all {max} subscriber slots taken ({}): further {who} are \
             refused until one leaves (limits.{who} in the configuration)",
            service.name().as_str(),
            holders.join(", ")
        );
    } else if !full && was_full {
        tracing::info!(
            "drive {drive}: {} has room for {who} again ({n} of {max} subscribers)",
            service.name().as_str()
        );
    }
    full
}

fn pollfd(fd: std::os::fd::RawFd) -> libc::pollfd {
    libc::pollfd {
        fd,
        events: libc::POLLIN,
        revents: 0,
    }
}

fn settings(d: &LoadedDrive, config: &Config) -> DriveSettings {
    DriveSettings {
        decimation: d.decimation,
        staleness_timeout_ns: (d.staleness_timeout_ms * 1e6) as u64,
        status_period_ns: (config.status_period_ms * 1e6) as u64,
        max_pause_prediction_ns: (d.max_pause_prediction_s * 1e9) as u64,
    }
}

/// Moves freshly loaded drives into the pipelines: new drives get a pipeline, removed
/// ones go, existing drives get the new settings (their counters continue) and the new
/// estimator only when their tables, estimator settings or auxiliary channels changed
/// (`previous` is the configuration they ran with): otherwise the running estimator's
/// state is still true, and a fresh one would start from nothing.
fn install_drives(
    pipelines: &mut BTreeMap<u32, Pipeline>,
    loaded: Vec<LoadedDrive>,
    config: &Config,
    previous: Option<&Config>,
    now: u64,
) {
    let ids: Vec<u32> = loaded.iter().map(|d| d.config.id).collect();
    pipelines.retain(|id, _| ids.contains(id));
    for d in loaded {
        let s = settings(&d, config);
        let label = format!("{} (motor {})", d.table_label, d.motor_id);
        tracing::info!(
            "drive {}: tables {label}, decimation {}, staleness timeout {} ms, predicts \
             across pauses up to {} s",
            d.config.id,
            s.decimation,
            d.staleness_timeout_ms,
            d.max_pause_prediction_s
        );
        match pipelines.get_mut(&d.config.id) {
            Some(p) => {
                let same_aux = previous
                    .and_then(|c| c.drives.iter().find(|old| old.id == d.config.id))
                    .is_some_and(|old| old.aux_channels == d.config.aux_channels);
                let running = p.estimator();
                let same = same_aux
                    && running.model() == d.estimator.model()
                    && running.config() == d.estimator.config();
                if same {
                    tracing::info!(
                        "drive {}: same tables and estimator settings; the estimator carries on",
                        d.config.id
                    );
                } else {
                    tracing::info!(
                        "drive {}: tables, estimator settings or aux_channels changed; the \
                         estimator starts anew",
                        d.config.id
                    );
                }
                p.replace((!same).then_some(d.estimator), s);
                p.set_table_label(label);
                p.set_last_error("");
            }
            None => {
                let mut p = DrivePipeline::new(d.config.id, d.estimator, s, now);
                p.set_table_label(label);
                pipelines.insert(d.config.id, p);
            }
        }
    }
}

enum LoopEnd {
    Stop,
    /// The new configuration changes ports (namespace, drives, wait strategy).
    Rebuild,
    /// A blocked drive's ports opened; the other drives' ports stay.
    Opened,
}

/// What stays the same across reloads that only swap tables and settings.
fn port_layout(c: &Config) -> (String, Vec<u32>, bool, bool) {
    (
        c.namespace.clone(),
        c.drives.iter().map(|d| d.id).collect(),
        c.wait == WaitStrategy::Event,
        c.wait == WaitStrategy::Semaphore,
    )
}

/// The consumer group's board for the configured drives, or `None` (switched off, no
/// such group, or it could not be made: said in the log, and the daemon serves on, since
/// the iceoryx2 consumers do not need it).
fn open_board(config: &Config) -> Option<std::sync::Arc<board::GroupBoard>> {
    let group = &config.consumer_group.group;
    if group.is_empty() {
        return None;
    }
    let slots = config.drives.iter().map(|d| d.id + 1).max().unwrap_or(0);
    if slots > pmtemp_shared::board::MAX_BOARD_DRIVES {
        tracing::warn!(
            "consumer group board: drive ids from {} on have no slot (the board holds ids \
             below {})",
            pmtemp_shared::board::MAX_BOARD_DRIVES,
            pmtemp_shared::board::MAX_BOARD_DRIVES
        );
    }
    match board::GroupBoard::create(&config.namespace, group, slots) {
        Ok(Some(b)) => {
            tracing::info!(
                "consumer group board {} readable by group `{group}`",
                b.path()
            );
            Some(std::sync::Arc::new(b))
        }
        Ok(None) => {
            tracing::warn!(
                "consumer_group.group = \"{group}\": no such group, so only the daemon's user \
                 can read estimates; create it (`groupadd {group}`) or set the key to \"\""
            );
            None
        }
        Err(e) => {
            tracing::error!("consumer group board not available: {e:#}");
            None
        }
    }
}

struct Daemon<'a> {
    config_path: PathBuf,
    config: Config,
    pipelines: BTreeMap<u32, Pipeline>,
    log: &'a logging::LogHandle,
    signals: &'a Signals,
    transport: Transport,
}

/// Runs the daemon until SIGINT/SIGTERM.
pub fn run(config_path: &Path, log: &logging::LogHandle, signals: &Signals) -> Result<()> {
    run_with_transport(config_path, log, signals, Transport::Iceoryx2)
}

/// [`run`] with the sample and estimate streams on `transport`.
pub fn run_with_transport(
    config_path: &Path,
    log: &logging::LogHandle,
    signals: &Signals,
    transport: Transport,
) -> Result<()> {
    let config = Config::load(config_path)?;
    let loaded = config::load_drives(&config, config_path)?;
    if let Err(e) = log.set_level(config.log_level.as_str()) {
        tracing::warn!("{e}");
    }
    let mut daemon = Daemon {
        config_path: config_path.to_path_buf(),
        config,
        pipelines: BTreeMap::new(),
        log,
        signals,
        transport,
    };
    install_drives(
        &mut daemon.pipelines,
        loaded,
        &daemon.config,
        None,
        now_ns(),
    );
    ipc::minimise_timer_slack();

    let mut rt_applied = false;
    let mut sem_blocked: Option<(std::time::Instant, String)> = None;
    loop {
        let node = ipc::create_node("pmtemp-serve")?;
        // The semaphore wake-up: its own node (service type and prefix, `ipc::sem`), its
        // listener before the drives' sample subscribers, so that a producer that sees
        // the daemon's subscriber also reaches its listener.
        let sem_node = if daemon.config.wait == WaitStrategy::Semaphore
            && daemon.transport == Transport::Iceoryx2
        {
            Some(ipc::sem::create_node("pmtemp-serve")?)
        } else {
            None
        };
        let sem_opened = sem_node
            .as_ref()
            .map(|n| SemWait::open(n, &daemon.config.namespace));
        let sem_wait = match sem_opened {
            Some(opened) => match opened {
                Ok(w) => Some(w),
                Err(e) if e.downcast_ref::<ipc::ServiceBlocked>().is_some() => {
                    // Shared by every drive of the namespace: nothing can be served.
                    drop(sem_node);
                    drop(node);
                    if !wait_out_block(&e, &mut sem_blocked, signals) {
                        return Ok(());
                    }
                    continue;
                }
                Err(e) => return Err(e),
            },
            None => None,
        };
        sem_blocked = None;
        let mut blocked = BlockedDrives::new(PortOpener {
            node: &node,
            sem_node: sem_node.as_ref(),
            namespace: daemon.config.namespace.clone(),
            event: daemon.config.wait == WaitStrategy::Event,
            transport: daemon.transport,
            limits: daemon.config.limits,
        });
        let ids: Vec<u32> = daemon.config.drives.iter().map(|d| d.id).collect();
        let mut ports = blocked.open_all(&ids, &mut daemon.pipelines)?;
        let group_board = open_board(&daemon.config);
        for port in &mut ports {
            port.board = group_board.clone();
        }
        blocked.set_board(group_board);
        if !rt_applied {
            // After the ports exist, so that locked memory covers the shared memory.
            crate::rt::apply(&daemon.config.rt);
            rt_applied = true;
        }
        tracing::info!(
            "serving drive(s) {:?} in namespace `{}`, wait strategy {:?}, transport {}{}",
            ports.iter().map(|p| p.id).collect::<Vec<_>>(),
            daemon.config.namespace,
            daemon.config.wait,
            daemon.transport,
            if blocked.is_empty() {
                String::new()
            } else {
                format!("; drive(s) {:?} blocked, retried", blocked.ids())
            }
        );
        let end = loop {
            match daemon.serve(&mut ports, &mut blocked, sem_wait.as_ref())? {
                // A blocked drive opened: serve again with its listener attached.
                LoopEnd::Opened => continue,
                end => break end,
            }
        };
        if let LoopEnd::Stop = end {
            daemon.say_goodbye(&mut ports);
            drop(ports);
            drop(blocked);
            drop(sem_wait);
            drop(sem_node);
            drop(node);
            tracing::info!("stopped; iceoryx2 resources released");
            return Ok(());
        }
        drop(ports);
        drop(blocked);
        drop(sem_wait);
        drop(sem_node);
        drop(node);
    }
}

/// The namespace's semaphore wake-up service is blocked ([`ipc::ServiceBlocked`]): logs
/// it (`logged` holds the last message and when; an unchanged one is repeated every
/// [`blocked::BLOCKED_LOG_PERIOD`]) and waits [`blocked::BLOCKED_RETRY`]. The caller makes
/// its nodes anew per attempt, so that their dead-node cleanup also frees services a
/// killed holder left behind. Returns `false` when a stop signal came meanwhile.
fn wait_out_block(
    e: &anyhow::Error,
    logged: &mut Option<(std::time::Instant, String)>,
    signals: &Signals,
) -> bool {
    let text = format!("{e:#}");
    if logged
        .as_ref()
        .is_none_or(|(at, last)| at.elapsed() >= blocked::BLOCKED_LOG_PERIOD || *last != text)
    {
        tracing::error!(
            "{text}; nothing is estimated until then, retrying every {} ms",
            blocked::BLOCKED_RETRY.as_millis(),
        );
        *logged = Some((std::time::Instant::now(), text));
    }
    let until = std::time::Instant::now() + blocked::BLOCKED_RETRY;
    while std::time::Instant::now() < until {
        if signals.stopping() {
            tracing::info!("stopped while waiting for the blocked service");
            return false;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    true
}

impl Daemon<'_> {
    /// Stopping: every drive's last estimate (stale) and status, so that clients fail
    /// safe at once instead of after their own age limit.
    fn say_goodbye(&mut self, ports: &mut [DrivePorts]) {
        let now = now_ns();
        for port in ports {
            if let Some(p) = self.pipelines.get_mut(&port.id) {
                if let Some(e) = p.on_shutdown() {
                    port.publish_estimate_now(p, e, now_ns());
                }
                port.publish_status(p, now);
            }
        }
    }

    /// Tries a SIGHUP reload. Returns whether the ports must be rebuilt.
    fn reload(&mut self) -> bool {
        tracing::info!("SIGHUP: reloading {}", self.config_path.display());
        let result = Config::load(&self.config_path).and_then(|c| {
            let loaded = config::load_drives(&c, &self.config_path)?;
            Ok((c, loaded))
        });
        let (mut new_config, loaded) = match result {
            Ok(v) => v,
            Err(e) => {
                tracing::error!("reload refused, keeping the running configuration: {e}");
                // The full error (with paths) is in the log; the status gets the gist.
                let text = format!("reload failed: {}", e.status_text());
                for p in self.pipelines.values_mut() {
                    p.set_last_error(text.clone());
                }
                return false;
            }
        };
        if new_config.rt != self.config.rt {
            tracing::warn!("rt settings changed; they take effect at the next restart");
        }
        if new_config.limits != self.config.limits {
            tracing::warn!(
                "limits changed; they take effect at the next restart (iceoryx2 keeps a \
                 service's limits while anybody holds it), the running ones stay"
            );
            new_config.limits = self.config.limits;
        }
        if let Err(e) = self.log.set_level(new_config.log_level.as_str()) {
            tracing::warn!("{e}");
        }
        let rebuild = port_layout(&new_config) != port_layout(&self.config);
        install_drives(
            &mut self.pipelines,
            loaded,
            &new_config,
            Some(&self.config),
            now_ns(),
        );
        self.config = new_config;
        tracing::info!(
            "reload done{}",
            if rebuild { "; reopening ports" } else { "" }
        );
        rebuild
    }

    /// Serves `ports` until a stop signal, a reload that changes the ports, or a blocked
    /// drive of `blocked` opening (its ports are then in `ports`, and the caller serves
    /// again so that its sample listener joins the wait).
    fn serve(
        &mut self,
        ports: &mut Vec<DrivePorts>,
        blocked: &mut BlockedDrives<'_>,
        sem: Option<&SemWait>,
    ) -> Result<LoopEnd> {
        let status_period_ns = (self.config.status_period_ms * 1e6) as u64;
        let waitset = WaitSetBuilder::new()
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<Svc>()
            .context("cannot create the iceoryx2 wait set")?;
        // The guards borrow the listeners; they only live while waiting, so the ports can
        // be drained mutably in between. The listeners go back into their ports at the
        // end, for the next call.
        let listeners: Vec<(usize, ipc::EventListener)> = ports
            .iter_mut()
            .enumerate()
            .filter_map(|(i, p)| match &mut p.input {
                SampleInput::Iceoryx2 { listener, .. } => listener.take().map(|l| (i, l)),
                SampleInput::Uds(_) => None,
            })
            .collect();
        let result = (|| {
            let guards = listeners
                .iter()
                .map(|(_, l)| waitset.attach_notification(l))
                .collect::<Result<Vec<_>, _>>()
                .context("cannot attach the sample listeners to the wait set")?;
            let mut waiting = Waiting::new(&waitset, !listeners.is_empty());
            let end = self.serve_loop(
                ports,
                blocked,
                sem,
                &listeners,
                &mut waiting,
                status_period_ns,
            );
            drop(guards);
            end
        })();
        for (i, l) in listeners {
            if let SampleInput::Iceoryx2 { listener, .. } = &mut ports[i].input {
                *listener = Some(l);
            }
        }
        result
    }

    /// The passes of [`Self::serve`]: drain every drive, the time-driven work, wait.
    fn serve_loop(
        &mut self,
        ports: &mut Vec<DrivePorts>,
        blocked: &mut BlockedDrives<'_>,
        sem: Option<&SemWait>,
        listeners: &[(usize, ipc::EventListener)],
        waiting: &mut Waiting<'_>,
        status_period_ns: u64,
    ) -> Result<LoopEnd> {
        let uds = self.transport == Transport::Uds;
        let mut next_accept = 0u64;
        let mut next_status = now_ns();
        loop {
            if self.signals.stopping() {
                return Ok(LoopEnd::Stop);
            }
            if self.signals.reload.swap(false, Ordering::Relaxed) && self.reload() {
                return Ok(LoopEnd::Rebuild);
            }
            for (_, l) in listeners {
                let _ = l.try_wait(|_| {});
            }
            if let Some(w) = sem {
                // As above: consumed before draining, so that a sample published after
                // this point leaves its notification pending for the wait below.
                let _ = w.listener.try_wait(|_| {});
            }
            let mut received = 0;
            let mut more = false;
            for port in ports.iter_mut() {
                if let Some(p) = self.pipelines.get_mut(&port.id) {
                    let (n, m) = port.drain(p);
                    received += n;
                    more |= m;
                }
            }

            let now = now_ns();
            waiting.after_wait(now, received);
            for port in ports.iter_mut() {
                if let Some(p) = self.pipelines.get_mut(&port.id)
                    && let Some(e) = p.on_tick(now)
                {
                    port.publish_estimate_now(p, e, now);
                }
            }
            if uds && now >= next_accept {
                for port in ports.iter_mut() {
                    port.accept_uds();
                }
                next_accept = now + UDS_ACCEPT_PERIOD_NS;
            }
            if now >= next_status {
                for port in ports.iter_mut() {
                    if let Some(p) = self.pipelines.get(&port.id) {
                        port.publish_status(p, now);
                    }
                    port.watch_subscriber_limit();
                }
                blocked.publish_status(&self.pipelines, now);
                next_status += status_period_ns;
                if next_status <= now {
                    next_status = now + status_period_ns;
                }
            }
            if blocked.retry(ports, &mut self.pipelines, now)? {
                return Ok(LoopEnd::Opened);
            }
            if more {
                continue;
            }

            // Never sleep past the next status, staleness or retry deadline, nor longer
            // than 100 ms (signals are checked once per pass).
            let deadline = self
                .pipelines
                .values()
                .filter_map(|p| p.stale_deadline_ns())
                .min()
                .unwrap_or(u64::MAX)
                .min(next_status)
                .min(blocked.next_retry_ns().unwrap_or(u64::MAX))
                .min(now + MAX_WAIT_NS);
            let before_wait = now_ns();
            // When this pass means to run again; a wake-up much later than this is a
            // freeze of the daemon itself (see `excuse_own_freeze`).
            let planned_wake = self.wait(ports, waiting, sem, received, now, deadline)?;
            let woke = now_ns();
            let overslept = woke.saturating_sub(planned_wake.max(before_wait));
            for p in self.pipelines.values_mut() {
                p.excuse_own_freeze(overslept, woke);
            }
        }
    }

    /// Waits once according to the configured strategy, at most until `deadline` (and
    /// for event waits a few sample gaps, [`WakeGuard`]); returns when it planned to wake.
    fn wait(
        &self,
        ports: &mut [DrivePorts],
        w: &mut Waiting<'_>,
        sem: Option<&SemWait>,
        received: usize,
        now: u64,
        deadline: u64,
    ) -> Result<u64> {
        let notified_deadline = deadline.min(now + w.wake.slice_ns());
        let uds = self.transport == Transport::Uds;
        let planned_wake = match self.config.wait {
            WaitStrategy::Event | WaitStrategy::Semaphore if uds => {
                w.polls.clear();
                w.poll_is_listener.clear();
                for port in ports.iter() {
                    port.uds_fds(&mut w.polls, &mut w.poll_is_listener);
                }
                uds::wait_pollfds(&mut w.polls, deadline.saturating_sub(now_ns()))
                    .context("waiting on the uds sockets failed")?;
                let connecting = w
                    .polls
                    .iter()
                    .zip(&w.poll_is_listener)
                    .any(|(p, &l)| l && p.revents != 0);
                if connecting {
                    for port in ports.iter_mut() {
                        port.accept_uds();
                    }
                }
                deadline
            }
            WaitStrategy::Event => {
                let timeout = Duration::from_nanos(notified_deadline.saturating_sub(now_ns()));
                if w.has_listeners {
                    let mut notified = false;
                    w.waitset
                        .wait_and_process_once_with_timeout(
                            |_| {
                                notified = true;
                                CallbackProgression::Continue
                            },
                            timeout,
                        )
                        .context("waiting for sample notifications failed")?;
                    w.last_wait_notified = Some(notified);
                } else {
                    std::thread::sleep(timeout);
                }
                notified_deadline
            }
            WaitStrategy::Semaphore => {
                match sem {
                    Some(s) if notified_deadline > now_ns() => {
                        // The alarm wakes the wait at the deadline; samples wake it
                        // through the producers' notifications.
                        s.alarm.set(notified_deadline);
                        ipc::sem::blocking_wait(&s.listener)
                            .context("waiting for sample notifications failed")?;
                        // The semaphore does not tell an alarm from a sample wake-up.
                        w.last_wait_notified = Some(now_ns() < notified_deadline);
                    }
                    Some(_) => {}
                    None => ipc::sleep_until_ns(deadline),
                }
                notified_deadline
            }
            WaitStrategy::Poll => {
                std::hint::spin_loop();
                now_ns()
            }
            WaitStrategy::Timer { period_us } => {
                let period_ns = ((period_us * 1e3) as u64).max(1);
                let now = now_ns();
                // A wake-up for a status or staleness deadline is not a tick.
                if now >= w.next_tick {
                    w.next_tick += period_ns;
                }
                if w.next_tick <= now {
                    // Ticks lost to a stall are skipped, not run back to back: the
                    // next tick drains everything that waited anyway.
                    w.next_tick = now + period_ns;
                }
                let planned = w.next_tick.min(deadline);
                ipc::sleep_until_ns(planned);
                planned
            }
            WaitStrategy::Adaptive {
                period_us,
                wake_ahead_us,
            } => self.wait_adaptive(ports, w, received, deadline, period_us, wake_ahead_us),
        };
        Ok(planned_wake)
    }

    /// The adaptive strategy's wait: sleep until shortly before the next sample of a
    /// running drive is due, then poll; back off while no drive is due.
    fn wait_adaptive(
        &self,
        ports: &mut [DrivePorts],
        w: &mut Waiting<'_>,
        received: usize,
        deadline: u64,
        period_us: f64,
        wake_ahead_us: f64,
    ) -> u64 {
        let period_ns = ((period_us * 1e3) as u64).max(1);
        let ahead_ns = (wake_ahead_us * 1e3) as u64;
        if received > 0 {
            w.idle_backoff_ns = 0;
        }
        let mut expected: Option<u64> = None;
        for port in ports.iter_mut() {
            // (Re)started, or the period changed on SIGHUP.
            if port
                .cadence
                .as_ref()
                .is_none_or(|c| c.period_ns() != period_ns)
            {
                port.cadence = Some(wait::Cadence::new(period_ns));
            }
            let running = self
                .pipelines
                .get(&port.id)
                .is_some_and(|p| p.state() == pmtemp_shared::DriveState::Running);
            if running && let Some(due) = port.cadence.as_ref().and_then(|c| c.next_due_ns()) {
                expected = Some(expected.map_or(due, |e: u64| e.min(due)));
            }
        }
        let now = now_ns();
        match expected {
            Some(due) if now + ahead_ns < due => {
                // Ask to be woken early by the kernel's usual lateness, so that the
                // wake-up lands `wake_ahead` before the sample.
                let target = due
                    .saturating_sub(ahead_ns + w.lateness.estimate_ns())
                    .min(deadline);
                if target > now + MIN_SLEEP_NS {
                    ipc::sleep_until_ns(target);
                    w.lateness
                        .observe(now_ns().saturating_sub(target), period_ns);
                    target
                } else {
                    if received > 0 {
                        w.lateness.skipped();
                    }
                    std::hint::spin_loop();
                    now
                }
            }
            Some(due) if now < due + period_ns + ahead_ns => {
                std::hint::spin_loop();
                now
            }
            _ => {
                // Overdue or idle: back off from one period up to 1 ms so that a
                // stopped producer does not cost a core.
                w.idle_backoff_ns = (w.idle_backoff_ns * 2).clamp(period_ns, 1_000_000);
                let planned = (now + w.idle_backoff_ns).min(deadline);
                ipc::sleep_until_ns(planned);
                planned
            }
        }
    }
}

/// What the waits of [`Daemon::serve`] keep from one pass to the next.
struct Waiting<'w> {
    waitset: &'w iceoryx2::waitset::WaitSet<Svc>,
    /// Whether any sample listener is attached to `waitset` (else the event wait sleeps).
    has_listeners: bool,
    idle_backoff_ns: u64,
    lateness: wait::WakeLateness,
    /// Timer strategy: the next tick, on absolute deadlines so that the rate does not
    /// drift with the work done per tick.
    next_tick: u64,
    /// Event and semaphore waits: bounded by a few sample gaps, because iceoryx2 can
    /// lose a wake-up (`pmtemp_shared::wake`).
    wake: WakeGuard,
    /// Whether the last event or semaphore wait was notified; `None` while no such wait
    /// preceded.
    last_wait_notified: Option<bool>,
    late_wakeups_logged: u64,
    polls: Vec<libc::pollfd>,
    poll_is_listener: Vec<bool>,
}

impl<'w> Waiting<'w> {
    fn new(waitset: &'w iceoryx2::waitset::WaitSet<Svc>, has_listeners: bool) -> Self {
        Self {
            waitset,
            has_listeners,
            idle_backoff_ns: 0,
            lateness: wait::WakeLateness::default(),
            next_tick: now_ns(),
            wake: WakeGuard::new(MAX_WAIT_NS),
            last_wait_notified: None,
            late_wakeups_logged: 0,
            polls: Vec::new(),
            poll_is_listener: Vec::new(),
        }
    }

    /// After a pass drained `received` samples: feeds an event wait's outcome to the
    /// wake-up bound, and logs lost or late wake-ups as they double.
    fn after_wait(&mut self, now: u64, received: usize) {
        let Some(notified) = self.last_wait_notified.take() else {
            return;
        };
        self.wake.after_wait(now, received, notified);
        if self.wake.late_wakeups() >= self.late_wakeups_logged.max(1) * 2 {
            self.late_wakeups_logged = self.wake.late_wakeups();
            tracing::debug!(
                "{} sample wait(s) ran to their bound and found samples (wake-ups lost or late)",
                self.late_wakeups_logged
            );
        }
    }
}
