//! One offline run of the daemon's estimator over a recording, sample by sample in
//! recording order, one output row per input row, scored by [`super::scoring`].

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use pmtemp_shared::TemperatureEstimate;
use pmtemp_tables::calibration::evaluate::{self, ErrorStats};
use pmtemp_tables::calibration::segments::{self, SegmentReport};
use pmtemp_tables::recording::Recording;
use pmtemp_tables::{CalibratedModel, Estimator};

use super::input::{InputArgs, InputCounts};
use super::scoring::{
    ContinuousScore, continuous_score, median_interval_s, scoring_steady_options,
};
use super::setup::{EstimatorSetup, aux_map, aux_names, load_tables};
use pmtemp_recording::{self as rec_io};

/// A finished offline run.
pub struct EstimateRun {
    pub estimates: Vec<TemperatureEstimate>,
    pub segments: SegmentReport,
    pub stats: Option<ErrorStats>,
    pub continuous: ContinuousScore,
}

/// Run the estimator over `rec` and score it.
pub fn run_over(
    model: &CalibratedModel,
    setup: &EstimatorSetup,
    rec: &Recording,
    data: &Path,
    region_boundary_a: f64,
) -> anyhow::Result<EstimateRun> {
    // Without a daemon config, the auxiliary channels a model extension reads are
    // taken from the recording by name (pmtemp diagnose).
    let aux = aux_names(model, setup);
    let map = aux_map(rec, &aux, data)?;
    let mut estimator = Estimator::with_aux_channels(model.clone(), setup.config.clone(), &aux)
        .with_context(|| format!("estimator with {}", setup.source))?;
    let estimates = evaluate::run_estimator(&mut estimator, rec, &map);
    let pole_pairs = model.parameters.sets[3][0].pole_pairs;
    let segments = segments::detect_segments(
        rec,
        scoring_steady_options(median_interval_s(&rec.t_s)),
        pole_pairs,
    );
    let stats = evaluate::error_stats_after(
        rec,
        &estimates,
        &segments,
        pole_pairs,
        region_boundary_a,
        evaluate::scoring_holdoff_s(&setup.config),
    );
    let continuous = continuous_score(rec, &estimates, &setup.config);
    Ok(EstimateRun {
        estimates,
        segments,
        stats,
        continuous,
    })
}

/// What `pmtemp estimate` was asked to do.
pub struct EstimateRequest {
    /// Table file, or `builtin`.
    pub tables: String,
    pub data: PathBuf,
    /// Output CSV of the estimates.
    pub out: PathBuf,
    pub pole_pairs: Option<u32>,
    pub input: InputArgs,
}

/// A finished `pmtemp estimate`: the run, and what it says about its input.
pub struct EstimateOutcome {
    /// Rows of the recording (= output rows).
    pub rows: usize,
    pub setup: EstimatorSetup,
    pub run: EstimateRun,
    pub counts: InputCounts,
    /// Output rows flagged BAD_INPUT.
    pub bad_input_samples: usize,
}

/// Read `req.data`, run the estimator over it, write the estimates CSV and score them.
pub fn estimate(req: &EstimateRequest) -> anyhow::Result<EstimateOutcome> {
    let model = load_tables(&req.tables)?;
    let setup = req.input.estimator()?;
    let pole_pairs = req
        .pole_pairs
        .unwrap_or(model.parameters.sets[3][0].pole_pairs);
    let opts = req.input.read_options(pole_pairs)?;
    let (rec, report) = rec_io::read_counting(&req.data, &opts)?;
    let mut counts = InputCounts {
        bad_value_rows: rec_io::bad_value_rows(&rec),
        ..Default::default()
    };
    counts.add_report(Some(&report));
    if rec.is_empty() {
        bail!("{}: the recording has no rows", req.data.display());
    }
    let run = run_over(
        &model,
        &setup,
        &rec,
        &req.data,
        model.parameters.region_boundary_a,
    )?;
    write_estimates(&req.out, &rec, &run.estimates, model.tables.len())?;
    let bad_input_samples = run
        .estimates
        .iter()
        .filter(|e| e.flags & pmtemp_shared::flags::BAD_INPUT != 0)
        .count();
    Ok(EstimateOutcome {
        rows: rec.len(),
        setup,
        run,
        counts,
        bad_input_samples,
    })
}

/// What happened to rows that were not ordinary samples.
pub fn input_text(counts: &InputCounts, bad_input_samples: usize) -> String {
    let mut s = counts.text("each is an output row flagged BAD_INPUT");
    if bad_input_samples > 0 {
        s.push_str(&format!(
            "{bad_input_samples} output rows flagged BAD_INPUT (bad values, or values outside the estimator's plausible range)\n"
        ));
    }
    s
}

/// One CSV row per input row.
fn write_estimates(
    path: &Path,
    rec: &Recording,
    estimates: &[TemperatureEstimate],
    tables: usize,
) -> anyhow::Result<()> {
    let file = File::create(path).with_context(|| format!("cannot create {}", path.display()))?;
    let mut w = BufWriter::with_capacity(1 << 20, file);
    let mut header = String::from("t_s,t_magnet_est_c,valid,t_magnet_raw_c");
    for k in 0..tables {
        header.push_str(&format!(",t_magnet_table{k}_c"));
    }
    header.push_str(",uncertainty_c,flags,table_in_use,parameter_set,selection_mode\n");
    let werr = |e: std::io::Error| anyhow::anyhow!("cannot write {}: {e}", path.display());
    w.write_all(header.as_bytes()).map_err(werr)?;
    let mut line = String::with_capacity(256);
    for (t, e) in rec.t_s.iter().zip(estimates) {
        use std::fmt::Write as _;
        line.clear();
        let _ = write!(
            line,
            "{},{},{},{}",
            t,
            num(e.t_magnet_filtered_c),
            u8::from(e.is_valid()),
            num(e.t_magnet_raw_c)
        );
        for k in 0..tables {
            let _ = write!(line, ",{}", num(e.t_magnet_per_table_c[k]));
        }
        let _ = writeln!(
            line,
            ",{},{},{},{},{}",
            num(e.uncertainty_c),
            e.flags,
            e.table_in_use,
            e.parameter_set,
            e.selection_mode
        );
        w.write_all(line.as_bytes()).map_err(werr)?;
    }
    w.flush().map_err(werr)?;
    Ok(())
}

/// Empty cell for NaN (what the recording reader reads back as a missing value).
fn num(v: f64) -> String {
    if v.is_finite() {
        format!("{v:.4}")
    } else {
        String::new()
    }
}
