//! `pmtemp produce`: publish inverter samples of one drive from a live simulation or a
//! recording (see [`crate::producer`]). Prints one JSON summary line on stdout at the end.

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;

use anyhow::{Context, Result};
use pmtemp_shared::DEFAULT_NAMESPACE;

use crate::daemon::config::LogLevel;
use crate::daemon::logging;
use crate::producer::args::{
    duration_s, interval_us, max_catch_up_ms, rate_hz, speedup, spin_us, wait_timeout_s,
};
use crate::producer::{self, NotifyMode, Pacing, ProducerOptions, SampleSource, source};
use crate::rt::{self, RtOptions};
use crate::transport::Transport;

#[derive(Debug, clap::Args)]
#[command(group(clap::ArgGroup::new("input").required(true).args(["scenario", "replay"])))]
pub struct Args {
    /// Drive id the samples carry (the first one with `--drives`).
    #[arg(long, default_value_t = 0)]
    pub drive: u32,
    /// Publish this many drives (ids `--drive` ..) from this one process, one sample per
    /// drive per period, each drive on its own samples service (1 to 256).
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u32).range(1..=256))]
    pub drives: u32,
    /// iceoryx2 namespace (must match the daemon's `namespace`).
    #[arg(long, default_value = DEFAULT_NAMESPACE)]
    pub namespace: String,
    /// Run the simulator live: a built-in scenario name or a scenario TOML file.
    #[arg(long)]
    pub scenario: Option<String>,
    /// Replay a recording (CSV or binary capture).
    #[arg(long)]
    pub replay: Option<PathBuf>,
    /// Replay (or simulate) this many times faster than the source's own time
    /// (0.001 to 1000).
    #[arg(long, default_value_t = 1.0, value_parser = speedup)]
    pub speedup: f64,
    /// Publish at exactly this rate, one source sample per period, whatever the
    /// source's own sample times are (1 Hz to 1 MHz).
    #[arg(long, value_parser = rate_hz)]
    pub rate_hz: Option<f64>,
    /// Stop after this many seconds of publishing (above 0, at most a year).
    #[arg(long, value_parser = duration_s)]
    pub duration: Option<f64>,
    /// When to notify `sample_events` (event-driven daemons wait for it): after every
    /// sample, `batch` (the same while the producer keeps up, once per 16 samples while it
    /// is more than 16 periods behind), or never (polling daemons).
    /// `interval`: at most once per `--notify-interval-us`.
    #[arg(long, value_enum, default_value = "batch")]
    pub notify: NotifyMode,
    /// With `--notify every`: notify once per this many samples (1 to 65536).
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u32).range(1..=65536))]
    pub notify_every_samples: u32,
    /// With `--notify interval`: at most one notification per this many µs (1 to 1e6).
    #[arg(long, default_value_t = 1000.0, value_parser = interval_us)]
    pub notify_interval_us: f64,
    /// Spin this long before each deadline instead of sleeping (lower jitter, more CPU;
    /// 0 to 1 000 000 µs).
    #[arg(long, default_value_t = 0.0, value_parser = spin_us)]
    pub spin_us: f64,
    /// A stall longer than this moves the schedule forward instead of catching up with a
    /// burst (the default keeps a 20 kHz burst well within the daemon's sample buffer,
    /// `qos::SAMPLE_BUFFER`).
    #[arg(long, default_value_t = 20.0, value_parser = max_catch_up_ms)]
    pub max_catch_up_ms: f64,
    /// Crash on purpose (SIGKILL itself) after this many samples; for fault tests.
    #[arg(long)]
    pub kill_after_samples: Option<u64>,
    /// Wait until this many subscribers (daemon, observers) are connected first.
    #[arg(long, default_value_t = 0)]
    pub wait_for_subscribers: usize,
    /// How long to wait for them, seconds (0 to 86400).
    #[arg(long, default_value_t = 10.0, value_parser = wait_timeout_s)]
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
    #[arg(long, value_enum, default_value_t = LogLevel::Info)]
    pub log_level: LogLevel,
    /// Transport of the samples: iceoryx2 shared memory, or Unix domain sockets (the
    /// load test's baseline; the daemon must run with the same `--transport`).
    #[arg(long, value_enum, default_value_t = Transport::Iceoryx2)]
    pub transport: Transport,
    /// Which iceoryx2 event the notifications use: `socket` (iceoryx2's default, the
    /// drive's `sample_events`) or `semaphore` (the namespace's semaphore wake-up, for a
    /// daemon with `wait = { strategy = "semaphore" }`).
    #[arg(long, value_enum, default_value_t = crate::ipc::EventTrigger::Socket)]
    pub event: crate::ipc::EventTrigger,
}

pub fn run(args: Args) -> Result<()> {
    logging::init(args.log_level.as_str());
    crate::ipc::init_iceoryx2_logging();
    let speedup = args.speedup;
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
        drives: args.drives,
        namespace: args.namespace.clone(),
        pacing,
        duration_s: args.duration,
        notify: args.notify,
        event: args.event,
        notify_every_samples: args.notify_every_samples,
        notify_interval_ns: (args.notify_interval_us * 1e3) as u64,
        spin_ns: (args.spin_us * 1e3) as u64,
        max_catch_up_ns: (args.max_catch_up_ms * 1e6) as u64,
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

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Debug, clap::Parser)]
    struct Cli {
        #[command(flatten)]
        args: Args,
    }

    fn parse(extra: &[&str]) -> Result<Args, String> {
        let mut argv = vec!["produce", "--scenario", "steady"];
        argv.extend_from_slice(extra);
        Cli::try_parse_from(argv)
            .map(|c| c.args)
            .map_err(|e| e.to_string())
    }

    #[test]
    fn numbers_out_of_range_are_refused_naming_the_option() {
        let cases: [(&[&str], &str); 9] = [
            (&["--rate-hz", "1e-9"], "--rate-hz"),
            (&["--rate-hz=-5"], "--rate-hz"),
            (&["--rate-hz", "inf"], "--rate-hz"),
            (&["--duration=-1"], "--duration"),
            (&["--duration", "0"], "--duration"),
            (&["--speedup", "0"], "--speedup"),
            (&["--spin-us=-1"], "--spin-us"),
            (&["--max-catch-up-ms", "nan"], "--max-catch-up-ms"),
            (&["--wait-timeout=-3"], "--wait-timeout"),
        ];
        for (argv, option) in cases {
            let e = parse(argv).expect_err(&format!("{argv:?} accepted"));
            assert!(e.contains(option) && e.contains("must be"), "{argv:?}: {e}");
        }
        let e = parse(&["--rate-hz", "1e-9"]).unwrap_err();
        assert!(e.contains("between 1 and 1000000 Hz"), "{e}");
        let e = parse(&["--log-level", "warnig"]).unwrap_err();
        assert!(e.contains("warnig") && e.contains("warn"), "{e}");
    }

    #[test]
    fn values_in_range_parse() {
        let a = parse(&["--rate-hz", "20000", "--duration", "0.5", "--speedup", "2"]).unwrap();
        assert_eq!(
            (a.rate_hz, a.duration, a.speedup),
            (Some(20000.0), Some(0.5), 2.0)
        );
        assert_eq!(parse(&[]).unwrap().log_level, LogLevel::Info);
    }
}
