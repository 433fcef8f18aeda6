//! `pmtemp demo`: the whole pipeline on one machine, as separate processes; the
//! orchestration and what makes it pass are [`crate::demo`].

use std::path::PathBuf;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Simulation scenario the producer runs (built-in name or TOML file).
    #[arg(long, default_value = "demo-heatup")]
    pub scenario: String,
    /// Protection thresholds (°C) given to the example protection client.
    #[arg(long, default_value_t = 90.0)]
    pub warn_c: f64,
    #[arg(long, default_value_t = 100.0)]
    pub derate_c: f64,
    #[arg(long, default_value_t = 110.0)]
    pub trip_c: f64,
    /// The protection client judges estimate + this many one-sigma uncertainties (the
    /// client library's default, `ProtectionConfig::DEFAULT_UNCERTAINTY_MARGIN_SIGMAS`).
    #[arg(long, default_value_t = 2.0)]
    pub margin_sigmas: f64,
    /// The protection client fails safe above this one-sigma uncertainty, °C (the client
    /// library's default, `ProtectionConfig::DEFAULT_MAX_UNCERTAINTY_C`; the estimator
    /// itself stops flagging `VALID` above its `max_valid_uncertainty_c`, 2 °C by default).
    #[arg(long, default_value_t = 5.0)]
    pub max_uncertainty_c: f64,
    /// Seconds between printed lines.
    #[arg(long, default_value_t = 1.0)]
    pub print_every: f64,
    /// Stop after this many seconds of samples (default: the whole scenario, or 3 s
    /// after the protection trips).
    #[arg(long)]
    pub duration: Option<f64>,
    /// The example protection client binary (default: next to this binary, under
    /// `examples/`, built with cargo if missing).
    #[arg(long)]
    pub protection_bin: Option<PathBuf>,
    /// Keep the temporary directory with the configuration and the children's logs.
    #[arg(long)]
    pub keep_logs: bool,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    crate::demo::run(&crate::demo::Options {
        scenario: args.scenario,
        warn_c: args.warn_c,
        derate_c: args.derate_c,
        trip_c: args.trip_c,
        margin_sigmas: args.margin_sigmas,
        max_uncertainty_c: args.max_uncertainty_c,
        print_every: args.print_every,
        duration: args.duration,
        protection_bin: args.protection_bin,
        keep_logs: args.keep_logs,
    })
}
