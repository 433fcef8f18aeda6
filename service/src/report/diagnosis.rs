//! The diagnosis report: the `--json` document, the terminal summary, and the Markdown
//! with its figures (drawn by [`super::plots`]).

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::Context;
use pmtemp_tables::calibration::evaluate::ErrorStats;
use pmtemp_tables::diagnosis::{Diagnosis, ErrorSummary, SegmentPoint};
use pmtemp_tables::extension::Multiplier;

use super::plots;
use crate::workflow::diagnose::{DiagnoseRequest, HoldoutResult};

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
pub fn summary_json(
    d: &Diagnosis,
    holdouts: &[HoldoutResult],
    args: &DiagnoseRequest,
) -> serde_json::Value {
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

pub fn write_report(
    dir: &Path,
    d: &Diagnosis,
    holdouts: &[HoldoutResult],
    args: &DiagnoseRequest,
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
