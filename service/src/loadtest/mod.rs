//! `pmtemp loadtest`: latency and loss of the whole pipeline, measured the way it runs.
//!
//! Each run starts three separate processes from this same binary: the estimator daemon
//! (`pmtemp serve`, with a configuration written for the run), a subscriber
//! (`pmtemp loadtest --role subscriber`, see [`subscriber`]) and the producer
//! (`pmtemp produce`, the plant simulator live at the requested rate). Daemon and
//! producer are the user's code paths, unchanged; only their configuration and flags
//! differ between runs:
//!
//! | daemon wait | daemon config | producer |
//! |---|---|---|
//! | event | `wait = { strategy = "event" }` | `--notify batch` |
//! | poll | `wait = { strategy = "poll" }` | `--notify none` |
//! | adaptive | `wait = { strategy = "adaptive", period_us, wake_ahead_us }` | `--notify none` |
//!
//! and `--transport uds` on both for the socket baseline. Latencies come from the
//! `CLOCK_MONOTONIC` stamps in the messages (sample publish, estimate publish) and the
//! subscriber's arrival time. Loss is counted by sequence number: samples the producer
//! sent that the daemon never saw (its final status), and samples whose estimate never
//! reached the subscriber. CPU use is read from `/proc/<pid>/stat` (daemon, subscriber)
//! over the producer's lifetime, and from `wait4`'s resource usage for the producer.
//!
//! The orchestrator itself sleeps while a run is in progress.

pub mod cabinet;
pub mod cabinet_report;
pub mod cabinet_run;
pub mod floor;
pub mod options;
pub mod procs;
pub mod report;
pub mod run;
pub mod stats;
pub mod subscriber;

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use serde::{Deserialize, Serialize};

use crate::ipc::EventTrigger;
use crate::producer::{NotifyMode, ProducerSummary};
use crate::transport::Transport;
use procs::Kid;
use subscriber::SubscriberReport;

/// How the daemon waits for samples.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum DaemonWait {
    Event,
    Poll,
    Adaptive,
}

impl DaemonWait {
    pub const ALL: [DaemonWait; 3] = [DaemonWait::Event, DaemonWait::Poll, DaemonWait::Adaptive];

    pub fn name(self) -> &'static str {
        match self {
            DaemonWait::Event => "event",
            DaemonWait::Poll => "poll",
            DaemonWait::Adaptive => "adaptive",
        }
    }
}

/// How the subscriber waits for estimates.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum SubscriberMode {
    /// Sleeps until the daemon's notification (iceoryx2 event, or the socket).
    Event,
    /// Spins on receive.
    Poll,
    /// Sleeps until shortly before the next estimate is due, then polls.
    Adaptive,
    /// A 1 kHz protection task reading the newest estimate (reports its age).
    Cyclic,
}

impl SubscriberMode {
    pub const ALL: [SubscriberMode; 4] = [
        SubscriberMode::Event,
        SubscriberMode::Poll,
        SubscriberMode::Adaptive,
        SubscriberMode::Cyclic,
    ];

    pub fn name(self) -> &'static str {
        match self {
            SubscriberMode::Event => "event",
            SubscriberMode::Poll => "poll",
            SubscriberMode::Adaptive => "adaptive",
            SubscriberMode::Cyclic => "cyclic",
        }
    }
}

/// One run: a transport, two wait strategies and a rate.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RunSpec {
    pub transport: Transport,
    pub wait: DaemonWait,
    pub subscriber: SubscriberMode,
    pub rate_hz: f64,
    pub duration_s: f64,
    /// iceoryx2 only: the event trigger of the event-driven hops (daemon `event` wait:
    /// `wait = { strategy = "semaphore" }` and the producer's `--event semaphore`;
    /// subscriber `event`: the drive's semaphore estimate events). `socket` otherwise.
    #[serde(default)]
    pub event: EventTrigger,
}

impl RunSpec {
    /// `iceoryx2 adaptive/adaptive 20 kHz`, `iceoryx2(sem) event/event 20 kHz`.
    pub fn label(&self) -> String {
        format!(
            "{}{} {}/{} {}",
            self.transport,
            if self.semaphore() { "(sem)" } else { "" },
            self.wait.name(),
            self.subscriber.name(),
            format_rate(self.rate_hz)
        )
    }

    /// Whether any hop of this run is woken by the semaphore trigger.
    pub fn semaphore(&self) -> bool {
        self.transport == Transport::Iceoryx2
            && self.event == EventTrigger::Semaphore
            && (self.wait == DaemonWait::Event || self.subscriber == SubscriberMode::Event)
    }

    /// The event trigger the daemon's and the producer's notifications use.
    fn daemon_event(&self) -> EventTrigger {
        if self.semaphore() && self.wait == DaemonWait::Event {
            EventTrigger::Semaphore
        } else {
            EventTrigger::Socket
        }
    }
}

/// `500 Hz`, `20 kHz`, `1.5 MHz`.
pub fn format_rate(hz: f64) -> String {
    if hz >= 1e6 {
        format!("{} MHz", trim(hz / 1e6))
    } else if hz >= 1e3 {
        format!("{} kHz", trim(hz / 1e3))
    } else {
        format!("{} Hz", trim(hz))
    }
}

fn trim(v: f64) -> String {
    let s = format!("{v:.3}");
    s.trim_end_matches('0').trim_end_matches('.').to_string()
}

/// Settings shared by every run.
#[derive(Debug, Clone)]
pub struct Settings {
    /// The `pmtemp` binary to run (normally this one).
    pub exe: PathBuf,
    /// Each run gets a directory here (configuration, scenario, logs).
    pub work_dir: PathBuf,
    pub keep_logs: bool,
    /// SCHED_FIFO base priority; see [`priorities`].
    pub rt_priority: Option<u8>,
    /// CPUs of producer, daemon and subscriber; `None`: [`default_layout`].
    pub cpus: Option<[usize; 3]>,
    /// When the producer notifies an event-driven daemon.
    pub producer_notify: NotifyMode,
    /// Adaptive strategies wake this long before the next sample is due.
    pub wake_ahead_us: f64,
    /// Producer spin before each deadline; `None`: 0 (sleep all the way).
    pub producer_spin_us: Option<f64>,
    pub cyclic_period_us: f64,
}

/// Where the three processes run when `--cpus` is not given, on a machine with `cpus`
/// CPUs (at least two; with one, everything shares it).
///
/// Event-driven runs put the whole pipeline on the last CPU. Two reasons, both measured
/// (docs/loadtest/RESULTS.md): a wake-up across CPUs costs an inter-processor interrupt,
/// which on a virtual machine is an exit to the hypervisor on both sides, while a wake-up
/// on the same CPU is a context switch; and a hypervisor that freezes vCPUs (this one
/// does, for tens of ms) mostly freezes them together, but a pipeline split across
/// vCPUs also sees one half frozen while the other publishes. The other CPU stays free
/// for the rest of the system. A polling daemon cannot share a CPU with the producer
/// feeding it (at its higher priority it would never let it run), so it gets the last
/// CPU alone and producer and subscriber share the first.
pub fn default_layout(wait: DaemonWait, cpus: usize) -> [usize; 3] {
    let last = cpus.saturating_sub(1);
    match wait {
        DaemonWait::Event => [last, last, last],
        DaemonWait::Poll | DaemonWait::Adaptive => [0, last, 0],
    }
}

fn layout(spec: &RunSpec, settings: &Settings) -> [usize; 3] {
    settings.cpus.unwrap_or_else(|| {
        let cpus = std::thread::available_parallelism().map_or(1, |n| n.get());
        default_layout(spec.wait, cpus)
    })
}

/// CPU use over the run, percent of one core, and per sample.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct CpuUsage {
    pub producer_pct: f64,
    pub daemon_pct: f64,
    pub subscriber_pct: f64,
    /// Wall time the percentages refer to (the producer's lifetime), s.
    pub window_s: f64,
    /// The same CPU time ÷ the samples the producer published, µs (0 without samples).
    #[serde(default)]
    pub producer_us_per_sample: f64,
    #[serde(default)]
    pub daemon_us_per_sample: f64,
    #[serde(default)]
    pub subscriber_us_per_sample: f64,
}

impl CpuUsage {
    /// Fills the per-sample figures from the percentages.
    fn per_sample(mut self, samples: u64) -> Self {
        let per = |pct: f64| {
            if samples > 0 {
                pct / 100.0 * self.window_s * 1e6 / samples as f64
            } else {
                0.0
            }
        };
        self.producer_us_per_sample = per(self.producer_pct);
        self.daemon_us_per_sample = per(self.daemon_pct);
        self.subscriber_us_per_sample = per(self.subscriber_pct);
        self
    }
}

/// What one run measured.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunResult {
    pub spec: RunSpec,
    pub label: String,
    /// CPUs of producer, daemon and subscriber.
    pub cpus: [usize; 3],
    /// The producer's `--notify` (event-driven daemons only).
    pub producer_notify: Option<NotifyMode>,
    pub producer: ProducerSummary,
    pub subscriber: SubscriberReport,
    pub cpu: CpuUsage,
    /// Samples the producer sent that the daemon never received.
    pub lost_samples: u64,
    /// Samples the producer sent whose estimate never reached the subscriber (includes
    /// `lost_samples`). Not a loss for the cyclic subscriber, which only wants the newest.
    pub missing_at_subscriber: u64,
    /// Producer deadlines met more than one period late, % of samples.
    pub deadline_miss_pct: f64,
    pub achieved_rate_hz: f64,
    /// No sample lost, and every estimate delivered (except to the cyclic subscriber).
    pub zero_loss: bool,
    /// Zero loss, and the producer kept the rate (at most 3 % of periods skipped after
    /// stalls, no send errors).
    pub sustained: bool,
    /// 1-minute load average before and after the run.
    pub load_before: f64,
    pub load_after: f64,
    /// Where the logs are (kept with `--keep-logs` or when the run failed).
    pub log_dir: Option<String>,
}

/// The steady operating point the producer simulates: a drive at 3000 min⁻¹ under load,
/// for the whole run (the estimator's per-sample cost does not depend on the point).
fn scenario_toml(rate_hz: f64, duration_s: f64) -> String {
    format!(
        "# written by `pmtemp loadtest`\nname = \"loadtest\"\ndescription = \"steady load at \
         {rate_hz} Hz\"\nseed = 1\nsample_rate_hz = {rate_hz}\n\n[[steps]]\nlabel = \
         \"steady\"\nspeed_rpm = 3000\nid_a = -60\niq_a = 120\nhold_s = {:.3}\n",
        duration_s + 5.0
    )
}

fn wait_toml(spec: &RunSpec, settings: &Settings) -> String {
    match spec.wait {
        DaemonWait::Event if spec.daemon_event() == EventTrigger::Semaphore => {
            "wait = { strategy = \"semaphore\" }".into()
        }
        DaemonWait::Event => "wait = { strategy = \"event\" }".into(),
        DaemonWait::Poll => "wait = { strategy = \"poll\" }".into(),
        DaemonWait::Adaptive => {
            let period_us = 1e6 / spec.rate_hz;
            format!(
                "wait = {{ strategy = \"adaptive\", period_us = {period_us}, wake_ahead_us = {} }}",
                wake_ahead_us(settings, spec.rate_hz)
            )
        }
    }
}

/// The configured wake-ahead, kept below half a period (the daemon requires it below one).
fn wake_ahead_us(settings: &Settings, rate_hz: f64) -> f64 {
    settings.wake_ahead_us.clamp(0.0, 0.5 * 1e6 / rate_hz)
}

/// SCHED_FIFO priorities of producer, daemon and subscriber from the base `p`.
///
/// Processes that sleep until they have work go downstream first (producer `p + 1`,
/// daemon `p + 2`, subscriber `p + 3`): each preempts the one feeding it as soon as it
/// has work, so on a shared CPU a sample is carried through the whole pipeline before
/// the producer publishes the next, and a producer's catch-up burst cannot hold back
/// the daemon. A process that polls (poll or adaptive) never gives up its CPU by
/// itself, so it gets `p`, below everything: whoever shares its CPU preempts it when
/// woken, instead of waiting behind it forever.
pub fn priorities(spec: &RunSpec, p: u8) -> [u8; 3] {
    let daemon_polls = spec.wait != DaemonWait::Event;
    let subscriber_polls = matches!(
        spec.subscriber,
        SubscriberMode::Poll | SubscriberMode::Adaptive
    );
    [
        p + 1,
        if daemon_polls { p } else { p + 2 },
        if subscriber_polls { p } else { p + 3 },
    ]
}

fn config_toml(namespace: &str, spec: &RunSpec, settings: &Settings, cpus: [usize; 3]) -> String {
    let mut rt = String::new();
    if let Some(p) = settings.rt_priority {
        rt.push_str(&format!(
            "sched_fifo_priority = {}\nlock_memory = true\n",
            priorities(spec, p)[1]
        ));
    }
    rt.push_str(&format!("cpu_affinity = [{}]\n", cpus[1]));
    format!(
        "# written by `pmtemp loadtest`\nnamespace = \"{namespace}\"\nlog_level = \"warn\"\n\
         publish_decimation = 1\n{}\n\n[rt]\n{rt}\n[[drives]]\nid = 0\ntables = \"builtin\"\n",
        wait_toml(spec, settings)
    )
}

fn s(v: impl ToString) -> String {
    v.to_string()
}

fn load_average() -> f64 {
    std::fs::read_to_string("/proc/loadavg")
        .ok()
        .and_then(|t| t.split_whitespace().next()?.parse().ok())
        .unwrap_or(f64::NAN)
}

fn fail(kid: &Kid, what: &str) -> anyhow::Error {
    anyhow::anyhow!(
        "{what}; last lines of the {}'s log ({}):\n{}",
        kid.name,
        kid.stderr_path.display(),
        kid.stderr_tail(15)
    )
}

/// Runs one configuration; `index` makes its namespace and directory unique.
pub fn run_one(spec: &RunSpec, settings: &Settings, index: usize) -> Result<RunResult> {
    if !(spec.rate_hz.is_finite() && spec.rate_hz > 0.0) {
        bail!(
            "--rate must be a positive number of Hz, got {}",
            spec.rate_hz
        );
    }
    if !(spec.duration_s.is_finite() && spec.duration_s > 0.0) {
        bail!(
            "--duration must be a positive number of seconds, got {}",
            spec.duration_s
        );
    }
    // Short: the uds transport puts it into abstract socket names (108 bytes at most).
    let namespace = format!("lt{}-{index}", std::process::id());
    let dir = settings.work_dir.join(format!(
        "run-{index:02}-{}{}-{}-{}-{}hz",
        spec.transport,
        if spec.semaphore() { "-sem" } else { "" },
        spec.wait.name(),
        spec.subscriber.name(),
        spec.rate_hz.round() as u64
    ));
    std::fs::create_dir_all(&dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let result = run_in(spec, settings, &namespace, &dir);
    let keep = settings.keep_logs || result.is_err();
    if !keep {
        let _ = std::fs::remove_dir_all(&dir);
    }
    let mut r =
        result.with_context(|| format!("run {} (logs in {})", spec.label(), dir.display()))?;
    r.log_dir = keep.then(|| dir.display().to_string());
    Ok(r)
}

fn run_in(spec: &RunSpec, settings: &Settings, namespace: &str, dir: &Path) -> Result<RunResult> {
    let load_before = load_average();
    let config = dir.join("pmtemp.toml");
    let cpus = layout(spec, settings);
    let notify = (spec.wait == DaemonWait::Event).then_some(settings.producer_notify);
    std::fs::write(&config, config_toml(namespace, spec, settings, cpus))?;
    let scenario = dir.join("scenario.toml");
    std::fs::write(&scenario, scenario_toml(spec.rate_hz, spec.duration_s))?;
    let exe = &settings.exe;
    let transport = spec.transport.name();

    let mut daemon = spawn_daemon(exe, &config, transport, dir)?;

    let sub_out = dir.join("subscriber.json");
    let mut sub_args = vec![
        s("loadtest"),
        s("--role"),
        s("subscriber"),
        s("--namespace"),
        s(namespace),
        s("--transport"),
        s(transport),
        s("--subscriber"),
        s(spec.subscriber.name()),
        s("--event"),
        s(if spec.semaphore() {
            EventTrigger::Semaphore
        } else {
            EventTrigger::Socket
        }
        .name()),
        s("--rate"),
        s(spec.rate_hz),
        s("--wake-ahead-us"),
        s(wake_ahead_us(settings, spec.rate_hz)),
        s("--cyclic-period-us"),
        s(settings.cyclic_period_us),
        s("--out"),
        sub_out.display().to_string(),
    ];
    if let Some(p) = settings.rt_priority {
        sub_args.extend([s("--rt-priority"), s(priorities(spec, p)[2])]);
    }
    sub_args.extend([s("--cpus"), format!("{},{},{}", cpus[0], cpus[1], cpus[2])]);
    let mut sub = Kid::spawn("subscriber", exe, &sub_args, dir)?;
    let ready_by = Instant::now() + Duration::from_secs(20);
    while !sub.stdout().contains("READY") {
        if !sub.running() {
            return Err(fail(&sub, "the subscriber exited at start"));
        }
        if !daemon.running() {
            return Err(fail(&daemon, "the daemon exited at start"));
        }
        if Instant::now() > ready_by {
            return Err(fail(&sub, "the subscriber was not ready within 20 s"));
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    // Lets a uds daemon accept the subscriber (it does every 10 ms) before sample 0.
    std::thread::sleep(Duration::from_millis(50));

    let mut prod_args = vec![
        s("produce"),
        s("--namespace"),
        s(namespace),
        s("--scenario"),
        scenario.display().to_string(),
        s("--rate-hz"),
        s(spec.rate_hz),
        s("--duration"),
        s(spec.duration_s),
        s("--notify"),
        s(notify.unwrap_or(NotifyMode::None).name()),
        s("--wait-for-subscribers"),
        s(1),
        s("--wait-timeout"),
        s(20),
        s("--transport"),
        s(transport),
        s("--event"),
        s(spec.daemon_event().name()),
        s("--log-level"),
        s("warn"),
    ];
    if let Some(spin) = settings.producer_spin_us {
        prod_args.extend([s("--spin-us"), s(spin)]);
    }
    if let Some(p) = settings.rt_priority {
        prod_args.extend([
            s("--rt-priority"),
            s(priorities(spec, p)[0]),
            s("--lock-memory"),
        ]);
    }
    prod_args.extend([s("--cpu"), s(cpus[0])]);
    let Measured {
        summary,
        producer_cpu_s,
        daemon_cpu_s,
        sub_cpu_s,
        window_s,
        report,
    } = measure::<SubscriberReport>(
        exe,
        &prod_args,
        dir,
        &mut daemon,
        &mut sub,
        Duration::from_secs_f64(spec.duration_s + 60.0),
        &sub_out,
    )?;

    Ok(evaluate(
        spec,
        (cpus, notify),
        summary,
        report,
        CpuUsage {
            producer_pct: 100.0 * producer_cpu_s / window_s,
            daemon_pct: 100.0 * daemon_cpu_s / window_s,
            subscriber_pct: 100.0 * sub_cpu_s / window_s,
            window_s,
            ..Default::default()
        },
        load_before,
        load_average(),
    ))
}

/// `pmtemp serve` with the run's config over `transport`.
fn spawn_daemon(exe: &Path, config: &Path, transport: &str, dir: &Path) -> Result<Kid> {
    Kid::spawn(
        "daemon",
        exe,
        &[
            s("serve"),
            s("--config"),
            config.display().to_string(),
            s("--transport"),
            s(transport),
        ],
        dir,
    )
}

/// What a run measured, its daemon and subscriber stopped after the producer ended.
struct Measured<R> {
    summary: ProducerSummary,
    producer_cpu_s: f64,
    daemon_cpu_s: f64,
    sub_cpu_s: f64,
    /// From the producer's start to its end, s.
    window_s: f64,
    /// The subscriber's report.
    report: R,
}

/// Run the producer to its end (within `limit`) while `daemon` and `sub` keep running,
/// then stop both and read the subscriber's report from `sub_out`; the one-drive and
/// the cabinet runs both end this way.
fn measure<R: serde::de::DeserializeOwned>(
    exe: &Path,
    prod_args: &[String],
    dir: &Path,
    daemon: &mut Kid,
    sub: &mut Kid,
    limit: Duration,
    sub_out: &Path,
) -> Result<Measured<R>> {
    let daemon_cpu0 = daemon.cpu_seconds().unwrap_or(0.0);
    let sub_cpu0 = sub.cpu_seconds().unwrap_or(0.0);
    let t0 = Instant::now();
    let mut producer = Kid::spawn("producer", exe, prod_args, dir)?;
    let (code, producer_cpu_s) = loop {
        if let Some(e) = producer.wait(Duration::from_millis(100)) {
            break e;
        }
        if !daemon.running() {
            return Err(fail(daemon, "the daemon died during the run"));
        }
        if !sub.running() {
            return Err(fail(sub, "the subscriber died during the run"));
        }
        if t0.elapsed() > limit {
            return Err(fail(&producer, "the producer did not finish in time"));
        }
    };
    let window_s = t0.elapsed().as_secs_f64();
    let daemon_cpu_s = daemon.cpu_seconds().unwrap_or(daemon_cpu0) - daemon_cpu0;
    let sub_cpu_s = sub.cpu_seconds().unwrap_or(sub_cpu0) - sub_cpu0;
    if code != 0 {
        return Err(fail(&producer, &format!("the producer exited with {code}")));
    }
    let out = producer.stdout();
    let line = out
        .lines()
        .rev()
        .find(|l| l.trim_start().starts_with('{'))
        .ok_or_else(|| fail(&producer, "the producer printed no summary"))?;
    let summary: ProducerSummary = serde_json::from_str(line)
        .with_context(|| format!("cannot parse the producer's summary `{line}`"))?;

    // The daemon drains what is left and publishes a status every 100 ms; stopping it
    // publishes a last one, which the subscriber picks up before it is stopped.
    std::thread::sleep(Duration::from_millis(300));
    match daemon.stop(Duration::from_secs(10)) {
        Some((0, _)) => {}
        Some((c, _)) => return Err(fail(daemon, &format!("the daemon exited with {c}"))),
        None => return Err(fail(daemon, "the daemon ignored SIGTERM for 10 s")),
    }
    std::thread::sleep(Duration::from_millis(50));
    match sub.stop(Duration::from_secs(10)) {
        Some((0, _)) => {}
        Some((c, _)) => return Err(fail(sub, &format!("the subscriber exited with {c}"))),
        None => return Err(fail(sub, "the subscriber ignored SIGTERM for 10 s")),
    }
    let text = std::fs::read_to_string(sub_out)
        .with_context(|| format!("the subscriber wrote no report {}", sub_out.display()))?;
    let report: R = serde_json::from_str(&text)
        .with_context(|| format!("cannot parse {}", sub_out.display()))?;
    Ok(Measured {
        summary,
        producer_cpu_s,
        daemon_cpu_s,
        sub_cpu_s,
        window_s,
        report,
    })
}

/// Loss and verdicts from the three processes' reports.
fn evaluate(
    spec: &RunSpec,
    (cpus, producer_notify): ([usize; 3], Option<NotifyMode>),
    producer: ProducerSummary,
    subscriber: SubscriberReport,
    cpu: CpuUsage,
    load_before: f64,
    load_after: f64,
) -> RunResult {
    let daemon_in = subscriber.daemon.map_or(0, |d| d.samples_in);
    let lost_samples = producer.samples.saturating_sub(daemon_in);
    let missing_at_subscriber = producer.samples.saturating_sub(subscriber.unique_samples);
    let cyclic = spec.subscriber == SubscriberMode::Cyclic;
    let cpu = cpu.per_sample(producer.samples);
    let zero_loss = producer.samples > 0
        && subscriber.daemon.is_some()
        && lost_samples == 0
        && (cyclic || missing_at_subscriber == 0);
    let deadline_miss_pct = if producer.samples > 0 {
        100.0 * producer.missed_deadlines as f64 / producer.samples as f64
    } else {
        0.0
    };
    let achieved_rate_hz = if producer.elapsed_s > 0.0 {
        producer.samples as f64 / producer.elapsed_s
    } else {
        0.0
    };
    // A shared machine stalls even real-time processes for tens of ms now and then; the
    // producer then skips ahead instead of bursting. Up to 3 % of periods skipped still
    // counts as keeping the rate; more means the producer could not.
    let periods = producer.samples + producer.skipped_periods;
    let kept_rate = producer.skipped_periods * 100 <= 3 * periods;
    RunResult {
        spec: *spec,
        label: spec.label(),
        cpus,
        producer_notify,
        sustained: zero_loss && kept_rate && producer.send_errors == 0,
        producer,
        subscriber,
        cpu,
        lost_samples,
        missing_at_subscriber,
        deadline_miss_pct,
        achieved_rate_hz,
        zero_loss,
        load_before,
        load_after,
        log_dir: None,
    }
}

/// The highest sustained rate of one (transport, wait, subscriber) combination.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SweepResult {
    pub transport: Transport,
    pub wait: DaemonWait,
    pub subscriber: SubscriberMode,
    #[serde(default)]
    pub event: EventTrigger,
    /// Highest rate without loss; `None` if even the lowest lost samples.
    pub highest_zero_loss_hz: Option<f64>,
    /// The first rate that lost samples (or failed); `None` if all held.
    pub first_failing_hz: Option<f64>,
}

/// Sweeps `rates` (ascending) for one combination, stopping at the first rate that
/// loses samples (or fails). Every run is passed to `on_run` as it finishes.
pub fn sweep(
    base: &RunSpec,
    rates: &[f64],
    settings: &Settings,
    next_index: &mut usize,
    on_run: &mut dyn FnMut(Result<RunResult>) -> Result<Option<RunResult>>,
) -> Result<SweepResult> {
    let mut out = SweepResult {
        transport: base.transport,
        wait: base.wait,
        subscriber: base.subscriber,
        event: base.event,
        highest_zero_loss_hz: None,
        first_failing_hz: None,
    };
    for &rate_hz in rates {
        let spec = RunSpec { rate_hz, ..*base };
        let index = *next_index;
        *next_index += 1;
        let run = on_run(run_one(&spec, settings, index))?;
        // The criterion is loss; whether the producer kept the rate through the machine's
        // stalls is reported per run (`sustained`, achieved rate) but does not end a sweep.
        match run {
            Some(r) if r.zero_loss => out.highest_zero_loss_hz = Some(rate_hz),
            _ => {
                out.first_failing_hz = Some(rate_hz);
                break;
            }
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn settings() -> Settings {
        Settings {
            exe: PathBuf::from("pmtemp"),
            work_dir: PathBuf::from("/tmp"),
            keep_logs: false,
            rt_priority: Some(40),
            cpus: Some([0, 1, 0]),
            producer_notify: NotifyMode::Batch,
            wake_ahead_us: 15.0,
            producer_spin_us: None,
            cyclic_period_us: 1000.0,
        }
    }

    fn spec(wait: DaemonWait, rate_hz: f64) -> RunSpec {
        RunSpec {
            transport: Transport::Iceoryx2,
            wait,
            subscriber: SubscriberMode::Event,
            rate_hz,
            duration_s: 1.0,
            event: EventTrigger::Socket,
        }
    }

    #[test]
    fn generated_config_and_scenario_are_accepted_by_their_parsers() {
        for wait in DaemonWait::ALL {
            for rate in [1e3, 2e4, 1e6] {
                let text = config_toml("lt1-0", &spec(wait, rate), &settings(), [0, 1, 0]);
                let c = crate::daemon::config::Config::from_toml_str(&text, Path::new("x.toml"))
                    .unwrap_or_else(|e| panic!("{text}\n{e}"));
                let expected = if wait == DaemonWait::Event { 42 } else { 40 };
                assert_eq!(c.rt.sched_fifo_priority, Some(expected));
                assert_eq!(c.rt.cpu_affinity, Some(vec![1]));
            }
        }
        let sc = pmtemp_sim::Scenario::from_toml_str(&scenario_toml(2e5, 3.0)).unwrap();
        assert_eq!(sc.sample_rate_hz(), 2e5);
        assert!(sc.duration_s() >= 3.0);
    }

    #[test]
    fn the_semaphore_event_reaches_the_daemon_config_and_the_label() {
        let mut sp = spec(DaemonWait::Event, 2e4);
        sp.event = EventTrigger::Semaphore;
        let text = config_toml("lt1-0", &sp, &settings(), [1, 1, 1]);
        let c = crate::daemon::config::Config::from_toml_str(&text, Path::new("x.toml")).unwrap();
        assert_eq!(c.wait, crate::daemon::config::WaitStrategy::Semaphore);
        assert_eq!(sp.label(), "iceoryx2(sem) event/event 20 kHz");
        assert_eq!(sp.daemon_event(), EventTrigger::Semaphore);
        // Over sockets, or with nothing event-driven, the trigger does not apply.
        sp.transport = Transport::Uds;
        assert!(!sp.semaphore());
        assert_eq!(sp.label(), "uds event/event 20 kHz");
        sp.transport = Transport::Iceoryx2;
        sp.wait = DaemonWait::Poll;
        sp.subscriber = SubscriberMode::Poll;
        assert!(!sp.semaphore());
        // A polling daemon with an event-driven subscriber: only the subscriber's hop.
        sp.subscriber = SubscriberMode::Event;
        assert!(sp.semaphore());
        assert_eq!(sp.daemon_event(), EventTrigger::Socket);
    }

    #[test]
    fn sleepers_go_downstream_first_and_pollers_below_everyone() {
        let mut sp = spec(DaemonWait::Event, 2e4);
        assert_eq!(priorities(&sp, 50), [51, 52, 53]);
        sp.subscriber = SubscriberMode::Cyclic;
        assert_eq!(priorities(&sp, 50), [51, 52, 53]);
        sp.subscriber = SubscriberMode::Poll;
        assert_eq!(priorities(&sp, 50), [51, 52, 50]);
        sp.wait = DaemonWait::Adaptive;
        sp.subscriber = SubscriberMode::Event;
        assert_eq!(priorities(&sp, 50), [51, 50, 53]);
    }

    #[test]
    fn wake_ahead_stays_below_half_a_period() {
        assert_eq!(wake_ahead_us(&settings(), 2e4), 15.0);
        assert_eq!(wake_ahead_us(&settings(), 1e6), 0.5);
    }

    #[test]
    fn loss_is_counted_from_the_three_reports() {
        let producer = ProducerSummary {
            samples: 1000,
            missed_deadlines: 1,
            elapsed_s: 0.05,
            ..Default::default()
        };
        let mut sub = SubscriberReport {
            unique_samples: 1000,
            daemon: Some(subscriber::DaemonCounters {
                samples_in: 1000,
                ..Default::default()
            }),
            ..Default::default()
        };
        let eval = |spec: &RunSpec, sub: &SubscriberReport| {
            let cpu = CpuUsage::default();
            evaluate(
                spec,
                ([0, 0, 0], None),
                producer.clone(),
                sub.clone(),
                cpu,
                0.0,
                0.0,
            )
        };
        let s = spec(DaemonWait::Event, 2e4);
        let r = eval(&s, &sub);
        assert!(r.zero_loss && r.sustained);
        assert!((r.deadline_miss_pct - 0.1).abs() < 1e-12);
        assert!((r.achieved_rate_hz - 2e4).abs() < 1e-6);
        sub.unique_samples = 990;
        let r = eval(&s, &sub);
        assert_eq!(r.missing_at_subscriber, 10);
        assert!(!r.zero_loss);
        // The cyclic subscriber only wants the newest estimate.
        let cyc = RunSpec {
            subscriber: SubscriberMode::Cyclic,
            ..s
        };
        assert!(eval(&cyc, &sub).zero_loss);
        sub.daemon = Some(subscriber::DaemonCounters {
            samples_in: 997,
            ..Default::default()
        });
        let r = eval(&cyc, &sub);
        assert_eq!(r.lost_samples, 3);
        assert!(!r.zero_loss);
    }

    #[test]
    fn rates_read_well() {
        assert_eq!(format_rate(500.0), "500 Hz");
        assert_eq!(format_rate(20_000.0), "20 kHz");
        assert_eq!(format_rate(1_500_000.0), "1.5 MHz");
    }
}
