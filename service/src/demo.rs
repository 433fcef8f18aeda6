//! The demo's orchestration: the whole pipeline on one machine, as separate processes.
//!
//! Starts the estimator daemon (built-in tables, a configuration written to a temporary
//! directory, a namespace of its own), the example protection client
//! (`client/examples/protection.rs`, built on first use) and a producer running the
//! `demo-heatup` simulation live at 20 kHz. While they run it prints the magnet
//! temperature (the simulated thermocouple) next to the estimate and the protection
//! state. It stops by itself (end of the scenario, or a few seconds after the protection
//! trips) and exits 0 only if everything worked: estimates arrived and became valid, no
//! sample was lost, the estimate stayed within tolerance of the thermocouple, the
//! protection reached Derate (and Trip, when the magnet really got that hot), it never
//! went `FailSafe` while the producer ran (current steps, speed ramps and low speed are
//! carried by the fusion estimator, `VALID` with `TRANSIENT`/`PREDICTED`, not lost), and
//! every child exited cleanly. Ctrl-C or any failure ends all children.

use std::collections::VecDeque;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use pmtemp_shared::{
    DriveState, DriveStatus, InverterSample, ServiceNames, TemperatureEstimate, channel,
};

use crate::ipc::{self, now_ns};

/// Largest |estimate − thermocouple| the demo accepts for a VALID estimate, °C: the
/// same bound as the pipeline tests (`pmtemp_tests::ACCURACY_TOLERANCE_C`), see there
/// why it is wider than the 3 °C calibration reaches offline.
pub const DEMO_TOLERANCE_C: f64 = 8.0;

/// How long the protection client holds its last fresh derating factor while the
/// temperature is unknown (`--fail-safe hold:<ms>`), before falling to 0.
///
/// With the fusion estimator current steps, speed ramps and low speed no longer make
/// estimates invalid (they stay `VALID`, flagged `TRANSIENT`/`LOW_SPEED`/`PREDICTED`,
/// with a growing `uncertainty_c` that the protection adds to the estimate), so the hold
/// only rides through a short real gap: a loaded machine delaying an estimate past the
/// 100 ms freshness limit. It drops the factor within a second when the estimate is
/// really lost (a dead producer or daemon). Any `FailSafe` while the producer runs is
/// counted, and fails the demo, whether or not the hold kept the factor.
const FAIL_SAFE_HOLD_MS: u64 = 1000;

/// What `pmtemp demo` runs, and how it judges it.
#[derive(Debug, Clone)]
pub struct Options {
    /// Simulation scenario the producer runs (built-in name or TOML file).
    pub scenario: String,
    /// Protection thresholds (°C) given to the example protection client.
    pub warn_c: f64,
    pub derate_c: f64,
    pub trip_c: f64,
    /// The protection client judges estimate + this many one-sigma uncertainties (the
    /// client library's default, `ProtectionConfig::DEFAULT_UNCERTAINTY_MARGIN_SIGMAS`).
    pub margin_sigmas: f64,
    /// The protection client fails safe above this one-sigma uncertainty, °C (the client
    /// library's default, `ProtectionConfig::DEFAULT_MAX_UNCERTAINTY_C`; the estimator
    /// itself stops flagging `VALID` above its `max_valid_uncertainty_c`, 2 °C by default).
    pub max_uncertainty_c: f64,
    /// Seconds between printed lines.
    pub print_every: f64,
    /// Stop after this many seconds of samples (default: the whole scenario, or 3 s
    /// after the protection trips).
    pub duration: Option<f64>,
    /// The example protection client binary (default: next to this binary, under
    /// `examples/`, built with cargo if missing).
    pub protection_bin: Option<PathBuf>,
    /// Keep the temporary directory with the configuration and the children's logs.
    pub keep_logs: bool,
}

/// A child process, killed if still running when dropped.
struct Kid {
    name: &'static str,
    child: Child,
    stderr_path: PathBuf,
    exit: Option<std::process::ExitStatus>,
}

impl Kid {
    fn running(&mut self) -> bool {
        if self.exit.is_none() {
            self.exit = self.child.try_wait().ok().flatten();
        }
        self.exit.is_none()
    }

    fn signal(&mut self, sig: i32) {
        if self.running() {
            // SAFETY: kill() on our own child's pid has no memory effects.
            unsafe {
                libc::kill(self.child.id() as libc::pid_t, sig);
            }
        }
    }

    /// SIGTERM, wait up to `timeout`, then SIGKILL. Returns the exit status.
    fn stop(&mut self, timeout: Duration) -> Option<std::process::ExitStatus> {
        self.signal(libc::SIGTERM);
        self.wait(timeout);
        if self.running() {
            self.signal(libc::SIGKILL);
            self.wait(Duration::from_secs(2));
            return None;
        }
        self.exit
    }

    fn wait(&mut self, timeout: Duration) -> Option<std::process::ExitStatus> {
        let until = Instant::now() + timeout;
        while self.running() && Instant::now() < until {
            std::thread::sleep(Duration::from_millis(10));
        }
        self.exit
    }

    fn stderr_tail(&self, lines: usize) -> String {
        let text = std::fs::read_to_string(&self.stderr_path).unwrap_or_default();
        let all: Vec<&str> = text.lines().collect();
        all[all.len().saturating_sub(lines)..].join("\n")
    }
}

impl Drop for Kid {
    fn drop(&mut self) {
        if self.running() {
            self.signal(libc::SIGKILL);
            let _ = self.child.wait();
        }
    }
}

fn spawn(
    name: &'static str,
    program: &Path,
    args: &[String],
    dir: &Path,
    stdout: Stdio,
) -> Result<Kid> {
    let stderr_path = dir.join(format!("{name}.log"));
    let stderr = std::fs::File::create(&stderr_path)
        .with_context(|| format!("cannot create {}", stderr_path.display()))?;
    let child = Command::new(program)
        .args(args)
        .stdin(Stdio::null())
        .stdout(stdout)
        .stderr(stderr)
        .spawn()
        .with_context(|| format!("cannot start the {name} ({})", program.display()))?;
    Ok(Kid {
        name,
        child,
        stderr_path,
        exit: None,
    })
}

/// Finds the example protection client, building it if it is missing.
fn protection_binary(explicit: Option<&Path>) -> Result<PathBuf> {
    if let Some(p) = explicit {
        return Ok(p.to_path_buf());
    }
    let exe = std::env::current_exe().context("cannot locate the pmtemp binary")?;
    let profile_dir = exe.parent().context("pmtemp binary has no directory")?;
    let bin = profile_dir.join("examples").join("protection");
    if bin.exists() {
        return Ok(bin);
    }
    let manifest = Path::new(env!("CARGO_MANIFEST_DIR")).join("../Cargo.toml");
    if !manifest.exists() {
        bail!(
            "the example protection client is not at {} and there is no source tree to build \
             it from; pass --protection-bin",
            bin.display()
        );
    }
    let release = profile_dir.file_name().is_some_and(|n| n == "release");
    println!(
        "building the example protection client (first run only): cargo build{} --example \
         protection -p pmtemp-client",
        if release { " --release" } else { "" }
    );
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let mut cmd = Command::new(cargo);
    cmd.args([
        "build",
        "--example",
        "protection",
        "-p",
        "pmtemp-client",
        "--manifest-path",
    ])
    .arg(&manifest);
    if release {
        cmd.arg("--release");
    }
    let status = cmd
        .status()
        .context("cannot run cargo to build the protection client")?;
    if !status.success() || !bin.exists() {
        bail!(
            "building the protection client failed ({status}); build it with `cargo build \
             --example protection -p pmtemp-client` or pass --protection-bin"
        );
    }
    Ok(bin)
}

/// What the protection client last reported.
#[derive(Debug, Clone, Default)]
struct ProtectionView {
    level: String,
    factor: String,
    /// Levels reached, in order, with the time (s since the first sample), estimate and
    /// the temperature judged (estimate + margin).
    reached: Vec<(String, f64, String, String)>,
    /// Every entry into `FailSafe` from another level: client `t_ns`, the level left and
    /// the reason (the rest of the line after `reason=`).
    fail_safe_entries: Vec<(u64, String, String)>,
    summary: Option<String>,
}

impl ProtectionView {
    /// Entries into `FailSafe` at client times within `[from_ns, to_ns]`.
    fn fail_safe_between(&self, from_ns: u64, to_ns: u64) -> Vec<&(u64, String, String)> {
        self.fail_safe_entries
            .iter()
            .filter(|(t, ..)| (from_ns..=to_ns).contains(t))
            .collect()
    }
}

fn field<'a>(line: &'a str, key: &str) -> Option<&'a str> {
    line.split(' ')
        .find_map(|kv| kv.strip_prefix(key).and_then(|v| v.strip_prefix('=')))
}

/// Reads the client's stdout lines (`PROTECTION …`, `STATE …`, `SUMMARY …`).
fn follow_protection(
    stdout: std::process::ChildStdout,
    view: Arc<Mutex<ProtectionView>>,
    t0_ns: Arc<Mutex<Option<u64>>>,
) -> std::thread::JoinHandle<()> {
    std::thread::spawn(move || {
        for line in BufReader::new(stdout).lines().map_while(Result::ok) {
            let Ok(mut v) = view.lock() else { return };
            if line.starts_with("SUMMARY") {
                v.summary = Some(line.clone());
                continue;
            }
            if let (Some(level), Some(factor)) = (field(&line, "level"), field(&line, "factor")) {
                let t_ns = field(&line, "t_ns").and_then(|t| t.parse::<u64>().ok());
                if line.starts_with("PROTECTION") && !v.reached.iter().any(|(l, ..)| l == level) {
                    let t0 = t0_ns.lock().ok().and_then(|t| *t);
                    let t_s = match (t0, t_ns) {
                        (Some(t0), Some(t)) => t.saturating_sub(t0) as f64 / 1e9,
                        _ => 0.0,
                    };
                    let t_c = field(&line, "t_c").unwrap_or("none").to_string();
                    let t_upper = field(&line, "t_upper_c").unwrap_or("none").to_string();
                    v.reached.push((level.to_string(), t_s, t_c, t_upper));
                }
                if line.starts_with("PROTECTION")
                    && level == "FailSafe"
                    && let Some(from) = field(&line, "from").filter(|f| *f != "FailSafe")
                {
                    let reason = line
                        .split_once(" reason=")
                        .map_or("", |(_, r)| r)
                        .to_string();
                    v.fail_safe_entries
                        .push((t_ns.unwrap_or(0), from.to_string(), reason));
                }
                v.level = level.to_string();
                v.factor = factor.to_string();
            }
        }
    })
}

/// Recent thermocouple readings by sample sequence.
struct TruthRing {
    by_seq: VecDeque<(u64, f64)>,
}

impl TruthRing {
    const CAPACITY: usize = 1 << 15;

    fn push(&mut self, s: &InverterSample) {
        if !s.has(channel::MAGNET) {
            return;
        }
        if self.by_seq.len() == Self::CAPACITY {
            self.by_seq.pop_front();
        }
        self.by_seq.push_back((s.sequence, s.t_magnet_c));
    }

    fn get(&self, seq: u64) -> Option<f64> {
        let first = self.by_seq.front()?.0;
        let i = seq.checked_sub(first)? as usize;
        // Sequences are contiguous unless the observer itself lost samples; then search.
        match self.by_seq.get(i) {
            Some(&(s, t)) if s == seq => Some(t),
            _ => self
                .by_seq
                .binary_search_by_key(&seq, |&(s, _)| s)
                .ok()
                .map(|i| self.by_seq[i].1),
        }
    }
}

#[derive(Debug, Default)]
struct ErrorStats {
    valid: u64,
    compared: u64,
    max_abs_c: f64,
    sum_sq: f64,
    first_valid_s: Option<f64>,
    /// `VALID` estimates also flagged `TRANSIENT`, `LOW_SPEED`, `PREDICTED`.
    valid_transient: u64,
    valid_low_speed: u64,
    valid_predicted: u64,
    /// Largest `uncertainty_c` of a `VALID` estimate.
    valid_max_sigma_c: f64,
    /// Estimates not `VALID` after the first valid one: count, union of their flags,
    /// largest `uncertainty_c`.
    invalid_after_valid: u64,
    invalid_flags: u32,
    invalid_max_sigma_c: f64,
}

pub fn run(args: &Options) -> Result<()> {
    crate::daemon::logging::init("warn");
    ipc::init_iceoryx2_logging();
    let interrupted = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(sig, Arc::clone(&interrupted))?;
    }
    if !(args.warn_c <= args.derate_c && args.derate_c < args.trip_c) {
        bail!("thresholds must satisfy --warn-c <= --derate-c < --trip-c");
    }

    let namespace = format!("demo-{}-{}", std::process::id(), now_ns() % 1_000_000);
    let dir = std::env::temp_dir().join(format!("pmtemp-{namespace}"));
    std::fs::create_dir_all(&dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let config_path = dir.join("pmtemp.toml");
    std::fs::write(
        &config_path,
        format!(
            "# written by `pmtemp demo`
namespace = \"{namespace}\"
log_level = \"info\"
staleness_timeout_ms = 50.0
status_period_ms = 100.0
# The latency layout (docs/loadtest/RESULTS.md): event-driven, woken through iceoryx2's
# semaphore event; the producer runs with --event semaphore.
wait = {{ strategy = \"semaphore\" }}

# Best effort: without CAP_SYS_NICE the daemon logs a warning and runs normally.
[rt]
sched_fifo_priority = 50

[[drives]]
id = 0
tables = \"builtin\"
"
        ),
    )?;
    let exe = std::env::current_exe().context("cannot locate the pmtemp binary")?;
    let protection_bin = protection_binary(args.protection_bin.as_deref())?;

    println!(
        "pmtemp demo: namespace `{namespace}`, logs in {}",
        dir.display()
    );
    let result = run_pipeline(
        args,
        &exe,
        &protection_bin,
        &namespace,
        &dir,
        &config_path,
        &interrupted,
    );
    match &result {
        Ok(()) if !args.keep_logs => {
            let _ = std::fs::remove_dir_all(&dir);
        }
        _ => println!("logs kept in {}", dir.display()),
    }
    result
}

#[allow(clippy::too_many_arguments)]
fn run_pipeline(
    args: &Options,
    exe: &Path,
    protection_bin: &Path,
    namespace: &str,
    dir: &Path,
    config_path: &Path,
    interrupted: &AtomicBool,
) -> Result<()> {
    let s = |v: &str| v.to_string();
    let names = ServiceNames::new(namespace, 0);

    // The demo's own view: samples (thermocouple), estimates, status.
    let node = ipc::create_node("pmtemp-demo")?;
    let sample_svc = ipc::sample_service(&node, &names.samples)?;
    let estimate_svc = ipc::estimate_service(&node, &names.estimates)?;
    let status_svc = ipc::status_service(&node, &names.status)?;
    let samples = ipc::sample_subscriber(&sample_svc)?;
    let mut estimates = ipc::EstimateReader::new(ipc::estimate_subscriber(&estimate_svc)?);
    let status = ipc::status_subscriber(&status_svc)?;

    let mut daemon = spawn(
        "daemon",
        exe,
        &[s("serve"), s("--config"), config_path.display().to_string()],
        dir,
        Stdio::null(),
    )?;
    let mut last_status: Option<DriveStatus> = None;
    let ready_by = Instant::now() + Duration::from_secs(15);
    while last_status.is_none() {
        while let Some(x) = status.receive().ok().flatten() {
            last_status = Some(*x.payload());
        }
        if !daemon.running() {
            bail!("the daemon exited at start:\n{}", daemon.stderr_tail(20));
        }
        if Instant::now() > ready_by || interrupted.load(Ordering::Relaxed) {
            bail!(
                "the daemon did not come up within 15 s:\n{}",
                daemon.stderr_tail(20)
            );
        }
        std::thread::sleep(Duration::from_millis(10));
    }

    let mut client = spawn(
        "protection",
        protection_bin,
        &[
            s("--namespace"),
            s(namespace),
            s("--drive"),
            s("0"),
            s("--warn-c"),
            args.warn_c.to_string(),
            s("--derate-c"),
            args.derate_c.to_string(),
            s("--trip-c"),
            args.trip_c.to_string(),
            // Transients hold the last factor, a real loss of the estimate drops it to
            // 0: see FAIL_SAFE_HOLD_MS.
            s("--fail-safe"),
            format!("hold:{FAIL_SAFE_HOLD_MS}"),
            s("--margin-sigmas"),
            args.margin_sigmas.to_string(),
            s("--max-uncertainty-c"),
            args.max_uncertainty_c.to_string(),
            s("--max-age-ms"),
            s("100"),
            s("--print-every-ms"),
            s("200"),
        ],
        dir,
        Stdio::piped(),
    )?;
    let view = Arc::new(Mutex::new(ProtectionView::default()));
    let t0_shared = Arc::new(Mutex::new(None));
    let reader = follow_protection(
        client
            .child
            .stdout
            .take()
            .context("protection client stdout")?,
        Arc::clone(&view),
        Arc::clone(&t0_shared),
    );

    let mut producer_args = vec![
        s("produce"),
        s("--namespace"),
        s(namespace),
        s("--drive"),
        s("0"),
        s("--scenario"),
        args.scenario.clone(),
        // The daemon waits with `strategy = "semaphore"`.
        s("--event"),
        s("semaphore"),
        // The daemon and this demo must both see the first sample.
        s("--wait-for-subscribers"),
        s("2"),
        // Best effort, like the daemon's: a warning in its log if not permitted.
        s("--rt-priority"),
        s("60"),
    ];
    if let Some(d) = args.duration {
        producer_args.extend([s("--duration"), d.to_string()]);
    }
    let mut producer = spawn("producer", exe, &producer_args, dir, Stdio::piped())?;

    println!(
        "protection: warn {} °C, derate {} °C, trip {} °C, judged on estimate + {} σ; \
         fail-safe above σ = {} °C, or when the estimate is lost: hold the last factor for \
         {} s, then 0\n",
        args.warn_c,
        args.derate_c,
        args.trip_c,
        args.margin_sigmas,
        args.max_uncertainty_c,
        FAIL_SAFE_HOLD_MS as f64 / 1000.0
    );
    println!(
        "{:>6}  {:>12}  {:>13}  {:>7}  {:<28}  protection",
        "t [s]", "magnet [°C]", "estimate ±σ", "error", "estimate flags"
    );

    let mut truth = TruthRing {
        by_seq: VecDeque::with_capacity(TruthRing::CAPACITY),
    };
    let mut stats = ErrorStats::default();
    let mut latest_estimate: Option<TemperatureEstimate> = None;
    let mut latest_truth: Option<f64> = None;
    let mut received_estimates = 0u64;
    let mut t0: Option<u64> = None;
    let mut last_sample_ns: Option<u64> = None;
    let mut next_print_s = 0.0;
    let mut trip_seen_at: Option<Instant> = None;
    let mut max_truth_c = f64::NEG_INFINITY;
    let deadline = Instant::now() + Duration::from_secs(120);

    let failure: Option<String> = loop {
        if interrupted.load(Ordering::Relaxed) {
            break Some("interrupted".into());
        }
        if Instant::now() > deadline {
            break Some("the demo did not finish within 120 s".into());
        }
        while let Some(x) = samples.receive().ok().flatten() {
            let smp = *x.payload();
            drop(x);
            last_sample_ns = Some(smp.timestamp_ns);
            if t0.is_none() {
                t0 = Some(smp.timestamp_ns);
                if let Ok(mut t) = t0_shared.lock() {
                    *t = Some(smp.timestamp_ns);
                }
            }
            if smp.has(channel::MAGNET) {
                latest_truth = Some(smp.t_magnet_c);
                max_truth_c = max_truth_c.max(smp.t_magnet_c);
            }
            truth.push(&smp);
        }
        while let Some(e) = estimates.receive().ok().flatten() {
            received_estimates += 1;
            if e.is_valid() {
                stats.valid += 1;
                let has = |bit: u32| u64::from(e.flags & bit != 0);
                stats.valid_transient += has(pmtemp_shared::flags::TRANSIENT);
                stats.valid_low_speed += has(pmtemp_shared::flags::LOW_SPEED);
                stats.valid_predicted += has(pmtemp_shared::flags::PREDICTED);
                stats.valid_max_sigma_c = stats.valid_max_sigma_c.max(e.uncertainty_c);
                if stats.first_valid_s.is_none()
                    && let Some(t0) = t0
                {
                    stats.first_valid_s =
                        Some(e.sample_timestamp_ns.saturating_sub(t0) as f64 / 1e9);
                }
                if let Some(tc) = truth.get(e.sample_sequence) {
                    let err = e.t_magnet_filtered_c - tc;
                    stats.compared += 1;
                    stats.max_abs_c = stats.max_abs_c.max(err.abs());
                    stats.sum_sq += err * err;
                }
            } else if stats.first_valid_s.is_some() {
                stats.invalid_after_valid += 1;
                stats.invalid_flags |= e.flags;
                stats.invalid_max_sigma_c = stats.invalid_max_sigma_c.max(e.uncertainty_c);
            }
            latest_estimate = Some(e);
        }
        while let Some(x) = status.receive().ok().flatten() {
            last_status = Some(*x.payload());
        }

        let elapsed_s = t0.map_or(0.0, |t0| now_ns().saturating_sub(t0) as f64 / 1e9);
        if t0.is_some() && elapsed_s >= next_print_s {
            next_print_s += args.print_every;
            let v = view.lock().map(|v| v.clone()).unwrap_or_default();
            let (est, flags, err) = match latest_estimate {
                Some(e) => (
                    format!(
                        "{:7.1} ±{:4.1}",
                        e.t_magnet_filtered_c,
                        e.uncertainty_c.clamp(0.0, 99.9)
                    ),
                    pmtemp_shared_flag_names(e.flags),
                    match latest_truth {
                        Some(t) if e.is_valid() => format!("{:+7.1}", e.t_magnet_filtered_c - t),
                        _ => format!("{:>7}", "-"),
                    },
                ),
                None => (
                    format!("{:>13}", "-"),
                    "no estimate yet".into(),
                    format!("{:>7}", "-"),
                ),
            };
            println!(
                "{elapsed_s:6.1}  {:>12}  {est}  {err}  {flags:<28}  {} {}",
                latest_truth.map_or("-".into(), |t| format!("{t:.1}")),
                v.level,
                v.factor
            );
        }

        let tripped = view.lock().is_ok_and(|v| v.level == "Trip");
        if tripped && trip_seen_at.is_none() {
            trip_seen_at = Some(Instant::now());
        }
        if args.duration.is_none()
            && trip_seen_at.is_some_and(|t| t.elapsed() > Duration::from_secs(3))
        {
            producer.signal(libc::SIGTERM);
        }
        if !producer.running() {
            break None;
        }
        if !daemon.running() {
            break Some(format!("the daemon died:\n{}", daemon.stderr_tail(20)));
        }
        if !client.running() {
            break Some(format!(
                "the protection client died:\n{}",
                client.stderr_tail(20)
            ));
        }
        std::thread::sleep(Duration::from_millis(2));
    };

    // Let the last status (counters after the final sample) arrive.
    let settle = Instant::now() + Duration::from_millis(400);
    while Instant::now() < settle {
        while let Some(x) = status.receive().ok().flatten() {
            last_status = Some(*x.payload());
        }
        std::thread::sleep(Duration::from_millis(10));
    }

    let producer_exit = producer.stop(Duration::from_secs(5));
    let producer_summary = producer
        .child
        .stdout
        .take()
        .and_then(|out| {
            BufReader::new(out)
                .lines()
                .map_while(Result::ok)
                .find(|l| l.starts_with('{'))
        })
        .and_then(|l| serde_json::from_str::<serde_json::Value>(&l).ok());
    let client_exit = client.stop(Duration::from_secs(5));
    let _ = reader.join();
    let daemon_exit = daemon.stop(Duration::from_secs(5));

    if let Some(f) = failure {
        bail!("{f}");
    }

    // Verdict.
    let mut problems = Vec::new();
    let v = view.lock().map(|v| v.clone()).unwrap_or_default();
    let produced = producer_summary
        .as_ref()
        .and_then(|j| j["samples"].as_u64())
        .unwrap_or(0);
    let st = last_status.unwrap_or_default();
    println!("\nsummary");
    println!(
        "  samples:    produced {produced}, daemon received {}, lost {}, invalid {}, late {}; \
         producer missed {} deadlines",
        st.samples_in,
        st.samples_lost,
        st.samples_invalid,
        st.samples_late,
        producer_summary
            .as_ref()
            .and_then(|j| j["missed_deadlines"].as_u64())
            .unwrap_or(0)
    );
    let rms = if stats.compared > 0 {
        (stats.sum_sq / stats.compared as f64).sqrt()
    } else {
        f64::NAN
    };
    println!(
        "  estimates:  daemon published {}, this demo received {received_estimates}, {} valid; \
         first valid at {}; |error| max {:.1} °C, rms {:.1} °C (tolerance {DEMO_TOLERANCE_C} °C)",
        st.estimates_out,
        stats.valid,
        stats
            .first_valid_s
            .map_or("never".into(), |t| format!("{t:.1} s")),
        stats.max_abs_c,
        rms
    );
    println!(
        "  valid:      {} with TRANSIENT, {} with LOW_SPEED, {} with PREDICTED; uncertainty \
         max {:.2} °C; {} not valid after the first valid one{}",
        stats.valid_transient,
        stats.valid_low_speed,
        stats.valid_predicted,
        stats.valid_max_sigma_c,
        stats.invalid_after_valid,
        if stats.invalid_after_valid > 0 {
            format!(
                " (flags {}, uncertainty max {:.2} °C)",
                pmtemp_shared::flags::FlagNames(stats.invalid_flags),
                stats.invalid_max_sigma_c
            )
        } else {
            String::new()
        }
    );
    let reached: Vec<String> = v
        .reached
        .iter()
        .map(|(l, t, tc, tu)| match tc.as_str() {
            "none" => format!("{l} at {t:.1} s"),
            _ => format!("{l} at {t:.1} s (estimate {tc} °C, judged {tu} °C)"),
        })
        .collect();
    println!("  protection: {}", reached.join(", "));
    // FailSafe while the producer ran: from its first to its last sample. The stream
    // ending (stale after the last sample) is expected and not counted.
    let run_fail_safe = match (t0, last_sample_ns) {
        (Some(a), Some(b)) => v.fail_safe_between(a, b),
        _ => Vec::new(),
    };
    println!(
        "  fail-safe:  {} FailSafe transition(s) while the producer ran{}",
        run_fail_safe.len(),
        if run_fail_safe.is_empty() { "" } else { ":" }
    );
    for (t_ns, from, reason) in run_fail_safe.iter().take(10) {
        println!(
            "              at {:.3} s from {from}: {reason}",
            t_ns.saturating_sub(t0.unwrap_or(0)) as f64 / 1e9
        );
    }
    println!("  magnet:     hottest {max_truth_c:.1} °C (thermocouple)");
    let show = |e: Option<std::process::ExitStatus>| e.map_or("killed".into(), |e| e.to_string());
    println!(
        "  processes:  producer {}, daemon {}, protection {}",
        show(producer_exit),
        show(daemon_exit),
        show(client_exit)
    );

    if produced == 0 {
        problems.push("the producer published nothing".to_string());
    }
    if st.samples_in != produced {
        problems.push(format!(
            "the daemon received {} of {produced} samples",
            st.samples_in
        ));
    }
    if st.samples_lost > 0 {
        problems.push(format!("{} samples lost", st.samples_lost));
    }
    if received_estimates == 0 || stats.valid == 0 {
        problems.push("no valid estimate arrived".into());
    }
    if stats.compared == 0 {
        problems.push("no estimate could be compared with the thermocouple".into());
    } else if stats.max_abs_c > DEMO_TOLERANCE_C {
        problems.push(format!(
            "estimate error {:.1} °C exceeds the tolerance {DEMO_TOLERANCE_C} °C",
            stats.max_abs_c
        ));
    }
    if !run_fail_safe.is_empty() {
        problems.push(format!(
            "the protection went FailSafe {} time(s) while the producer ran",
            run_fail_safe.len()
        ));
    }
    let has = |level: &str| v.reached.iter().any(|(l, ..)| l == level);
    if !has("Derate") && !has("Trip") {
        problems.push("the protection never derated".into());
    }
    if max_truth_c > args.trip_c + DEMO_TOLERANCE_C && !has("Trip") {
        problems.push(format!(
            "the magnet reached {max_truth_c:.1} °C but the protection never tripped"
        ));
    }
    for (name, exit) in [
        ("producer", producer_exit),
        ("daemon", daemon_exit),
        ("protection client", client_exit),
    ] {
        if !exit.is_some_and(|e| e.success()) {
            problems.push(format!("the {name} did not exit cleanly ({})", show(exit)));
        }
    }
    if st.drive_state() == DriveState::Waiting {
        problems.push("the daemon never saw a sample".into());
    }
    drop((
        samples,
        estimates,
        status,
        sample_svc,
        estimate_svc,
        status_svc,
        node,
    ));
    if problems.is_empty() {
        println!("\nresult: PASS");
        Ok(())
    } else {
        println!("\nresult: FAIL");
        for p in &problems {
            println!("  - {p}");
        }
        for kid in [&daemon, &client, &producer] {
            println!(
                "--- last lines of the {} log ---\n{}",
                kid.name,
                kid.stderr_tail(10)
            );
        }
        bail!("demo failed: {}", problems.join("; "))
    }
}

/// Flag names for display (`-` for none).
fn pmtemp_shared_flag_names(flags: u32) -> String {
    if flags == 0 {
        "-".into()
    } else {
        pmtemp_shared::flags::FlagNames(flags).to_string()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_protection_lines() {
        let line = "PROTECTION t_ns=5 drive=0 from=Warn level=Derate factor=0.730 t_c=133.50 reason=Rising threshold_c=130.00";
        assert_eq!(field(line, "level"), Some("Derate"));
        assert_eq!(field(line, "factor"), Some("0.730"));
        assert_eq!(field(line, "t_ns"), Some("5"));
        assert_eq!(field(line, "nope"), None);
    }

    #[test]
    fn truth_ring_finds_by_sequence() {
        let mut r = TruthRing {
            by_seq: VecDeque::new(),
        };
        for k in [3u64, 4, 5, 7, 8] {
            r.push(&InverterSample {
                sequence: k,
                valid_mask: channel::MAGNET,
                t_magnet_c: k as f64,
                ..Default::default()
            });
        }
        assert_eq!(r.get(4), Some(4.0));
        assert_eq!(r.get(8), Some(8.0));
        assert_eq!(r.get(6), None);
        assert_eq!(r.get(1), None);
    }

    #[test]
    fn flag_names() {
        use pmtemp_shared::flags as f;
        assert_eq!(
            pmtemp_shared_flag_names(f::VALID | f::SETTLING),
            "VALID|SETTLING"
        );
        assert_eq!(pmtemp_shared_flag_names(0), "-");
        assert_eq!(
            pmtemp_shared_flag_names(f::VALID | f::TRANSIENT | f::PREDICTED),
            "VALID|TRANSIENT|PREDICTED"
        );
    }

    #[test]
    fn counts_fail_safe_entries_within_the_run() {
        let view = Arc::new(Mutex::new(ProtectionView::default()));
        let t0 = Arc::new(Mutex::new(Some(1000)));
        let mut child = Command::new("printf")
            .arg(
                "PROTECTION t_ns=900 drive=0 from=FailSafe level=FailSafe factor=0.000 t_c=none sigma_c=none t_upper_c=none reason=NoEstimator\n\
                 PROTECTION t_ns=1100 drive=0 from=FailSafe level=Normal factor=1.000 t_c=50.00 sigma_c=1.00 t_upper_c=52.00 reason=Recovered\n\
                 PROTECTION t_ns=1500 drive=0 from=Normal level=FailSafe factor=1.000 t_c=none sigma_c=none t_upper_c=none reason=UncertaintyTooLarge uncertainty_c=6.00 limit_c=5.00\n\
                 PROTECTION t_ns=1600 drive=0 from=FailSafe level=FailSafe factor=0.000 t_c=none sigma_c=none t_upper_c=none reason=HoldExpired held_ms=1000.0\n\
                 PROTECTION t_ns=1700 drive=0 from=FailSafe level=Warn factor=1.000 t_c=90.00 sigma_c=1.00 t_upper_c=92.00 reason=Recovered\n\
                 PROTECTION t_ns=3000 drive=0 from=Warn level=FailSafe factor=1.000 t_c=none sigma_c=none t_upper_c=none reason=Stale age_ms=101.0\n",
            )
            .stdout(Stdio::piped())
            .spawn()
            .unwrap();
        let reader = follow_protection(child.stdout.take().unwrap(), Arc::clone(&view), t0);
        reader.join().unwrap();
        child.wait().unwrap();
        let v = view.lock().unwrap();
        assert_eq!(v.fail_safe_entries.len(), 2);
        let within = v.fail_safe_between(1000, 2000);
        assert_eq!(within.len(), 1);
        assert_eq!(within[0].1, "Normal");
        assert_eq!(
            within[0].2,
            "UncertaintyTooLarge uncertainty_c=6.00 limit_c=5.00"
        );
        let (level, _, t_c, t_upper) = &v.reached[1];
        assert_eq!(
            (level.as_str(), t_c.as_str(), t_upper.as_str()),
            ("Normal", "50.00", "52.00")
        );
    }
}
