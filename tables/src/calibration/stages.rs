//! The paper's staged bounded optimisation (section 4), two unknowns at a time.
//!
//! 1. Φn, β from the no-load flux `vq*/ωe` at zero current against magnet temperature,
//!    a straight line per eq. (2).
//! 2. Ld and a constant ΔVq from id < 0, iq = 0 (eq. 5).
//! 3. Ra and a constant ΔVq from id = 0, iq > 0 and from id = 0, iq < 0 (eq. 6).
//!
//! Stages 2 and 3 minimise Σ (Tpm − T̂)², the paper's cost (eq. 4), which is linear in
//! the two unknowns once Φn and β are known; they run once per current region.

use super::lsq::{self, BoundState, LmOptions, LsqError};
use super::options::{BoundedValue, Bounds};
use super::points::{PointClass, SteadyPoint};
use crate::extension::{ExtensionTerm, Multiplier};
use crate::params::CurrentRegion;
use nalgebra::{DMatrix, DVector};

/// Which stage.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub enum Stage {
    Flux,
    Inductance,
    Resistance,
}

impl Stage {
    pub fn name(self) -> &'static str {
        match self {
            Stage::Flux => "stage 1 (Φn, β from no-load back-EMF)",
            Stage::Inductance => "stage 2 (Ld, ΔVq from id<0, iq=0)",
            Stage::Resistance => "stage 3 (Ra, ΔVq from id=0, iq≠0)",
        }
    }

    /// How to record data this stage can use.
    pub fn how_to_record(self, class: PointClass) -> &'static str {
        match (self, class) {
            (Stage::Flux, _) => {
                "drive the motor from the load machine with zero current at one or more constant speeds while the magnet temperature changes by at least 20 K (thermocouple on the magnet), e.g. `pmtemp simulate --scenario backemf`"
            }
            (Stage::Inductance, _) => {
                "hold constant speed and step id* through negative values with iq* = 0, holding each step until currents settle, in both the small and the large current region, e.g. `pmtemp simulate --scenario staircase-30`"
            }
            (_, PointClass::ZeroIdNegativeIq) => {
                "hold constant speed and step iq* through negative values with id* = 0 (generating), small and large currents, e.g. `pmtemp simulate --scenario staircase-30`"
            }
            _ => {
                "hold constant speed and step iq* through positive values with id* = 0 (motoring), small and large currents, e.g. `pmtemp simulate --scenario staircase-30`"
            }
        }
    }
}

/// A stage that cannot be completed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum StageError {
    #[error(
        "{stage}: no usable steady segment {what}; to calibrate, {hint}",
        stage = stage.name(),
        hint = stage.how_to_record(*class)
    )]
    NoPoints {
        stage: Stage,
        class: PointClass,
        what: String,
    },
    #[error(
        "{stage}: cannot be solved from {points} segments {what}: {source}; {advice}",
        stage = stage.name()
    )]
    Unsolvable {
        stage: Stage,
        what: String,
        points: usize,
        #[source]
        source: LsqError,
        advice: String,
    },
}

/// Result of stage 1.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct FluxFit {
    pub flux_wb: f64,
    pub beta_per_k: f64,
    pub flux_state: BoundState,
    pub beta_state: BoundState,
    pub points: usize,
    pub t_min_c: f64,
    pub t_max_c: f64,
    /// RMS of the flux residual, weber.
    pub rms_wb: f64,
    /// The same expressed as temperature (residual / (Φn β)), kelvin.
    pub rms_k: f64,
    /// The flux's second order in temperature, when the data show one.
    pub curvature: Option<FluxCurvature>,
}

/// A second-order term of Φ(T) that stage 1's data show beyond their scatter.
///
/// Eq. (2) is a straight line; a real magnet's remanence bends (NdFeB's β2 is of order
/// −1e-6 /K²). A table absorbs the flux at its own calibration temperature, so the
/// bend costs nothing there and grows quadratically away from it: at 106 °C with tables
/// at 30 and 70 °C a β2 of −1e-6 /K² reads +2.5 K. The quadratic
/// `flux = q0 + q1 ΔT + q2 ΔT²` is kept as the difference `D(T)` from the stored line
/// Φn (1 + β ΔT), which the estimator adds as the model extension `flux_curvature`:
/// `ωe·(D(T̂) − D(T_cal))`, zero at each table's temperature.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct FluxCurvature {
    /// q1 − Φn β: the first-order part of D, Wb/K.
    pub slope_wb_per_k: f64,
    /// q2: the second-order part of D, Wb/K².
    pub curvature_wb_per_k2: f64,
    /// q2 / Φn, for comparison with a data sheet, 1/K².
    pub beta2_per_k2: f64,
    /// F statistic of the quadratic against the straight line (1 and n − 3 degrees of
    /// freedom).
    pub f_statistic: f64,
    /// Largest departure of the quadratic from its chord over the data's temperature
    /// span, kelvin: how much the bend matters where it was measured.
    pub departure_k: f64,
}

/// Effect name of the terms [`FluxCurvature::extension_terms`] writes.
pub const FLUX_CURVATURE_EFFECT: &str = "flux_curvature";

impl FluxCurvature {
    /// D(T) − D(T_cal), Wb: the flux at `t_c` that a table calibrated at `t_cal_c`
    /// lacks (T0 = `t0_c`).
    pub fn flux_change_wb(&self, t_c: f64, t_cal_c: f64, t0_c: f64) -> f64 {
        let deviation_k = t_c - t_cal_c;
        self.slope_wb_per_k * deviation_k
            + self.curvature_wb_per_k2 * deviation_k * (deviation_k + 2.0 * (t_cal_c - t0_c))
    }

    /// The bend as model extension terms: ωe·(D(T̂) − D(T_cal)).
    pub fn extension_terms(&self) -> Vec<ExtensionTerm> {
        [
            (Multiplier::OmegaTemperatureDeviation, self.slope_wb_per_k),
            (Multiplier::OmegaFluxCurvature, self.curvature_wb_per_k2),
        ]
        .into_iter()
        .map(|(multiplier, coefficient)| ExtensionTerm {
            effect: FLUX_CURVATURE_EFFECT.into(),
            channel: None,
            reference: Vec::new(),
            multiplier,
            coefficient,
        })
        .collect()
    }
}

/// A bend is accepted at F above the 0.1 % point of F(1, ∞) (χ²₁): a linear motor's
/// data pass it once in a thousand calibrations.
const CURVATURE_F_CRITICAL: f64 = 10.83;
/// A bend that moves eq. (3) by less than this over the measured span is not worth a
/// model term, however significant (noise-free simulated data make everything
/// significant), kelvin.
const MIN_CURVATURE_DEPARTURE_K: f64 = 0.1;
/// The F test needs residual degrees of freedom to judge the scatter.
const MIN_CURVATURE_POINTS: usize = 8;

/// The quadratic of stage 1 against the line `flux_wb (1 + beta_per_k ΔT)` (`None`
/// when the data do not justify it).
fn fit_curvature(flux: &[f64], dt: &[f64], flux_wb: f64, beta_per_k: f64) -> Option<FluxCurvature> {
    let n = flux.len();
    if n < MIN_CURVATURE_POINTS {
        return None;
    }
    let dt_min = dt.iter().copied().fold(f64::INFINITY, f64::min);
    let dt_max = dt.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    // Centred and scaled so that the normal equations are well conditioned.
    let centre_k = 0.5 * (dt_min + dt_max);
    let half_span_k = 0.5 * (dt_max - dt_min);
    if half_span_k <= 0.0 {
        return None;
    }
    let u: Vec<f64> = dt.iter().map(|d| (d - centre_k) / half_span_k).collect();
    let b = DVector::from_column_slice(flux);
    let rss = |columns: usize| -> Option<(DVector<f64>, f64)> {
        let a = DMatrix::from_fn(n, columns, |i, j| u[i].powi(j as i32));
        let x = a.clone().svd(true, true).solve(&b, 1e-14).ok()?;
        let r = &a * &x - &b;
        Some((x, r.norm_squared()))
    };
    let (_, rss_line) = rss(2)?;
    let (x, rss_quad) = rss(3)?;
    let f_statistic = (rss_line - rss_quad) / (rss_quad / (n - 3) as f64);
    // Back from u to ΔT: q0 + q1 ΔT + q2 ΔT² with ΔT = centre + half_span·u.
    let q2 = x[2] / (half_span_k * half_span_k);
    let q1 = x[1] / half_span_k - 2.0 * q2 * centre_k;
    // The quadratic's largest departure from its own chord over the span, at its
    // middle: q2·half_span².
    let departure_k = (q2 * half_span_k * half_span_k / (flux_wb * beta_per_k)).abs();
    let significant = f_statistic.is_nan() || f_statistic > CURVATURE_F_CRITICAL;
    (significant && departure_k >= MIN_CURVATURE_DEPARTURE_K && q1.is_finite() && q2.is_finite())
        .then_some(FluxCurvature {
            slope_wb_per_k: q1 - flux_wb * beta_per_k,
            curvature_wb_per_k2: q2,
            beta2_per_k2: q2 / flux_wb,
            f_statistic,
            departure_k,
        })
}

/// Stage 1: Φn and β by least squares of `vq*/ωe` against magnet temperature.
pub fn fit_flux(
    points: &[&SteadyPoint],
    t0_c: f64,
    flux_wb: BoundedValue,
    beta_per_k: BoundedValue,
) -> Result<FluxFit, StageError> {
    let what = "at zero current with a thermocouple".to_string();
    if points.is_empty() {
        return Err(StageError::NoPoints {
            stage: Stage::Flux,
            class: PointClass::ZeroCurrent,
            what,
        });
    }
    let flux: Vec<f64> = points
        .iter()
        .map(|p| p.vq_ref_v / p.omega_e_rad_s)
        .collect();
    let dt: Vec<f64> = points.iter().map(|p| p.t_magnet_c - t0_c).collect();
    let t_min_c = points
        .iter()
        .map(|p| p.t_magnet_c)
        .fold(f64::INFINITY, f64::min);
    let t_max_c = points
        .iter()
        .map(|p| p.t_magnet_c)
        .fold(f64::NEG_INFINITY, f64::max);
    // A straight line through a narrow temperature band has an arbitrary slope.
    const MIN_SPAN_K: f64 = 5.0;
    if points.len() < 3 || t_max_c - t_min_c < MIN_SPAN_K {
        return Err(StageError::Unsolvable {
            stage: Stage::Flux,
            what,
            points: points.len(),
            source: LsqError::Unidentifiable {
                condition: f64::INFINITY,
            },
            advice: format!(
                "the magnet temperature spans only {:.1} K ({:.1} to {:.1} °C) over {} points; β needs at least {MIN_SPAN_K} K and 3 points: {}",
                (t_max_c - t_min_c).max(0.0),
                t_min_c,
                t_max_c,
                points.len(),
                Stage::Flux.how_to_record(PointClass::ZeroCurrent)
            ),
        });
    }
    // Linear fit flux = a + b ΔT as the starting point, then the bounded fit in the
    // physical unknowns (Φn, β) whose bounds the user gave.
    let a = DMatrix::from_fn(points.len(), 2, |i, j| if j == 0 { 1.0 } else { dt[i] });
    let b = DVector::from_column_slice(&flux);
    let lin = a
        .clone()
        .svd(true, true)
        .solve(&b, 1e-14)
        .map_err(|_| LsqError::NonFinite)
        .map_err(|source| unsolvable_flux(points.len(), source))?;
    let x0 = [lin[0], lin[1] / lin[0]];
    let residuals = |x: &[f64], r: &mut [f64]| {
        for i in 0..flux.len() {
            r[i] = x[0] * (1.0 + x[1] * dt[i]) - flux[i];
        }
    };
    let sol = lsq::bounded_levenberg_marquardt(
        residuals,
        flux.len(),
        &x0,
        &[flux_wb.min, beta_per_k.min],
        &[flux_wb.max, beta_per_k.max],
        LmOptions::default(),
    )
    .map_err(|source| unsolvable_flux(points.len(), source))?;
    let rms_wb = (sol.cost / flux.len() as f64).sqrt();
    let curvature = fit_curvature(&flux, &dt, sol.x[0], sol.x[1]);
    Ok(FluxFit {
        flux_wb: sol.x[0],
        beta_per_k: sol.x[1],
        flux_state: sol.state[0],
        beta_state: sol.state[1],
        points: points.len(),
        t_min_c,
        t_max_c,
        rms_wb,
        rms_k: rms_wb / (sol.x[0] * sol.x[1]).abs(),
        curvature,
    })
}

fn unsolvable_flux(points: usize, source: LsqError) -> StageError {
    StageError::Unsolvable {
        stage: Stage::Flux,
        what: "at zero current".into(),
        points,
        source,
        advice: Stage::Flux.how_to_record(PointClass::ZeroCurrent).into(),
    }
}

/// Result of stage 2 or 3 in one class and region.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct LinearFit {
    pub stage: Stage,
    pub class: PointClass,
    pub region: CurrentRegion,
    /// Ld (henry) for stage 2, Ra (ohm) for stage 3.
    pub coefficient: f64,
    pub coefficient_state: BoundState,
    /// The constant ΔVq of this class and region, volt.
    pub dvq_v: f64,
    pub dvq_state: BoundState,
    pub points: usize,
    /// Residual temperature error of the fit, kelvin.
    pub rms_k: f64,
    pub max_abs_k: f64,
    pub condition: f64,
}

impl LinearFit {
    pub fn on_bound(&self) -> bool {
        self.coefficient_state != BoundState::Free || self.dvq_state != BoundState::Free
    }
}

/// Known parameters a linear stage holds fixed.
#[derive(Debug, Clone, Copy)]
pub struct Fixed {
    pub t0_c: f64,
    pub flux_wb: f64,
    pub beta_per_k: f64,
    /// Ld for stage 3's small leak of id (|id| within the zero tolerance).
    pub ld_h: f64,
    /// Ra for stage 2's small leak of iq.
    pub ra_ohm: f64,
}

/// Stage 2 (`Stage::Inductance`, unknowns Ld and ΔVq, eq. 5) or stage 3
/// (`Stage::Resistance`, unknowns Ra and ΔVq, eq. 6) on the points of one class and
/// region.
pub fn fit_linear(
    stage: Stage,
    class: PointClass,
    region: CurrentRegion,
    points: &[&SteadyPoint],
    fixed: Fixed,
    coefficient: BoundedValue,
    dvq_v: Bounds,
) -> Result<LinearFit, StageError> {
    let what = format!(
        "with {} in the {} current region",
        class.name(),
        region.name()
    );
    if points.is_empty() {
        return Err(StageError::NoPoints { stage, class, what });
    }
    let k_of = |p: &SteadyPoint| fixed.flux_wb * fixed.beta_per_k * p.omega_e_rad_s;
    // T̂ = T0 + (vq − Φn ωe − [known term] − c·x − ΔVq) / (Φn β ωe), so
    // Tpm − T̂ = A·(c, ΔVq) − b with A = (x/K, 1/K), b = T0 + (vq − Φn ωe − known)/K − Tpm.
    let n = points.len();
    let mut a = DMatrix::zeros(n, 2);
    let mut b = DVector::zeros(n);
    for (i, p) in points.iter().enumerate() {
        let k = k_of(p);
        let (x, known) = match stage {
            Stage::Inductance => (p.omega_e_rad_s * p.id_a, fixed.ra_ohm * p.iq_a),
            _ => (p.iq_a, fixed.ld_h * p.id_a * p.omega_e_rad_s),
        };
        a[(i, 0)] = x / k;
        a[(i, 1)] = 1.0 / k;
        b[i] =
            fixed.t0_c + (p.vq_ref_v - fixed.flux_wb * p.omega_e_rad_s - known) / k - p.t_magnet_c;
    }
    let sol = lsq::bounded_linear_lsq(
        &a,
        &b,
        &[coefficient.min, dvq_v.min],
        &[coefficient.max, dvq_v.max],
    )
    .map_err(|source| {
        let advice = match (&source, stage) {
            (LsqError::Unidentifiable { .. } | LsqError::TooFewPoints { .. }, Stage::Inductance) => {
                "Ld and ΔVq separate only when ωe·id varies: record several id steps (and speeds) in this region"
            }
            (LsqError::Unidentifiable { .. } | LsqError::TooFewPoints { .. }, _) => {
                "Ra and ΔVq separate only when iq varies: record several iq steps in this region"
            }
            _ => "check the recording for implausible values",
        };
        StageError::Unsolvable {
            stage,
            what: what.clone(),
            points: n,
            source,
            advice: advice.into(),
        }
    })?;
    let x = DVector::from_column_slice(&sol.x);
    let r = &a * x - &b;
    let rms_k = (r.norm_squared() / n as f64).sqrt();
    let max_abs_k = r.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    Ok(LinearFit {
        stage,
        class,
        region,
        coefficient: sol.x[0],
        coefficient_state: sol.state[0],
        dvq_v: sol.x[1],
        dvq_state: sol.state[1],
        points: n,
        rms_k,
        max_abs_k,
        condition: sol.condition,
    })
}
