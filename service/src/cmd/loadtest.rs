//! `pmtemp loadtest`: producer, daemon and a subscriber as separate processes, with
//! latency histograms, loss, producer deadline misses and CPU use per process; see
//! [`crate::loadtest`].
//!
//! ```text
//! pmtemp loadtest --rate 20000 --duration 60 --transport both --wait all --report out/
//! pmtemp loadtest --sweep --duration 10 --wait poll --json
//! ```
//!
//! Prints the Markdown tables (or, with `--json`, the JSON summary) on stdout and
//! progress on stderr. With `--report DIR` it also writes `loadtest.md`, `loadtest.json`,
//! `latency-cdf.svg` and, for a sweep, `sweep.svg`. Exit status 0 when every run could
//! be carried out (and, with `--require-zero-loss`, lost nothing).

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;

use anyhow::{Context, Result, bail};

use crate::loadtest::report::{self, Machine, Summary};
use crate::loadtest::subscriber::{self, SubscriberOptions};
use crate::loadtest::{self as lt, DaemonWait, RunResult, RunSpec, Settings, SubscriberMode};
use crate::producer::NotifyMode;
use crate::rt::RtOptions;
use crate::transport::Transport;

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum TransportChoice {
    Iceoryx2,
    Uds,
    /// Both, run after run, so that every report shows the ratio.
    Both,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum WaitChoice {
    Event,
    Poll,
    Adaptive,
    All,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum SubscriberChoice {
    /// The same strategy as the daemon's wait.
    Match,
    Event,
    Poll,
    Adaptive,
    /// A 1 kHz protection task reading the newest estimate.
    Cyclic,
    All,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Role {
    Orchestrator,
    Subscriber,
    /// The multi-drive protection subscriber (`--drives`).
    CabinetSubscriber,
}

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Sample rate of the producer, Hz.
    #[arg(long, default_value_t = 20_000.0)]
    pub rate: f64,
    /// Seconds of samples per run.
    #[arg(long, default_value_t = 10.0)]
    pub duration: f64,
    /// Transport of samples and estimates.
    #[arg(long, value_enum, default_value = "iceoryx2")]
    pub transport: TransportChoice,
    /// The daemon's wait strategy (`all`: one run each).
    #[arg(long, value_enum, default_value = "event")]
    pub wait: WaitChoice,
    /// The subscriber's wait strategy.
    #[arg(long, value_enum, default_value = "match")]
    pub subscriber: SubscriberChoice,
    /// iceoryx2 event trigger(s) of the event-driven runs: `socket` (iceoryx2's default,
    /// a Unix datagram) and/or `semaphore` (`ipc::sem`: daemon `wait = { strategy =
    /// "semaphore" }`, producer `--event semaphore`, an event subscriber on the drive's
    /// semaphore estimate events). `socket,semaphore` runs both, side by side with uds.
    #[arg(long, value_enum, value_delimiter = ',', default_value = "socket")]
    pub event: Vec<crate::ipc::EventTrigger>,
    /// Sweep the rates of `--sweep-rates` (each for `--duration`), per combination up to
    /// the first rate that loses samples.
    #[arg(long)]
    pub sweep: bool,
    /// Rates of the sweep, Hz, ascending.
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "1000,10000,20000,50000,100000,200000,300000,500000,1000000"
    )]
    pub sweep_rates: Vec<f64>,
    /// Print the JSON summary instead of the Markdown tables.
    #[arg(long)]
    pub json: bool,
    /// Write loadtest.md, loadtest.json and the SVG figures into this directory.
    #[arg(long)]
    pub report: Option<PathBuf>,
    /// SCHED_FIFO (and locked memory) for all three, from P to P+3: downstream first for
    /// processes that sleep (producer P+1, daemon P+2, subscriber P+3), P for one that
    /// polls, so that it never starves a process sharing its CPU. Without privileges each
    /// logs a warning and runs normally.
    #[arg(long)]
    pub rt_priority: Option<u8>,
    /// CPUs of producer, daemon and subscriber, e.g. `0,1,0`.
    #[arg(long, value_delimiter = ',')]
    pub cpus: Vec<usize>,
    /// Adaptive strategies (daemon and subscriber) wake this long before the next sample
    /// is due, µs (at most half a period).
    #[arg(long, default_value_t = 15.0)]
    pub wake_ahead_us: f64,
    /// The producer spins this long before each deadline instead of sleeping, µs.
    #[arg(long)]
    pub producer_spin_us: Option<f64>,
    /// When the producer notifies an event-driven daemon: after every sample, or `batch`
    /// (the same while it keeps up, once per 16 samples while it is more than 16 periods
    /// behind).
    #[arg(long, value_enum, default_value = "batch")]
    pub producer_notify: NotifyMode,
    /// Seconds of each machine-floor probe before the runs (freezes of each CPU, and a
    /// reference sleeper at the rate); 0 skips them.
    #[arg(long, default_value_t = 3.0)]
    pub floor_s: f64,
    /// Period of the cyclic subscriber, µs.
    #[arg(long, default_value_t = 1000.0)]
    pub cyclic_period_us: f64,
    /// Keep every run's directory (configuration, scenario, logs).
    #[arg(long)]
    pub keep_logs: bool,
    /// Exit with status 2 if any run lost a sample.
    #[arg(long)]
    pub require_zero_loss: bool,
    /// Several drives at `--rate` each: one producer process publishing them all, one
    /// daemon serving them all, one 1 kHz protection subscriber reading every drive; one
    /// run per `--strategy` and transport.
    #[arg(long, value_parser = clap::value_parser!(u32).range(1..=256))]
    pub drives: Option<u32>,
    /// Find the largest drive count of `--capacity-drives` that holds zero loss and an
    /// estimate age p99 ≤ 1 ms at the subscriber for `--duration`, per strategy and
    /// transport.
    #[arg(long)]
    pub capacity: bool,
    /// Drive counts a capacity search tries, ascending (it stops at the first that fails).
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "1,2,4,8,12,16,24,32,48,64"
    )]
    pub capacity_drives: Vec<u32>,
    /// Multi-drive wake-up strategies (`--drives`, `--capacity`); default all four.
    #[arg(long, value_enum, value_delimiter = ',')]
    pub strategy: Vec<lt::cabinet::Strategy>,
    /// `every-k`: the producer notifies once per this many samples per drive.
    #[arg(long, default_value_t = 16)]
    pub batch_samples: u32,
    /// `interval`: the producer notifies at most once per this many µs per drive.
    #[arg(long, default_value_t = 500.0)]
    pub batch_interval_us: f64,
    /// `timer`: the daemon's timer period, µs. 250 by default: the age a 1 kHz
    /// protection task sees is up to one timer period plus the drain of every drive plus
    /// its own phase; measured at 16 drives for 60 s, 250 µs held the 1 ms p99 (878 µs)
    /// and 500 µs did not (1133 µs), docs/loadtest/RESULTS.md.
    #[arg(long, default_value_t = 250.0)]
    pub timer_us: f64,
    /// Internal: this process is a run's subscriber.
    #[arg(long, value_enum, default_value = "orchestrator", hide = true)]
    pub role: Role,
    /// Internal (subscriber): the run's namespace.
    #[arg(long, hide = true)]
    pub namespace: Option<String>,
    /// Internal (subscriber): where to write the report.
    #[arg(long, hide = true)]
    pub out: Option<PathBuf>,
}

pub fn run(args: Args) -> Result<()> {
    crate::daemon::logging::init("warn");
    crate::ipc::init_iceoryx2_logging();
    match args.role {
        Role::Subscriber => run_subscriber(&args),
        Role::CabinetSubscriber => run_cabinet_subscriber(&args),
        Role::Orchestrator if args.drives.is_some() || args.capacity => {
            if args
                .event
                .iter()
                .any(|e| *e != crate::ipc::EventTrigger::Socket)
            {
                bail!(
                    "--event semaphore is measured on the one-drive latency path only; the \
                     --drives/--capacity runs use iceoryx2's default event"
                );
            }
            super::loadtest_cabinet::orchestrate(&args)
        }
        Role::Orchestrator => orchestrate(&args),
    }
}

pub(super) fn cpus(args: &Args) -> Result<Option<[usize; 3]>> {
    match args.cpus.as_slice() {
        [] => Ok(None),
        &[p, d, s] => Ok(Some([p, d, s])),
        other => bail!(
            "--cpus takes three CPUs (producer,daemon,subscriber), got {}",
            other.len()
        ),
    }
}

fn run_subscriber(args: &Args) -> Result<()> {
    let transport = match args.transport {
        TransportChoice::Iceoryx2 => Transport::Iceoryx2,
        TransportChoice::Uds => Transport::Uds,
        TransportChoice::Both => bail!("--role subscriber needs one --transport"),
    };
    let mode = match args.subscriber {
        SubscriberChoice::Event => SubscriberMode::Event,
        SubscriberChoice::Poll => SubscriberMode::Poll,
        SubscriberChoice::Adaptive => SubscriberMode::Adaptive,
        SubscriberChoice::Cyclic => SubscriberMode::Cyclic,
        SubscriberChoice::Match | SubscriberChoice::All => {
            bail!("--role subscriber needs one concrete --subscriber mode")
        }
    };
    let rt = RtOptions {
        sched_fifo_priority: args.rt_priority,
        cpu_affinity: cpus(args)?.map(|c| vec![c[2]]),
        lock_memory: args.rt_priority.is_some(),
    };
    rt.validate().map_err(anyhow::Error::msg)?;
    let event = match args.event.as_slice() {
        [e] => *e,
        _ => bail!("--role subscriber needs one --event"),
    };
    let opts = SubscriberOptions {
        namespace: args
            .namespace
            .clone()
            .context("--role subscriber needs --namespace")?,
        drive_id: 0,
        transport,
        mode,
        event,
        period_ns: (1e9 / positive(args.rate, "--rate")?) as u64,
        wake_ahead_ns: (args.wake_ahead_us.max(0.0) * 1e3) as u64,
        cyclic_period_ns: (positive(args.cyclic_period_us, "--cyclic-period-us")? * 1e3) as u64,
        out: args.out.clone().context("--role subscriber needs --out")?,
        rt,
        connect_timeout_s: 20.0,
    };
    let stop = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(sig, Arc::clone(&stop))
            .context("cannot install the SIGINT/SIGTERM handler")?;
    }
    subscriber::run(&opts, &stop)?;
    Ok(())
}

fn run_cabinet_subscriber(args: &Args) -> Result<()> {
    let transport = match args.transport {
        TransportChoice::Iceoryx2 => Transport::Iceoryx2,
        TransportChoice::Uds => Transport::Uds,
        TransportChoice::Both => bail!("--role cabinet-subscriber needs one --transport"),
    };
    let rt = RtOptions {
        sched_fifo_priority: args.rt_priority,
        cpu_affinity: cpus(args)?.map(|c| vec![c[2]]),
        lock_memory: args.rt_priority.is_some(),
    };
    rt.validate().map_err(anyhow::Error::msg)?;
    let opts = lt::cabinet::CabinetSubscriberOptions {
        namespace: args
            .namespace
            .clone()
            .context("--role cabinet-subscriber needs --namespace")?,
        drives: args.drives.unwrap_or(1),
        transport,
        period_ns: (positive(args.cyclic_period_us, "--cyclic-period-us")? * 1e3) as u64,
        out: args
            .out
            .clone()
            .context("--role cabinet-subscriber needs --out")?,
        rt,
        connect_timeout_s: 30.0,
    };
    let stop = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(sig, Arc::clone(&stop))
            .context("cannot install the SIGINT/SIGTERM handler")?;
    }
    lt::cabinet::run_subscriber(&opts, &stop)?;
    Ok(())
}

pub(super) fn positive(v: f64, what: &str) -> Result<f64> {
    if v.is_finite() && v > 0.0 {
        Ok(v)
    } else {
        bail!("{what} must be a positive number, got {v}")
    }
}

fn orchestrate(args: &Args) -> Result<()> {
    positive(args.rate, "--rate")?;
    positive(args.duration, "--duration")?;
    positive(args.cyclic_period_us, "--cyclic-period-us")?;
    if let Some(p) = args.rt_priority
        && !(1..=96).contains(&p)
    {
        bail!("--rt-priority {p}: must be 1..=96 (an event-driven subscriber runs at P+3)");
    }
    let transports: Vec<Transport> = match args.transport {
        TransportChoice::Iceoryx2 => vec![Transport::Iceoryx2],
        TransportChoice::Uds => vec![Transport::Uds],
        TransportChoice::Both => vec![Transport::Iceoryx2, Transport::Uds],
    };
    let waits: Vec<DaemonWait> = match args.wait {
        WaitChoice::Event => vec![DaemonWait::Event],
        WaitChoice::Poll => vec![DaemonWait::Poll],
        WaitChoice::Adaptive => vec![DaemonWait::Adaptive],
        WaitChoice::All => DaemonWait::ALL.to_vec(),
    };
    let subscribers = |w: DaemonWait| -> Vec<SubscriberMode> {
        match args.subscriber {
            SubscriberChoice::Match => vec![match w {
                DaemonWait::Event => SubscriberMode::Event,
                DaemonWait::Poll => SubscriberMode::Poll,
                DaemonWait::Adaptive => SubscriberMode::Adaptive,
            }],
            SubscriberChoice::Event => vec![SubscriberMode::Event],
            SubscriberChoice::Poll => vec![SubscriberMode::Poll],
            SubscriberChoice::Adaptive => vec![SubscriberMode::Adaptive],
            SubscriberChoice::Cyclic => vec![SubscriberMode::Cyclic],
            SubscriberChoice::All => SubscriberMode::ALL.to_vec(),
        }
    };
    let mut events = args.event.clone();
    events.dedup();
    if events.is_empty() {
        bail!("--event needs socket and/or semaphore");
    }
    // Transports (and iceoryx2's event triggers) innermost, so that the runs of a ratio
    // are taken side by side. The trigger matters only where something is event-driven.
    let mut combos = Vec::new();
    for &w in &waits {
        for sm in subscribers(w) {
            for &t in &transports {
                let event_driven = w == DaemonWait::Event || sm == SubscriberMode::Event;
                if t == Transport::Iceoryx2 && event_driven {
                    for &e in &events {
                        combos.push((t, w, sm, e));
                    }
                } else {
                    combos.push((t, w, sm, crate::ipc::EventTrigger::Socket));
                }
            }
        }
    }
    let mut rates = args.sweep_rates.clone();
    if args.sweep {
        if rates.is_empty() || rates.iter().any(|r| !(r.is_finite() && *r > 0.0)) {
            bail!("--sweep-rates must be positive rates in Hz");
        }
        rates.sort_by(f64::total_cmp);
        rates.dedup();
    }

    let work_dir = match &args.report {
        Some(d) => d.join("runs"),
        None => std::env::temp_dir().join(format!("pmtemp-loadtest-{}", std::process::id())),
    };
    std::fs::create_dir_all(&work_dir)
        .with_context(|| format!("cannot create {}", work_dir.display()))?;
    let settings = Settings {
        exe: std::env::current_exe().context("cannot locate the pmtemp binary")?,
        work_dir: work_dir.clone(),
        keep_logs: args.keep_logs,
        rt_priority: args.rt_priority,
        cpus: cpus(args)?,
        wake_ahead_us: args.wake_ahead_us.max(0.0),
        producer_spin_us: args.producer_spin_us,
        producer_notify: match args.producer_notify {
            NotifyMode::None => bail!(
                "--producer-notify none would leave an event-driven daemon waiting forever; \
                 use every or batch"
            ),
            n => n,
        },
        cyclic_period_us: args.cyclic_period_us,
    };
    let floor = (args.floor_s > 0.0).then(|| {
        // On the CPU the event runs' producer uses, at its priority.
        let cpu = match settings.cpus {
            Some(c) => c[0],
            None => lt::default_layout(
                DaemonWait::Event,
                std::thread::available_parallelism().map_or(1, |n| n.get()),
            )[0],
        };
        eprintln!("probing the machine floor ({} s per probe)", args.floor_s);
        let f = lt::floor::measure(
            args.floor_s,
            args.rate,
            cpu,
            args.rt_priority.map(|p| p + 1),
        );
        eprintln!(
            "floor: frozen {} % of the time; reference sleeper at {} Hz misses {:.3} % of \
             its deadlines, {:.1} µs CPU per wake-up",
            f.cpus
                .iter()
                .map(|c| format!("{:.2}", c.frozen_pct))
                .collect::<Vec<_>>()
                .join("/"),
            args.rate,
            f.sleeper.miss_pct,
            f.sleeper.cpu_us_per_wakeup
        );
        f
    });
    let command = std::env::args()
        .map(|a| if a.contains(' ') { format!("'{a}'") } else { a })
        .collect::<Vec<_>>()
        .join(" ");
    let started_unix_s = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs());

    let mut runs: Vec<RunResult> = Vec::new();
    let mut failures: Vec<String> = Vec::new();
    let mut sweeps = Vec::new();
    let mut index = 0usize;
    let mut on_run = |r: Result<RunResult>| -> Result<Option<RunResult>> {
        match r {
            Ok(r) => {
                let l = &r.subscriber.sample_to_estimate;
                eprintln!(
                    "{}: sample→estimate p50 {:.1} µs, p99 {:.1} µs, p99.9 {:.1} µs; lost {}, \
                     missing {}, producer misses {:.3} %, CPU daemon {:.0} % ({:.1} µs/sample)",
                    r.label,
                    l.p50_us,
                    l.p99_us,
                    l.p999_us,
                    r.lost_samples,
                    r.missing_at_subscriber,
                    r.deadline_miss_pct,
                    r.cpu.daemon_pct,
                    r.cpu.daemon_us_per_sample
                );
                runs.push(r.clone());
                Ok(Some(r))
            }
            Err(e) => {
                eprintln!("FAILED: {e:#}");
                failures.push(format!("{e:#}"));
                Ok(None)
            }
        }
    };
    for &(transport, wait, subscriber, event) in &combos {
        let base = RunSpec {
            transport,
            wait,
            subscriber,
            rate_hz: args.rate,
            duration_s: args.duration,
            event,
        };
        if args.sweep {
            sweeps.push(lt::sweep(
                &base,
                &rates,
                &settings,
                &mut index,
                &mut on_run,
            )?);
        } else {
            eprintln!("running {} for {} s", base.label(), args.duration);
            let r = lt::run_one(&base, &settings, index);
            index += 1;
            on_run(r)?;
        }
    }

    let summary = Summary::new(
        Machine::describe(),
        command,
        started_unix_s,
        runs,
        sweeps,
        failures,
        floor,
    );
    let md = report::markdown(&summary);
    if let Some(dir) = &args.report {
        std::fs::write(dir.join("loadtest.md"), &md)?;
        std::fs::write(
            dir.join("loadtest.json"),
            serde_json::to_string_pretty(&summary)?,
        )?;
        let refs: Vec<&RunResult> = summary.runs.iter().collect();
        if !refs.is_empty() {
            if args.sweep {
                report::sweep_plot(&dir.join("sweep.svg"), &refs)?;
                // The CDFs of a sweep: each combination at its highest zero-loss rate.
                let best: Vec<&RunResult> = summary
                    .sweeps
                    .iter()
                    .filter_map(|w| {
                        summary.runs.iter().find(|r| {
                            (
                                r.spec.transport,
                                r.spec.wait,
                                r.spec.subscriber,
                                r.spec.event,
                            ) == (w.transport, w.wait, w.subscriber, w.event)
                                && Some(r.spec.rate_hz) == w.highest_zero_loss_hz
                        })
                    })
                    .collect();
                if !best.is_empty() {
                    report::cdf_plot(&dir.join("latency-cdf.svg"), &best)?;
                }
            } else {
                report::cdf_plot(&dir.join("latency-cdf.svg"), &refs)?;
            }
        }
        if !args.keep_logs {
            // Only failed runs left a directory behind.
            let _ = std::fs::remove_dir(&work_dir);
        }
        eprintln!("report written to {}", dir.display());
    } else if !args.keep_logs {
        let _ = std::fs::remove_dir(&work_dir);
    }
    if args.json {
        println!("{}", serde_json::to_string_pretty(&summary.compact())?);
    } else {
        print!("{md}");
    }
    if !summary.failures.is_empty() {
        bail!("{} run(s) failed (see above)", summary.failures.len());
    }
    if args.require_zero_loss && summary.runs.iter().any(|r| !r.zero_loss) {
        eprintln!("--require-zero-loss: a run lost samples");
        std::process::exit(2);
    }
    Ok(())
}
