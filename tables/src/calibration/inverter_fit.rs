//! Fitting the parametric inverter model (eq. 7-8, [`InverterModel`]) to ΔVq points.
//!
//! ΔVq points from eq. (10) are not the inverter error alone: they also absorb every
//! parameter error of the set used to compute them, `(Ra − Ra*) iq` (speed-independent,
//! linear in iq) and `ωe [(Ld(id) − Ld*) id + Φ(T, iq) − Φ*(T)]` (proportional to speed,
//! smooth in the currents: saturation and cross-saturation). Fitting the inverter model
//! to the raw points would let it bend to those terms. So the fit carries a smooth
//! *nuisance* part alongside, `c0 + ωe (c1 + c2 id + c3 iq + c4 id² + c5 iq² + c6 id iq)`,
//! which is estimated and discarded: what stays in the model is what only the inverter
//! explains (the saturating, current-angle dependent part that is the same at every
//! speed). The nuisance part returns through the residual table.
//!
//! For a fixed knee current the problem is linear (variable projection): the nuisance
//! columns are projected out, the two inverter unknowns (`v_sat_v`, `r_device_ohm`) are
//! solved by bounded least squares, and the knee is found by a log-spaced scan refined
//! by golden-section search. Residuals are weighted by `1/|Φn β ωe|`, so the fit
//! minimises temperature error, not volts: a volt at low speed costs more degrees.

use super::lsq::{self, BoundState, LsqError};
use super::options::InverterOptions;
use crate::voltage_error::InverterModel;
use nalgebra::{DMatrix, DVector};

/// One ΔVq observation for the inverter fit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DvqPoint {
    pub omega_e_rad_s: f64,
    pub id_a: f64,
    pub iq_a: f64,
    pub dvq_v: f64,
    /// Φn β ωe of the point: volts per kelvin of estimate.
    pub volts_per_kelvin: f64,
}

/// A fitted inverter model and how it sits in its bounds.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct InverterFit {
    pub model_v_sat_v: f64,
    pub model_i_knee_a: f64,
    pub model_r_device_ohm: f64,
    pub v_sat_state: BoundState,
    pub i_knee_state: BoundState,
    pub r_device_state: BoundState,
    /// Weighted RMS of the fit including the nuisance part, kelvin.
    pub rms_k: f64,
    pub points: usize,
}

impl InverterFit {
    pub fn model(&self) -> InverterModel {
        InverterModel {
            v_sat_v: self.model_v_sat_v,
            i_knee_a: self.model_i_knee_a,
            r_device_ohm: self.model_r_device_ohm,
        }
    }
}

fn saturation_column(id_a: f64, iq_a: f64, knee_a: f64) -> f64 {
    InverterModel::unit_dvq(id_a, iq_a, knee_a)
}

struct Projected {
    /// Orthonormal basis of the weighted nuisance columns.
    q: DMatrix<f64>,
    b: DVector<f64>,
    w: Vec<f64>,
}

fn nuisance(points: &[DvqPoint]) -> Projected {
    let n = points.len();
    let ws = points
        .iter()
        .map(|p| p.omega_e_rad_s.abs())
        .fold(1e-9, f64::max);
    let is = points
        .iter()
        .map(|p| p.id_a.hypot(p.iq_a))
        .fold(1e-9, f64::max);
    let speeds_differ = {
        let lo = points
            .iter()
            .map(|p| p.omega_e_rad_s)
            .fold(f64::INFINITY, f64::min);
        let hi = points
            .iter()
            .map(|p| p.omega_e_rad_s)
            .fold(f64::NEG_INFINITY, f64::max);
        hi - lo > 0.05 * ws
    };
    let w: Vec<f64> = points
        .iter()
        .map(|p| 1.0 / p.volts_per_kelvin.abs())
        .collect();
    let mut cols: Vec<Vec<f64>> = vec![points.iter().map(|_| 1.0).collect()];
    if speeds_differ {
        // At a single speed every ωe term is a speed-independent term in disguise and
        // would swallow the inverter's shape; then only the offset is a nuisance.
        for f in [
            |_d: f64, _q: f64| 1.0,
            |d: f64, _q: f64| d,
            |_d: f64, q: f64| q,
            |d: f64, _q: f64| d * d,
            |_d: f64, q: f64| q * q,
            |d: f64, q: f64| d * q,
        ] {
            cols.push(
                points
                    .iter()
                    .map(|p| p.omega_e_rad_s / ws * f(p.id_a / is, p.iq_a / is))
                    .collect(),
            );
        }
    }
    let m = DMatrix::from_fn(n, cols.len(), |i, j| cols[j][i] * w[i]);
    // Orthonormal basis by SVD (robust to collinear nuisance columns).
    let svd = m.svd(true, false);
    let u = svd.u.expect("requested");
    let smax = svd.singular_values.iter().cloned().fold(0.0, f64::max);
    let keep: Vec<usize> = (0..svd.singular_values.len())
        .filter(|&k| svd.singular_values[k] > 1e-10 * smax)
        .collect();
    let q = u.select_columns(&keep);
    let b = DVector::from_iterator(n, points.iter().zip(&w).map(|(p, w)| p.dvq_v * w));
    Projected { q, b, w }
}

fn project(q: &DMatrix<f64>, v: &DVector<f64>) -> DVector<f64> {
    v - q * (q.transpose() * v)
}

fn solve_at_knee(
    points: &[DvqPoint],
    proj: &Projected,
    knee_a: f64,
    options: &InverterOptions,
) -> Result<lsq::BoundedSolution, LsqError> {
    let n = points.len();
    let a = DMatrix::from_fn(n, 2, |i, j| {
        let p = &points[i];
        let v = if j == 0 {
            saturation_column(p.id_a, p.iq_a, knee_a)
        } else {
            p.iq_a
        };
        v * proj.w[i]
    });
    let mut ap = a.clone();
    for j in 0..2 {
        let c = project(&proj.q, &a.column(j).into_owned());
        ap.set_column(j, &c);
    }
    let bp = project(&proj.q, &proj.b);
    lsq::bounded_linear_lsq(
        &ap,
        &bp,
        &[options.v_sat_v.min, options.r_device_ohm.min],
        &[options.v_sat_v.max, options.r_device_ohm.max],
    )
}

/// Fit the inverter model to ΔVq points (see the module documentation).
pub fn fit_inverter(
    points: &[DvqPoint],
    options: &InverterOptions,
) -> Result<InverterFit, LsqError> {
    if points.len() < 12 {
        return Err(LsqError::TooFewPoints {
            rows: points.len(),
            unknowns: 12,
        });
    }
    if points.iter().any(|p| {
        !(p.dvq_v.is_finite() && p.volts_per_kelvin.is_finite() && p.volts_per_kelvin != 0.0)
    }) {
        return Err(LsqError::NonFinite);
    }
    let proj = nuisance(points);
    let (lo, hi) = (
        options.i_knee_a.min.max(1e-6),
        options.i_knee_a.max.max(1e-6),
    );
    let cost = |k: f64| -> f64 {
        solve_at_knee(points, &proj, k, options)
            .map(|s| s.cost)
            .unwrap_or(f64::INFINITY)
    };
    // Coarse log-spaced scan, then golden section in log(knee) around the best.
    const SCAN: usize = 48;
    let (llo, lhi) = (lo.ln(), hi.ln());
    let at = |j: usize| (llo + (lhi - llo) * j as f64 / (SCAN - 1) as f64).exp();
    let mut best_j = 0;
    let mut best_c = f64::INFINITY;
    for j in 0..SCAN {
        let c = cost(at(j));
        if c < best_c {
            best_c = c;
            best_j = j;
        }
    }
    if !best_c.is_finite() {
        // Every knee failed: report why a representative one did.
        solve_at_knee(points, &proj, at(SCAN / 2), options)?;
        return Err(LsqError::NonFinite);
    }
    let mut a = at(best_j.saturating_sub(1)).ln();
    let mut b = at((best_j + 1).min(SCAN - 1)).ln();
    let g = 0.5 * (5f64.sqrt() - 1.0);
    let mut x1 = b - g * (b - a);
    let mut x2 = a + g * (b - a);
    let (mut f1, mut f2) = (cost(x1.exp()), cost(x2.exp()));
    for _ in 0..60 {
        if f1 <= f2 {
            b = x2;
            x2 = x1;
            f2 = f1;
            x1 = b - g * (b - a);
            f1 = cost(x1.exp());
        } else {
            a = x1;
            x1 = x2;
            f1 = f2;
            x2 = a + g * (b - a);
            f2 = cost(x2.exp());
        }
        if (b - a).abs() < 1e-6 {
            break;
        }
    }
    let mut knee = (0.5 * (a + b)).exp();
    if cost(knee) > best_c {
        knee = at(best_j);
    }
    let sol = solve_at_knee(points, &proj, knee, options)?;
    let knee_tol = 1e-6 * (hi - lo).max(1e-12);
    let i_knee_state = if knee <= lo + knee_tol {
        BoundState::AtLower
    } else if knee >= hi - knee_tol {
        BoundState::AtUpper
    } else {
        BoundState::Free
    };
    Ok(InverterFit {
        model_v_sat_v: sol.x[0],
        model_i_knee_a: knee,
        model_r_device_ohm: sol.x[1],
        v_sat_state: sol.state[0],
        i_knee_state,
        r_device_state: sol.state[1],
        rms_k: (sol.cost / points.len() as f64).sqrt(),
        points: points.len(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn recovers_the_model_under_speed_proportional_nuisance() {
        let truth = InverterModel {
            v_sat_v: 4.5,
            i_knee_a: 6.0,
            r_device_ohm: 2.5e-3,
        };
        let mut pts = Vec::new();
        for &w in &[500.0, 1000.0, 1500.0] {
            for k in 0..13 {
                for m in 0..17 {
                    let id = -240.0 + 20.0 * k as f64;
                    let iq = -240.0 + 30.0 * m as f64;
                    // Saturation-like nuisance proportional to speed, plus an Ra error.
                    let nuisance = w * (2e-6 * id + 1e-9 * iq * iq) + 1e-3 * iq;
                    pts.push(DvqPoint {
                        omega_e_rad_s: w,
                        id_a: id,
                        iq_a: iq,
                        dvq_v: truth.dvq_v(id, iq) + nuisance,
                        volts_per_kelvin: -7e-5 * w,
                    });
                }
            }
        }
        let fit = fit_inverter(&pts, &InverterOptions::default()).unwrap();
        assert!((fit.model_v_sat_v - 4.5).abs() < 1e-3, "{fit:?}");
        assert!((fit.model_i_knee_a - 6.0).abs() < 1e-2, "{fit:?}");
        // The Ra error is indistinguishable from the device slope and lands there.
        assert!((fit.model_r_device_ohm - 3.5e-3).abs() < 1e-5, "{fit:?}");
    }
}
