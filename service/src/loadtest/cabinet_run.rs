//! The orchestrator of `pmtemp loadtest --drives N` and `--capacity`: the multi-drive
//! load test ([`super::cabinet`]). Prints Markdown (or, with `--json`, the JSON summary)
//! on stdout and progress on stderr; `--report DIR` also writes `cabinet.md`,
//! `cabinet.json` and `cabinet.svg`.

use anyhow::{Context, Result, bail};

use super::cabinet::{self, CabinetResult, CabinetSpec, Strategy, StrategyParams};
use super::cabinet_report::{self, CabinetSummary};
use super::options::{Args, TransportChoice};
use super::report::Machine;
use super::run::{cpus, positive};
use super::{self as lt, Settings};
use crate::producer::NotifyMode;
use crate::transport::Transport;

pub fn orchestrate(args: &Args) -> Result<()> {
    positive(args.rate, "--rate")?;
    positive(args.duration, "--duration")?;
    positive(args.cyclic_period_us, "--cyclic-period-us")?;
    positive(args.timer_us, "--timer-us")?;
    positive(args.batch_interval_us, "--batch-interval-us")?;
    if args.batch_samples == 0 {
        bail!("--batch-samples must be at least 1");
    }
    if args.sweep {
        bail!("--sweep is for one drive; use --capacity with --drives/--capacity");
    }
    if let Some(p) = args.rt_priority
        && !(1..=96).contains(&p)
    {
        bail!("--rt-priority {p}: must be 1..=96 (the subscriber runs at P+3)");
    }
    let transports: Vec<Transport> = match args.transport {
        TransportChoice::Iceoryx2 => vec![Transport::Iceoryx2],
        TransportChoice::Uds => vec![Transport::Uds],
        TransportChoice::Both => vec![Transport::Iceoryx2, Transport::Uds],
    };
    let strategies: Vec<Strategy> = if args.strategy.is_empty() {
        Strategy::ALL.to_vec()
    } else {
        args.strategy.clone()
    };
    let params = StrategyParams {
        every_samples: args.batch_samples,
        interval_us: args.batch_interval_us,
        timer_us: args.timer_us,
    };
    // Transports innermost, so that the two runs of a ratio are taken side by side.
    let mut combos = Vec::new();
    for &st in &strategies {
        for &t in &transports {
            if st.applies_to(t) {
                combos.push((t, st));
            }
        }
    }
    let mut counts = args.capacity_drives.clone();
    counts.sort_unstable();
    counts.dedup();
    if args.capacity && (counts.is_empty() || counts[0] == 0) {
        bail!("--capacity-drives must be drive counts of at least 1");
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
        producer_notify: NotifyMode::Batch,
        wake_ahead_us: args.wake_ahead_us.max(0.0),
        producer_spin_us: args.producer_spin_us,
        cyclic_period_us: args.cyclic_period_us,
    };
    let floor = (args.floor_s > 0.0).then(|| {
        let n = std::thread::available_parallelism().map_or(1, |n| n.get());
        let cpu = settings.cpus.map_or(n.saturating_sub(1), |c| c[0]);
        eprintln!("probing the machine floor ({} s per probe)", args.floor_s);
        lt::floor::measure(
            args.floor_s,
            args.rate,
            cpu,
            args.rt_priority.map(|p| p + 1),
        )
    });
    let command = std::env::args()
        .map(|a| if a.contains(' ') { format!("'{a}'") } else { a })
        .collect::<Vec<_>>()
        .join(" ");
    let started_unix_s = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs());

    let mut runs: Vec<CabinetResult> = Vec::new();
    let mut failures: Vec<String> = Vec::new();
    let mut rows = Vec::new();
    let mut index = 0usize;
    let mut on_run = |r: Result<CabinetResult>| -> Option<CabinetResult> {
        match r {
            Ok(r) => {
                let a = &r.subscriber.age_at_read;
                eprintln!(
                    "{}: age p50 {:.0} µs, p99 {:.0} µs, p99.9 {:.0} µs; lost {}, missing {}; \
                     CPU µs/sample daemon {:.2}, all {:.2}; CPU all {:.0} % of a core{}{}",
                    r.label,
                    a.p50_us,
                    a.p99_us,
                    a.p999_us,
                    r.lost_samples,
                    r.missing_at_subscriber,
                    r.cpu.daemon_cpu_us_per_sample,
                    r.cpu.total_cpu_us_per_sample,
                    r.cpu.total_pct,
                    r.subscriber
                        .estimates_per_slice
                        .map_or(String::new(), |k| format!("; {k:.1} estimates per slice")),
                    if r.holds { "" } else { "  (does not hold)" }
                );
                runs.push(r.clone());
                Some(r)
            }
            Err(e) => {
                eprintln!("FAILED: {e:#}");
                failures.push(format!("{e:#}"));
                None
            }
        }
    };
    for &(transport, strategy) in &combos {
        let base = CabinetSpec {
            transport,
            strategy,
            drives: args.drives.unwrap_or(1),
            rate_hz: args.rate,
            duration_s: args.duration,
        };
        if args.capacity {
            eprintln!(
                "capacity of {transport} {}: drives {:?}, {} s each",
                params.label(strategy),
                counts,
                args.duration
            );
            rows.push(cabinet::capacity(
                &base,
                &params,
                &counts,
                &settings,
                &mut index,
                &mut on_run,
            ));
        } else {
            eprintln!(
                "running {transport} {} with {} drives for {} s",
                params.label(strategy),
                base.drives,
                args.duration
            );
            on_run(cabinet::run_cabinet(&base, &params, &settings, index));
            index += 1;
        }
    }
    let summary = CabinetSummary::new(
        Machine::describe(),
        command,
        started_unix_s,
        params,
        runs,
        rows,
        failures,
        floor,
    );
    let md = cabinet_report::markdown(&summary);
    if let Some(dir) = &args.report {
        std::fs::write(dir.join("cabinet.md"), &md)?;
        std::fs::write(
            dir.join("cabinet.json"),
            serde_json::to_string_pretty(&summary.compact())?,
        )?;
        if !summary.runs.is_empty() {
            cabinet_report::plot(&dir.join("cabinet.svg"), &summary)?;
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
    // Only a run that could not be carried out at all is an error; a count that does
    // not hold is the capacity search's answer.
    if !summary.failures.is_empty() && summary.runs.is_empty() {
        bail!("{} run(s) failed (see above)", summary.failures.len());
    }
    if !args.capacity && !summary.failures.is_empty() {
        bail!("{} run(s) failed (see above)", summary.failures.len());
    }
    if args.require_zero_loss && summary.runs.iter().any(|r| !r.zero_loss) {
        eprintln!("--require-zero-loss: a run lost samples");
        std::process::exit(2);
    }
    Ok(())
}
