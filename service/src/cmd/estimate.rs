//! `pmtemp estimate`: the daemon's estimator ([`pmtemp_tables::Estimator`]) run offline
//! over a recording, sample by sample in recording order, one output row per input row.
//!
//! The run is [`crate::workflow::estimate_run`], its scores and their JSON keys
//! [`crate::workflow::scoring`]; this module parses the arguments and prints.

use std::path::PathBuf;

use crate::workflow::estimate_run::{self, EstimateOutcome, EstimateRequest, input_text};
use crate::workflow::input::InputArgs;
use crate::workflow::scoring::{continuous_text, stats_text};

#[derive(Debug, clap::Args)]
#[command(arg_required_else_help = true)]
pub struct Args {
    /// Table file from `pmtemp calibrate`, or `builtin` for the compiled-in tables.
    #[arg(long)]
    pub tables: String,
    /// Recording to estimate over (.csv, .parquet, .mf4 or .pmrec).
    #[arg(long)]
    pub data: PathBuf,
    /// Output CSV: `t_s,t_magnet_est_c,valid`, then the other fields of each estimate.
    #[arg(long)]
    pub out: PathBuf,
    /// Print the error summary as JSON instead of text.
    #[arg(long)]
    pub json: bool,
    /// Pole pairs for recordings that give `speed_rpm` (default: the tables' pole pairs).
    #[arg(long)]
    pub pole_pairs: Option<u32>,
    #[command(flatten)]
    pub input: InputArgs,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let json = args.json;
    let req = EstimateRequest {
        tables: args.tables,
        data: args.data,
        out: args.out,
        pole_pairs: args.pole_pairs,
        input: args.input,
    };
    let EstimateOutcome {
        rows,
        setup,
        run,
        counts,
        bad_input_samples,
    } = estimate_run::estimate(&req)?;
    let input_rows = serde_json::json!({
        "bad_value_rows": counts.bad_value_rows,
        "skipped_rows": counts.skipped_rows,
        "first_skipped": counts.first_skipped,
        "bad_input_samples": bad_input_samples,
    });
    match (&run.stats, json) {
        (Some(stats), true) => {
            let summary = serde_json::json!({
                "data": req.data.display().to_string(),
                "tables": req.tables,
                "rows": rows,
                "estimator": setup.source,
                "steady_segments": run.segments.segments.len(),
                "stats": stats,
                "continuous": run.continuous,
                "input_rows": input_rows,
            });
            println!("{}", serde_json::to_string_pretty(&summary)?);
        }
        (None, true) => {
            let summary = serde_json::json!({
                "data": req.data.display().to_string(),
                "rows": rows,
                "stats": null,
                "continuous": run.continuous,
                "input_rows": input_rows,
                "note": "no t_magnet_c in the recording: nothing to compare with",
            });
            println!("{}", serde_json::to_string_pretty(&summary)?);
        }
        (Some(stats), false) => {
            println!(
                "{} rows, {} steady segments; estimates written to {} (settings: {})",
                rows,
                run.segments.segments.len(),
                req.out.display(),
                setup.source
            );
            print!("{}", stats_text(stats));
            print!("{}", continuous_text(&run.continuous));
            print!("{}", input_text(&counts, bad_input_samples));
        }
        (None, false) => {
            println!(
                "{} rows; estimates written to {}; no t_magnet_c in the recording, so no error statistics",
                rows,
                req.out.display()
            );
            print!("{}", continuous_text(&run.continuous));
            print!("{}", input_text(&counts, bad_input_samples));
        }
    }
    Ok(())
}
