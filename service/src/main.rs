//! `pmtemp`: magnet temperature estimation for PM synchronous motor drives.

use clap::{Parser, Subcommand};
use pmtemp_service::cmd;

#[derive(Debug, Parser)]
#[command(
    name = "pmtemp",
    version,
    about = "Magnet temperature estimation for PM synchronous motor drives"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Run producer, daemon and protection client on a simulated drive (built-in tables).
    Demo(cmd::demo::Args),
    /// Generate a bench recording from a scenario file with the plant simulator.
    Simulate(cmd::simulate::Args),
    /// Convert recordings between CSV and the binary capture format.
    Convert(cmd::convert::Args),
    /// Derive parameters and voltage-error tables from bench recordings.
    Calibrate(cmd::calibrate::Args),
    /// Run the estimator offline over a recording, sample by sample.
    Estimate(cmd::estimate::Args),
    /// Find the residual of a model, trace it to a missing effect and add it.
    Diagnose(cmd::diagnose::Args),
    /// Publish inverter samples (live simulation or replay) into shared memory.
    Produce(cmd::produce::Args),
    /// The estimator daemon.
    Serve(cmd::serve::Args),
    /// Live terminal view of estimates and status.
    Watch(cmd::watch::Args),
    /// Latency load test of producer, daemon and subscriber as separate processes.
    Loadtest(cmd::loadtest::Args),
    /// Family of machines: write a machine's bench, score its estimates, report.
    Family(cmd::family::Args),
}

fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Demo(a) => cmd::demo::run(a),
        Command::Simulate(a) => cmd::simulate::run(a),
        Command::Convert(a) => cmd::convert::run(a),
        Command::Calibrate(a) => cmd::calibrate::run(a),
        Command::Estimate(a) => cmd::estimate::run(a),
        Command::Diagnose(a) => cmd::diagnose::run(a),
        Command::Produce(a) => cmd::produce::run(a),
        Command::Serve(a) => cmd::serve::run(a),
        Command::Watch(a) => cmd::watch::run(a),
        Command::Loadtest(a) => cmd::loadtest::run(a),
        Command::Family(a) => cmd::family::run(a),
    };
    match result {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
