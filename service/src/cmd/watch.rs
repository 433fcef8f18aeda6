//! `pmtemp watch`: live terminal view of the estimates and status of one or more drives;
//! the reading and rendering are [`crate::watch`].

use pmtemp_shared::DEFAULT_NAMESPACE;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// iceoryx2 namespace the daemon uses.
    #[arg(long, default_value = DEFAULT_NAMESPACE)]
    pub namespace: String,
    /// Drive to show; repeat for several (`--drive 0 --drive 1`).
    #[arg(long = "drive", default_values_t = [0u32])]
    pub drives: Vec<u32>,
    /// Redraw period.
    #[arg(long, default_value_t = 200)]
    pub interval_ms: u64,
    /// Estimates older than this are shown as STALE.
    #[arg(long, default_value_t = 500)]
    pub max_age_ms: u64,
    /// Print one snapshot and exit; fails (exit 1) if a drive sent no estimate within
    /// `--wait-ms`.
    #[arg(long)]
    pub once: bool,
    /// With `--once`: how long to wait for the first estimate and status of every drive.
    #[arg(long, default_value_t = 2000)]
    pub wait_ms: u64,
    /// Plain lines even when stdout is a terminal.
    #[arg(long)]
    pub plain: bool,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    crate::watch::run(&crate::watch::Options {
        namespace: args.namespace,
        drives: args.drives,
        interval_ms: args.interval_ms,
        max_age_ms: args.max_age_ms,
        once: args.once,
        wait_ms: args.wait_ms,
        plain: args.plain,
    })
}
