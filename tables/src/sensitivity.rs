//! Sensitivity of eq. (3) to its inputs (paper, Table 1), used for the estimate's
//! uncertainty.
//!
//! With `N = vq* − Ra iq − (Ld id + Φn) ωe − ΔVq` and `T̂ − T0 = N / (Φn β ωe)`:
//!
//! | input | ∂T̂/∂x | per 1 % of x |
//! |---|---|---|
//! | ΔVq | `−1/(Φn β ωe)` | (°C/V, not per %) |
//! | Φn | `−1/(Φn β) − (T̂ − T0)/Φn` | `−0.01/β − 0.01 (T̂ − T0)` |
//! | β | `−(T̂ − T0)/β` | `−0.01 (T̂ − T0)` |
//! | Ld | `−id/(Φn β)` | `−0.01 Ld id/(Φn β)` |
//! | Ra | `−iq/(Φn β ωe)` | `−0.01 Ra iq/(Φn β ωe)` |
//!
//! The Φn and β rows depend on where T̂ sits: [`sensitivity`] evaluates them at
//! `T̂ = T0`, the estimator at its present estimate with [`sensitivity_at`].
//!
//! ## Reproducing Table 1
//! At id = −40√3 A, iq = 60√3 A, 4 pole pairs, [`MotorParameters::PAPER_75KW`]:
//! * the ΔVq column (28.45, 18.96, 14.20 °C/V at 1200/1800/2400 min⁻¹) is `1/(Φn|β|ωe)`
//!   and implies Φn·|β| = 6.99e-5, 6.99e-5, 7.00e-5 Wb/K: one constant, reproduced
//!   within 0.2 %;
//! * the Ld column (−1.27, −1.26, −1.26) is speed independent as the formula says and
//!   gives Ld ≈ 0.128 mH; the Ra column falls as 1/ωe and gives Ra ≈ 7.96 mΩ;
//! * the Φn and β columns cannot be reproduced at T̂ = T0 (there the β row is zero and
//!   the Φn row is the speed-independent −0.01/β). Both are reproduced, however, by the
//!   same T̂ − T0 ≈ −258, −137, −61 K per speed: the paper's Φn column minus its β
//!   column is 9.67 °C/% at all three speeds, which is −0.01/β with β = −0.1034 %/K.
//!   So the paper evaluated the partial derivatives at a T̂ well below T0, most likely
//!   eq. (9)'s T̂ (ΔVq = 0) from its measured vq*, which the uncompensated inverter
//!   error pulls far down, and more so at low speed. Those voltages are not published,
//!   so the speed pattern of these two columns can only be reproduced from the implied
//!   T̂ (tests/sensitivity_table1.rs), not predicted.

use crate::model::ParameterSigma;
use crate::params::MotorParameters;

/// Partial derivatives of eq. (3) at one operating point.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Sensitivity {
    /// °C per volt of ΔVq error.
    pub c_per_v_dvq: f64,
    /// °C per 1 % error of Φn.
    pub c_per_pct_flux: f64,
    /// °C per 1 % error of β.
    pub c_per_pct_beta: f64,
    /// °C per 1 % error of Ld.
    pub c_per_pct_ld: f64,
    /// °C per 1 % error of Ra.
    pub c_per_pct_ra: f64,
}

/// Sensitivity of eq. (3) at (ωe, id, iq) for an estimate at the reference
/// temperature T0, where the Φn and β terms reduce to their intrinsic parts.
pub fn sensitivity(p: &MotorParameters, omega_e_rad_s: f64, id_a: f64, iq_a: f64) -> Sensitivity {
    sensitivity_at(p, omega_e_rad_s, id_a, iq_a, p.t0_c)
}

/// Sensitivity of eq. (3) at (ωe, id, iq) for an estimate `t_hat_c`.
///
/// Infinite or NaN at ωe = 0, like eq. (3) itself.
pub fn sensitivity_at(
    p: &MotorParameters,
    omega_e_rad_s: f64,
    id_a: f64,
    iq_a: f64,
    t_hat_c: f64,
) -> Sensitivity {
    sensitivity_with_inverses(
        p,
        1.0 / (p.flux_wb * p.beta_per_k),
        1.0 / omega_e_rad_s,
        id_a,
        iq_a,
        t_hat_c,
    )
}

/// [`sensitivity_at`] from precomputed `1/(Φn β)` and `1/ωe`: the estimator's
/// per-sample path, free of divisions.
#[inline]
pub(crate) fn sensitivity_with_inverses(
    p: &MotorParameters,
    inv_flux_beta: f64,
    inv_omega: f64,
    id_a: f64,
    iq_a: f64,
    t_hat_c: f64,
) -> Sensitivity {
    let inv_denominator = inv_flux_beta * inv_omega;
    let rise_k = t_hat_c - p.t0_c;
    Sensitivity {
        c_per_v_dvq: -inv_denominator,
        // −0.01/β = −0.01 Φn/(Φn β)
        c_per_pct_flux: -0.01 * p.flux_wb * inv_flux_beta - 0.01 * rise_k,
        c_per_pct_beta: -0.01 * rise_k,
        c_per_pct_ld: -0.01 * p.ld_h * id_a * inv_flux_beta,
        c_per_pct_ra: -0.01 * p.ra_ohm * iq_a * inv_denominator,
    }
}

impl Sensitivity {
    /// One-sigma temperature error from independent one-sigma input errors, in
    /// quadrature: ΔVq in volt, parameters in percent.
    #[inline]
    pub fn combine(&self, sigma_dvq_v: f64, sigma_pct: &ParameterSigma) -> f64 {
        let terms = [
            self.c_per_v_dvq * sigma_dvq_v,
            self.c_per_pct_flux * sigma_pct.flux_pct,
            self.c_per_pct_beta * sigma_pct.beta_pct,
            self.c_per_pct_ld * sigma_pct.ld_pct,
            self.c_per_pct_ra * sigma_pct.ra_pct,
        ];
        terms.iter().map(|t| t * t).sum::<f64>().sqrt()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The analytic partials agree with central finite differences of eq. (3).
    #[test]
    fn partials_match_finite_differences() {
        let p = MotorParameters::PAPER_75KW;
        let (w, id, iq, dvq) = (753.98, -69.28, 103.92, 2.5);
        let t_true = 55.0;
        let vq = p.vq_steady_v(w, id, iq, t_true, dvq);
        let t_hat = p.temperature_c(vq, w, id, iq, dvq);
        let s = sensitivity_at(&p, w, id, iq, t_hat);
        let eval = |q: MotorParameters, dv: f64| q.temperature_c(vq, w, id, iq, dv);
        let h = 1e-4;
        let fd_dvq = (eval(p, dvq + h) - eval(p, dvq - h)) / (2.0 * h);
        assert!((fd_dvq - s.c_per_v_dvq).abs() < 1e-6 * s.c_per_v_dvq.abs());
        let pct = |f: &dyn Fn(&mut MotorParameters, f64)| {
            let (mut a, mut b) = (p, p);
            f(&mut a, 1.0 + 1e-6);
            f(&mut b, 1.0 - 1e-6);
            (eval(a, dvq) - eval(b, dvq)) / 2e-6 * 0.01
        };
        let close = |fd: f64, an: f64| {
            assert!(
                (fd - an).abs() < 1e-5 * (1.0 + an.abs()),
                "fd {fd} analytic {an}"
            )
        };
        close(pct(&|q, k| q.flux_wb *= k), s.c_per_pct_flux);
        close(pct(&|q, k| q.beta_per_k *= k), s.c_per_pct_beta);
        close(pct(&|q, k| q.ld_h *= k), s.c_per_pct_ld);
        close(pct(&|q, k| q.ra_ohm *= k), s.c_per_pct_ra);
    }

    #[test]
    fn combine_is_quadrature() {
        let s = Sensitivity {
            c_per_v_dvq: 3.0,
            c_per_pct_flux: 4.0,
            ..Default::default()
        };
        let sigma = ParameterSigma {
            flux_pct: 1.0,
            beta_pct: 0.0,
            ld_pct: 0.0,
            ra_pct: 0.0,
        };
        assert!((s.combine(1.0, &sigma) - 5.0).abs() < 1e-12);
    }
}
