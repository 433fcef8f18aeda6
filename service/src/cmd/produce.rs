//! `pmtemp produce`: publish inverter samples of one drive from a live simulation or a
//! recording (see [`crate::producer`]). Prints one JSON summary line on stdout at the end.

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;

use anyhow::{Context, Result};
use pmtemp_shared::DEFAULT_NAMESPACE;

use crate::daemon::logging;
use crate::producer::{self, NotifyMode, Pacing, ProducerOptions, SampleSource, source};
use crate::rt::{self, RtOptions};
use crate::transport::Transport;

#[derive(Debug, clap::Args)]
#[command(group(clap::ArgGroup::new("input").required(true).args(["scenario", "replay"])))]
pub struct Args {
    /// Drive id the samples carry.
    #[arg(long, default_value_t = 0)]
    pub drive: u32,
    /// iceoryx2 namespace (must match the daemon's `namespace`).
    #[arg(long, default_value = DEFAULT_NAMESPACE)]
    pub namespace: String,
    /// Run the simulator live: a built-in scenario name or a scenario TOML file.
    #[arg(long)]
    pub scenario: Option<String>,
    /// Replay a recording (CSV or binary capture).
    #[arg(long)]
    pub replay: Option<PathBuf>,
    /// Replay (or simulate) this many times faster than the source's own time.
    #[arg(long, default_value_t = 1.0)]
    pub speedup: f64,
    /// Publish at exactly this rate, one source sample per period, whatever the
    /// source's own sample times are.
    #[arg(long)]
    pub rate_hz: Option<f64>,
    /// Stop after this many seconds of publishing.
    #[arg(long)]
    pub duration: Option<f64>,
    /// When to notify `sample_events` (event-driven daemons wait for it): after every
    /// sample, `batch` (the same while the producer keeps up, once per 16 samples while it
    /// is more than 16 periods behind), or never (polling daemons).
    #[arg(long, value_enum, default_value = "batch")]
    pub notify: NotifyMode,
    /// Spin this long before each deadline instead of sleeping (lower jitter, more CPU).
    #[arg(long, default_value_t = 0.0)]
    pub spin_us: f64,
    /// A stall longer than this moves the schedule forward instead of catching up with a
    /// burst (the default keeps a 20 kHz burst well within the daemon's sample buffer,
    /// `qos::SAMPLE_BUFFER`).
    #[arg(long, default_value_t = 20.0)]
    pub max_catch_up_ms: f64,
    /// Crash on purpose (SIGKILL itself) after this many samples; for fault tests.
    #[arg(long)]
    pub kill_after_samples: Option<u64>,
    /// Wait until this many subscribers (daemon, observers) are connected first.
    #[arg(long, default_value_t = 0)]
    pub wait_for_subscribers: usize,
    /// How long to wait for them, seconds.
    #[arg(long, default_value_t = 10.0)]
    pub wait_timeout: f64,
    /// Recording channels to carry in auxiliary slots 0.. (replay only).
    #[arg(long, value_delimiter = ',')]
    pub aux: Vec<String>,
    /// SCHED_FIFO priority (1..=99); warning if not permitted.
    #[arg(long)]
    pub rt_priority: Option<u8>,
    /// CPUs to run on, e.g. 0 or 0,1.
    #[arg(long, value_delimiter = ',')]
    pub cpu: Vec<usize>,
    /// Lock memory (mlockall).
    #[arg(long)]
    pub lock_memory: bool,
    /// Log level when RUST_LOG is not set.
    #[arg(long, default_value = "info")]
    pub log_level: String,
    /// Transport of the samples: iceoryx2 shared memory, or Unix domain sockets (the
    /// load test's baseline; the daemon must run with the same `--transport`).
    #[arg(long, value_enum, default_value_t = Transport::Iceoryx2)]
    pub transport: Transport,
}

pub fn run(args: Args) -> Result<()> {
    logging::init(&args.log_level);
    crate::ipc::init_iceoryx2_logging();
    let speedup = producer::positive(args.speedup, "--speedup")?;
    if let Some(r) = args.rate_hz {
        producer::positive(r, "--rate-hz")?;
    }
    let mut src: Box<dyn SampleSource> = match (&args.scenario, &args.replay) {
        (Some(name), None) => Box::new(source::SimSource::open(name)?),
        (None, Some(path)) => Box::new(source::ReplaySource::open(path, &args.aux)?),
        _ => anyhow::bail!("give exactly one of --scenario and --replay"),
    };
    let pacing = match args.rate_hz {
        Some(rate_hz) => Pacing::FixedRate { rate_hz },
        None => Pacing::SourceTime {
            speedup,
            nominal_period_s: src.nominal_period_s(),
        },
    };
    let rt_opts = RtOptions {
        sched_fifo_priority: args.rt_priority,
        cpu_affinity: (!args.cpu.is_empty()).then(|| args.cpu.clone()),
        lock_memory: args.lock_memory,
    };
    rt_opts.validate().map_err(|e| anyhow::anyhow!("{e}"))?;
    let opts = ProducerOptions {
        drive_id: args.drive,
        namespace: args.namespace.clone(),
        pacing,
        duration_s: args.duration,
        notify: args.notify,
        spin_ns: (args.spin_us.max(0.0) * 1e3) as u64,
        max_catch_up_ns: (args.max_catch_up_ms.max(0.0) * 1e6) as u64,
        kill_after_samples: args.kill_after_samples,
        wait_for_subscribers: args.wait_for_subscribers,
        wait_timeout_s: args.wait_timeout,
        transport: args.transport,
    };
    let stop = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(sig, Arc::clone(&stop))
            .context("cannot install the SIGINT/SIGTERM handler")?;
    }
    if !rt_opts.is_empty() {
        rt::apply(&rt_opts);
    }
    tracing::info!(
        "drive {} in namespace `{}`: {}, {:?}",
        args.drive,
        args.namespace,
        src.describe(),
        pacing
    );
    let summary = producer::run(src.as_mut(), &opts, &stop)?;
    tracing::info!(
        "published {} samples in {:.2} s, {} missed deadlines, max lateness {:.0} µs",
        summary.samples,
        summary.elapsed_s,
        summary.missed_deadlines,
        summary.max_late_us
    );
    println!("{}", serde_json::to_string(&summary)?);
    Ok(())
}
