//! The calibration report: Markdown plus SVG figures in the style of the paper's
//! (the figures of the diagnosis report are in [`plots`] too).
//!
//! * what preprocessing kept and dropped, and why;
//! * stage 1 (flux against magnet temperature, Fig. of section 4.2), stages 2-3 with
//!   their bounds;
//! * the voltage-error tables: ΔVq points of eq. (10) against the chosen representation,
//!   and the cross-validated comparison of the plain table with model + residual;
//! * held-out recordings estimated with each model variant (design parameters with
//!   ΔVq = 0, fitted parameters, one table, two tables; paper Figs. 2, 3, 4, 7), with
//!   error statistics per speed and per current region.

pub mod diagnosis;
pub mod plots;
pub mod style;

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::Context;
use pmtemp_tables::calibration::Calibration;
use pmtemp_tables::calibration::lsq::BoundState;
use pmtemp_tables::calibration::options::Representation;
use pmtemp_tables::calibration::points::PointClass;

use crate::workflow::calibrate::{HoldoutRun, VariantRun};
use crate::workflow::setup::EstimatorSetup;

fn state(s: BoundState) -> &'static str {
    match s {
        BoundState::Free => "",
        BoundState::AtLower => " (at lower bound)",
        BoundState::AtUpper => " (at upper bound)",
    }
}

fn representation(r: Representation) -> &'static str {
    match r {
        Representation::Auto => "auto",
        Representation::Table => "table",
        Representation::ModelResidual => "inverter model + residual table",
    }
}

/// What calibration used and found, as text for the terminal (and the report).
pub fn summary_text(cal: &Calibration) -> String {
    let mut s = String::new();
    let _ = writeln!(s, "preprocessing (steady segments):");
    for r in &cal.recordings {
        let discarded: Vec<String> = r
            .discarded
            .iter()
            .map(|(reason, n)| format!("{n} {}", reason.describe()))
            .collect();
        let _ = writeln!(
            s,
            "  {}: {} rows, {} steady runs -> {} segments; discarded runs: {}",
            r.name,
            r.rows,
            r.steady_runs,
            r.segments,
            if discarded.is_empty() {
                "none".into()
            } else {
                discarded.join("; ")
            }
        );
    }
    let _ = writeln!(s, "segments by class (used for):");
    for class in PointClass::ALL {
        let n = cal.points.iter().filter(|p| p.class == class).count();
        let staged = cal
            .points
            .iter()
            .zip(&cal.point_use)
            .filter(|(p, u)| p.class == class && u.stage.is_some())
            .count();
        let tabled = cal
            .points
            .iter()
            .zip(&cal.point_use)
            .filter(|(p, u)| p.class == class && u.table.is_some())
            .count();
        let _ = writeln!(
            s,
            "  {:<12} {n:>5} segments: {staged} in stages, {tabled} in tables",
            class.name()
        );
    }
    let drops = cal.drop_counts();
    if drops.is_empty() {
        let _ = writeln!(s, "  every segment was used");
    }
    for (reason, n) in drops {
        let _ = writeln!(s, "  dropped {n}: {}", reason.describe());
    }
    let f = &cal.flux;
    let _ = writeln!(
        s,
        "stage 1: Φn = {:.5} Wb{}, β = {:.4} %/K{} from {} points at {:.1}..{:.1} °C (RMS {:.2} K; design Φn {:.5}, β {:.4} %/K)",
        f.flux_wb,
        state(f.flux_state),
        100.0 * f.beta_per_k,
        state(f.beta_state),
        f.points,
        f.t_min_c,
        f.t_max_c,
        f.rms_k,
        cal.design.flux_wb,
        100.0 * cal.design.beta_per_k
    );
    for l in &cal.linear {
        let (name, value) = match l.stage {
            pmtemp_tables::calibration::stages::Stage::Inductance => {
                ("Ld", format!("{:.4} mH", l.coefficient * 1e3))
            }
            _ => ("Ra", format!("{:.3} mΩ", l.coefficient * 1e3)),
        };
        let _ = writeln!(
            s,
            "stage {}: {:<10} {:<5}: {name} = {value}{}, ΔVq = {:+.3} V{} from {} points (RMS {:.2} K, max {:.2} K)",
            if name == "Ld" { 2 } else { 3 },
            l.class.name(),
            l.region.name(),
            state(l.coefficient_state),
            l.dvq_v,
            state(l.dvq_state),
            l.points,
            l.rms_k,
            l.max_abs_k
        );
    }
    let r = &cal.reference;
    let _ = writeln!(
        s,
        "parameters under the tables: Φn {:.5} Wb, β {:.4} %/K, Ld {:.4} mH, Ra {:.3} mΩ",
        r.flux_wb,
        100.0 * r.beta_per_k,
        r.ld_h * 1e3,
        r.ra_ohm * 1e3
    );
    for t in &cal.tables {
        let model = t
            .score_model_residual
            .map(|m| format!("RMS {:.2} K, max {:.2} K", m.rms_k, m.max_abs_k))
            .unwrap_or_else(|| {
                format!(
                    "not available ({})",
                    t.inverter_fit_error.clone().unwrap_or_default()
                )
            });
        let _ = writeln!(
            s,
            "table {} °C: {} points, {} nodes ({} extrapolated); held-out error: table RMS {:.2} K, max {:.2} K; model + residual {}; kept: {}",
            t.temperature_c,
            t.points,
            t.nodes,
            t.extrapolated_nodes,
            t.score_table.rms_k,
            t.score_table.max_abs_k,
            model,
            representation(t.chosen)
        );
        if let Some(fit) = &t.inverter_fit {
            let _ = writeln!(
                s,
                "  inverter model: v_sat {:.3} V{}, knee {:.2} A{}, device slope {:.2} mΩ{}",
                fit.model_v_sat_v,
                state(fit.v_sat_state),
                fit.model_i_knee_a,
                state(fit.i_knee_state),
                fit.model_r_device_ohm * 1e3,
                state(fit.r_device_state)
            );
        }
    }
    if !cal.model.channel_references.is_empty() {
        let refs: Vec<String> = cal
            .model
            .channel_references
            .iter()
            .map(|r| {
                let v: Vec<String> = r.per_table.iter().map(|v| format!("{v:.4}")).collect();
                format!("{} {}", r.channel, v.join(" / "))
            })
            .collect();
        let _ = writeln!(
            s,
            "conditions per table (channel means, stored for later extensions): {}",
            refs.join("; ")
        );
    }
    let on_bound: Vec<String> = cal
        .linear
        .iter()
        .filter(|l| l.on_bound())
        .map(|l| format!("{} {}", l.class.name(), l.region.name()))
        .collect();
    if !on_bound.is_empty() {
        let _ = writeln!(
            s,
            "note: solutions on a bound ({}): the data pull the parameter outside its physical range; the tables absorb the rest, but check the bounds in the motor file",
            on_bound.join(", ")
        );
    }
    s
}

/// The summary as JSON (`pmtemp calibrate --json`).
pub fn summary_json(
    cal: &Calibration,
    holdouts: &[HoldoutRun],
    rows: usize,
    seconds: f64,
) -> serde_json::Value {
    let held: Vec<serde_json::Value> = holdouts
        .iter()
        .map(|h| {
            serde_json::json!({
                "recording": h.name,
                "variants": h.runs.iter().map(|r| serde_json::json!({
                    "variant": r.variant.name(),
                    "stats": r.stats,
                })).collect::<Vec<_>>(),
            })
        })
        .collect();
    serde_json::json!({
        "motor_id": cal.motor_id,
        "rows": rows,
        "seconds": seconds,
        "recordings": cal.recordings,
        "drops": cal.drop_counts().iter().map(|(r, n)| serde_json::json!({"reason": r.describe(), "segments": n})).collect::<Vec<_>>(),
        "flux": cal.flux,
        "linear": cal.linear,
        "reference": cal.reference,
        "tables": cal.tables,
        "channel_references": cal.model.channel_references,
        "holdout": held,
    })
}

fn stats_table(out: &mut String, runs: &[VariantRun]) {
    let _ = writeln!(
        out,
        "| variant | group | coverage | RMS °C | max abs °C | mean °C |"
    );
    let _ = writeln!(out, "|---|---|---|---|---|---|");
    for r in runs {
        let Some(st) = &r.stats else { continue };
        for g in std::iter::once(&st.all)
            .chain(&st.per_speed)
            .chain(&st.per_region)
        {
            let _ = writeln!(
                out,
                "| {} | {} | {:.1} % | {:.2} | {:.2} | {:+.2} |",
                r.variant.name(),
                g.label,
                100.0 * g.coverage,
                g.rms_c,
                g.max_abs_c,
                g.mean_c
            );
        }
    }
}

fn file_stem(name: &str) -> String {
    let base = Path::new(name)
        .file_stem()
        .and_then(|s| s.to_str())
        .unwrap_or("holdout");
    base.chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '-' || c == '_' {
                c
            } else {
                '_'
            }
        })
        .collect()
}

/// Write `index.md` and the figures into `dir`; returns the index path.
pub fn write_report(
    dir: &Path,
    cal: &Calibration,
    holdouts: &[HoldoutRun],
    setup: &EstimatorSetup,
) -> anyhow::Result<PathBuf> {
    std::fs::create_dir_all(dir)
        .with_context(|| format!("cannot create report directory {}", dir.display()))?;
    let mut md = String::new();
    let _ = writeln!(md, "# Calibration report: {}\n", cal.motor_id);
    let _ = writeln!(md, "## Summary\n\n```text\n{}```\n", summary_text(cal));

    let _ = writeln!(md, "## Stage 1: magnet flux against temperature\n");
    plots::flux(&dir.join("flux.svg"), cal)?;
    let _ = writeln!(
        md,
        "No-load back-EMF / ωe at zero current against the thermocouple, with the fitted line of eq. (2) and the design line.\n\n![flux](flux.svg)\n"
    );

    let _ = writeln!(
        md,
        "## Stages 2 and 3: residuals of the sign-condition fits\n"
    );
    plots::stage_residuals(&dir.join("stages.svg"), cal)?;
    let _ = writeln!(
        md,
        "Tpm − T̂ of every segment used by eq. (5) (id < 0, iq = 0) and eq. (6) (id = 0, iq ≷ 0) with that condition's fitted parameters and constant ΔVq, against the current. The pattern at small current is the inverter non-linearity that made the paper split each condition into regions.\n\n![stages](stages.svg)\n"
    );

    let _ = writeln!(md, "## Voltage-error tables\n");
    let _ = writeln!(
        md,
        "| table | points | nodes | extrapolated | table: held-out RMS / max K | model + residual: RMS / max K | kept |"
    );
    let _ = writeln!(md, "|---|---|---|---|---|---|---|");
    for t in &cal.tables {
        let m = t
            .score_model_residual
            .map(|m| format!("{:.2} / {:.2}", m.rms_k, m.max_abs_k))
            .unwrap_or_else(|| "n/a".into());
        let _ = writeln!(
            md,
            "| {} °C | {} | {} | {} | {:.2} / {:.2} | {m} | {} |",
            t.temperature_c,
            t.points,
            t.nodes,
            t.extrapolated_nodes,
            t.score_table.rms_k,
            t.score_table.max_abs_k,
            representation(t.chosen)
        );
    }
    let _ = writeln!(
        md,
        "\nHeld-out scores are {}-fold cross-validation in which every operating point (speed, id, iq) is left out as a whole: they measure the error between measured points, where the paper's plain table interpolates linearly across the sharp small-current non-linearity of the dead-time error.\n",
        cal.tables.first().map_or(0, |t| t.folds)
    );
    for (k, t) in cal.tables.iter().enumerate() {
        let file = format!("dvq-table{k}.svg");
        plots::dvq(&dir.join(&file), cal, k)?;
        let _ = writeln!(
            md,
            "ΔVq of eq. (10) at {} °C (points) and the kept representation (lines), at the calibrated speed nearest 1800 min⁻¹, against iq for several id:\n\n![dvq {k}]({file})\n",
            t.temperature_c
        );
    }

    let _ = writeln!(md, "## Held-out recordings\n");
    if holdouts.is_empty() {
        let _ = writeln!(
            md,
            "No held-out recording was given. Pass `--holdout REC...` (recordings not used for calibration, with `t_magnet_c`), e.g. `pmtemp simulate --scenario validate-varying --out v.pmrec`.\n"
        );
    }
    let _ = writeln!(md, "Estimator settings: {}.\n", setup.source);
    for h in holdouts {
        let stem = file_stem(&h.name);
        let file = format!("holdout-{stem}.svg");
        plots::holdout(&dir.join(&file), h)?;
        let _ = writeln!(md, "### {}\n\n![{stem}]({file})\n", h.name);
        stats_table(&mut md, &h.runs);
        let _ = writeln!(md);
    }
    let index = dir.join("index.md");
    std::fs::write(&index, md).with_context(|| format!("cannot write {}", index.display()))?;
    Ok(index)
}
