//! The producer: publishes `InverterSample`s of one drive into shared memory at a fixed
//! rate, from a live simulation or a recording.
//!
//! The sample for deadline `k` is computed before the pacer waits for that deadline, so the
//! time between the deadline and the publish is only the wake-up latency plus one zero-copy
//! send, not the simulator's step time. Each published sample gets the next sequence number
//! (starting at 0: a daemon treats sequence 0 as the start of a new stream) and a
//! `timestamp_ns` on `CLOCK_MONOTONIC`. A source with its own time axis (a live
//! simulation, a replay: [`Pacing::SourceTime`]) is stamped with its deadline, the
//! instant the sample stands for, as a drive stamps a sample at acquisition: a late
//! producer's catch-up burst then keeps the true spacing (stamped at publish, a 20 ms
//! stall compressed a burst's intervals 20-fold, eq. 3's Lq·diq/dt went wrong and the
//! demo's estimate lagged the heat-up by 9-15 °C), and its lateness counts as data age.
//! The load test's synthetic samples ([`Pacing::FixedRate`]) are stamped at publish, so
//! that its sample→estimate latency is that of the IPC and the daemon. After each sample the producer may
//! notify the drive's `sample_events` service so that an event-driven daemon wakes up.
//!
//! With [`Transport::Uds`] (the load test's baseline) the samples go to the daemon's
//! samples socket instead ([`crate::transport::uds`]); the producer connects to it
//! (waiting up to `wait_timeout_s`), and a sample the daemon's full socket buffer refuses
//! is dropped and counted, never waited for.

pub mod args;
pub mod pacer;
pub mod source;

use std::sync::atomic::{AtomicBool, Ordering};

use anyhow::{Context, Result};
use iceoryx2::prelude::PortFactory;
use pmtemp_shared::{InverterSample, ServiceNames};
use serde::{Deserialize, Serialize};

use crate::ipc::{self, now_ns};
use crate::transport::{Transport, uds};
pub use pacer::{Pacer, PacerConfig, PacerStats};
pub use source::{SampleSource, SourceSample};

/// When the producer notifies the `sample_events` service.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum NotifyMode {
    /// After every sample, or with `notify_every_samples` k > 1 once per k samples (the
    /// daemon then wakes once per k samples and drains them all).
    Every,
    /// After every sample while the producer keeps up; once per [`BATCH_NOTIFY_MAX`]
    /// samples while it is more than that many periods behind its schedule (the rate
    /// exceeds what per-sample wake-ups can follow, or it catches up after a stall), and
    /// always before it waits. Measured (docs/loadtest/RESULTS.md): on time, waking the
    /// daemon per sample gives the lowest latency; far behind, a wake-up per sample costs
    /// more than the samples and the producer never catches up.
    Batch,
    /// At most once per `notify_interval_ns` (the first sample after the interval has
    /// passed notifies), so that the daemon's wake-ups follow a time budget instead of
    /// the sample rate.
    Interval,
    /// Never (the daemon polls or runs on a timer; saves one system call per sample).
    None,
}

impl NotifyMode {
    pub fn name(self) -> &'static str {
        match self {
            NotifyMode::Every => "every",
            NotifyMode::Batch => "batch",
            NotifyMode::Interval => "interval",
            NotifyMode::None => "none",
        }
    }
}

/// Backlog (periods behind schedule) from which a `batch` producer notifies once per this
/// many samples instead of after each: small enough that the daemon starts draining long
/// before its buffer (`qos::SAMPLE_BUFFER`) could fill.
pub const BATCH_NOTIFY_MAX: u32 = 16;

/// How samples are paced.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Pacing {
    /// Sample `k` at `k / rate_hz` after the start, whatever the source's own time says.
    FixedRate { rate_hz: f64 },
    /// Sample at `(t_s − t_s of the first) / speedup` after the start.
    SourceTime { speedup: f64, nominal_period_s: f64 },
}

impl Pacing {
    fn period_ns(&self) -> u64 {
        match *self {
            Pacing::FixedRate { rate_hz } => (1e9 / rate_hz) as u64,
            Pacing::SourceTime {
                speedup,
                nominal_period_s,
            } => (nominal_period_s * 1e9 / speedup) as u64,
        }
    }
}

#[derive(Debug, Clone)]
pub struct ProducerOptions {
    /// The first drive; with `drives` > 1 the producer publishes drives `drive_id ..
    /// drive_id + drives`.
    pub drive_id: u32,
    /// How many drives this one process publishes, each on its own samples service with
    /// its own publisher (one producer per drive still holds), all in the same period.
    pub drives: u32,
    pub namespace: String,
    pub pacing: Pacing,
    /// Stop after this much publish time.
    pub duration_s: Option<f64>,
    pub notify: NotifyMode,
    /// Which iceoryx2 event the notifications use (`ipc::sem`).
    pub event: ipc::EventTrigger,
    /// `Every`: notify once per this many samples (1: each).
    pub notify_every_samples: u32,
    /// `Interval`: at most one notification per this many ns.
    pub notify_interval_ns: u64,
    pub spin_ns: u64,
    pub max_catch_up_ns: u64,
    /// Simulate a crash: SIGKILL itself right after publishing this many samples.
    pub kill_after_samples: Option<u64>,
    /// Before the first sample, wait until this many subscribers are connected
    /// (the daemon, observers), so that none misses the start of the stream.
    pub wait_for_subscribers: usize,
    pub wait_timeout_s: f64,
    pub transport: Transport,
}

/// What a producer run did; printed as one JSON line at the end.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct ProducerSummary {
    pub drive_id: u32,
    /// Drives published (`drive_id ..`); 0 in summaries of older builds means 1.
    pub drives: u32,
    /// Samples published per drive (every drive gets one per period).
    pub samples: u64,
    /// Notifications sent, all drives together.
    pub notifications: u64,
    pub missed_deadlines: u64,
    pub max_late_us: f64,
    pub mean_late_us: f64,
    pub resyncs: u64,
    pub skipped_periods: u64,
    pub send_errors: u64,
    /// Samples sent (counted in `samples`) that the receiver's full socket buffer dropped
    /// (uds transport only; iceoryx2 overwrites the receiver's oldest sample instead).
    pub dropped: u64,
    pub notify_errors: u64,
    pub elapsed_s: f64,
    pub rate_hz: f64,
    pub last_sequence: Option<u64>,
    /// Why the run ended: `source_exhausted`, `duration`, `signal`.
    pub end: String,
}

/// The iceoryx2 ports of the producer. Field order is drop order: ports, then services,
/// then the node (dropping them removes this producer's iceoryx2 resources).
struct Iceoryx2Sink {
    notifier: Option<ipc::sem::AnyNotifier>,
    publisher: ipc::SamplePublisher,
    _events: iceoryx2::service::port_factory::event::PortFactory<ipc::Svc>,
    /// `--event semaphore`: the namespace's semaphore wake-up service.
    _sem_events: Option<ipc::sem::SemEventFactory>,
    samples: iceoryx2::service::port_factory::publish_subscribe::PortFactory<
        ipc::Svc,
        InverterSample,
        (),
    >,
    /// Shared by every drive this process publishes: one node per process keeps
    /// iceoryx2's node list short (the daemon looks each new publisher's node up in it).
    _node: std::rc::Rc<iceoryx2::node::Node<ipc::Svc>>,
    /// The semaphore service type's node, shared the same way.
    _sem_node: Option<std::rc::Rc<iceoryx2::node::Node<ipc::sem::SemService>>>,
}

/// Where the samples go.
// Built once; boxing the iceoryx2 ports would only add an indirection per sample.
#[allow(clippy::large_enum_variant)]
enum Sink {
    Iceoryx2(Iceoryx2Sink),
    Uds { peer: uds::Peer, name: String },
}

/// What became of one sample.
enum Sent {
    Published,
    /// Sent, but dropped by a full receiver (uds).
    Dropped,
}

impl Sink {
    fn open(
        opts: &ProducerOptions,
        drive_id: u32,
        nodes: &mut Nodes,
        stopped: &dyn Fn() -> bool,
    ) -> Result<Self> {
        let names = &ServiceNames::new(&opts.namespace, drive_id);
        match opts.transport {
            Transport::Iceoryx2 => {
                let node = match &nodes.ipc {
                    Some(n) => std::rc::Rc::clone(n),
                    None => {
                        let n = std::rc::Rc::new(ipc::create_node(&format!(
                            "pmtemp-produce-{drive_id}"
                        ))?);
                        nodes.ipc = Some(std::rc::Rc::clone(&n));
                        n
                    }
                };
                let sem_node = match (&nodes.sem, opts.event) {
                    (_, ipc::EventTrigger::Socket) => None,
                    (Some(n), ipc::EventTrigger::Semaphore) => Some(std::rc::Rc::clone(n)),
                    (None, ipc::EventTrigger::Semaphore) => {
                        let n = std::rc::Rc::new(ipc::sem::create_node(&format!(
                            "pmtemp-produce-{drive_id}"
                        ))?);
                        nodes.sem = Some(std::rc::Rc::clone(&n));
                        Some(n)
                    }
                };
                let samples = ipc::sample_service(&node, &names.samples)?;
                let events = ipc::event_service(&node, &names.sample_events)?;
                let max_publishers = samples.static_config().max_publishers();
                if max_publishers > 1 {
                    // Created by another program (or release) with other settings: iceoryx2
                    // will not refuse a second producer here; the daemon detects one.
                    tracing::warn!(
                        "{} allows {max_publishers} publishers, not 1: it was created by a \
                         program with other settings; a second producer on this drive would \
                         not be refused (the daemon reports it as a fault)",
                        names.samples
                    );
                }
                let publisher = ipc::sample_publisher(&samples).with_context(|| {
                    format!(
                        "drive {drive_id} (namespace `{}`): cannot publish samples",
                        opts.namespace
                    )
                })?;
                let sem_events = match &sem_node {
                    Some(n) => Some(ipc::sem::sample_wake_service(n, &opts.namespace)?),
                    None => None,
                };
                let notifier = match (opts.notify, &sem_events) {
                    (NotifyMode::None, _) => None,
                    (_, None) => Some(ipc::sem::AnyNotifier::Socket(ipc::notifier(&events)?)),
                    (_, Some(sem)) => {
                        Some(ipc::sem::AnyNotifier::Semaphore(ipc::sem::notifier(sem)?))
                    }
                };
                let sink = Iceoryx2Sink {
                    notifier,
                    publisher,
                    _events: events,
                    _sem_events: sem_events,
                    samples,
                    _node: node,
                    _sem_node: sem_node,
                };
                if opts.wait_for_subscribers > 0 {
                    tracing::info!(
                        "waiting for {} subscriber(s) on {}",
                        opts.wait_for_subscribers,
                        names.samples
                    );
                    wait_until(opts, stopped, || {
                        sink.samples.dynamic_config().number_of_subscribers()
                            >= opts.wait_for_subscribers
                    })
                    .with_context(|| {
                        format!(
                            "no {} subscriber(s) on {} within {} s (is the daemon running \
                             with namespace `{}`?)",
                            opts.wait_for_subscribers,
                            names.samples,
                            opts.wait_timeout_s,
                            opts.namespace
                        )
                    })?;
                }
                Ok(Sink::Iceoryx2(sink))
            }
            Transport::Uds => {
                // The daemon binds the socket; there is nobody to send to before it does.
                let name = uds::socket_name(&opts.namespace, drive_id, uds::Stream::Samples);
                tracing::info!("connecting to the daemon's socket @{name}");
                let mut peer = None;
                let mut last_error = None;
                wait_until(opts, stopped, || match uds::Peer::connect(&name) {
                    Ok(p) => {
                        peer = Some(p);
                        true
                    }
                    Err(e) => {
                        last_error = Some(e);
                        false
                    }
                })
                .with_context(|| {
                    format!(
                        "cannot connect to @{name} within {} s ({}); is `pmtemp serve \
                         --transport uds` running with namespace `{}`?",
                        opts.wait_timeout_s.max(0.0),
                        last_error.map_or_else(|| "no attempt".to_string(), |e| e.to_string()),
                        opts.namespace
                    )
                })?;
                let peer = peer.context("connected without a socket")?;
                Ok(Sink::Uds { peer, name })
            }
        }
    }

    /// Wakes an event-driven daemon (uds daemons wake on their socket).
    fn notify(&self, summary: &mut ProducerSummary) {
        if let Sink::Iceoryx2(s) = self
            && let Some(n) = &s.notifier
        {
            summary.notifications += 1;
            if n.notify().is_err() {
                summary.notify_errors += 1;
            }
        }
    }

    fn send(&mut self, sample: InverterSample) -> Result<Sent> {
        match self {
            Sink::Iceoryx2(s) => {
                ipc::publish(&s.publisher, sample)?;
                Ok(Sent::Published)
            }
            Sink::Uds { peer, name } => match peer.send(&sample)? {
                uds::Sent::Delivered => Ok(Sent::Published),
                uds::Sent::Full => Ok(Sent::Dropped),
                uds::Sent::Closed => {
                    // The daemon went away: try once to reach a restarted one; the
                    // sample itself is gone either way.
                    if let Ok(p) = uds::Peer::connect(name) {
                        *peer = p;
                    }
                    anyhow::bail!("the daemon closed the socket @{name}")
                }
            },
        }
    }
}

/// The iceoryx2 nodes of a producer process, made by the first drive's sink and shared
/// by the others.
#[derive(Default)]
struct Nodes {
    ipc: Option<std::rc::Rc<iceoryx2::node::Node<ipc::Svc>>>,
    sem: Option<std::rc::Rc<iceoryx2::node::Node<ipc::sem::SemService>>>,
}

/// Polls `ready` every 5 ms until it holds, the wait timeout passes or `stopped`.
fn wait_until(
    opts: &ProducerOptions,
    stopped: &dyn Fn() -> bool,
    mut ready: impl FnMut() -> bool,
) -> Result<()> {
    let until = now_ns() + (opts.wait_timeout_s.max(0.0) * 1e9) as u64;
    loop {
        if ready() {
            return Ok(());
        }
        if stopped() {
            anyhow::bail!("stopped by a signal while waiting");
        }
        if now_ns() > until {
            anyhow::bail!("timed out");
        }
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
}

/// One drive's sink and its notification bookkeeping.
struct DriveOut {
    drive_id: u32,
    sink: Sink,
    /// Samples published since the last notification.
    unnotified: u32,
    last_notify_ns: u64,
}

impl DriveOut {
    fn notify(&mut self, summary: &mut ProducerSummary, now: u64) {
        self.sink.notify(summary);
        self.unnotified = 0;
        self.last_notify_ns = now;
    }
}

/// Notifies for every drive marked in `due` (and clears the marks). With `shared_wake`
/// all drives notify one wake-up service (`--event semaphore`: the namespace's), so one
/// notification wakes the daemon for all of them: one per period instead of one per
/// drive, each of which would wake it again.
fn notify_due(
    outs: &mut [DriveOut],
    due: &mut [bool],
    shared_wake: bool,
    summary: &mut ProducerSummary,
    now: u64,
) {
    if shared_wake {
        if due.iter().any(|&d| d) {
            let (first, rest) = outs.split_first_mut().expect("at least one drive");
            first.notify(summary, now);
            for out in rest {
                out.unnotified = 0;
                out.last_notify_ns = now;
            }
        }
    } else {
        for (out, &d) in outs.iter_mut().zip(due.iter()) {
            if d {
                out.notify(summary, now);
            }
        }
    }
    due.fill(false);
}

/// Runs the publish loop until the source ends, the duration passes or `stop` is set.
///
/// Several drives (`opts.drives`) are published by one loop: each period, one sample per
/// drive, all computed from the same source sample (only `drive_id`, `sequence` and the
/// time stamp differ). That is how drives reach a cabinet PC (one fieldbus master
/// receiving every drive's frame per cycle), and it costs one wake-up per period for all
/// drives instead of one per drive; the estimator's cost does not depend on the values.
pub fn run(
    source: &mut dyn SampleSource,
    opts: &ProducerOptions,
    stop: &AtomicBool,
) -> Result<ProducerSummary> {
    let stopped = || stop.load(Ordering::Relaxed);
    let drives = opts.drives.max(1);
    let mut outs: Vec<DriveOut> = Vec::with_capacity(drives as usize);
    let mut nodes = Nodes::default();
    for k in 0..drives {
        let drive_id = opts.drive_id + k;
        match Sink::open(opts, drive_id, &mut nodes, &stopped) {
            Ok(sink) => outs.push(DriveOut {
                drive_id,
                sink,
                unnotified: 0,
                last_notify_ns: 0,
            }),
            // SIGTERM while waiting for the daemon is a requested end, not a failure.
            Err(_) if stopped() => {
                return Ok(ProducerSummary {
                    drive_id: opts.drive_id,
                    drives,
                    rate_hz: 1e9 / opts.pacing.period_ns().max(1) as f64,
                    end: "signal".into(),
                    ..Default::default()
                });
            }
            Err(e) => return Err(e),
        }
    }

    ipc::minimise_timer_slack();
    let period_ns = opts.pacing.period_ns().max(1);
    let mut pacer = Pacer::new(
        PacerConfig {
            period_ns,
            spin_ns: opts.spin_ns,
            max_catch_up_ns: opts.max_catch_up_ns,
        },
        // The first deadline is one period out, so setup jitter is not counted as lateness.
        now_ns() + period_ns,
    );
    let duration_ns = opts.duration_s.map(|d| (d * 1e9) as u64);
    let mut summary = ProducerSummary {
        drive_id: opts.drive_id,
        drives,
        rate_hz: 1e9 / period_ns as f64,
        end: "source_exhausted".into(),
        ..Default::default()
    };
    let mut first_t_s = None;
    let mut sequence: u64 = 0;
    let every_k = opts.notify_every_samples.max(1);
    let shared_wake = opts.event == ipc::EventTrigger::Semaphore && outs.len() > 1;
    let mut due = vec![false; outs.len()];
    let started = now_ns();

    loop {
        if stopped() {
            summary.end = "signal".into();
            break;
        }
        let Some(next) = source.next_sample() else {
            break;
        };
        let offset_ns = match opts.pacing {
            Pacing::FixedRate { .. } => sequence.saturating_mul(period_ns),
            Pacing::SourceTime { speedup, .. } => {
                let t0 = *first_t_s.get_or_insert(next.t_s);
                (((next.t_s - t0) / speedup).max(0.0) * 1e9) as u64
            }
        };
        if duration_ns.is_some_and(|d| offset_ns >= d) {
            summary.end = "duration".into();
            break;
        }
        // `batch`: samples still unnotified when the producer is about to sleep are
        // notified now, so that none waits a period for the next sample's notification.
        // (`every` with k > 1 and `interval` deliberately let them wait: that is the
        // batching they ask for.)
        if opts.notify == NotifyMode::Batch {
            let will_wait = !pacer.is_due(offset_ns);
            for (out, d) in outs.iter().zip(due.iter_mut()) {
                *d = out.unnotified > 0 && (out.unnotified >= BATCH_NOTIFY_MAX || will_wait);
            }
            notify_due(&mut outs, &mut due, shared_wake, &mut summary, now_ns());
        }
        pacer.wait(offset_ns, &stopped);
        if stopped() {
            summary.end = "signal".into();
            break;
        }
        let mut published_any = false;
        for (out, due) in outs.iter_mut().zip(due.iter_mut()) {
            let sample = InverterSample {
                drive_id: out.drive_id,
                sequence,
                timestamp_ns: match opts.pacing {
                    Pacing::SourceTime { .. } => pacer.start_ns().saturating_add(offset_ns),
                    Pacing::FixedRate { .. } => now_ns(),
                },
                ..next.sample
            };
            match out.sink.send(sample) {
                Ok(sent) => {
                    published_any = true;
                    out.unnotified += 1;
                    let now = now_ns();
                    let notify_now = match opts.notify {
                        NotifyMode::Every => out.unnotified >= every_k,
                        NotifyMode::Batch => {
                            // With a fixed rate the backlog is known now; a replay paced
                            // by its own time stamps is notified per sample.
                            let backlog = match opts.pacing {
                                Pacing::FixedRate { .. } => {
                                    pacer.deadlines_passed((sequence + 1).saturating_mul(period_ns))
                                }
                                Pacing::SourceTime { .. } => 0,
                            };
                            out.unnotified >= BATCH_NOTIFY_MAX
                                || backlog <= u64::from(BATCH_NOTIFY_MAX)
                        }
                        NotifyMode::Interval => {
                            now.saturating_sub(out.last_notify_ns) >= opts.notify_interval_ns
                        }
                        NotifyMode::None => {
                            out.unnotified = 0;
                            false
                        }
                    };
                    // Each drive's own wake-up goes at once (a daemon above the
                    // producer drains it while the next is published); one shared
                    // wake-up waits until every drive of the period is published.
                    if notify_now && shared_wake {
                        *due = true;
                    } else if notify_now {
                        out.notify(&mut summary, now);
                    }
                    if let Sent::Dropped = sent {
                        summary.dropped += 1;
                    }
                }
                Err(e) => {
                    summary.send_errors += 1;
                    if summary.send_errors == 1 {
                        tracing::error!(
                            "drive {}: cannot publish sample {sequence}: {e:#}",
                            out.drive_id
                        );
                    }
                }
            }
        }
        notify_due(&mut outs, &mut due, shared_wake, &mut summary, now_ns());
        if published_any {
            summary.samples += 1;
            summary.last_sequence = Some(sequence);
            sequence += 1;
        }
        if opts.kill_after_samples == Some(summary.samples) {
            tracing::warn!(
                "--kill-after-samples {}: killing myself with SIGKILL",
                summary.samples
            );
            // SAFETY: kill(getpid(), SIGKILL) has no memory effects; it ends the process
            // exactly like `kill -9`, leaving its iceoryx2 resources behind on purpose.
            unsafe {
                libc::kill(libc::getpid(), libc::SIGKILL);
            }
        }
    }

    for (out, d) in outs.iter().zip(due.iter_mut()) {
        *d = out.unnotified > 0 && opts.notify != NotifyMode::None;
    }
    notify_due(&mut outs, &mut due, shared_wake, &mut summary, now_ns());
    let stats = pacer.stats();
    summary.missed_deadlines = stats.missed;
    summary.max_late_us = stats.max_late_ns as f64 / 1e3;
    summary.mean_late_us = if stats.deadlines > 0 {
        stats.total_late_ns as f64 / stats.deadlines as f64 / 1e3
    } else {
        0.0
    };
    summary.resyncs = stats.resyncs;
    summary.skipped_periods = stats.skipped_periods;
    summary.elapsed_s = (now_ns() - started) as f64 / 1e9;
    drop(outs);
    Ok(summary)
}

/// Parses `--speedup`-like positive finite numbers.
pub fn positive(value: f64, what: &str) -> Result<f64> {
    (value.is_finite() && value > 0.0)
        .then_some(value)
        .with_context(|| format!("{what} must be a positive number, got {value}"))
}
