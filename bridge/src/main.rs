//! `pmtemp-bridge run | watch | router`.

use clap::{Parser, Subcommand};
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;
use zenoh::Wait;

#[derive(Parser)]
#[command(
    name = "pmtemp-bridge",
    about = "pmtemp magnet temperatures of a cabinet on Zenoh"
)]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Forward one cabinet's estimates, status and alarms to Zenoh.
    Run {
        /// `bridge.toml` (every key documented in bridge/assets/bridge.toml).
        #[arg(long)]
        config: PathBuf,
        /// Check the configuration and exit.
        #[arg(long)]
        check: bool,
    },
    /// Every drive the Zenoh network knows, one line per drive; alarms as they arrive.
    Watch {
        /// Zenoh endpoint (router) to connect to, e.g. tcp/10.0.0.1:7447; repeatable.
        #[arg(long = "zenoh", required = true)]
        endpoints: Vec<String>,
        /// Key expression to follow.
        #[arg(long, default_value = "pmtemp/**")]
        key: String,
        #[arg(long, default_value_t = 1000)]
        interval_ms: u64,
        /// Plain lines even on a terminal.
        #[arg(long)]
        plain: bool,
        /// Exit after this many seconds (prints a SUMMARY line).
        #[arg(long)]
        duration_s: Option<f64>,
        /// Zenoh configuration file (JSON5): TLS, credentials.
        #[arg(long)]
        zenoh_config: Option<PathBuf>,
        /// SCHED_FIFO priority (1..=99) for the watcher and its Zenoh threads.
        #[arg(long)]
        rt_priority: Option<u8>,
    },
    /// A Zenoh router (for a plant without zenohd, and for tests).
    Router {
        /// Endpoint to listen on, e.g. tcp/0.0.0.0:7447; repeatable.
        #[arg(long, required = true)]
        listen: Vec<String>,
        /// Zenoh configuration file (JSON5): TLS, access control.
        #[arg(long)]
        zenoh_config: Option<PathBuf>,
        /// SCHED_FIFO priority (1..=99) for the router's threads.
        #[arg(long)]
        rt_priority: Option<u8>,
    },
}

fn init_logging() {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info,zenoh=warn"));
    tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_ansi(false)
        .init();
}

fn stop_flag() -> anyhow::Result<Arc<AtomicBool>> {
    let stop = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGTERM, signal_hook::consts::SIGINT] {
        signal_hook::flag::register(sig, Arc::clone(&stop))?;
    }
    Ok(stop)
}

fn main() {
    let cli = Cli::parse();
    init_logging();
    if let Err(e) = run(cli) {
        eprintln!("pmtemp-bridge: {e:#}");
        std::process::exit(1);
    }
}

fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.cmd {
        Cmd::Run { config, check } => {
            let cfg = pmtemp_bridge::config::BridgeConfig::load(&config)?;
            if check {
                println!("{}: ok", config.display());
                return Ok(());
            }
            let stop = stop_flag()?;
            let stats = pmtemp_bridge::bridge::run(&cfg, &stop)?;
            tracing::info!(?stats, "bridge stopped");
            Ok(())
        }
        Cmd::Watch {
            endpoints,
            key,
            interval_ms,
            plain,
            duration_s,
            zenoh_config,
            rt_priority,
        } => {
            pmtemp_bridge::rt::sched_fifo_or_warn(rt_priority, "watch");
            let stop = stop_flag()?;
            let opts = pmtemp_bridge::watch::WatchOptions {
                endpoints,
                key,
                interval: Duration::from_millis(interval_ms.max(10)),
                plain,
                duration: duration_s.map(Duration::from_secs_f64),
                zenoh_config,
            };
            pmtemp_bridge::watch::run(&opts, &stop)
        }
        Cmd::Router {
            listen,
            zenoh_config,
            rt_priority,
        } => {
            pmtemp_bridge::rt::sched_fifo_or_warn(rt_priority, "router");
            let stop = stop_flag()?;
            let cfg = pmtemp_bridge::zconf::session_config(
                "router",
                &[],
                &listen,
                zenoh_config.as_deref(),
            )?;
            let session = zenoh::open(cfg)
                .wait()
                .map_err(|e| anyhow::anyhow!("cannot start the Zenoh router on {listen:?}: {e}"))?;
            tracing::info!("router listening on {listen:?}");
            println!("ROUTER listening={}", listen.join(","));
            while !stop.load(Ordering::Relaxed) {
                std::thread::sleep(Duration::from_millis(50));
            }
            let _ = session.close().wait();
            Ok(())
        }
    }
}
