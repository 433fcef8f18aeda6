//! `pmtemp calibrate`: bench recordings with a magnet thermocouple to a table file
//! (paper, sections 4 and 5; the maths is `pmtemp_tables::calibration`).
//!
//! Recordings are streamed through steady-segment detection chunk by chunk, so an hour
//! of 10 kHz capture is never resident in memory; only the segment averages are kept.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, bail};
use indicatif::{ProgressBar, ProgressStyle};
use pmtemp_tables::calibration::options::MotorFile;
use pmtemp_tables::calibration::segments::SegmentDetector;
use pmtemp_tables::calibration::{self, Calibration, RecordingSegments};
use pmtemp_tables::recording::names;

use super::common_input::{self, InputArgs, InputCounts, StepBars};
use crate::report;
use pmtemp_recording::{ReadOptions, RecordingReader};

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

/// Reads and checks a motor file; errors name the file, and the key (with its line for
/// syntax and type errors).
pub fn load_motor(path: &Path) -> anyhow::Result<MotorFile> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("cannot read motor file {}", path.display()))?;
    let motor: MotorFile =
        toml::from_str(&text).map_err(|e| anyhow::anyhow!("motor file {}: {e}", path.display()))?;
    motor
        .validate()
        .map_err(|e| anyhow::anyhow!("motor file {}: {e}", path.display()))?;
    Ok(motor)
}

/// Rows per chunk of streamed detection.
const CHUNK_ROWS: usize = 1 << 18;

fn bar(quiet: bool, message: String) -> ProgressBar {
    if quiet {
        return ProgressBar::hidden();
    }
    let pb = ProgressBar::new_spinner();
    pb.set_style(
        ProgressStyle::with_template("{spinner} {msg} {human_pos} rows ({per_sec}, {elapsed})")
            .unwrap_or_else(|_| ProgressStyle::default_spinner()),
    );
    pb.set_message(message);
    pb
}

/// Stream one recording file through steady-segment detection.
pub fn detect_file(
    path: &Path,
    opts: &ReadOptions,
    motor: &MotorFile,
    quiet: bool,
    counts: &mut InputCounts,
) -> anyhow::Result<RecordingSegments> {
    let mut reader = RecordingReader::open(path, opts)?;
    let columns = reader.channel_names();
    if !columns.iter().any(|c| c == names::T_MAGNET_C) {
        bail!(calibration::CalibrationError::NoThermocouple {
            recording: path.display().to_string()
        });
    }
    let pb = bar(quiet, format!("steady segments in {}", path.display()));
    let mut detector: Option<SegmentDetector> = None;
    while let Some(mut chunk) = reader.next_chunk(CHUNK_ROWS)? {
        pb.inc(chunk.len() as u64);
        // A sample without usable values leaves its segment one row shorter.
        counts.bad_value_rows += pmtemp_recording::drop_bad_value_rows(&mut chunk);
        if chunk.is_empty() {
            continue;
        }
        if detector.is_none() {
            let dt = median_interval_s(&chunk.t_s);
            let steady = &motor.calibration.steady;
            if dt >= steady.gap_s {
                bail!(
                    "{}: samples are {dt} s apart, not less than calibration.steady.gap_s = {} s, so every row would be a gap between recordings; set gap_s to a few sample intervals (e.g. {}) in the motor file",
                    path.display(),
                    steady.gap_s,
                    3.0 * dt
                );
            }
        }
        let d = detector.get_or_insert_with(|| {
            SegmentDetector::new(&chunk, motor.calibration.steady, motor.pole_pairs)
        });
        d.push(&chunk);
    }
    counts.add_report(reader.report());
    pb.finish_and_clear();
    let Some(d) = detector else {
        bail!("{}: the recording has no rows", path.display());
    };
    Ok(RecordingSegments {
        name: path.display().to_string(),
        report: d.finish(),
    })
}

/// Median step of the first rows of `t_s` (0 for fewer than two rows).
pub fn median_interval_s(t_s: &[f64]) -> f64 {
    let mut d: Vec<f64> = t_s.windows(2).take(1000).map(|w| w[1] - w[0]).collect();
    if d.is_empty() {
        return 0.0;
    }
    d.sort_by(f64::total_cmp);
    d[d.len() / 2]
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let started = Instant::now();
    let motor = load_motor(&args.motor)?;
    common_input::create_report_dir(args.report.as_deref())?;
    let setup = args.input.estimator()?;
    let opts = args.input.read_options(motor.pole_pairs)?;
    let mut segments = Vec::new();
    let mut rows = 0usize;
    let mut counts = InputCounts::default();
    for path in &args.data {
        let s = detect_file(path, &opts, &motor, args.quiet, &mut counts)?;
        rows += s.report.rows;
        segments.push(s);
    }
    let detect_s = started.elapsed().as_secs_f64();
    let mut bars = StepBars::new(args.quiet);
    let mut cal = calibration::calibrate(&motor, &segments, &mut bars)?;
    if !args.thermal_data.is_empty() {
        let thermal = identify_thermal(&args.thermal_data, &opts, &mut counts)?;
        if !args.json {
            print_thermal(&thermal);
        }
        cal.model.thermal = Some(thermal);
    }
    cal.model
        .save(&args.out)
        .with_context(|| format!("writing the table file {}", args.out.display()))?;
    let total_s = started.elapsed().as_secs_f64();

    let mut holdouts = Vec::new();
    if args.report.is_some() {
        for path in &args.holdout {
            let rec = common_input::read_for_fitting(path, &opts, &mut counts)?;
            holdouts.push(report::HoldoutRun::evaluate(
                &path.display().to_string(),
                rec,
                &cal,
                &setup,
            )?);
        }
    } else if !args.holdout.is_empty() {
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
            args.out.display()
        );
    }
    if let Some(dir) = &args.report {
        let index = report::write_report(dir, &cal, &holdouts, &setup)?;
        if !args.json {
            println!("report: {}", index.display());
        }
    }
    Ok(())
}

/// The thermal model from whole recordings (they are read into memory: at the thermal
/// pace a few kHz for tens of minutes is some million rows).
pub fn identify_thermal(
    paths: &[PathBuf],
    opts: &ReadOptions,
    counts: &mut InputCounts,
) -> anyhow::Result<pmtemp_tables::thermal::ThermalModel> {
    let mut recordings = Vec::new();
    for path in paths {
        recordings.push(common_input::read_for_fitting(path, opts, counts)?);
    }
    let refs: Vec<_> = recordings.iter().collect();
    pmtemp_tables::thermal::identify(&refs, &Default::default()).with_context(|| {
        format!(
            "identifying the thermal model from {}",
            paths
                .iter()
                .map(|p| p.display().to_string())
                .collect::<Vec<_>>()
                .join(", ")
        )
    })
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

/// Calibration from files, for tests and scripts that want the result in memory.
pub fn calibrate_files(
    motor: &MotorFile,
    data: &[PathBuf],
    opts: &ReadOptions,
) -> anyhow::Result<Calibration> {
    let mut segments = Vec::new();
    for path in data {
        segments.push(detect_file(
            path,
            opts,
            motor,
            true,
            &mut InputCounts::default(),
        )?);
    }
    Ok(calibration::calibrate(
        motor,
        &segments,
        &mut calibration::NoProgress,
    )?)
}
