//! An example protection program: follows one drive's estimate and prints every
//! protection transition.
//!
//! ```text
//! cargo run -p pmtemp-client --example protection -- --drive 0 --warn-c 120 \
//!     --derate-c 130 --trip-c 150 --hysteresis-c 3 --fail-safe derate:0.3 --duration-s 30
//! ```
//!
//! Built binary: `target/<profile>/examples/protection`.
//!
//! # Output (stdout, one line each, `key=value` fields separated by single spaces)
//!
//! ```text
//! PROTECTION t_ns=<CLOCK_MONOTONIC> drive=0 from=Warn level=Derate factor=0.730 t_c=131.50 sigma_c=1.00 t_upper_c=133.50 reason=Rising threshold_c=130.00
//! STATE t_ns=... drive=0 level=Derate factor=0.730 t_c=131.50 sigma_c=1.00 t_upper_c=133.50 reading=fresh flags=VALID|PREDICTED  (every --print-every-ms)
//! SUMMARY drive=0 updates=... transitions=... fresh=... invalid=... stale=... no_estimator=... max_level=Trip
//! ```
//!
//! `t_c` is the estimate, `sigma_c` its one-sigma uncertainty, `t_upper_c` = `t_c` +
//! `--margin-sigmas` · `sigma_c`, the temperature compared with the thresholds; all
//! three are `none` when the reading was not used (fail-safe). `flags=` (STATE only) are
//! the estimate's flags, `none` without an estimate. `reason=` is always last and is one
//! of `Rising threshold_c=X`, `Falling threshold_c=X`, `Stale age_ms=X|unknown`,
//! `Invalid flags=NAME|NAME`, `UncertaintyTooLarge uncertainty_c=X limit_c=X`,
//! `NoEstimator`, `Recovered`, `HoldExpired held_ms=X`.
//! The first line is always a `PROTECTION` line (the initial state). Runs until
//! SIGINT/SIGTERM or `--duration-s`, then prints `SUMMARY` and exits 0; exits 2 on bad
//! arguments or when the client cannot connect.

use clap::Parser;
use pmtemp_client::clock::monotonic_now_ns;
use pmtemp_client::protection::{
    Decision, FailSafeAction, Protection, ProtectionConfig, ProtectionLevel,
};
use pmtemp_client::{Client, ClientConfig, FlagNames, Reading};
use std::io::Write;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

#[derive(Debug, Parser)]
#[command(about = "Example protection client for pmtemp estimates")]
struct Args {
    #[arg(long, default_value_t = 0)]
    drive: u32,
    #[arg(long, default_value = pmtemp_shared::DEFAULT_NAMESPACE)]
    namespace: String,
    #[arg(long, default_value_t = 120.0)]
    warn_c: f64,
    #[arg(long, default_value_t = 130.0)]
    derate_c: f64,
    #[arg(long, default_value_t = 150.0)]
    trip_c: f64,
    #[arg(long, default_value_t = 3.0)]
    hysteresis_c: f64,
    /// Derating factor reached at the trip threshold.
    #[arg(long, default_value_t = 0.2)]
    min_factor: f64,
    /// The thresholds see the estimate plus this many of its one-sigma uncertainties.
    #[arg(long, default_value_t = ProtectionConfig::DEFAULT_UNCERTAINTY_MARGIN_SIGMAS)]
    margin_sigmas: f64,
    /// Fail-safe when the estimate's one-sigma uncertainty exceeds this (°C).
    #[arg(long, default_value_t = ProtectionConfig::DEFAULT_MAX_UNCERTAINTY_C)]
    max_uncertainty_c: f64,
    /// `trip`, `derate:<factor>` or `hold:<milliseconds>`.
    #[arg(long, default_value = "trip", value_parser = parse_fail_safe)]
    fail_safe: FailSafeAction,
    /// An estimate older than this is stale.
    #[arg(long, default_value_t = 100)]
    max_age_ms: u64,
    /// Cyclic mode: call `latest()` every this many microseconds (e.g. 1000 = 1 kHz).
    /// Without it, the loop is event-driven (`wait_next`).
    #[arg(long)]
    period_us: Option<u64>,
    /// Also print a STATE line this often (0: only transitions).
    #[arg(long, default_value_t = 0)]
    print_every_ms: u64,
    /// Stop after this many seconds (default: run until SIGINT/SIGTERM).
    #[arg(long)]
    duration_s: Option<f64>,
}

fn parse_fail_safe(s: &str) -> Result<FailSafeAction, String> {
    let bad = || format!("`{s}`: expected `trip`, `derate:<0..1>` or `hold:<ms>`");
    match s.split_once(':') {
        None if s == "trip" => Ok(FailSafeAction::Trip),
        Some(("derate", f)) => f
            .parse::<f64>()
            .map(FailSafeAction::Derate)
            .map_err(|_| bad()),
        Some(("hold", ms)) => ms
            .parse::<u64>()
            .map(|ms| FailSafeAction::HoldLast {
                max_hold: Duration::from_millis(ms),
            })
            .map_err(|_| bad()),
        _ => Err(bad()),
    }
}

struct Counts {
    updates: u64,
    transitions: u64,
    fresh: u64,
    invalid: u64,
    stale: u64,
    no_estimator: u64,
    max_level: Option<ProtectionLevel>,
}

/// `t_c=… sigma_c=… t_upper_c=…`.
fn fmt_t(d: &Decision) -> String {
    let f = |v: Option<f64>| v.map_or_else(|| "none".to_string(), |t| format!("{t:.2}"));
    format!(
        "t_c={} sigma_c={} t_upper_c={}",
        f(d.t_c),
        f(d.uncertainty_c),
        f(d.t_upper_c)
    )
}

fn main() -> std::process::ExitCode {
    let args = Args::parse();
    match run(&args) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("protection: {e}");
            std::process::ExitCode::from(2)
        }
    }
}

fn run(args: &Args) -> Result<(), Box<dyn std::error::Error>> {
    // iceoryx2's console logger would interleave warnings with the output lines.
    iceoryx2::prelude::set_log_level_from_env_or(iceoryx2::prelude::LogLevel::Error);
    let mut protection = Protection::new(ProtectionConfig {
        warn_c: args.warn_c,
        derate_c: args.derate_c,
        trip_c: args.trip_c,
        hysteresis_c: args.hysteresis_c,
        min_derate_factor: args.min_factor,
        fail_safe: args.fail_safe,
        uncertainty_margin_sigmas: args.margin_sigmas,
        max_uncertainty_c: args.max_uncertainty_c,
    })?;
    let config = ClientConfig {
        namespace: args.namespace.clone(),
        max_age: Duration::from_millis(args.max_age_ms),
        ..ClientConfig::default()
    };
    let mut client = Client::connect(args.drive, &config)?;

    let stop = Arc::new(AtomicBool::new(false));
    signal_hook::flag::register(signal_hook::consts::SIGINT, Arc::clone(&stop))?;
    signal_hook::flag::register(signal_hook::consts::SIGTERM, Arc::clone(&stop))?;

    let start = Instant::now();
    let end = args.duration_s.map(Duration::from_secs_f64);
    let print_every = Duration::from_millis(args.print_every_ms);
    let mut next_print = start;
    let mut next_cycle = start;
    let mut counts = Counts {
        updates: 0,
        transitions: 0,
        fresh: 0,
        invalid: 0,
        stale: 0,
        no_estimator: 0,
        max_level: None,
    };
    let stdout = std::io::stdout();
    let drive = args.drive;

    while !stop.load(Ordering::Relaxed) && end.is_none_or(|e| start.elapsed() < e) {
        let reading = match args.period_us {
            Some(us) => {
                // Absolute deadlines: the cycle does not drift with the work done in it.
                next_cycle += Duration::from_micros(us.max(1));
                let now = Instant::now();
                if next_cycle > now {
                    std::thread::sleep(next_cycle - now);
                } else {
                    next_cycle = now;
                }
                client.latest()
            }
            None => client.wait_next(Duration::from_millis(50)),
        };
        let decision = protection.update(&reading);
        counts.updates += 1;
        match reading {
            Reading::Fresh(_) => counts.fresh += 1,
            Reading::Invalid(_) => counts.invalid += 1,
            Reading::Stale { .. } => counts.stale += 1,
            Reading::NoEstimator => counts.no_estimator += 1,
        }
        if decision.level != ProtectionLevel::FailSafe {
            counts.max_level = counts.max_level.max(Some(decision.level));
        }
        let mut out = stdout.lock();
        if let Some(t) = decision.transition {
            counts.transitions += 1;
            writeln!(
                out,
                "PROTECTION t_ns={} drive={drive} from={} level={} factor={:.3} {} reason={}",
                monotonic_now_ns(),
                t.from,
                decision.level,
                decision.derate_factor,
                fmt_t(&decision),
                t.reason
            )?;
            out.flush()?;
        }
        if !print_every.is_zero() && Instant::now() >= next_print {
            next_print += print_every;
            writeln!(
                out,
                "STATE t_ns={} drive={drive} level={} factor={:.3} {} reading={} flags={}",
                monotonic_now_ns(),
                decision.level,
                decision.derate_factor,
                fmt_t(&decision),
                reading.kind(),
                reading
                    .estimate()
                    .map_or_else(|| "none".to_string(), |e| FlagNames(e.flags).to_string())
            )?;
            out.flush()?;
        }
    }
    let max_level = counts.max_level.map_or("none", |l| l.name());
    let mut out = stdout.lock();
    writeln!(
        out,
        "SUMMARY drive={drive} updates={} transitions={} fresh={} invalid={} stale={} \
         no_estimator={} max_level={max_level}",
        counts.updates,
        counts.transitions,
        counts.fresh,
        counts.invalid,
        counts.stale,
        counts.no_estimator
    )?;
    out.flush()?;
    Ok(())
}
