//! Diagnosis of a calibrated model (the maths: `pmtemp_tables::diagnosis`): the
//! residual on recordings with a magnet thermocouple, traced to an effect the model
//! lacks, added to the model, with the error before and after on held-out data.
//!
//! * `out` is always written. With an effect it is the input model plus the new
//!   extension terms (table file format 2). Without a significant effect it is the
//!   input model unchanged: a byte-for-byte copy of `tables` (the built-in tables are
//!   saved as they are).
//! * "Before" and "after" are the real estimator, sample by sample after its filter,
//!   over the steady rows of held-out time blocks of the `data` recordings: the
//!   "after" model of a block was fitted without that block. `holdout` recordings are
//!   never fitted; they are scored with the input model and with the final one.
//! * Diagnosing the written model again finds the next effect, or none.

use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use pmtemp_shared::TemperatureEstimate;
use pmtemp_tables::calibration::evaluate::{self, ErrorStats};
use pmtemp_tables::calibration::segments::{self, SegmentReport};
use pmtemp_tables::diagnosis::{self, Diagnosis, DiagnosisInput, DiagnosisOptions};
use pmtemp_tables::recording::Recording;
use pmtemp_tables::{CalibratedModel, CreationInfo, Estimator};

use super::input::{self, InputArgs, InputCounts, StepBars};
use super::scoring::{median_interval_s, scoring_steady_options};
use super::setup::{EstimatorSetup, aux_map, aux_names, load_tables};
use pmtemp_recording::ReadOptions;

/// What `pmtemp diagnose` was asked to do.
pub struct DiagnoseRequest {
    /// Table file to diagnose, or `builtin`.
    pub tables: String,
    pub data: Vec<PathBuf>,
    /// Table file to write.
    pub out: PathBuf,
    /// Directory of the report, made here (the report itself is [`crate::report`]'s).
    pub report: Option<PathBuf>,
    pub holdout: Vec<PathBuf>,
    pub input: InputArgs,
    /// `KEY=VALUE` overrides of the diagnosis thresholds.
    pub option: Vec<String>,
    /// No progress bars.
    pub quiet: bool,
}

/// A finished diagnosis, its model written to `out`.
pub struct DiagnoseOutcome {
    pub diagnosis: Diagnosis,
    pub holdouts: Vec<HoldoutResult>,
    pub counts: InputCounts,
}

/// Diagnose, write the table file, and score the holdout recordings before and after.
pub fn diagnose(args: &DiagnoseRequest) -> anyhow::Result<DiagnoseOutcome> {
    let model = load_tables(&args.tables)?;
    let setup = args.input.estimator()?;
    let options = resolve_options(&args.option)?;
    input::create_report_dir(args.report.as_deref())?;
    let opts = args
        .input
        .read_options(model.parameters.sets[3][0].pole_pairs)?;
    let mut recs = Vec::new();
    let mut counts = input::InputCounts::default();
    for path in &args.data {
        let rec = input::read_for_fitting(path, &opts, &mut counts)?;
        if rec.is_empty() {
            bail!("{}: the recording has no rows", path.display());
        }
        let segs = detect(&rec, &model);
        recs.push((path.display().to_string(), rec, segs));
    }
    let inputs: Vec<DiagnosisInput> = recs
        .iter()
        .map(|(name, rec, segs)| DiagnosisInput {
            name,
            recording: rec,
            segments: segs,
        })
        .collect();
    let mut bars = StepBars::new(args.quiet);
    let mut d = diagnosis::diagnose(&model, &setup.config, &inputs, &options, &mut bars)
        .with_context(|| format!("diagnosing {}", args.tables))?;
    // The recordings are not needed past the diagnosis: free them before the holdouts.
    drop(inputs);
    drop(recs);

    let sigma_raised = d.sigma_updates.iter().any(|u| u.written_v > u.calibrated_v);
    if d.effect.is_some() || sigma_raised {
        let what = match &d.effect {
            Some(effect) => format!("added `{}`", effect.name),
            None => "raised the tables' sigma to their held-out error".to_string(),
        };
        d.model.created = CreationInfo::now(format!(
            "{}; pmtemp diagnose {what} from {}",
            model.created.source,
            d.recordings.join(", ")
        ));
        d.model
            .save(&args.out)
            .with_context(|| format!("writing the table file {}", args.out.display()))?;
    } else if args.tables == "builtin" {
        model
            .save(&args.out)
            .with_context(|| format!("writing the table file {}", args.out.display()))?;
    } else if Path::new(&args.tables) != args.out {
        std::fs::copy(&args.tables, &args.out).with_context(|| {
            format!(
                "copying {} to {} unchanged",
                args.tables,
                args.out.display()
            )
        })?;
    }

    let mut holdouts = Vec::new();
    for path in &args.holdout {
        holdouts.push(holdout_run(
            &model,
            &d.model,
            &setup,
            path,
            &opts,
            &mut counts,
        )?);
    }
    Ok(DiagnoseOutcome {
        diagnosis: d,
        holdouts,
        counts,
    })
}

/// Diagnosis thresholds with `--option` overrides.
pub fn resolve_options(overrides: &[String]) -> anyhow::Result<DiagnosisOptions> {
    let mut table = toml::Table::try_from(DiagnosisOptions::default())
        .context("serialising the diagnosis options")?;
    for kv in overrides {
        let over: toml::Table = kv.parse().with_context(|| {
            format!("--option {kv}: expected KEY=VALUE in TOML syntax, e.g. folds=4")
        })?;
        for (k, v) in over {
            if !table.contains_key(&k) {
                bail!(
                    "--option {kv}: `{k}` is not a diagnosis option; options are {}",
                    table.keys().cloned().collect::<Vec<_>>().join(", ")
                );
            }
            table.insert(k, v);
        }
    }
    table
        .try_into()
        .with_context(|| format!("--option {}: wrong type of value", overrides.join(" ")))
}

/// Segments as `pmtemp calibrate` and `pmtemp estimate` find them, for every recording.
pub fn detect(rec: &Recording, model: &CalibratedModel) -> SegmentReport {
    segments::detect_segments(
        rec,
        scoring_steady_options(median_interval_s(&rec.t_s)),
        model.parameters.sets[3][0].pole_pairs,
    )
}

/// Auxiliary slot names for running `model`: the daemon config's when given, else
/// the channels the model's extension reads (in the recording under those names).
/// The estimator over `rec` with `model`, scored over its steady segments.
pub fn score(
    model: &CalibratedModel,
    setup: &EstimatorSetup,
    rec: &Recording,
    data: &Path,
    segments: &SegmentReport,
) -> anyhow::Result<Option<ErrorStats>> {
    Ok(estimate_and_score(model, setup, rec, data, segments)?.1)
}

/// Every estimate of `model` over `rec`, and their error over `segments`.
fn estimate_and_score(
    model: &CalibratedModel,
    setup: &EstimatorSetup,
    rec: &Recording,
    data: &Path,
    segments: &SegmentReport,
) -> anyhow::Result<(Vec<TemperatureEstimate>, Option<ErrorStats>)> {
    let aux = aux_names(model, setup);
    let map = aux_map(rec, &aux, data)?;
    let mut est = Estimator::with_aux_channels(model.clone(), setup.config.clone(), &aux)
        .with_context(|| format!("estimator with {}", setup.source))?;
    let estimates = evaluate::run_estimator(&mut est, rec, &map);
    let stats = evaluate::error_stats_after(
        rec,
        &estimates,
        segments,
        model.parameters.sets[3][0].pole_pairs,
        model.parameters.region_boundary_a,
        evaluate::scoring_holdoff_s(&setup.config),
    );
    Ok((estimates, stats))
}

/// A `--holdout` recording scored before and after.
#[derive(Debug, Clone, serde::Serialize)]
pub struct HoldoutResult {
    pub data: String,
    pub before: Option<ErrorStats>,
    pub after: Option<ErrorStats>,
    /// (t_s, error before, error after) of valid steady samples, thinned for plots.
    #[serde(skip)]
    pub trace: Vec<(f64, f64, f64)>,
}

fn holdout_run(
    before_model: &CalibratedModel,
    after_model: &CalibratedModel,
    setup: &EstimatorSetup,
    path: &Path,
    opts: &ReadOptions,
    counts: &mut input::InputCounts,
) -> anyhow::Result<HoldoutResult> {
    let rec = input::read_for_fitting(path, opts, counts)?;
    if rec.t_magnet_c.is_none() {
        bail!(
            "{}: no `t_magnet_c`: a --holdout recording needs the thermocouple to be scored",
            path.display()
        );
    }
    let segs = detect(&rec, before_model);
    let mut traces = Vec::new();
    let mut stats = Vec::new();
    for model in [before_model, after_model] {
        let (estimates, s) = estimate_and_score(model, setup, &rec, path, &segs)?;
        stats.push(s);
        traces.push(estimates);
    }
    let t_mag = rec.t_magnet_c.as_deref().unwrap_or_default();
    let mask = segs.steady_mask();
    let mut trace = Vec::new();
    for i in 0..rec.len() {
        let (b, a) = (&traces[0][i], &traces[1][i]);
        if mask[i] && b.is_valid() && a.is_valid() {
            trace.push((
                rec.t_s[i],
                b.t_magnet_filtered_c - t_mag[i],
                a.t_magnet_filtered_c - t_mag[i],
            ));
        }
    }
    let step = (trace.len() / 2000).max(1);
    let trace = trace.into_iter().step_by(step).collect();
    let after = stats.pop().flatten();
    let before = stats.pop().flatten();
    Ok(HoldoutResult {
        data: path.display().to_string(),
        before,
        after,
        trace,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn options_override_and_refuse_unknown_keys() {
        let o = resolve_options(&["folds=4".into(), "max_p_value=1e-3".into()]).unwrap();
        assert_eq!(o.folds, 4);
        assert_eq!(o.max_p_value, 1e-3);
        let e = resolve_options(&["fold=4".into()]).unwrap_err().to_string();
        assert!(e.contains("not a diagnosis option"), "{e}");
    }
}
