//! `pmtemp diagnose`: the residual of a calibrated model on recordings with a magnet
//! thermocouple, traced to an effect the model lacks, added to the model, with the
//! error before and after on held-out data (the maths: `pmtemp_tables::diagnosis`).
//!
//! * `--out` is always written. With an effect it is the input model plus the new
//!   extension terms (table file format 2). Without a significant effect it is the
//!   input model unchanged: a byte-for-byte copy of `--tables` (the built-in tables are
//!   saved as they are), and `--json` prints `"effect": null`.
//! * "Before" and "after" are the real estimator, sample by sample after its filter,
//!   over the steady rows of held-out time blocks of the `--data` recordings: the
//!   "after" model of a block was fitted without that block. `--holdout` recordings are
//!   never fitted; they are scored with the input model and with the final one.
//! * Diagnosing the written model again finds the next effect, or none.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use pmtemp_shared::TemperatureEstimate;
use pmtemp_tables::calibration::evaluate::{self, ErrorStats};
use pmtemp_tables::calibration::segments::{self, SegmentReport};
use pmtemp_tables::diagnosis::{
    self, Diagnosis, DiagnosisInput, DiagnosisOptions, ErrorSummary, SegmentPoint,
};
use pmtemp_tables::extension::Multiplier;
use pmtemp_tables::recording::Recording;
use pmtemp_tables::{CalibratedModel, CreationInfo, Estimator};

use super::common_input::{self, InputArgs, StepBars};
use super::estimate::{self, EstimatorSetup};
use crate::report::plots;
use pmtemp_recording::ReadOptions;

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
        estimate::scoring_steady_options(super::calibrate::median_interval_s(&rec.t_s)),
        model.parameters.sets[3][0].pole_pairs,
    )
}

/// Auxiliary slot names for running `model`: the daemon config's when given, else
/// the channels the model's extension reads (in the recording under those names).
pub fn aux_names(model: &CalibratedModel, setup: &EstimatorSetup) -> Vec<String> {
    if setup.aux_channels.is_empty() {
        model
            .extension
            .aux_channels()
            .into_iter()
            .map(String::from)
            .collect()
    } else {
        setup.aux_channels.clone()
    }
}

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
    let map = estimate::aux_map(rec, &aux, data)?;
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
    counts: &mut common_input::InputCounts,
) -> anyhow::Result<HoldoutResult> {
    let rec = common_input::read_for_fitting(path, opts, counts)?;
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

pub fn run(args: Args) -> anyhow::Result<()> {
    let model = estimate::load_tables(&args.tables)?;
    let setup = args.input.estimator()?;
    let options = resolve_options(&args.option)?;
    common_input::create_report_dir(args.report.as_deref())?;
    let opts = args
        .input
        .read_options(model.parameters.sets[3][0].pole_pairs)?;
    let mut recs = Vec::new();
    let mut counts = common_input::InputCounts::default();
    for path in &args.data {
        let rec = common_input::read_for_fitting(path, &opts, &mut counts)?;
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
    let mut bars = StepBars::new(args.quiet || args.json);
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

    if args.json {
        let mut summary = summary_json(&d, &holdouts, &args);
        if let Some(o) = summary.as_object_mut() {
            o.insert("input_rows".into(), serde_json::to_value(&counts)?);
        }
        println!("{}", serde_json::to_string_pretty(&summary)?);
    } else {
        print!("{}", summary_text(&d, &holdouts));
        print!("{}", counts.text("dropped from their segments"));
        println!("wrote {}", args.out.display());
    }
    if let Some(dir) = &args.report {
        let index = write_report(dir, &d, &holdouts, &args)?;
        if !args.json {
            println!("report: {}", index.display());
        }
    }
    Ok(())
}

fn summary_numbers(s: &ErrorSummary) -> serde_json::Value {
    serde_json::json!({
        "rms_c": finite(s.rms_c),
        "max_abs_c": finite(s.max_abs_c),
        "mean_c": finite(s.mean_c),
        "coverage": s.coverage,
        "valid_samples": s.valid_samples,
        "steady_samples": s.steady_samples,
    })
}

fn finite(v: f64) -> serde_json::Value {
    if v.is_finite() {
        serde_json::json!(v)
    } else {
        serde_json::Value::Null
    }
}

/// The `--json` document.
pub fn summary_json(d: &Diagnosis, holdouts: &[HoldoutResult], args: &Args) -> serde_json::Value {
    let effect = d.effect.as_ref().map(|e| {
        let mut coefficients = serde_json::Map::new();
        let mut references = serde_json::Map::new();
        for t in &e.terms {
            coefficients.insert(t.label(), serde_json::json!(t.coefficient));
            if t.channel.is_some() {
                references.insert(t.label(), serde_json::json!(t.reference));
            }
        }
        serde_json::json!({
            "name": e.name,
            "kind": e.kind,
            "channels": e.channels,
            "coefficients": coefficients,
            "references": references,
            "terms": e.terms,
            "meaning": e.plausibility.meaning,
            "implied": e.plausibility.implied,
            "plausible": e.plausibility.plausible,
        })
    });
    let group = |s: &Option<ErrorStats>| {
        s.as_ref().map(|s| {
            serde_json::json!({
                "rms_c": finite(s.all.rms_c),
                "max_abs_c": finite(s.all.max_abs_c),
                "mean_c": finite(s.all.mean_c),
                "coverage": s.all.coverage,
            })
        })
    };
    serde_json::json!({
        "tables": args.tables,
        "data": d.recordings,
        "out": args.out.display().to_string(),
        "model_changed": d.effect.is_some(),
        "effect": effect,
        "before": summary_numbers(&d.before),
        "after": summary_numbers(&d.after),
        "sigma_v": d.sigma_updates.iter().map(|u| serde_json::json!({
            "table_c": u.calibration_temp_c,
            "calibrated_v": finite(u.calibrated_v),
            "held_out_v": finite(u.held_out_v),
            "segments": u.segments,
            "written_v": finite(u.written_v),
        })).collect::<Vec<_>>(),
        "held_out": format!(
            "steady samples of {} time blocks per recording, each estimated with a model fitted without it",
            d.options.folds
        ),
        "segments": {
            "found": d.segments_found,
            "used": d.points.len(),
            "skipped": d.segments_skipped,
            "before": d.segments_before,
            "after": d.segments_after,
        },
        "holdout": holdouts.iter().map(|h| serde_json::json!({
            "data": h.data,
            "before": group(&h.before),
            "after": group(&h.after),
        })).collect::<Vec<_>>(),
        "candidates": d.candidates.iter().map(|c| serde_json::json!({
            "name": c.name,
            "kind": c.kind,
            "channel": c.channel,
            "parameters": c.parameters,
            "share": finite(c.share),
            "channel_share": finite(c.channel_share),
            "rms_held_out_c": finite(c.rms_held_out_c),
            "p_value": c.p_value,
            "min_abs_t": finite(c.min_abs_t),
            "significant": c.significant,
            "verdict": c.verdict,
        })).collect::<Vec<_>>(),
        "channels": d.channels,
        "options": d.options,
    })
}

fn fmt_summary(s: &ErrorSummary) -> String {
    format!(
        "RMS {:.2} °C, max |e| {:.2} °C, mean {:+.2} °C, coverage {:.1} %",
        s.rms_c,
        s.max_abs_c,
        s.mean_c,
        100.0 * s.coverage
    )
}

/// Human-readable summary.
pub fn summary_text(d: &Diagnosis, holdouts: &[HoldoutResult]) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "{} steady segments found, {} used{}",
        d.segments_found,
        d.points.len(),
        if d.segments_skipped.is_empty() {
            String::new()
        } else {
            format!(
                " (skipped: {})",
                d.segments_skipped
                    .iter()
                    .map(|(w, n)| format!("{n} {w}"))
                    .collect::<Vec<_>>()
                    .join(", ")
            )
        }
    );
    let _ = writeln!(
        s,
        "residual of the present model per segment: RMS {:.3} °C ({:.4} V on the q axis), max |e| {:.2} °C",
        d.segments_before.rms_c, d.segments_before.rms_v, d.segments_before.max_abs_c
    );
    let untested: Vec<String> = d
        .channels
        .iter()
        .filter(|c| !c.tested)
        .map(|c| format!("{} ({})", c.name, c.note))
        .collect();
    if !untested.is_empty() {
        let _ = writeln!(s, "channels not tested: {}", untested.join("; "));
    }
    let _ = writeln!(
        s,
        "candidates (best held-out first; share = part of the held-out residual energy explained):"
    );
    for c in d.candidates.iter().take(12) {
        let _ = writeln!(
            s,
            "  {:<28} {:>7.1} %  held-out RMS {:>7.3} °C  {}",
            c.name,
            100.0 * c.share,
            c.rms_held_out_c,
            if c.significant {
                "significant"
            } else {
                &c.verdict
            }
        );
    }
    if d.candidates.len() > 12 {
        let _ = writeln!(
            s,
            "  ... {} more (see --json or the report)",
            d.candidates.len() - 12
        );
    }
    match &d.effect {
        None => {
            let _ = writeln!(
                s,
                "no candidate is significant: the model is left unchanged (nothing is invented)"
            );
        }
        Some(e) => {
            let _ = writeln!(s, "effect found: {} ({:?})", e.name, e.kind);
            for t in &e.terms {
                let _ = writeln!(s, "  term {}", t.describe());
            }
            let _ = writeln!(s, "  meaning: {}", e.plausibility.meaning);
            let _ = writeln!(s, "  implied: {}", e.plausibility.implied);
            let _ = writeln!(
                s,
                "  physically plausible: {}",
                match e.plausibility.plausible {
                    Some(true) => "yes",
                    Some(false) => "NO: the term helps but probably stands for something else",
                    None => "no physical prior (generic term)",
                }
            );
            let _ = writeln!(
                s,
                "per segment, held out: RMS {:.3} → {:.3} °C, max |e| {:.2} → {:.2} °C",
                d.segments_before.rms_c,
                d.segments_after.rms_c,
                d.segments_before.max_abs_c,
                d.segments_after.max_abs_c
            );
        }
    }
    for u in &d.sigma_updates {
        let _ = writeln!(
            s,
            "{} °C table: ΔVq sigma {:.4} V from calibration, {} held out here ({} segments); written {:.4} V",
            u.calibration_temp_c,
            u.calibrated_v,
            if u.held_out_v.is_finite() {
                format!("{:.4} V", u.held_out_v)
            } else {
                "not measurable".to_string()
            },
            u.segments,
            u.written_v
        );
    }
    let _ = writeln!(
        s,
        "sample by sample on held-out time blocks ({} folds):\n  before: {}\n  after:  {}",
        d.options.folds,
        fmt_summary(&d.before),
        fmt_summary(&d.after)
    );
    for h in holdouts {
        let f = |x: &Option<ErrorStats>| {
            x.as_ref().map_or("no thermocouple".to_string(), |s| {
                format!(
                    "RMS {:.2} °C, max |e| {:.2} °C, coverage {:.1} %",
                    s.all.rms_c,
                    s.all.max_abs_c,
                    100.0 * s.all.coverage
                )
            })
        };
        let _ = writeln!(
            s,
            "holdout {}:\n  before: {}\n  after:  {}",
            h.data,
            f(&h.before),
            f(&h.after)
        );
    }
    s
}

/// What to plot the residual against: the winner's channel, else its first
/// multiplier, else the best candidate's.
/// A plotted quantity of a segment.
type XOf<'a> = Box<dyn Fn(&SegmentPoint) -> f64 + 'a>;

fn x_axis(d: &Diagnosis) -> (String, XOf<'_>) {
    let pick = d
        .effect
        .as_ref()
        .map(|e| &d.candidates[e.candidate])
        .or_else(|| d.candidates.first());
    if let Some(c) = pick {
        if let Some(ch) = &c.channel
            && let Some(i) = d.channels.iter().position(|x| &x.name == ch)
        {
            return (ch.clone(), Box::new(move |p: &SegmentPoint| p.channels[i]));
        }
        if let Some(&m) = c.multipliers.first()
            && m != Multiplier::One
        {
            return (
                m.label().to_string(),
                Box::new(move |p: &SegmentPoint| m.value(&p.inputs())),
            );
        }
    }
    (
        "t_s (segment middle)".into(),
        Box::new(|p: &SegmentPoint| p.t_mid_s),
    )
}

fn write_report(
    dir: &Path,
    d: &Diagnosis,
    holdouts: &[HoldoutResult],
    args: &Args,
) -> anyhow::Result<PathBuf> {
    let (x_name, x_of) = x_axis(d);
    let file_safe: String = x_name
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '_' {
                c
            } else {
                '_'
            }
        })
        .collect();
    let vs_name = format!("residual_vs_{file_safe}.svg");
    plots::residual_vs(&dir.join(&vs_name), d, &x_name, &*x_of)?;
    plots::residual_over_time(&dir.join("residual_over_time.svg"), d)?;
    let mut hold_files = Vec::new();
    for (k, h) in holdouts.iter().enumerate() {
        let name = format!("holdout_{k}.svg");
        plots::diagnosis_holdout(&dir.join(&name), h)?;
        hold_files.push(name);
    }

    let mut md = String::new();
    let _ = writeln!(md, "# Diagnosis of `{}`\n", args.tables);
    let _ = writeln!(
        md,
        "Recordings: {}. Estimator settings: {}.\n",
        d.recordings
            .iter()
            .map(|r| format!("`{r}`"))
            .collect::<Vec<_>>()
            .join(", "),
        if args.input.set.is_empty() && args.input.config.is_none() {
            "defaults".to_string()
        } else {
            format!(
                "{}{}",
                args.input
                    .config
                    .as_ref()
                    .map(|c| format!("`{}` drive {} ", c.display(), args.input.drive))
                    .unwrap_or_default(),
                args.input.set.join(" ")
            )
        }
    );
    let _ = writeln!(md, "## Residual of the present model\n");
    let _ = writeln!(
        md,
        "{} steady segments found, {} used. Per segment, eq. (3) of the model on the segment means \
         minus the thermocouple: RMS {:.3} °C, max |e| {:.2} °C; on the q axis (eq. 9-10 applied \
         to the full model) RMS {:.4} V.\n",
        d.segments_found,
        d.points.len(),
        d.segments_before.rms_c,
        d.segments_before.max_abs_c,
        d.segments_before.rms_v
    );
    for (w, n) in &d.segments_skipped {
        let _ = writeln!(md, "* skipped: {n} segments {w}");
    }
    let _ = writeln!(md, "\n## Channels\n");
    let _ = writeln!(
        md,
        "| channel | role | min | mean | max | calibration reference | tested |"
    );
    let _ = writeln!(md, "|---|---|---|---|---|---|---|");
    for c in &d.channels {
        let _ = writeln!(
            md,
            "| `{}` | {:?} | {:.4} | {:.4} | {:.4} | {} | {} |",
            c.name,
            c.role,
            c.min,
            c.mean,
            c.max,
            c.calibration_reference
                .as_ref()
                .map_or("unknown (fitted)".to_string(), |r| {
                    r.iter()
                        .map(|v| format!("{v:.4}"))
                        .collect::<Vec<_>>()
                        .join(", ")
                }),
            if c.tested {
                "yes".to_string()
            } else {
                format!("no: {}", c.note)
            }
        );
    }
    let _ = writeln!(md, "\n## Candidates\n");
    let _ = writeln!(
        md,
        "Held out: {} time blocks per recording; each block is predicted by a fit that did not see it. \
         Share = fraction of the held-out residual energy explained; channel share = the part beyond \
         the reference (companion) terms alone.\n",
        d.options.folds
    );
    let _ = writeln!(
        md,
        "| candidate | kind | params | share | channel share | held-out RMS °C | F-test p | min abs t | verdict |"
    );
    let _ = writeln!(md, "|---|---|---|---|---|---|---|---|---|");
    for c in &d.candidates {
        let _ = writeln!(
            md,
            "| `{}` | {:?} | {} | {:.1} % | {:.1} % | {:.3} | {:.1e} | {:.1} | {} |",
            c.name,
            c.kind,
            c.parameters,
            100.0 * c.share,
            100.0 * c.channel_share,
            c.rms_held_out_c,
            c.p_value,
            c.min_abs_t,
            c.verdict
        );
    }
    let _ = writeln!(md, "\n## Result\n");
    match &d.effect {
        None => {
            let _ = writeln!(
                md,
                "**No candidate is significant.** The model is left unchanged; `{}` is a copy of the input.\n",
                args.out.display()
            );
        }
        Some(e) => {
            let _ = writeln!(
                md,
                "**Effect: `{}`** ({:?}), added to `{}`.\n",
                e.name,
                e.kind,
                args.out.display()
            );
            for t in &e.terms {
                let _ = writeln!(md, "* term `{}`", t.describe());
            }
            let _ = writeln!(md, "\nMeaning: {}.\n", e.plausibility.meaning);
            let _ = writeln!(md, "Implied: {}.\n", e.plausibility.implied);
            let _ = writeln!(
                md,
                "Physically plausible: {}.\n",
                match e.plausibility.plausible {
                    Some(true) => "yes",
                    Some(false) =>
                        "**no** — it reduces the error but probably stands for another effect",
                    None =>
                        "no physical prior (generic term); check that the channel can act on the q-axis voltage",
                }
            );
        }
    }
    let _ = writeln!(md, "## Error before and after, held out\n");
    let _ = writeln!(
        md,
        "| data | model | RMS °C | max abs °C | mean °C | coverage |"
    );
    let _ = writeln!(md, "|---|---|---|---|---|---|");
    for (label, s) in [("before", &d.before), ("after", &d.after)] {
        let _ = writeln!(
            md,
            "| held-out blocks of --data (sample by sample) | {label} | {:.3} | {:.3} | {:+.3} | {:.1} % |",
            s.rms_c,
            s.max_abs_c,
            s.mean_c,
            100.0 * s.coverage
        );
    }
    for (label, s) in [("before", &d.segments_before), ("after", &d.segments_after)] {
        let _ = writeln!(
            md,
            "| held-out segments (means) | {label} | {:.3} | {:.3} | | |",
            s.rms_c, s.max_abs_c
        );
    }
    for h in holdouts {
        for (label, s) in [("before", &h.before), ("after", &h.after)] {
            if let Some(s) = s {
                let _ = writeln!(
                    md,
                    "| `{}` (never fitted) | {label} | {:.3} | {:.3} | {:+.3} | {:.1} % |",
                    h.data,
                    s.all.rms_c,
                    s.all.max_abs_c,
                    s.all.mean_c,
                    100.0 * s.all.coverage
                );
            }
        }
    }
    let _ = writeln!(md, "\n![residual against {x_name}]({vs_name})\n");
    let _ = writeln!(
        md,
        "![residual per segment over time](residual_over_time.svg)\n"
    );
    for (h, f) in holdouts.iter().zip(&hold_files) {
        let _ = writeln!(md, "![error over time, {}]({f})\n", h.data);
    }
    let index = dir.join("diagnosis.md");
    std::fs::write(&index, md).with_context(|| format!("cannot write {}", index.display()))?;
    Ok(index)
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
