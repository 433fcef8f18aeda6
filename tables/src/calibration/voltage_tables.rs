//! Voltage-error tables from eq. (9)(10), one per table temperature, and the choice of
//! how ΔVq is represented between measured points.
//!
//! Every steady point `p` near a table temperature gives, with the parameter set the
//! estimator will apply to it, `ΔVq_p = (Tpm − T̂_noΔVq) Φn β ωe` (eq. 10). Two
//! representations are built from those points on the same grid:
//!
//! * **table**: the paper's, the points alone on the grid ([`super::grid`]);
//! * **model + residual**: the inverter model of eq. (7)(8) fitted to the points
//!   ([`super::inverter_fit`]) plus a grid of what it leaves.
//!
//! Both are scored by k-fold cross-validation in which whole operating points are held
//! out (all segments at the same speed and current go to one fold), so the score
//! measures what matters: the error *between* measured points, in kelvin of estimate.
//! The better one is kept unless the motor file forces a choice; both scores are
//! reported.

use super::grid::{self, GridPoint};
use super::inverter_fit::{self, DvqPoint, InverterFit};
use super::options::{GridOptions, InverterOptions, Representation};
use crate::voltage_error::{Axis, InverterModel, TableError, VoltageErrorTable};

/// Fewest segments with current a table is built from.
pub const MIN_LOADED_POINTS: usize = 6;

/// Cross-validated error of one representation, kelvin of estimate.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize)]
pub struct Score {
    pub rms_k: f64,
    pub max_abs_k: f64,
    /// RMS in volt of ΔVq.
    pub rms_v: f64,
    pub points: usize,
}

/// The grid axes of a table.
#[derive(Debug, Clone, PartialEq)]
pub struct Axes {
    pub speed_rad_s: Axis,
    pub id_a: Axis,
    pub iq_a: Axis,
}

/// A built table and everything said about it.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct TableBuild {
    pub temperature_c: f64,
    pub points: usize,
    pub inverter_fit: Option<InverterFit>,
    /// Why there is no inverter fit, when there is none.
    pub inverter_fit_error: Option<String>,
    /// Folds of the cross-validation behind the scores.
    pub folds: usize,
    pub score_table: Score,
    pub score_model_residual: Option<Score>,
    pub chosen: Representation,
    /// Smoothness weight of the kept representation (the candidate cross-validation
    /// chose).
    pub smoothing: f64,
    /// Nodes filled by extrapolation / all nodes.
    pub extrapolated_nodes: usize,
    pub nodes: usize,
    #[serde(skip)]
    pub table: VoltageErrorTable,
}

/// Why a table could not be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TableBuildError {
    #[error(
        "no steady segment with a magnet temperature within ±{tolerance_c} K of the {temperature_c} °C table; record current staircases and an (id, iq) grid at several speeds while the magnet is held near {temperature_c} °C (e.g. `pmtemp simulate --scenario grid-30`), or change calibration.table_temperatures_c"
    )]
    NoPoints {
        temperature_c: f64,
        tolerance_c: f64,
    },
    #[error(
        "the {temperature_c} °C table has {loaded} steady segments with current (and {idle} at zero current); it needs at least {MIN_LOADED_POINTS} to describe ΔVq over (speed, id, iq): record current staircases and an (id, iq) grid at several speeds while the magnet is held near {temperature_c} °C (e.g. `pmtemp simulate --scenario grid-70`)"
    )]
    TooFewPoints {
        temperature_c: f64,
        loaded: usize,
        idle: usize,
    },
    #[error("the {temperature_c} °C table: {source}")]
    Table {
        temperature_c: f64,
        #[source]
        source: TableError,
    },
    #[error(
        "the {temperature_c} °C table must be a model + residual (calibration.inverter.representation), but the inverter model cannot be fitted: {reason}"
    )]
    ModelRequired { temperature_c: f64, reason: String },
}

/// Grid axes for a set of points.
pub fn axes_for(
    points: &[DvqPoint],
    options: &GridOptions,
    rad_s_per_rpm: f64,
) -> Result<Axes, TableError> {
    let speed_nodes: Vec<f64> = if options.speed_rpm.is_empty() {
        let speeds: Vec<f64> = points.iter().map(|p| p.omega_e_rad_s).collect();
        cluster_means(&speeds, options.speed_cluster_rpm * rad_s_per_rpm)
    } else {
        options
            .speed_rpm
            .iter()
            .map(|r| r * rad_s_per_rpm)
            .collect()
    };
    let id_nodes = if options.id_a.is_empty() {
        let v: Vec<f64> = points.iter().map(|p| p.id_a).collect();
        grid::axis_from_levels(&v, options.id_step_a, &[0.0])
    } else {
        options.id_a.clone()
    };
    let iq_nodes = if options.iq_a.is_empty() {
        let v: Vec<f64> = points.iter().map(|p| p.iq_a).collect();
        grid::axis_from_levels(&v, options.iq_step_a, &[0.0])
    } else {
        options.iq_a.clone()
    };
    let axis = |name: &'static str, nodes: Vec<f64>| {
        Axis::new(nodes).map_err(|source| TableError::Axis { axis: name, source })
    };
    Ok(Axes {
        speed_rad_s: axis("speed_axis_rad_s", speed_nodes)?,
        id_a: axis("id_axis_a", id_nodes)?,
        iq_a: axis("iq_axis_a", iq_nodes)?,
    })
}

/// Means of clusters of sorted values; a new cluster starts more than `width` above
/// the first member of the current one.
pub fn cluster_means(values: &[f64], width: f64) -> Vec<f64> {
    let mut v: Vec<f64> = values.iter().copied().filter(|x| x.is_finite()).collect();
    v.sort_by(f64::total_cmp);
    let mut out: Vec<(f64, f64, usize)> = Vec::new();
    for x in v {
        match out.last_mut() {
            Some((first, sum, n)) if x - *first <= width => {
                *sum += x;
                *n += 1;
            }
            _ => out.push((x, x, 1)),
        }
    }
    out.iter().map(|(_, s, n)| s / *n as f64).collect()
}

struct Built {
    inverter: InverterModel,
    grid: grid::GridFit,
}

fn build_one(
    points: &[DvqPoint],
    axes: &Axes,
    smoothing: f64,
    inverter: Option<InverterModel>,
) -> Built {
    let inv = inverter.unwrap_or(InverterModel::zero());
    let gp: Vec<GridPoint> = points
        .iter()
        .map(|p| GridPoint {
            omega_e_rad_s: p.omega_e_rad_s,
            id_a: p.id_a,
            iq_a: p.iq_a,
            value_v: p.dvq_v - inv.dvq_v(p.id_a, p.iq_a),
        })
        .collect();
    let g = grid::fit_grid(&gp, &axes.speed_rad_s, &axes.id_a, &axes.iq_a, smoothing);
    Built {
        inverter: inv,
        grid: g,
    }
}

fn predict(b: &Built, axes: &Axes, p: &DvqPoint) -> f64 {
    b.inverter.dvq_v(p.id_a, p.iq_a)
        + grid::interpolate(
            &b.grid.values,
            &axes.speed_rad_s,
            &axes.id_a,
            &axes.iq_a,
            p.omega_e_rad_s,
            p.id_a,
            p.iq_a,
        )
}

/// Fold of a point: whole operating points (speed, id, iq rounded) go to one fold, so
/// repeated segments of one hold never sit on both sides.
fn fold_of(p: &DvqPoint, folds: usize, speed_step: f64) -> usize {
    let key = (
        (p.omega_e_rad_s / speed_step).round() as i64,
        p.id_a.round() as i64,
        p.iq_a.round() as i64,
    );
    // A fixed integer hash (FNV-1a) keeps folds deterministic across runs and builds.
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for v in [key.0, key.1, key.2] {
        for b in v.to_le_bytes() {
            h ^= b as u64;
            h = h.wrapping_mul(0x0100_0000_01b3);
        }
    }
    (h % folds as u64) as usize
}

/// Cross-validated scores of one representation, one per smoothing candidate.
fn cross_validate(
    points: &[DvqPoint],
    axes: &Axes,
    smoothing: &[f64],
    inverter_options: &InverterOptions,
    with_model: bool,
    speed_step: f64,
) -> Option<Vec<Score>> {
    let folds = inverter_options.holdout_folds.max(2);
    let fold: Vec<usize> = points
        .iter()
        .map(|p| fold_of(p, folds, speed_step))
        .collect();
    #[derive(Default, Clone, Copy)]
    struct Acc {
        sum_k: f64,
        sum_v: f64,
        max_k: f64,
        n: usize,
    }
    let mut acc = vec![Acc::default(); smoothing.len()];
    for f in 0..folds {
        let train: Vec<DvqPoint> = points
            .iter()
            .zip(&fold)
            .filter(|(_, k)| **k != f)
            .map(|(p, _)| *p)
            .collect();
        let test: Vec<&DvqPoint> = points
            .iter()
            .zip(&fold)
            .filter(|(_, k)| **k == f)
            .map(|(p, _)| p)
            .collect();
        if test.is_empty() || train.is_empty() {
            continue;
        }
        let inverter = if with_model {
            Some(
                inverter_fit::fit_inverter(&train, inverter_options)
                    .ok()?
                    .model(),
            )
        } else {
            None
        };
        for (a, &lambda) in acc.iter_mut().zip(smoothing) {
            let b = build_one(&train, axes, lambda, inverter);
            for p in &test {
                let e_v = predict(&b, axes, p) - p.dvq_v;
                let e_k = e_v / p.volts_per_kelvin;
                a.sum_v += e_v * e_v;
                a.sum_k += e_k * e_k;
                a.max_k = a.max_k.max(e_k.abs());
                a.n += 1;
            }
        }
    }
    acc.iter()
        .map(|a| {
            (a.n > 0).then(|| Score {
                rms_k: (a.sum_k / a.n as f64).sqrt(),
                max_abs_k: a.max_k,
                rms_v: (a.sum_v / a.n as f64).sqrt(),
                points: a.n,
            })
        })
        .collect()
}

/// The candidate with the lowest cross-validated RMS: (index, score).
fn best(scores: &[Score]) -> Option<(usize, Score)> {
    scores
        .iter()
        .copied()
        .enumerate()
        .min_by(|a, b| a.1.rms_k.total_cmp(&b.1.rms_k))
}

/// Build the table at `temperature_c` from its ΔVq points.
pub fn build_table(
    temperature_c: f64,
    points: &[DvqPoint],
    grid_options: &GridOptions,
    inverter_options: &InverterOptions,
    rad_s_per_rpm: f64,
    tolerance_c: f64,
    zero_current_tolerance_a: f64,
) -> Result<TableBuild, TableBuildError> {
    if points.is_empty() {
        return Err(TableBuildError::NoPoints {
            temperature_c,
            tolerance_c,
        });
    }
    let loaded = points
        .iter()
        .filter(|p| {
            p.id_a.abs() > zero_current_tolerance_a || p.iq_a.abs() > zero_current_tolerance_a
        })
        .count();
    if loaded < MIN_LOADED_POINTS {
        return Err(TableBuildError::TooFewPoints {
            temperature_c,
            loaded,
            idle: points.len() - loaded,
        });
    }
    let table_err = |source| TableBuildError::Table {
        temperature_c,
        source,
    };
    let axes = axes_for(points, grid_options, rad_s_per_rpm).map_err(table_err)?;
    let speed_step = grid_options.speed_cluster_rpm * rad_s_per_rpm;
    let fit = inverter_fit::fit_inverter(points, inverter_options);
    let (inverter_fit, inverter_fit_error) = match fit {
        Ok(f) => (Some(f), None),
        Err(e) => (None, Some(e.to_string())),
    };
    let smoothing = &grid_options.smoothing;
    let table_scores = cross_validate(
        points,
        &axes,
        smoothing,
        inverter_options,
        false,
        speed_step,
    );
    let (table_pick, score_table) = table_scores
        .as_deref()
        .and_then(best)
        .unwrap_or((0, Score::default()));
    let model_best = if inverter_fit.is_some() {
        cross_validate(points, &axes, smoothing, inverter_options, true, speed_step)
            .as_deref()
            .and_then(best)
    } else {
        None
    };
    let score_model_residual = model_best.map(|(_, s)| s);
    let chosen = match inverter_options.representation {
        Representation::Table => Representation::Table,
        Representation::ModelResidual => {
            if inverter_fit.is_none() {
                return Err(TableBuildError::ModelRequired {
                    temperature_c,
                    reason: inverter_fit_error.unwrap_or_default(),
                });
            }
            Representation::ModelResidual
        }
        Representation::Auto => match score_model_residual {
            Some(s) if s.rms_k < score_table.rms_k => Representation::ModelResidual,
            _ => Representation::Table,
        },
    };
    let (model, pick, score) = match chosen {
        Representation::ModelResidual => (
            inverter_fit.as_ref().map(|f| f.model()),
            model_best.map_or(table_pick, |(i, _)| i),
            score_model_residual.unwrap_or(score_table),
        ),
        _ => (None, table_pick, score_table),
    };
    let smoothing_used = smoothing.get(pick).copied().unwrap_or(0.0);
    let built = build_one(points, &axes, smoothing_used, model);
    // The table's sigma is its cross-validated error, the honest one between points.
    let sigma_v = if score.points > 0 {
        score.rms_v
    } else {
        built.grid.rms_v
    };
    let nodes = built.grid.values.len();
    let extrapolated_nodes = built.grid.extrapolated.iter().filter(|e| **e).count();
    let table = VoltageErrorTable::new(
        temperature_c,
        axes.speed_rad_s.clone(),
        axes.id_a.clone(),
        axes.iq_a.clone(),
        built.inverter,
        built.grid.values,
    )
    .and_then(|t| t.with_quality(built.grid.extrapolated, built.grid.support, sigma_v))
    .map_err(table_err)?;
    Ok(TableBuild {
        temperature_c,
        points: points.len(),
        inverter_fit,
        inverter_fit_error,
        folds: inverter_options.holdout_folds,
        score_table,
        score_model_residual,
        chosen,
        smoothing: smoothing_used,
        extrapolated_nodes,
        nodes,
        table,
    })
}
