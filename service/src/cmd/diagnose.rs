//! `pmtemp diagnose`: the residual of a calibrated model traced to an effect the model
//! lacks and added to it; the work is [`crate::workflow::diagnose`], the summary and
//! report [`crate::report::diagnosis`].

use std::path::PathBuf;

use crate::report::diagnosis::{summary_json, summary_text, write_report};
use crate::workflow::diagnose::{self, DiagnoseOutcome, DiagnoseRequest};
use crate::workflow::input::InputArgs;

#[derive(Debug, clap::Args)]
#[command(arg_required_else_help = true)]
pub struct Args {
    /// Table file to diagnose (from `pmtemp calibrate` or an earlier diagnose), or
    /// `builtin`.
    #[arg(long)]
    pub tables: String,
    /// Recordings with the magnet thermocouple `t_magnet_c` and any other channels
    /// (.csv or .pmrec). Every channel is tried as the cause of the residual.
    #[arg(long, num_args = 1.., required = true)]
    pub data: Vec<PathBuf>,
    /// Table file to write: the extended model, or a copy of the input without an effect.
    #[arg(long)]
    pub out: PathBuf,
    /// Directory for the report: Markdown plus SVG figures.
    #[arg(long)]
    pub report: Option<PathBuf>,
    /// Print the result as JSON instead of text.
    #[arg(long)]
    pub json: bool,
    /// Recordings never fitted: scored with the input model and with the output model.
    #[arg(long, num_args = 1..)]
    pub holdout: Vec<PathBuf>,
    #[command(flatten)]
    pub input: InputArgs,
    /// Override a diagnosis threshold, e.g. `--option folds=4` (repeatable; keys:
    /// folds, min_segments, max_p_value, min_abs_t, min_rms_reduction,
    /// min_improvement_c, physical_preference).
    #[arg(long = "option", value_name = "KEY=VALUE")]
    pub option: Vec<String>,
    /// No progress bars.
    #[arg(long)]
    pub quiet: bool,
}
pub fn run(args: Args) -> anyhow::Result<()> {
    let req = DiagnoseRequest {
        tables: args.tables,
        data: args.data,
        out: args.out,
        report: args.report,
        holdout: args.holdout,
        input: args.input,
        option: args.option,
        quiet: args.quiet || args.json,
    };
    let DiagnoseOutcome {
        diagnosis: d,
        holdouts,
        counts,
    } = diagnose::diagnose(&req)?;
    if args.json {
        let mut summary = summary_json(&d, &holdouts, &req);
        if let Some(o) = summary.as_object_mut() {
            o.insert("input_rows".into(), serde_json::to_value(&counts)?);
        }
        println!("{}", serde_json::to_string_pretty(&summary)?);
    } else {
        print!("{}", summary_text(&d, &holdouts));
        print!("{}", counts.text("dropped from their segments"));
        println!("wrote {}", req.out.display());
    }
    if let Some(dir) = &req.report {
        let index = write_report(dir, &d, &holdouts, &req)?;
        if !args.json {
            println!("report: {}", index.display());
        }
    }
    Ok(())
}
