//! Several drives in one cabinet: `pmtemp loadtest --drives N` and `--capacity`.
//!
//! One run is three processes, as in [`super::run_one`], but each serves every drive:
//!
//! - one producer (`pmtemp produce --drives N`) publishes N drives at the rate each, one
//!   sample per drive per period. One process, because that is how a cabinet PC gets its
//!   drives' data (one fieldbus master receiving every drive's frame per cycle), and
//!   because on a 2-vCPU KVM guest a wake-up costs about 27 µs of CPU: N producer processes would
//!   pay N × 20 000 of them per second, more than the whole machine from N = 2.
//! - one daemon (`pmtemp serve`, N `[[drives]]` entries: the daemon has always served
//!   several drives from one thread) with the strategy's wait and the producer's notify:
//!
//!   | strategy | daemon `wait` | producer `--notify` | daemon wakes |
//!   |---|---|---|---|
//!   | `event` | `event` | `batch` (per sample while on time) | per sample and drive |
//!   | `semaphore` | `semaphore` | `batch --event semaphore` | per period, all drives at once |
//!   | `every-k` | `event` | `every --notify-every-samples K` | per K samples and drive |
//!   | `interval` | `event` | `interval --notify-interval-us T` | at most per T and drive |
//!   | `timer` | `timer, period_us = T` | `none` | per T, all drives at once |
//!
//!   Over uds (`--transport uds`) every datagram wakes a `ppoll`, so only `event` and
//!   `timer` exist there (a socket has no notification to batch). `semaphore`: every
//!   drive notifies the namespace's one semaphore wake-up service, so the producer sends
//!   one notification per period after publishing every drive, and the daemon wakes
//!   once for all of them (one futex instead of a datagram per drive).
//! - one protection subscriber (`pmtemp loadtest --role cabinet-subscriber`): a cyclic
//!   task (1 kHz by default) that each tick takes every estimate of every drive and
//!   records the age of each drive's newest estimate (now − `sample_timestamp_ns`, the
//!   producer's `CLOCK_MONOTONIC` stamp), which is what protection acts on.
//!
//! CPU per sample is each process's CPU time over the producer's lifetime (`/proc`, and
//! `wait4` for the producer) divided by the samples of all drives.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use pmtemp_shared::ServiceNames;
use serde::{Deserialize, Serialize};

use super::procs::Kid;
use super::stats::{Latency, LatencyStats};
use super::subscriber::{DaemonCounters, Recorder, StatusWatch};
use super::{Measured, Settings, fail, load_average, measure, s, scenario_toml, spawn_daemon};
use crate::ipc::{self, now_ns, sleep_until_ns};
use crate::producer::ProducerSummary;
use crate::rt::{self, RtOptions};
use crate::transport::{Transport, uds};

/// Estimate age p99 at the protection subscriber a capacity run must hold, µs.
pub const AGE_P99_LIMIT_US: f64 = 1000.0;

/// Share of the nominal rate the producer must keep (samples ÷ its run time) for a run to
/// hold. A producer the pipeline starves of CPU moves its schedule forward after each
/// stall (`produce`'s catch-up limit): no sample is lost, but the drives ran slower than
/// 20 kHz. The quiet machine's own stalls cost 0.05–0.4 % (docs/loadtest/RESULTS.md).
pub const MIN_RATE_FRACTION: f64 = 0.99;

/// SCHED_FIFO priorities of producer, daemon and protection task above
/// `--rt-priority`, per strategy (all measured, docs/loadtest/RESULTS.md):
///
/// - `event`: the daemon above the producer, as in the single-drive runs. Below it, the
///   daemon waits out every catch-up burst of the producer after a stall (up to the
///   20 ms catch-up limit): at 12 drives the age p99 rose from 0.6 ms to 37 ms.
/// - `every-k`, `interval`: the daemon *below* the producer. Above it, the daemon
///   preempts the producer at the first drive's notification, drains one drive and
///   sleeps, and is woken again by the next drive's: N wake-ups per notification
///   period instead of one (with `interval` at 16 drives the producer starved until the
///   run was given up; at 12 drives the daemon spent 21 µs of CPU per sample). Below
///   it, the daemon runs once the producer has published every drive's samples and
///   drains them in one pass: the same capacity at 40-60 % of the daemon CPU.
/// - `timer`: the daemon above the protection task, which reads on its own clock: when
///   its tick and the daemon's fall together, the daemon must publish first, or the
///   task reads estimates one timer period older than they need be.
pub fn priorities(strategy: Strategy) -> [u8; 3] {
    match strategy {
        Strategy::Event | Strategy::Semaphore | Strategy::Timer => [1, 3, 2],
        Strategy::EveryK | Strategy::Interval => [2, 1, 3],
    }
}

/// How the daemon is woken (see the module table).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum Strategy {
    Event,
    Semaphore,
    EveryK,
    Interval,
    Timer,
}

impl Strategy {
    pub const ALL: [Strategy; 5] = [
        Strategy::Event,
        Strategy::Semaphore,
        Strategy::EveryK,
        Strategy::Interval,
        Strategy::Timer,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Strategy::Event => "event",
            Strategy::Semaphore => "semaphore",
            Strategy::EveryK => "every-k",
            Strategy::Interval => "interval",
            Strategy::Timer => "timer",
        }
    }

    /// Whether the strategy exists on `transport` (a socket wakes per datagram).
    pub fn applies_to(self, transport: Transport) -> bool {
        transport == Transport::Iceoryx2 || matches!(self, Strategy::Event | Strategy::Timer)
    }
}

/// The strategies' parameters.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct StrategyParams {
    /// `every-k`: samples per notification.
    pub every_samples: u32,
    /// `interval`: shortest time between notifications, µs.
    pub interval_us: f64,
    /// `timer`: the daemon's timer period, µs.
    pub timer_us: f64,
}

impl StrategyParams {
    /// `every-16`, `interval-500us`, `timer-500us`.
    pub fn label(&self, s: Strategy) -> String {
        match s {
            Strategy::Event => "event".into(),
            Strategy::Semaphore => "semaphore".into(),
            Strategy::EveryK => format!("every-{}", self.every_samples),
            Strategy::Interval => format!("interval-{}us", self.interval_us),
            Strategy::Timer => format!("timer-{}us", self.timer_us),
        }
    }
}

/// One multi-drive run.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CabinetSpec {
    pub transport: Transport,
    pub strategy: Strategy,
    pub drives: u32,
    /// Per drive.
    pub rate_hz: f64,
    pub duration_s: f64,
}

/// CPU use over the run, per process.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct CabinetCpu {
    /// Percent of one core.
    pub producer_pct: f64,
    pub daemon_pct: f64,
    pub subscriber_pct: f64,
    pub total_pct: f64,
    /// CPU time per sample (all drives' samples), µs.
    pub producer_cpu_us_per_sample: f64,
    pub daemon_cpu_us_per_sample: f64,
    pub subscriber_cpu_us_per_sample: f64,
    pub total_cpu_us_per_sample: f64,
    pub window_s: f64,
}

/// One drive as the subscriber saw it.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct DriveSeen {
    pub drive_id: u32,
    pub unique_samples: u64,
    pub sample_gaps: u64,
    pub estimate_gaps: u64,
    pub daemon: Option<DaemonCounters>,
}

/// What the cabinet subscriber measured (all drives together).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct CabinetSubscriberReport {
    pub transport: String,
    pub drives: Vec<DriveSeen>,
    /// Age of each drive's newest estimate at each tick (now − sample time stamp).
    pub age_at_read: LatencyStats,
    /// Age of every estimate when the task took it (includes the wait for the tick).
    pub delivery_age: LatencyStats,
    /// Sample publish → estimate publish.
    pub sample_to_estimate: LatencyStats,
    pub ticks: u64,
    /// Ticks that started more than one period late.
    pub late_ticks: u64,
    /// Ticks after the stream ended (not aged).
    pub ticks_after_stream: u64,
    /// iceoryx2 only: estimates received ÷ iceoryx2 samples (slices) received, all
    /// drives; how many estimates one loan and send of the daemon carried.
    #[serde(default)]
    pub estimates_per_slice: Option<f64>,
}

/// What one multi-drive run measured.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CabinetResult {
    pub spec: CabinetSpec,
    /// `iceoryx2 timer-500us 16 drives`.
    pub label: String,
    pub strategy_label: String,
    /// CPUs of producer, daemon and subscriber.
    pub cpus: [usize; 3],
    pub producer: ProducerSummary,
    pub subscriber: CabinetSubscriberReport,
    pub cpu: CabinetCpu,
    /// Samples the producer published that the daemon never received, all drives.
    pub lost_samples: u64,
    /// Samples whose estimate never reached the subscriber (includes `lost_samples`).
    pub missing_at_subscriber: u64,
    pub deadline_miss_pct: f64,
    /// Per drive.
    pub achieved_rate_hz: f64,
    pub zero_loss: bool,
    /// Zero loss, `age_at_read` p99 ≤ [`AGE_P99_LIMIT_US`] and the producer kept
    /// [`MIN_RATE_FRACTION`] of the nominal rate.
    pub holds: bool,
    pub load_before: f64,
    pub load_after: f64,
    pub log_dir: Option<String>,
}

/// The largest drive count of one (transport, strategy) that held.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CapacityRow {
    pub transport: Transport,
    pub strategy: Strategy,
    pub strategy_label: String,
    /// `None`: not even the smallest count held.
    pub max_drives: Option<u32>,
    /// The first count that did not hold, and why.
    pub first_failing_drives: Option<u32>,
    pub failure: Option<String>,
    /// The run at `max_drives` (its figures are the capacity table's).
    pub at_max: Option<CabinetResult>,
}

fn strategy_toml(spec: &CabinetSpec, p: &StrategyParams) -> String {
    match spec.strategy {
        Strategy::Timer => format!(
            "wait = {{ strategy = \"timer\", period_us = {} }}",
            p.timer_us
        ),
        Strategy::Semaphore => "wait = { strategy = \"semaphore\" }".into(),
        _ => "wait = { strategy = \"event\" }".into(),
    }
}

fn config_toml(
    namespace: &str,
    spec: &CabinetSpec,
    p: &StrategyParams,
    settings: &Settings,
    cpu: usize,
) -> String {
    let mut rt = String::new();
    if let Some(prio) = settings.rt_priority {
        rt.push_str(&format!(
            "sched_fifo_priority = {}\nlock_memory = true\n",
            prio + priorities(spec.strategy)[1]
        ));
    }
    rt.push_str(&format!("cpu_affinity = [{cpu}]\n"));
    let mut text = format!(
        "# written by `pmtemp loadtest --drives`\nnamespace = \"{namespace}\"\nlog_level = \
         \"warn\"\npublish_decimation = 1\n{}\n\n[rt]\n{rt}\n",
        strategy_toml(spec, p)
    );
    for id in 0..spec.drives {
        text.push_str(&format!("[[drives]]\nid = {id}\ntables = \"builtin\"\n"));
    }
    text
}

fn producer_notify_args(spec: &CabinetSpec, p: &StrategyParams) -> Vec<String> {
    match (spec.transport, spec.strategy) {
        (Transport::Uds, _) | (_, Strategy::Timer) => vec![s("--notify"), s("none")],
        (_, Strategy::Event) => vec![s("--notify"), s("batch")],
        (_, Strategy::Semaphore) => vec![s("--notify"), s("batch"), s("--event"), s("semaphore")],
        (_, Strategy::EveryK) => vec![
            s("--notify"),
            s("every"),
            s("--notify-every-samples"),
            s(p.every_samples),
        ],
        (_, Strategy::Interval) => vec![
            s("--notify"),
            s("interval"),
            s("--notify-interval-us"),
            s(p.interval_us),
        ],
    }
}

/// Runs one multi-drive configuration; `index` makes its namespace and directory unique.
pub fn run_cabinet(
    spec: &CabinetSpec,
    params: &StrategyParams,
    settings: &Settings,
    index: usize,
) -> Result<CabinetResult> {
    if spec.drives == 0 {
        bail!("--drives must be at least 1");
    }
    if !spec.strategy.applies_to(spec.transport) {
        bail!(
            "strategy {} does not exist on {} (a socket wakes per datagram)",
            spec.strategy.name(),
            spec.transport
        );
    }
    // Short: the uds transport puts it into abstract socket names (108 bytes at most).
    let namespace = format!("lc{}-{index}", std::process::id());
    let label = format!(
        "{} {} {} drives",
        spec.transport,
        params.label(spec.strategy),
        spec.drives
    );
    let dir = settings.work_dir.join(format!(
        "cab-{index:02}-{}-{}-{}d",
        spec.transport,
        params.label(spec.strategy),
        spec.drives
    ));
    std::fs::create_dir_all(&dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let result = cabinet_in(spec, params, settings, &namespace, &dir, label.clone());
    let keep = settings.keep_logs || result.is_err();
    if !keep {
        let _ = std::fs::remove_dir_all(&dir);
    }
    let mut r = result.with_context(|| format!("run {label} (logs in {})", dir.display()))?;
    r.log_dir = keep.then(|| dir.display().to_string());
    Ok(r)
}

fn cabinet_in(
    spec: &CabinetSpec,
    params: &StrategyParams,
    settings: &Settings,
    namespace: &str,
    dir: &Path,
    label: String,
) -> Result<CabinetResult> {
    let load_before = load_average();
    // Every process sleeps between its wake-ups, so all three share the last CPU (as the
    // single-drive event runs, docs/loadtest/RESULTS.md), downstream first; the other CPU
    // stays for the rest of the system, and "fits on one core" is then what is tested.
    let cpus = settings.cpus.unwrap_or_else(|| {
        let n = std::thread::available_parallelism().map_or(1, |n| n.get());
        let last = n.saturating_sub(1);
        [last, last, last]
    });
    let config = dir.join("pmtemp.toml");
    std::fs::write(
        &config,
        config_toml(namespace, spec, params, settings, cpus[1]),
    )?;
    let scenario = dir.join("scenario.toml");
    std::fs::write(&scenario, scenario_toml(spec.rate_hz, spec.duration_s))?;
    let exe = &settings.exe;
    let transport = spec.transport.name();

    let mut daemon = spawn_daemon(exe, &config, transport, dir)?;
    let sub_out = dir.join("subscriber.json");
    let mut sub_args = vec![
        s("loadtest"),
        s("--role"),
        s("cabinet-subscriber"),
        s("--namespace"),
        s(namespace),
        s("--transport"),
        s(transport),
        s("--drives"),
        s(spec.drives),
        s("--cyclic-period-us"),
        s(settings.cyclic_period_us),
        s("--out"),
        sub_out.display().to_string(),
        s("--cpus"),
        format!("{},{},{}", cpus[0], cpus[1], cpus[2]),
    ];
    if let Some(p) = settings.rt_priority {
        sub_args.extend([s("--rt-priority"), s(p + priorities(spec.strategy)[2])]);
    }
    let mut sub = Kid::spawn("subscriber", exe, &sub_args, dir)?;
    let ready_by = Instant::now() + Duration::from_secs(30);
    while !sub.stdout().contains("READY") {
        if !sub.running() {
            return Err(fail(&sub, "the subscriber exited at start"));
        }
        if !daemon.running() {
            return Err(fail(&daemon, "the daemon exited at start"));
        }
        if Instant::now() > ready_by {
            return Err(fail(&sub, "the subscriber was not ready within 30 s"));
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    // Lets a uds daemon accept the subscriber (it does every 10 ms) before sample 0.
    std::thread::sleep(Duration::from_millis(50));

    let mut prod_args = vec![
        s("produce"),
        s("--namespace"),
        s(namespace),
        s("--drives"),
        s(spec.drives),
        s("--scenario"),
        scenario.display().to_string(),
        s("--rate-hz"),
        s(spec.rate_hz),
        s("--duration"),
        s(spec.duration_s),
        s("--wait-for-subscribers"),
        s(1),
        s("--wait-timeout"),
        s(30),
        s("--transport"),
        s(transport),
        s("--log-level"),
        s("warn"),
        s("--cpu"),
        s(cpus[0]),
    ];
    prod_args.extend(producer_notify_args(spec, params));
    if let Some(spin) = settings.producer_spin_us {
        prod_args.extend([s("--spin-us"), s(spin)]);
    }
    if let Some(p) = settings.rt_priority {
        prod_args.extend([
            s("--rt-priority"),
            s(p + priorities(spec.strategy)[0]),
            s("--lock-memory"),
        ]);
    }
    let Measured {
        summary,
        producer_cpu_s,
        daemon_cpu_s,
        sub_cpu_s,
        window_s,
        report,
    } = measure::<CabinetSubscriberReport>(
        exe,
        &prod_args,
        dir,
        &mut daemon,
        &mut sub,
        Duration::from_secs_f64(spec.duration_s + 90.0),
        &sub_out,
    )?;
    Ok(evaluate(
        spec,
        params,
        label,
        cpus,
        summary,
        report,
        [producer_cpu_s, daemon_cpu_s, sub_cpu_s],
        window_s,
        (load_before, load_average()),
    ))
}

#[allow(clippy::too_many_arguments)]
fn evaluate(
    spec: &CabinetSpec,
    params: &StrategyParams,
    label: String,
    cpus: [usize; 3],
    producer: ProducerSummary,
    subscriber: CabinetSubscriberReport,
    [producer_cpu_s, daemon_cpu_s, sub_cpu_s]: [f64; 3],
    window_s: f64,
    (load_before, load_after): (f64, f64),
) -> CabinetResult {
    let mut lost_samples = 0;
    let mut missing = 0;
    let mut complete = subscriber.drives.len() == spec.drives as usize;
    for d in &subscriber.drives {
        match d.daemon {
            Some(c) => lost_samples += producer.samples.saturating_sub(c.samples_in),
            None => complete = false,
        }
        missing += producer.samples.saturating_sub(d.unique_samples);
    }
    let total_samples = producer.samples * u64::from(spec.drives);
    let per_sample = |cpu_s: f64| {
        if total_samples > 0 {
            cpu_s * 1e6 / total_samples as f64
        } else {
            0.0
        }
    };
    let pct = |cpu_s: f64| 100.0 * cpu_s / window_s.max(1e-9);
    let total_cpu_s = producer_cpu_s + daemon_cpu_s + sub_cpu_s;
    let zero_loss = producer.samples > 0 && complete && lost_samples == 0 && missing == 0;
    let achieved_rate_hz = if producer.elapsed_s > 0.0 {
        producer.samples as f64 / producer.elapsed_s
    } else {
        0.0
    };
    let holds = zero_loss
        && subscriber.age_at_read.p99_us <= AGE_P99_LIMIT_US
        && achieved_rate_hz >= MIN_RATE_FRACTION * spec.rate_hz;
    CabinetResult {
        spec: *spec,
        label,
        strategy_label: params.label(spec.strategy),
        cpus,
        cpu: CabinetCpu {
            producer_pct: pct(producer_cpu_s),
            daemon_pct: pct(daemon_cpu_s),
            subscriber_pct: pct(sub_cpu_s),
            total_pct: pct(total_cpu_s),
            producer_cpu_us_per_sample: per_sample(producer_cpu_s),
            daemon_cpu_us_per_sample: per_sample(daemon_cpu_s),
            subscriber_cpu_us_per_sample: per_sample(sub_cpu_s),
            total_cpu_us_per_sample: per_sample(total_cpu_s),
            window_s,
        },
        lost_samples,
        missing_at_subscriber: missing,
        deadline_miss_pct: if producer.samples > 0 {
            100.0 * producer.missed_deadlines as f64 / producer.samples as f64
        } else {
            0.0
        },
        achieved_rate_hz,
        zero_loss,
        holds,
        producer,
        subscriber,
        load_before,
        load_after,
        log_dir: None,
    }
}

/// Why a run did not hold, for the capacity table.
fn why_not(r: &CabinetResult) -> String {
    if !r.zero_loss {
        format!(
            "lost {} samples, {} estimates missing at the subscriber",
            r.lost_samples, r.missing_at_subscriber
        )
    } else if r.subscriber.age_at_read.p99_us > AGE_P99_LIMIT_US {
        format!(
            "age p99 {:.0} µs > {AGE_P99_LIMIT_US:.0} µs",
            r.subscriber.age_at_read.p99_us
        )
    } else {
        format!(
            "the producer kept {:.0} Hz of {:.0} (< {:.0} %: starved of CPU)",
            r.achieved_rate_hz,
            r.spec.rate_hz,
            100.0 * MIN_RATE_FRACTION
        )
    }
}

/// Runs `drive_counts` (ascending) for one (transport, strategy) up to the first count
/// that does not hold. Every run is passed to `on_run` as it finishes.
pub fn capacity(
    base: &CabinetSpec,
    params: &StrategyParams,
    drive_counts: &[u32],
    settings: &Settings,
    next_index: &mut usize,
    on_run: &mut dyn FnMut(Result<CabinetResult>) -> Option<CabinetResult>,
) -> CapacityRow {
    let mut row = CapacityRow {
        transport: base.transport,
        strategy: base.strategy,
        strategy_label: params.label(base.strategy),
        max_drives: None,
        first_failing_drives: None,
        failure: None,
        at_max: None,
    };
    for &drives in drive_counts {
        let spec = CabinetSpec { drives, ..*base };
        let index = *next_index;
        *next_index += 1;
        match on_run(run_cabinet(&spec, params, settings, index)) {
            Some(r) if r.holds => {
                row.max_drives = Some(drives);
                row.at_max = Some(r);
            }
            Some(r) => {
                row.first_failing_drives = Some(drives);
                row.failure = Some(why_not(&r));
                break;
            }
            None => {
                row.first_failing_drives = Some(drives);
                row.failure = Some("the run failed (see failures)".into());
                break;
            }
        }
    }
    row
}

/// What the cabinet subscriber is told.
#[derive(Debug, Clone)]
pub struct CabinetSubscriberOptions {
    pub namespace: String,
    pub drives: u32,
    pub transport: Transport,
    pub period_ns: u64,
    pub out: PathBuf,
    pub rt: RtOptions,
    pub connect_timeout_s: f64,
}

/// One drive's estimates.
#[allow(clippy::large_enum_variant)] // built once per drive
enum DriveSource {
    Iceoryx2(ipc::EstimateReader),
    Uds(Option<uds::Peer>),
}

impl DriveSource {
    fn receive(
        &mut self,
        disconnected: &mut bool,
    ) -> Result<Option<pmtemp_shared::TemperatureEstimate>> {
        match self {
            DriveSource::Iceoryx2(reader) => reader.receive(),
            DriveSource::Uds(peer) => {
                let Some(p) = peer else { return Ok(None) };
                match p.receive() {
                    Ok(v) => Ok(v),
                    Err(e) if e.kind() == std::io::ErrorKind::UnexpectedEof => {
                        *disconnected = true;
                        *peer = None;
                        Ok(None)
                    }
                    Err(e) => Err(e).context("cannot receive estimates from the socket"),
                }
            }
        }
    }
}

/// The cabinet subscriber process: runs until `stop`, then writes its report.
pub fn run_subscriber(
    opts: &CabinetSubscriberOptions,
    stop: &AtomicBool,
) -> Result<CabinetSubscriberReport> {
    let node = ipc::create_node("pmtemp-loadtest-cabinet")?;
    let mut services: Vec<Box<dyn std::any::Any>> = Vec::new();
    let mut sources = Vec::new();
    let mut statuses = Vec::new();
    for id in 0..opts.drives {
        let names = ServiceNames::new(&opts.namespace, id);
        let status_svc = ipc::status_service(&node, &names.status)?;
        statuses.push(StatusWatch {
            subscriber: ipc::status_subscriber(&status_svc)?,
            next_check_ns: 0,
            last: None,
        });
        services.push(Box::new(status_svc));
        sources.push(match opts.transport {
            Transport::Iceoryx2 => {
                let svc = ipc::estimate_service(&node, &names.estimates)?;
                let sub = ipc::EstimateReader::new(ipc::estimate_subscriber(&svc)?);
                services.push(Box::new(svc));
                DriveSource::Iceoryx2(sub)
            }
            Transport::Uds => {
                let name = uds::socket_name(&opts.namespace, id, uds::Stream::Estimates);
                let until = now_ns() + (opts.connect_timeout_s * 1e9) as u64;
                let peer = loop {
                    match uds::Peer::connect(&name) {
                        Ok(p) => break p,
                        Err(e) if now_ns() > until || stop.load(Ordering::Relaxed) => {
                            return Err(e).with_context(|| format!("cannot connect to @{name}"));
                        }
                        Err(_) => std::thread::sleep(Duration::from_millis(5)),
                    }
                };
                DriveSource::Uds(Some(peer))
            }
        });
    }
    if !opts.rt.is_empty() {
        rt::apply(&opts.rt);
    }
    ipc::minimise_timer_slack();
    // READY only once the daemon publishes the status of every drive: it does so from
    // its serving loop, after locking its memory (hundreds of MB of shared memory with
    // many drives). A producer started earlier is held up by that at SCHED_FIFO on
    // the shared CPU (measured: a 326 ms stall at 16 drives), which is a start-up
    // artefact, not the pipeline.
    let until = now_ns() + (opts.connect_timeout_s * 1e9) as u64;
    while statuses.iter().any(|st| st.last.is_none()) {
        for st in statuses.iter_mut() {
            st.next_check_ns = 0;
            st.poll(now_ns());
        }
        if now_ns() > until || stop.load(Ordering::Relaxed) {
            bail!(
                "the daemon published no status for some drives within {} s",
                opts.connect_timeout_s
            );
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    for st in statuses.iter_mut() {
        st.last = None;
    }
    println!("READY");
    use std::io::Write as _;
    std::io::stdout().flush().ok();

    let mut recs: Vec<Recorder> = (0..opts.drives).map(|_| Recorder::default()).collect();
    let mut report = CabinetSubscriberReport {
        transport: opts.transport.name().to_string(),
        ..Default::default()
    };
    let mut disconnected = false;
    let drain =
        |sources: &mut [DriveSource], recs: &mut [Recorder], disc: &mut bool| -> Result<()> {
            for (src, rec) in sources.iter_mut().zip(recs.iter_mut()) {
                while let Some(e) = src.receive(disc)? {
                    rec.on_estimate(&e, now_ns(), true);
                }
            }
            Ok(())
        };
    let period = opts.period_ns.max(1);
    let mut next = now_ns() + period;
    while !stop.load(Ordering::Relaxed) {
        sleep_until_ns(next);
        let now = now_ns();
        report.ticks += 1;
        if now > next + period {
            report.late_ticks += 1;
        }
        drain(&mut sources, &mut recs, &mut disconnected)?;
        let now = now_ns();
        for rec in recs.iter_mut() {
            rec.on_tick(now);
        }
        for st in statuses.iter_mut() {
            st.poll(now);
        }
        next += period;
        if next <= now {
            // Skip ticks lost to a stall instead of running them back to back.
            next = now + period;
        }
    }
    drain(&mut sources, &mut recs, &mut disconnected)?;
    let mut age = Latency::new();
    let mut delivery = Latency::new();
    let mut to_estimate = Latency::new();
    for (id, (rec, st)) in recs.iter().zip(statuses.iter_mut()).enumerate() {
        st.next_check_ns = 0;
        st.poll(now_ns());
        age.add(&rec.age);
        delivery.add(&rec.to_subscriber);
        to_estimate.add(&rec.to_estimate);
        report.ticks_after_stream += rec.pending_ages.len() as u64;
        report.drives.push(DriveSeen {
            drive_id: id as u32,
            unique_samples: rec.report.unique_samples,
            sample_gaps: rec.report.sample_gaps,
            estimate_gaps: rec.report.estimate_gaps,
            daemon: st.last.as_ref().map(DaemonCounters::from),
        });
    }
    let (slices, estimates) = sources.iter().fold((0u64, 0u64), |(n, m), s| match s {
        DriveSource::Iceoryx2(r) => (n + r.slices(), m + r.estimates()),
        DriveSource::Uds(_) => (n, m),
    });
    report.estimates_per_slice = (slices > 0).then(|| estimates as f64 / slices as f64);
    report.age_at_read = age.summary();
    report.delivery_age = delivery.summary();
    report.sample_to_estimate = to_estimate.summary();
    std::fs::write(&opts.out, serde_json::to_string(&report)?)
        .with_context(|| format!("cannot write {}", opts.out.display()))?;
    drop(sources);
    drop(statuses);
    drop(services);
    drop(node);
    Ok(report)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_run_holds_only_with_zero_loss_young_estimates_and_the_full_rate() {
        let spec = CabinetSpec {
            transport: Transport::Iceoryx2,
            strategy: Strategy::Timer,
            drives: 2,
            rate_hz: 2e4,
            duration_s: 1.0,
        };
        let params = StrategyParams {
            every_samples: 16,
            interval_us: 500.0,
            timer_us: 250.0,
        };
        let counters = DaemonCounters {
            samples_in: 20_000,
            ..Default::default()
        };
        let drive = |id| DriveSeen {
            drive_id: id,
            unique_samples: 20_000,
            daemon: Some(counters),
            ..Default::default()
        };
        let mut subscriber = CabinetSubscriberReport {
            drives: vec![drive(0), drive(1)],
            ..Default::default()
        };
        subscriber.age_at_read.p99_us = 400.0;
        let judge = |elapsed_s: f64, sub: &CabinetSubscriberReport| {
            let producer = ProducerSummary {
                samples: 20_000,
                elapsed_s,
                ..Default::default()
            };
            evaluate(
                &spec,
                &params,
                "run".into(),
                [1, 1, 1],
                producer,
                sub.clone(),
                [0.1, 0.1, 0.1],
                1.0,
                (0.0, 0.0),
            )
        };
        assert!(judge(1.005, &subscriber).holds);
        // Every sample arrived, but the drives ran at 90 % of 20 kHz.
        let slow = judge(1.0 / 0.9, &subscriber);
        assert!(slow.zero_loss && !slow.holds);
        assert!(why_not(&slow).contains("starved"), "{}", why_not(&slow));
        subscriber.age_at_read.p99_us = 1500.0;
        assert!(!judge(1.0, &subscriber).holds);
    }

    #[test]
    fn generated_config_serves_every_drive_with_the_strategy() {
        let settings = Settings {
            exe: PathBuf::from("pmtemp"),
            work_dir: PathBuf::from("/tmp"),
            keep_logs: false,
            rt_priority: Some(40),
            cpus: None,
            producer_notify: crate::producer::NotifyMode::Batch,
            wake_ahead_us: 15.0,
            producer_spin_us: None,
            cyclic_period_us: 1000.0,
        };
        let params = StrategyParams {
            every_samples: 16,
            interval_us: 500.0,
            timer_us: 500.0,
        };
        for strategy in Strategy::ALL {
            let spec = CabinetSpec {
                transport: Transport::Iceoryx2,
                strategy,
                drives: 5,
                rate_hz: 2e4,
                duration_s: 1.0,
            };
            let text = config_toml("lc1-0", &spec, &params, &settings, 1);
            let c = crate::daemon::config::Config::from_toml_str(&text, Path::new("x.toml"))
                .unwrap_or_else(|e| panic!("{text}\n{e}"));
            assert_eq!(c.drives.len(), 5);
            assert_eq!(c.rt.sched_fifo_priority, Some(40 + priorities(strategy)[1]));
            let timer = matches!(c.wait, crate::daemon::config::WaitStrategy::Timer { .. });
            assert_eq!(timer, strategy == Strategy::Timer);
        }
        assert!(!Strategy::EveryK.applies_to(Transport::Uds));
        assert!(Strategy::Timer.applies_to(Transport::Uds));
        assert_eq!(params.label(Strategy::EveryK), "every-16");
    }
}
