//! Calibration from bench recordings (paper, sections 4 and 5; the maths is
//! `pmtemp_tables::calibration`), and the held-out recordings its report compares.
//!
//! Recordings are streamed through steady-segment detection chunk by chunk, so an hour
//! of 10 kHz capture is never resident in memory; only the segment averages are kept.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, bail};
use indicatif::{ProgressBar, ProgressStyle};
use pmtemp_tables::calibration::evaluate::ErrorStats;
use pmtemp_tables::calibration::options::MotorFile;
use pmtemp_tables::calibration::segments::SegmentDetector;
use pmtemp_tables::calibration::{self, Calibration, RecordingSegments, Variant};
use pmtemp_tables::recording::{Recording, names};

use super::estimate_run;
use super::input::{self, InputArgs, InputCounts, StepBars};
use super::scoring::median_interval_s;
use super::setup::EstimatorSetup;
use pmtemp_recording::{ReadOptions, RecordingReader};

/// What `pmtemp calibrate` was asked to do.
pub struct CalibrateRequest {
    pub motor: PathBuf,
    pub data: Vec<PathBuf>,
    /// Table file to write.
    pub out: PathBuf,
    /// Directory of the report, made here (the report itself is [`crate::report`]'s);
    /// held-out recordings are only estimated for it.
    pub report: Option<PathBuf>,
    pub holdout: Vec<PathBuf>,
    pub thermal_data: Vec<PathBuf>,
    pub input: InputArgs,
    /// No progress bars.
    pub quiet: bool,
}

/// A finished calibration, saved to the table file.
pub struct CalibrateOutcome {
    pub cal: Calibration,
    pub setup: EstimatorSetup,
    pub holdouts: Vec<HoldoutRun>,
    pub counts: InputCounts,
    pub rows: usize,
    /// Time of the streamed segment detection, s.
    pub detect_s: f64,
    /// Time from start to the saved table file, s.
    pub total_s: f64,
}

/// Detect, fit, identify the thermal model, save `req.out`, and estimate the held-out
/// recordings with every model variant when a report is wanted.
pub fn calibrate(req: &CalibrateRequest) -> anyhow::Result<CalibrateOutcome> {
    let started = Instant::now();
    let motor = load_motor(&req.motor)?;
    input::create_report_dir(req.report.as_deref())?;
    let setup = req.input.estimator()?;
    let opts = req.input.read_options(motor.pole_pairs)?;
    let mut segments = Vec::new();
    let mut rows = 0usize;
    let mut counts = InputCounts::default();
    for path in &req.data {
        let s = detect_file(path, &opts, &motor, req.quiet, &mut counts)?;
        rows += s.report.rows;
        segments.push(s);
    }
    let detect_s = started.elapsed().as_secs_f64();
    let mut bars = StepBars::new(req.quiet);
    let mut cal = calibration::calibrate(&motor, &segments, &mut bars)?;
    if !req.thermal_data.is_empty() {
        cal.model.thermal = Some(identify_thermal(&req.thermal_data, &opts, &mut counts)?);
    }
    cal.model
        .save(&req.out)
        .with_context(|| format!("writing the table file {}", req.out.display()))?;
    let total_s = started.elapsed().as_secs_f64();

    let mut holdouts = Vec::new();
    if req.report.is_some() {
        for path in &req.holdout {
            let rec = input::read_for_fitting(path, &opts, &mut counts)?;
            holdouts.push(HoldoutRun::evaluate(
                &path.display().to_string(),
                rec,
                &cal,
                &setup,
            )?);
        }
    }
    Ok(CalibrateOutcome {
        cal,
        setup,
        holdouts,
        counts,
        rows,
        detect_s,
        total_s,
    })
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

/// The thermal model from whole recordings (they are read into memory: at the thermal
/// pace a few kHz for tens of minutes is some million rows).
pub fn identify_thermal(
    paths: &[PathBuf],
    opts: &ReadOptions,
    counts: &mut InputCounts,
) -> anyhow::Result<pmtemp_tables::thermal::ThermalModel> {
    let mut recordings = Vec::new();
    for path in paths {
        recordings.push(input::read_for_fitting(path, opts, counts)?);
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

/// One model variant run over a held-out recording.
pub struct VariantRun {
    pub variant: Variant,
    pub stats: Option<ErrorStats>,
    /// (t_s, filtered estimate) of valid samples, thinned for plotting.
    pub series: Vec<(f64, f64)>,
}

/// A held-out recording and every variant's estimate of it.
pub struct HoldoutRun {
    pub name: String,
    /// (t_s, thermocouple), thinned for plotting.
    pub measured: Vec<(f64, f64)>,
    pub runs: Vec<VariantRun>,
}

/// Points kept per plotted series.
const PLOT_POINTS: usize = 1500;

fn thin<T: Copy>(v: &[T]) -> Vec<T> {
    let step = (v.len() / PLOT_POINTS).max(1);
    v.iter().step_by(step).copied().collect()
}

impl HoldoutRun {
    /// Estimate `rec` with every variant of `cal`.
    pub fn evaluate(
        name: &str,
        rec: Recording,
        cal: &Calibration,
        setup: &EstimatorSetup,
    ) -> anyhow::Result<Self> {
        let t_magnet = rec.t_magnet_c.clone().with_context(|| {
            format!(
                "held-out recording {name} has no t_magnet_c: the report compares estimates with it"
            )
        })?;
        let measured: Vec<(f64, f64)> = thin(
            &rec.t_s
                .iter()
                .zip(&t_magnet)
                .map(|(t, m)| (*t, *m))
                .collect::<Vec<_>>(),
        );
        let mut runs = Vec::new();
        for variant in Variant::ALL {
            let model = cal.variant(variant)?;
            let run = estimate_run::run_over(
                &model,
                setup,
                &rec,
                Path::new(name),
                cal.fitted_sets.region_boundary_a,
            )?;
            let valid: Vec<(f64, f64)> = rec
                .t_s
                .iter()
                .zip(&run.estimates)
                .filter(|(_, e)| e.is_valid())
                .map(|(t, e)| (*t, e.t_magnet_filtered_c))
                .collect();
            runs.push(VariantRun {
                variant,
                stats: run.stats,
                series: thin(&valid),
            });
        }
        Ok(HoldoutRun {
            name: name.to_string(),
            measured,
            runs,
        })
    }
}
