//! One-drive load test runs: the orchestrator's sweep over transports, daemon waits
//! and subscriber modes, and the measuring subscriber process it spawns.

use std::sync::Arc;
use std::sync::atomic::AtomicBool;

use anyhow::{Context, Result, bail};

use super::options::{Args, SubscriberChoice, TransportChoice, WaitChoice};
use super::report::{self, Machine, Summary};
use super::subscriber::{self, SubscriberOptions};
use super::{self as lt, DaemonWait, RunResult, RunSpec, Settings, SubscriberMode};
use crate::producer::NotifyMode;
use crate::rt::RtOptions;
use crate::transport::Transport;

pub fn cpus(args: &Args) -> Result<Option<[usize; 3]>> {
    match args.cpus.as_slice() {
        [] => Ok(None),
        &[p, d, s] => Ok(Some([p, d, s])),
        other => bail!(
            "--cpus takes three CPUs (producer,daemon,subscriber), got {}",
            other.len()
        ),
    }
}

pub fn run_subscriber(args: &Args) -> Result<()> {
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

pub fn run_cabinet_subscriber(args: &Args) -> Result<()> {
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

pub fn positive(v: f64, what: &str) -> Result<f64> {
    if v.is_finite() && v > 0.0 {
        Ok(v)
    } else {
        bail!("{what} must be a positive number, got {v}")
    }
}

pub fn orchestrate(args: &Args) -> Result<()> {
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
