//! `pmtemp serve`: the estimator daemon (see [`crate::daemon`]).

use std::path::PathBuf;

use anyhow::Context;

use crate::daemon::{self, config::Config, logging};
use crate::transport::Transport;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Configuration file (TOML; a commented example is service/assets/pmtemp.toml).
    #[arg(long, short, default_value = "/etc/pmtemp/pmtemp.toml")]
    pub config: PathBuf,
    /// Only check the configuration and the tables, then exit (0 if they are fine).
    #[arg(long)]
    pub check: bool,
    /// Transport of samples and estimates: iceoryx2 shared memory, or Unix domain
    /// sockets (the load test's baseline; producer and subscribers must use the same).
    /// Status stays on iceoryx2 either way.
    #[arg(long, value_enum, default_value_t = Transport::Iceoryx2)]
    pub transport: Transport,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    // The level is known only after parsing; parse errors are still reported (anyhow).
    let level = Config::load(&args.config)
        .map(|c| c.log_level)
        .unwrap_or_default();
    let log = logging::init(level.as_str());
    crate::ipc::init_iceoryx2_logging();
    if args.check {
        let config = Config::load(&args.config)?;
        let drives = daemon::config::load_drives(&config, &args.config)?;
        for d in &drives {
            println!(
                "drive {}: tables {} (motor {}), decimation {}, staleness {} ms, predicts \
                 across pauses up to {} s",
                d.config.id,
                d.table_label,
                d.motor_id,
                d.decimation,
                d.staleness_timeout_ms,
                d.max_pause_prediction_s
            );
        }
        println!("{}: OK", args.config.display());
        return Ok(());
    }
    let signals = daemon::Signals::install()?;
    daemon::run_with_transport(&args.config, &log, &signals, args.transport)
        .with_context(|| format!("pmtemp serve --config {}", args.config.display()))
}
