//! SVG figures of the calibration and diagnosis reports (plotters, SVG backend, no
//! font files needed).

use std::path::Path;

use plotters::prelude::*;
use pmtemp_tables::calibration::points::PointClass;
use pmtemp_tables::calibration::{Calibration, Variant};
use pmtemp_tables::diagnosis::{Diagnosis, SegmentPoint};

use crate::workflow::calibrate::HoldoutRun;
use crate::workflow::diagnose::HoldoutResult;

use super::style::{Chart, Frame, PALETTE, Result, axes, canvas, draw_err, finite_range, legend};

/// Diagnosis: the present model's residual.
const BEFORE: RGBColor = PALETTE[1];
/// Diagnosis: the residual with the found effect.
const AFTER: RGBColor = PALETTE[0];

/// Stage 1: vq*/ωe at zero current against magnet temperature.
pub fn flux(path: &Path, cal: &Calibration) -> Result {
    let e = draw_err(path);
    let pts: Vec<(f64, f64)> = cal
        .points
        .iter()
        .zip(&cal.point_use)
        .filter(|(p, u)| p.class == PointClass::ZeroCurrent && u.dropped.is_none())
        .map(|(p, _)| (p.t_magnet_c, p.vq_ref_v / p.omega_e_rad_s * 1e3))
        .collect();
    let (x0, x1) = finite_range(pts.iter().map(|p| p.0));
    let line =
        |flux_wb: f64, beta: f64, t: f64| flux_wb * (1.0 + beta * (t - cal.design.t0_c)) * 1e3;
    let (y0, y1) = finite_range(
        pts.iter()
            .map(|p| p.1)
            .chain([x0, x1].iter().flat_map(|&t| {
                [
                    line(cal.flux.flux_wb, cal.flux.beta_per_k, t),
                    line(cal.design.flux_wb, cal.design.beta_per_k, t),
                ]
            })),
    );
    let root = canvas(path, (800, 500))?;
    let mut chart = axes(
        &root,
        path,
        Frame::Figure,
        "Stage 1: no-load flux vs magnet temperature",
        ((x0, x1), (y0, y1)),
        ("magnet temperature (thermocouple), °C", "vq* / ωe, mWb"),
    )?;
    chart
        .draw_series(
            pts.iter()
                .map(|&(x, y)| Circle::new((x, y), 3, PALETTE[0].filled())),
        )
        .map_err(&e)?
        .label("segments at zero current")
        .legend(|(x, y)| Circle::new((x, y), 3, PALETTE[0].filled()));
    chart
        .draw_series(LineSeries::new(
            [x0, x1]
                .iter()
                .map(|&t| (t, line(cal.flux.flux_wb, cal.flux.beta_per_k, t))),
            PALETTE[1].stroke_width(2),
        ))
        .map_err(&e)?
        .label("fit, eq. (2)")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], PALETTE[1]));
    chart
        .draw_series(LineSeries::new(
            [x0, x1]
                .iter()
                .map(|&t| (t, line(cal.design.flux_wb, cal.design.beta_per_k, t))),
            PALETTE[2].stroke_width(1),
        ))
        .map_err(&e)?
        .label("design values")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], PALETTE[2]));
    legend(&mut chart, path, None)?;
    root.present().map_err(&e)?;
    Ok(())
}

/// Stages 2-3: residual of each sign-condition point with its condition's fit.
pub fn stage_residuals(path: &Path, cal: &Calibration) -> Result {
    let e = draw_err(path);
    let classes = [
        PointClass::NegativeIdZeroIq,
        PointClass::ZeroIdPositiveIq,
        PointClass::ZeroIdNegativeIq,
    ];
    let mut series: Vec<(PointClass, Vec<(f64, f64)>)> = Vec::new();
    for class in classes {
        let mut v = Vec::new();
        for (p, u) in cal.points.iter().zip(&cal.point_use) {
            if p.class != class || u.stage.is_none() {
                continue;
            }
            let Some(fit) = cal
                .linear
                .iter()
                .find(|f| f.class == class && f.region == p.region)
            else {
                continue;
            };
            let set = cal.fitted_sets.sets[class.condition() as usize][p.region as usize];
            let t_hat = set.temperature_c(p.vq_ref_v, p.omega_e_rad_s, p.id_a, p.iq_a, fit.dvq_v);
            let x = if class == PointClass::NegativeIdZeroIq {
                p.id_a
            } else {
                p.iq_a
            };
            v.push((x, p.t_magnet_c - t_hat));
        }
        series.push((class, v));
    }
    let (x0, x1) = finite_range(series.iter().flat_map(|(_, v)| v.iter().map(|p| p.0)));
    let (y0, y1) = finite_range(series.iter().flat_map(|(_, v)| v.iter().map(|p| p.1)));
    let root = canvas(path, (800, 500))?;
    let mut chart = axes(
        &root,
        path,
        Frame::Figure,
        "Stages 2-3: Tpm − T̂ with the fitted parameters",
        ((x0, x1), (y0, y1)),
        ("id (for id<0, iq=0) or iq (for id=0), A", "Tpm − T̂, K"),
    )?;
    for (k, (class, v)) in series.iter().enumerate() {
        let color = PALETTE[k % PALETTE.len()];
        chart
            .draw_series(
                v.iter()
                    .map(|&(x, y)| Circle::new((x, y), 3, color.filled())),
            )
            .map_err(&e)?
            .label(class.name())
            .legend(move |(x, y)| Circle::new((x, y), 3, color.filled()));
    }
    legend(&mut chart, path, None)?;
    root.present().map_err(&e)?;
    Ok(())
}

/// ΔVq points of table `k` and the table's lookup, against iq, for several id.
pub fn dvq(path: &Path, cal: &Calibration, k: usize) -> Result {
    let e = draw_err(path);
    let table = &cal.model.tables[k];
    let speeds = table.speed_axis_rad_s.nodes();
    let target = 1800.0 * cal.reference.pole_pairs as f64 * std::f64::consts::TAU / 60.0;
    let speed = speeds
        .iter()
        .copied()
        .min_by(|a, b| (a - target).abs().total_cmp(&(b - target).abs()))
        .unwrap_or(target);
    let tol = 0.03 * speed.abs().max(1.0);
    let id_levels: Vec<f64> = {
        let nodes = table.id_axis_a.nodes();
        let mut v: Vec<f64> = nodes
            .iter()
            .rev()
            .step_by((nodes.len() / 4).max(1))
            .copied()
            .collect();
        v.truncate(5);
        v
    };
    let r = &cal.reference;
    let mut pts: Vec<(usize, f64, f64)> = Vec::new();
    for (p, u) in cal.points.iter().zip(&cal.point_use) {
        if u.table != Some(k) || (p.omega_e_rad_s - speed).abs() > tol {
            continue;
        }
        let Some(level) = id_levels.iter().position(|l| (p.id_a - l).abs() < 2.0) else {
            continue;
        };
        let dvq =
            r.dvq_for_temperature_v(p.vq_ref_v, p.omega_e_rad_s, p.id_a, p.iq_a, p.t_magnet_c);
        pts.push((level, p.iq_a, dvq));
    }
    let (q0, q1) = (table.iq_axis_a.first(), table.iq_axis_a.last());
    let curve = |id: f64| -> Vec<(f64, f64)> {
        (0..=400)
            .map(|j| {
                let iq = q0 + (q1 - q0) * j as f64 / 400.0;
                (iq, table.lookup(speed, id, iq).dvq_v)
            })
            .collect()
    };
    let curves: Vec<Vec<(f64, f64)>> = id_levels.iter().map(|&id| curve(id)).collect();
    let (y0, y1) = finite_range(
        pts.iter()
            .map(|p| p.2)
            .chain(curves.iter().flatten().map(|p| p.1)),
    );
    let root = canvas(path, (800, 500))?;
    let rpm = speed * 60.0 / (std::f64::consts::TAU * r.pole_pairs as f64);
    let mut chart = axes(
        &root,
        path,
        Frame::Figure,
        format!("ΔVq at {} °C, {:.0} min⁻¹", table.calibration_temp_c, rpm),
        ((q0, q1), (y0, y1)),
        ("iq, A", "ΔVq, V"),
    )?;
    for (j, &id) in id_levels.iter().enumerate() {
        let color = PALETTE[j % PALETTE.len()];
        chart
            .draw_series(LineSeries::new(
                curves[j].iter().copied(),
                color.stroke_width(1),
            ))
            .map_err(&e)?
            .label(format!("id = {id:.0} A"))
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], color));
        chart
            .draw_series(
                pts.iter()
                    .filter(|p| p.0 == j)
                    .map(|p| Circle::new((p.1, p.2), 3, color.filled())),
            )
            .map_err(&e)?;
    }
    legend(&mut chart, path, None)?;
    root.present().map_err(&e)?;
    Ok(())
}

/// Measured and estimated temperature over time, one panel per variant.
pub fn holdout(path: &Path, h: &HoldoutRun) -> Result {
    let e = draw_err(path);
    let root = canvas(path, (900, 260 * h.runs.len().max(1) as u32))?;
    let panels = root.split_evenly((h.runs.len().max(1), 1));
    let (t0, t1) = finite_range(h.measured.iter().map(|p| p.0));
    let (m0, m1) = finite_range(h.measured.iter().map(|p| p.1));
    for (panel, run) in panels.iter().zip(&h.runs) {
        // Keep the measured range in view; a wild variant is clipped, not rescaled.
        let (y0, y1) = (m0 - 10.0, m1 + 10.0);
        let stats = run
            .stats
            .as_ref()
            .map(|s| {
                format!(
                    " (RMS {:.2} °C, max {:.2} °C, coverage {:.0} %)",
                    s.all.rms_c,
                    s.all.max_abs_c,
                    100.0 * s.all.coverage
                )
            })
            .unwrap_or_default();
        let mut chart = axes(
            panel,
            path,
            Frame::Panel,
            format!("{}{}", run.variant.name(), stats),
            ((t0, t1), (y0, y1)),
            ("t, s", "°C"),
        )?;
        chart
            .draw_series(LineSeries::new(
                h.measured.iter().copied(),
                BLACK.stroke_width(2),
            ))
            .map_err(&e)?
            .label("measured (thermocouple)")
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLACK));
        let color = match run.variant {
            Variant::Design => PALETTE[2],
            Variant::Fitted => PALETTE[4],
            Variant::OneTable => PALETTE[0],
            Variant::TwoTables => PALETTE[1],
        };
        chart
            .draw_series(
                run.series
                    .iter()
                    .filter(|p| p.1 >= y0 && p.1 <= y1)
                    .map(|&(t, v)| Circle::new((t, v), 1, color.filled())),
            )
            .map_err(&e)?
            .label("estimated (valid samples)")
            .legend(move |(x, y)| Circle::new((x, y), 3, color.filled()));
        legend(&mut chart, path, Some(SeriesLabelPosition::LowerRight))?;
    }
    root.present().map_err(&e)?;
    Ok(())
}

/// Diagnosis: residual per segment against the identified channel, before and after.
pub fn residual_vs(
    path: &Path,
    d: &Diagnosis,
    x_name: &str,
    x_of: &dyn Fn(&SegmentPoint) -> f64,
) -> Result {
    let e = draw_err(path);
    let before: Vec<(f64, f64)> = d.points.iter().map(|p| (x_of(p), p.residual_c)).collect();
    let after: Vec<(f64, f64)> = d
        .points
        .iter()
        .filter(|p| p.residual_after_c.is_finite())
        .map(|p| (x_of(p), p.residual_after_c))
        .collect();
    let x = finite_range(before.iter().map(|p| p.0));
    let y = finite_range(before.iter().chain(&after).map(|p| p.1));
    let root = canvas(path, (900, 520))?;
    let mut chart = axes(
        &root,
        path,
        Frame::Figure,
        format!("residual per steady segment vs {x_name}"),
        (x, y),
        (x_name, "estimate − thermocouple, °C"),
    )?;
    before_after_series(
        &mut chart,
        path,
        &before,
        &after,
        "before (present model)",
        "after (held out: fitted without the segment's block)",
    )?;
    legend(&mut chart, path, None)?;
    root.present().map_err(&e)?;
    Ok(())
}

/// Diagnosis: residual per segment over time, one panel per recording.
pub fn residual_over_time(path: &Path, d: &Diagnosis) -> Result {
    let e = draw_err(path);
    let n = d.recordings.len().max(1);
    let root = canvas(path, (900, 280 * n as u32))?;
    let y = finite_range(
        d.points
            .iter()
            .flat_map(|p| [p.residual_c, p.residual_after_c]),
    );
    for (r, panel) in root.split_evenly((n, 1)).iter().enumerate() {
        let pts: Vec<&SegmentPoint> = d.points.iter().filter(|p| p.recording == r).collect();
        let x = finite_range(pts.iter().map(|p| p.t_mid_s));
        let name = d.recordings.get(r).map_or("", String::as_str);
        let mut chart = axes(
            panel,
            path,
            Frame::Panel,
            format!("residual per segment: {name}"),
            (x, y),
            ("t, s", "°C"),
        )?;
        let before: Vec<(f64, f64)> = pts.iter().map(|p| (p.t_mid_s, p.residual_c)).collect();
        let after: Vec<(f64, f64)> = pts
            .iter()
            .filter(|p| p.residual_after_c.is_finite())
            .map(|p| (p.t_mid_s, p.residual_after_c))
            .collect();
        before_after_series(
            &mut chart,
            path,
            &before,
            &after,
            "before",
            "after (held out)",
        )?;
        legend(&mut chart, path, None)?;
    }
    root.present().map_err(&e)?;
    Ok(())
}

/// Before as dots, after as crosses (after is left out when empty: no effect found).
fn before_after_series<'a, DB: DrawingBackend + 'a>(
    chart: &mut Chart<'a, DB>,
    path: &Path,
    before: &[(f64, f64)],
    after: &[(f64, f64)],
    before_label: &str,
    after_label: &str,
) -> Result {
    let e = draw_err(path);
    chart
        .draw_series(before.iter().map(|&p| Circle::new(p, 3, BEFORE.filled())))
        .map_err(&e)?
        .label(before_label)
        .legend(|(x, y)| Circle::new((x + 10, y), 3, BEFORE.filled()));
    if !after.is_empty() {
        chart
            .draw_series(
                after
                    .iter()
                    .map(|&p| Cross::new(p, 3, AFTER.stroke_width(2))),
            )
            .map_err(&e)?
            .label(after_label)
            .legend(|(x, y)| Cross::new((x + 10, y), 3, AFTER.stroke_width(2)));
    }
    Ok(())
}

/// Diagnosis: error of the filtered estimate over time on a never-fitted recording.
pub fn diagnosis_holdout(path: &Path, h: &HoldoutResult) -> Result {
    let e = draw_err(path);
    let x = finite_range(h.trace.iter().map(|p| p.0));
    let y = finite_range(h.trace.iter().flat_map(|p| [p.1, p.2]));
    let root = canvas(path, (900, 400))?;
    let mut chart = axes(
        &root,
        path,
        Frame::Panel,
        format!("estimate − thermocouple, valid steady samples: {}", h.data),
        (x, y),
        ("t, s", "°C"),
    )?;
    for (label, color, pick) in [
        (
            "before",
            BEFORE,
            (|p: &(f64, f64, f64)| p.1) as fn(&(f64, f64, f64)) -> f64,
        ),
        ("after", AFTER, |p: &(f64, f64, f64)| p.2),
    ] {
        chart
            .draw_series(
                h.trace
                    .iter()
                    .map(|p| Circle::new((p.0, pick(p)), 1, color.filled())),
            )
            .map_err(&e)?
            .label(label)
            .legend(move |(x, y)| Circle::new((x + 10, y), 3, color.filled()));
    }
    legend(&mut chart, path, None)?;
    root.present().map_err(&e)?;
    Ok(())
}
