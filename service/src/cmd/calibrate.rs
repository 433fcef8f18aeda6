//! `pmtemp calibrate`: bench recordings with a magnet thermocouple to a table file; the
//! work is [`crate::workflow::calibrate`], the summary and report [`crate::report`].

use std::path::PathBuf;

use crate::report;
use crate::workflow::calibrate::{self, CalibrateOutcome, CalibrateRequest};
use crate::workflow::input::InputArgs;

#[derive(Debug, clap::Args)]
#[command(arg_required_else_help = true)]
pub struct Args {
    /// Motor file (TOML): pole pairs, T0, design parameters with bounds, calibration
    /// options. `service/assets/default-motor.toml` documents every key.
    #[arg(long)]
    pub motor: PathBuf,
    /// Bench recordings (.csv or .pmrec) with the magnet thermocouple `t_magnet_c`.
    #[arg(long, num_args = 1.., required = true)]
    pub data: Vec<PathBuf>,
    /// Table file to write.
    #[arg(long)]
    pub out: PathBuf,
    /// Directory for the report: Markdown plus SVG figures.
    #[arg(long)]
    pub report: Option<PathBuf>,
    /// Held-out recordings for the report: estimated with every model variant and
    /// compared with their thermocouple, never calibrated from.
    #[arg(long, num_args = 1..)]
    pub holdout: Vec<PathBuf>,
    /// Recordings with magnet, winding and coolant thermocouples (`t_magnet_c`,
    /// `t_winding_c`, `t_coolant_c`) under varied load, tens of minutes long, at the
    /// real thermal pace: the lumped thermal model the estimator fuses with is
    /// identified from them and stored in the table file.
    #[arg(long, num_args = 1..)]
    pub thermal_data: Vec<PathBuf>,
    #[command(flatten)]
    pub input: InputArgs,
    /// Print the summary as JSON instead of text.
    #[arg(long)]
    pub json: bool,
    /// No progress bars.
    #[arg(long)]
    pub quiet: bool,
}
pub fn run(args: Args) -> anyhow::Result<()> {
    let req = CalibrateRequest {
        motor: args.motor,
        data: args.data,
        out: args.out,
        report: args.report,
        holdout: args.holdout,
        thermal_data: args.thermal_data,
        input: args.input,
        quiet: args.quiet,
    };
    let CalibrateOutcome {
        cal,
        setup,
        holdouts,
        counts,
        rows,
        detect_s,
        total_s,
    } = calibrate::calibrate(&req)?;
    if !req.thermal_data.is_empty()
        && !args.json
        && let Some(thermal) = &cal.model.thermal
    {
        print_thermal(thermal);
    }
    if req.report.is_none() && !req.holdout.is_empty() {
        eprintln!("note: --holdout recordings are only used by the report; add --report DIR");
    }
    if args.json {
        let mut summary = report::summary_json(&cal, &holdouts, rows, total_s);
        if let Some(o) = summary.as_object_mut() {
            o.insert("input_rows".into(), serde_json::to_value(&counts)?);
        }
        println!("{}", serde_json::to_string_pretty(&summary)?);
    } else {
        print!("{}", report::summary_text(&cal));
        print!("{}", counts.text("dropped from their segments"));
        println!(
            "calibrated from {rows} rows in {total_s:.1} s ({:.0} rows/s in detection); wrote {}",
            rows as f64 / detect_s.max(1e-9),
            req.out.display()
        );
    }
    if let Some(dir) = &req.report {
        let index = report::write_report(dir, &cal, &holdouts, &setup)?;
        if !args.json {
            println!("report: {}", index.display());
        }
    }
    Ok(())
}

fn print_thermal(t: &pmtemp_tables::thermal::ThermalModel) {
    let runs = |v: &[(f64, f64)]| {
        v.iter()
            .map(|(h, e)| format!("{h:.0} s: {e:.2} °C"))
            .collect::<Vec<_>>()
            .join(", ")
    };
    println!(
        "thermal model from {} blocks of {} s: magnet free-run RMS {}; winding {}; prediction noise {:.2e} K²/s (magnet), {:.2e} K²/s (winding)",
        t.fit.blocks,
        t.fit.block_s,
        runs(&t.fit.magnet_free_run_rms_c),
        runs(&t.fit.winding_free_run_rms_c),
        t.magnet_process_noise_k2_per_s,
        t.winding_process_noise_k2_per_s
    );
}
