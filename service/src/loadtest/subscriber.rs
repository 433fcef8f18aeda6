//! The load test's subscriber process (`pmtemp loadtest --role subscriber`): receives
//! every estimate of one drive, timestamps its arrival and keeps the histograms.
//!
//! Per estimate (stale ones, which repeat an old sample, are counted and skipped):
//! sample→estimate is `publish_timestamp_ns − sample_timestamp_ns` (both stamped by the
//! producer and daemon on `CLOCK_MONOTONIC`), sample→subscriber is the arrival time here
//! minus `sample_timestamp_ns`. The cyclic mode is a 1 kHz protection task instead: each
//! tick it takes whatever arrived and records the age of the newest estimate (now −
//! `sample_timestamp_ns`), which is what protection code acts on. A tick's age counts
//! once a later sample shows the stream was still running at that tick: the ticks after
//! the producer's last sample (until the orchestrator stops this process) measure the
//! end of the run, not the pipeline, and are only counted (`cyclic_ticks_after_stream`).
//!
//! The process prints `READY` on stdout once it is connected, and on SIGTERM/SIGINT
//! writes its [`SubscriberReport`] as JSON to the `--out` file and exits.

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use anyhow::{Context, Result};
use iceoryx2::port::listener::ListenerWaitError;
use pmtemp_shared::wake::WakeGuard;
use pmtemp_shared::{DriveStatus, ServiceNames, TemperatureEstimate, flags};
use serde::{Deserialize, Serialize};

use super::SubscriberMode;
use super::stats::{Latency, LatencyStats};
use crate::daemon::wait::{Cadence, WakeLateness};
use crate::ipc::{self, now_ns, sleep_until_ns};
use crate::rt::{self, RtOptions};
use crate::transport::{Transport, uds};

/// What the subscriber process is told.
#[derive(Debug, Clone)]
pub struct SubscriberOptions {
    pub namespace: String,
    pub drive_id: u32,
    pub transport: Transport,
    pub mode: SubscriberMode,
    /// Event mode over iceoryx2: which event trigger wakes it (`ipc::sem`).
    pub event: ipc::EventTrigger,
    /// Sample period, for the adaptive mode.
    pub period_ns: u64,
    /// Adaptive mode: how early to wake before the next estimate is due.
    pub wake_ahead_ns: u64,
    /// Cyclic mode: the protection task's period.
    pub cyclic_period_ns: u64,
    pub out: PathBuf,
    pub rt: RtOptions,
    pub connect_timeout_s: f64,
}

/// The daemon's counters from its last status message.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct DaemonCounters {
    pub samples_in: u64,
    pub samples_lost: u64,
    pub samples_invalid: u64,
    pub samples_late: u64,
    pub estimates_out: u64,
}

impl From<&DriveStatus> for DaemonCounters {
    fn from(s: &DriveStatus) -> Self {
        Self {
            samples_in: s.samples_in,
            samples_lost: s.samples_lost,
            samples_invalid: s.samples_invalid,
            samples_late: s.samples_late,
            estimates_out: s.estimates_out,
        }
    }
}

/// Everything the subscriber measured.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct SubscriberReport {
    pub mode: String,
    pub transport: String,
    /// Estimates of fresh samples received (stale repeats excluded).
    pub received: u64,
    /// Distinct sample sequence numbers among them.
    pub unique_samples: u64,
    pub first_sample_sequence: Option<u64>,
    pub last_sample_sequence: Option<u64>,
    /// Sample sequence numbers missing between the first and the last received.
    pub sample_gaps: u64,
    /// Estimate sequence numbers missing (estimates lost between daemon and here).
    pub estimate_gaps: u64,
    pub out_of_order: u64,
    pub stale_estimates: u64,
    pub sample_to_estimate: LatencyStats,
    /// Not measured by the cyclic mode (it reads on its own clock, not on arrival).
    pub sample_to_subscriber: Option<LatencyStats>,
    /// Cyclic mode: age of the newest estimate at each tick.
    pub age_at_read: Option<LatencyStats>,
    pub cyclic_ticks: u64,
    /// Cyclic ticks that started more than one period late.
    pub cyclic_late_ticks: u64,
    /// Cyclic ticks after the last sample of the stream (their ages are not recorded).
    #[serde(default)]
    pub cyclic_ticks_after_stream: u64,
    /// The daemon's counters from its last status.
    pub daemon: Option<DaemonCounters>,
    /// Times the uds socket closed under the subscriber (the daemon stopped).
    pub disconnects: u64,
    /// Event mode: waits that ended on their timeout (no notification) and then found
    /// estimates waiting, i.e. wake-ups that were lost between daemon and here.
    #[serde(default)]
    pub event_timeouts_with_estimates: u64,
    /// Event mode: waits that ended on their timeout with nothing waiting.
    #[serde(default)]
    pub event_timeouts_idle: u64,
}

/// Histograms and sequence bookkeeping.
#[derive(Default)]
pub(super) struct Recorder {
    pub(super) to_estimate: Latency,
    pub(super) to_subscriber: Latency,
    pub(super) age: Latency,
    pub(super) report: SubscriberReport,
    last_estimate_sequence: Option<u64>,
    newest: Option<TemperatureEstimate>,
    /// Cyclic ticks (time, age) not yet confirmed by a later sample.
    pub(super) pending_ages: std::collections::VecDeque<(u64, u64)>,
}

/// Unconfirmed ticks kept; a stream silent for longer than this many ticks (10 s at
/// 1 kHz) has ended, and older ticks are dropped as after-stream ticks.
const MAX_PENDING_AGES: usize = 10_000;

impl Recorder {
    pub(super) fn on_estimate(&mut self, e: &TemperatureEstimate, rx_ns: u64, delivery: bool) {
        let r = &mut self.report;
        if let Some(last) = self.last_estimate_sequence
            && e.sequence > last + 1
        {
            r.estimate_gaps += e.sequence - last - 1;
        }
        self.last_estimate_sequence = Some(e.sequence);
        if e.flags & flags::STALE_INPUT != 0 || e.sample_timestamp_ns == 0 {
            r.stale_estimates += 1;
            return;
        }
        r.received += 1;
        match r.last_sample_sequence {
            Some(last) if e.sample_sequence <= last => {
                r.out_of_order += 1;
                return;
            }
            Some(last) => r.sample_gaps += e.sample_sequence - last - 1,
            None => r.first_sample_sequence = Some(e.sample_sequence),
        }
        r.last_sample_sequence = Some(e.sample_sequence);
        r.unique_samples += 1;
        self.to_estimate
            .record_ns(e.publish_timestamp_ns.saturating_sub(e.sample_timestamp_ns));
        if delivery {
            self.to_subscriber
                .record_ns(rx_ns.saturating_sub(e.sample_timestamp_ns));
        }
        self.newest = Some(*e);
        while let Some(&(tick_ns, age_ns)) = self.pending_ages.front() {
            if tick_ns > e.sample_timestamp_ns {
                break;
            }
            self.age.record_ns(age_ns);
            self.pending_ages.pop_front();
        }
    }

    /// Cyclic tick at `now_ns`: the age of the newest estimate, recorded once a later
    /// sample confirms the stream was running.
    pub(super) fn on_tick(&mut self, now_ns: u64) {
        if let Some(e) = self.newest {
            if self.pending_ages.len() == MAX_PENDING_AGES {
                self.pending_ages.pop_front();
                self.report.cyclic_ticks_after_stream += 1;
            }
            self.pending_ages
                .push_back((now_ns, now_ns.saturating_sub(e.sample_timestamp_ns)));
        }
    }
}

/// The daemon's status, read at most every 10 ms.
pub(super) struct StatusWatch {
    pub(super) subscriber: ipc::StatusSubscriber,
    pub(super) next_check_ns: u64,
    pub(super) last: Option<DriveStatus>,
}

impl StatusWatch {
    pub(super) fn poll(&mut self, now: u64) {
        if now >= self.next_check_ns {
            while let Ok(Some(s)) = self.subscriber.receive() {
                self.last = Some(*s.payload());
            }
            self.next_check_ns = now + 10_000_000;
        }
    }
}

/// Where the estimates come from. Field order is drop order.
// Built once; boxing the iceoryx2 ports would only add an indirection per receive.
#[allow(clippy::large_enum_variant)]
enum Source {
    Iceoryx2 {
        listener: Option<ipc::EventListener>,
        /// Event mode with `--event semaphore` (instead of `listener`).
        sem: Option<SemWake>,
        subscriber: ipc::EstimateReader,
        _services: Vec<Box<dyn std::any::Any>>,
    },
    Uds(Option<uds::Peer>),
}

impl Source {
    fn receive(&mut self, report: &mut SubscriberReport) -> Result<Option<TemperatureEstimate>> {
        match self {
            Source::Iceoryx2 { subscriber, .. } => subscriber.receive(),
            Source::Uds(peer) => {
                let Some(p) = peer else { return Ok(None) };
                match p.receive() {
                    Ok(v) => Ok(v),
                    Err(e) if e.kind() == std::io::ErrorKind::UnexpectedEof => {
                        // The daemon stopped: nothing more will come.
                        report.disconnects += 1;
                        *peer = None;
                        Ok(None)
                    }
                    Err(e) => Err(e).context("cannot receive estimates from the socket"),
                }
            }
        }
    }

    /// Event mode: blocks until an estimate is signalled (or `timeout`). Returns
    /// whether the wait lasted its whole timeout.
    fn wait_event(&mut self, timeout: Duration) -> Result<bool> {
        let started = now_ns();
        let timed_out = || now_ns().saturating_sub(started) >= timeout.as_nanos() as u64;
        Ok(match self {
            Source::Iceoryx2 { sem: Some(w), .. } => {
                // The semaphore's own timed wait polls; the alarm ends the wait instead.
                w.alarm.set(started + timeout.as_nanos() as u64);
                ipc::sem::blocking_wait(&w.listener)?;
                timed_out()
            }
            Source::Iceoryx2 {
                listener: Some(l), ..
            } => {
                match l.timed_wait(|_| {}, timeout) {
                    // Not the count: a lost wake-up leaves its event bits set, so the
                    // wait that ends on its timeout reports them (`pmtemp_shared::wake`).
                    Ok(_) => timed_out(),
                    // A signal (SIGTERM ends the run): the caller checks its flag.
                    Err(ListenerWaitError::InterruptSignal) => false,
                    Err(e) => anyhow::bail!("waiting for estimate events failed: {e:?}"),
                }
            }
            Source::Iceoryx2 { listener: None, .. } | Source::Uds(None) => {
                std::thread::sleep(timeout);
                false
            }
            Source::Uds(Some(p)) => {
                uds::wait_readable(&[p.raw_fd()], timeout.as_nanos() as u64)
                    .context("waiting on the estimates socket failed")?;
                timed_out()
            }
        })
    }
}

/// The semaphore estimate events of the drive, and the alarm that bounds each wait.
/// Field order is drop order.
struct SemWake {
    alarm: ipc::sem::Alarm,
    listener: ipc::sem::SemListener,
    _service: ipc::sem::SemEventFactory,
    _node: iceoryx2::node::Node<ipc::sem::SemService>,
}

impl SemWake {
    fn open(namespace: &str, drive_id: u32) -> Result<Self> {
        let node = ipc::sem::create_node("pmtemp-loadtest-subscriber")?;
        let service = ipc::sem::estimate_wake_service(&node, namespace, drive_id)?;
        let listener = ipc::sem::listener(&service)?;
        let alarm = ipc::sem::Alarm::start(
            "pmtemp-loadtest-subscriber-alarm",
            ipc::sem::AlarmTarget::EstimateWake {
                namespace: namespace.to_string(),
                drive_id,
            },
        )?;
        Ok(Self {
            alarm,
            listener,
            _service: service,
            _node: node,
        })
    }
}

fn connect_uds(opts: &SubscriberOptions, stop: &AtomicBool) -> Result<uds::Peer> {
    let name = uds::socket_name(&opts.namespace, opts.drive_id, uds::Stream::Estimates);
    let until = now_ns() + (opts.connect_timeout_s * 1e9) as u64;
    loop {
        match uds::Peer::connect(&name) {
            Ok(p) => return Ok(p),
            Err(e) if now_ns() > until || stop.load(Ordering::Relaxed) => {
                return Err(e).with_context(|| {
                    format!(
                        "cannot connect to @{name} within {} s (is `pmtemp serve --transport \
                         uds` running with namespace `{}`?)",
                        opts.connect_timeout_s, opts.namespace
                    )
                });
            }
            Err(_) => std::thread::sleep(Duration::from_millis(5)),
        }
    }
}

/// Runs until `stop`, then returns the report (also written to `opts.out`).
pub fn run(opts: &SubscriberOptions, stop: &AtomicBool) -> Result<SubscriberReport> {
    let names = ServiceNames::new(&opts.namespace, opts.drive_id);
    let node = ipc::create_node("pmtemp-loadtest-subscriber")?;
    let status_svc = ipc::status_service(&node, &names.status)?;
    let status = ipc::status_subscriber(&status_svc)?;
    let mut source = match opts.transport {
        Transport::Iceoryx2 => {
            let svc = ipc::estimate_service(&node, &names.estimates)?;
            let events = ipc::event_service(&node, &names.estimate_events)?;
            let subscriber = ipc::EstimateReader::new(ipc::estimate_subscriber(&svc)?);
            let event_mode = opts.mode == SubscriberMode::Event;
            let semaphore = opts.event == ipc::EventTrigger::Semaphore;
            let listener = if event_mode && !semaphore {
                Some(ipc::listener(&events)?)
            } else {
                None
            };
            let sem = if event_mode && semaphore {
                Some(SemWake::open(&opts.namespace, opts.drive_id)?)
            } else {
                None
            };
            Source::Iceoryx2 {
                listener,
                sem,
                subscriber,
                _services: vec![Box::new(svc), Box::new(events)],
            }
        }
        Transport::Uds => Source::Uds(Some(connect_uds(opts, stop)?)),
    };
    if !opts.rt.is_empty() {
        rt::apply(&opts.rt);
    }
    ipc::minimise_timer_slack();
    println!("READY");
    use std::io::Write as _;
    std::io::stdout().flush().ok();

    let mut rec = Recorder::default();
    rec.report.mode = opts.mode.name().to_string();
    rec.report.transport = opts.transport.name().to_string();
    let mut status = StatusWatch {
        subscriber: status,
        next_check_ns: 0,
        last: None,
    };
    // Drains everything pending; returns how many estimates arrived.
    let drain = |source: &mut Source, rec: &mut Recorder, delivery: bool| -> Result<usize> {
        let mut n = 0;
        while let Some(e) = source.receive(&mut rec.report)? {
            rec.on_estimate(&e, now_ns(), delivery);
            n += 1;
        }
        Ok(n)
    };
    let stopped = || stop.load(Ordering::Relaxed);
    let period_ns = opts.period_ns.max(1);

    match opts.mode {
        SubscriberMode::Event => {
            // Bounded as the client library bounds `wait_next` (`pmtemp_shared::wake`).
            let mut wake = WakeGuard::new(50_000_000);
            while !stopped() {
                let timed_out = source.wait_event(Duration::from_nanos(wake.slice_ns()))?;
                let got = drain(&mut source, &mut rec, true)?;
                wake.after_wait(now_ns(), got, !timed_out);
                match (timed_out, got) {
                    (false, _) => {}
                    (true, 0) => rec.report.event_timeouts_idle += 1,
                    (true, _) => rec.report.event_timeouts_with_estimates += 1,
                }
                status.poll(now_ns());
            }
        }
        SubscriberMode::Poll => {
            let mut spins = 0u32;
            while !stopped() {
                if drain(&mut source, &mut rec, true)? == 0 {
                    std::hint::spin_loop();
                }
                spins = spins.wrapping_add(1);
                if spins.is_multiple_of(1024) {
                    status.poll(now_ns());
                }
            }
        }
        SubscriberMode::Adaptive => {
            // The daemon's adaptive policy ([`crate::daemon::wait`]): follow the
            // producer's schedule through the estimates' sample stamps, sleep until
            // `wake_ahead` before the next sample can exist (earlier by the learned
            // wake-up lateness), poll until its estimate arrives, and back off from one
            // period to 1 ms while nothing comes.
            let mut cadence = Cadence::new(period_ns);
            let mut lateness = WakeLateness::default();
            let mut backoff_ns = 0u64;
            let mut seen = 0u64;
            while !stopped() {
                let got = drain(&mut source, &mut rec, true)?;
                if rec.report.unique_samples != seen {
                    seen = rec.report.unique_samples;
                    if let Some(e) = rec.newest {
                        cadence.observe(e.sample_sequence, e.sample_timestamp_ns);
                    }
                }
                let now = now_ns();
                status.poll(now);
                if got > 0 {
                    backoff_ns = 0;
                }
                match cadence.next_due_ns() {
                    Some(due) if now + opts.wake_ahead_ns < due => {
                        let target =
                            due.saturating_sub(opts.wake_ahead_ns + lateness.estimate_ns());
                        if target > now + 2_000 {
                            sleep_until_ns(target);
                            lateness.observe(now_ns().saturating_sub(target), period_ns);
                        } else {
                            if got > 0 {
                                lateness.skipped();
                            }
                            std::hint::spin_loop();
                        }
                    }
                    Some(due) if now < due + period_ns + opts.wake_ahead_ns => {
                        std::hint::spin_loop();
                    }
                    _ => {
                        backoff_ns = (backoff_ns * 2).clamp(period_ns, 1_000_000);
                        sleep_until_ns(now + backoff_ns);
                    }
                }
            }
        }
        SubscriberMode::Cyclic => {
            let period = opts.cyclic_period_ns.max(1);
            let mut next = now_ns() + period;
            while !stopped() {
                sleep_until_ns(next);
                let now = now_ns();
                rec.report.cyclic_ticks += 1;
                if now > next + period {
                    rec.report.cyclic_late_ticks += 1;
                }
                drain(&mut source, &mut rec, false)?;
                rec.on_tick(now);
                status.poll(now);
                next += period;
                if next <= now {
                    // Skip ticks lost to a stall instead of running them back to back.
                    next = now + period;
                }
            }
        }
    }
    // Whatever arrived between the last wait and the signal, and the final status.
    drain(&mut source, &mut rec, opts.mode != SubscriberMode::Cyclic)?;
    status.next_check_ns = 0;
    status.poll(now_ns());

    rec.report.cyclic_ticks_after_stream += rec.pending_ages.len() as u64;
    let mut report = rec.report;
    report.sample_to_estimate = rec.to_estimate.summary();
    if opts.mode == SubscriberMode::Cyclic {
        report.age_at_read = Some(rec.age.summary());
    } else {
        report.sample_to_subscriber = Some(rec.to_subscriber.summary());
    }
    report.daemon = status.last.as_ref().map(DaemonCounters::from);
    std::fs::write(&opts.out, serde_json::to_string(&report)?)
        .with_context(|| format!("cannot write {}", opts.out.display()))?;
    drop(source);
    drop(status);
    drop(status_svc);
    drop(node);
    Ok(report)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn est(sequence: u64, sample_sequence: u64, t_ns: u64, pub_ns: u64) -> TemperatureEstimate {
        TemperatureEstimate {
            sequence,
            sample_sequence,
            sample_timestamp_ns: t_ns,
            publish_timestamp_ns: pub_ns,
            flags: flags::VALID,
            ..Default::default()
        }
    }

    #[test]
    fn gaps_stale_and_latencies_are_accounted() {
        let mut r = Recorder::default();
        r.on_estimate(&est(0, 0, 1_000, 3_000), 5_000, true);
        r.on_estimate(&est(1, 1, 2_000, 4_000), 6_000, true);
        // Samples 2..4 lost upstream, estimate 2 lost on the way here.
        r.on_estimate(&est(3, 5, 3_000, 5_000), 7_000, true);
        let mut stale = est(4, 5, 3_000, 9_000);
        stale.flags = flags::STALE_INPUT;
        r.on_estimate(&stale, 10_000, true);
        r.on_estimate(&est(5, 5, 3_000, 9_000), 10_000, true);
        let rep = &r.report;
        assert_eq!(rep.received, 4);
        assert_eq!(rep.unique_samples, 3);
        assert_eq!(rep.sample_gaps, 3);
        assert_eq!(rep.estimate_gaps, 1);
        assert_eq!(rep.stale_estimates, 1);
        assert_eq!(rep.out_of_order, 1);
        assert_eq!(rep.first_sample_sequence, Some(0));
        assert_eq!(rep.last_sample_sequence, Some(5));
        let s = r.to_estimate.summary();
        assert_eq!(s.count, 3);
        assert!((s.max_us - 2.0).abs() < 0.01);
        assert!((r.to_subscriber.summary().max_us - 4.0).abs() < 0.01);
    }

    #[test]
    fn cyclic_ages_count_only_while_the_stream_runs() {
        let mut r = Recorder::default();
        r.on_tick(500); // before the first estimate: nothing to age
        r.on_estimate(&est(0, 0, 1_000, 1_500), 2_000, false);
        r.on_tick(3_000); // age 2 µs, confirmed by the sample at 4 µs
        r.on_estimate(&est(1, 1, 4_000, 4_500), 5_000, false);
        // A 50 µs stall inside the stream still counts in full once samples resume.
        r.on_tick(54_000);
        r.on_estimate(&est(2, 2, 60_000, 60_500), 61_000, false);
        // The stream ended at 60 µs: these ticks age without bound and must not count.
        r.on_tick(100_000);
        r.on_tick(900_000);
        let ages = r.age.summary();
        assert_eq!(ages.count, 2);
        assert!((ages.max_us - 50.0).abs() < 0.1, "{ages:?}");
        assert_eq!(r.pending_ages.len(), 2);
    }
}
