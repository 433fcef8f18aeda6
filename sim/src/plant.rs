//! The electrical plant: flux linkages with saturation, resistance, the inverter's
//! voltage error of eq. (7)(8), and the voltage equation (1). Pure functions, public so
//! that tests (and anyone checking the simulator) can evaluate the same equations.
//!
//! Power-invariant dq throughout: the Park transform is √(2/3) [cos θ, cos(θ − 2π/3),
//! cos(θ + 2π/3); −sin θ, −sin(θ − 2π/3), −sin(θ + 2π/3)] as in eq. (8), and its
//! transpose maps dq back to phases.

use crate::scenario::{Effects, InverterConfig, MotorConfig};
use std::f64::consts::FRAC_PI_2;
use std::sync::OnceLock;

/// √(2/3).
pub const SQRT_2_3: f64 = 0.816_496_580_927_726;
const SQRT_3_2: f64 = 0.866_025_403_784_438_6; // √3 / 2

/// Smallest differential inductance left by saturation, as a fraction of L0. The
/// saturation law keeps (1 − s) anyway; this only guards the derivative.
const MIN_INDUCTANCE_FRACTION: f64 = 0.05;

/// cos and sin of θ, θ − 2π/3, θ + 2π/3 (one `sin_cos` call).
#[inline]
fn three_phase_angles(theta_e_rad: f64) -> ([f64; 3], [f64; 3]) {
    let (s, c) = theta_e_rad.sin_cos();
    let cos = [c, -0.5 * c + SQRT_3_2 * s, -0.5 * c - SQRT_3_2 * s];
    let sin = [s, -0.5 * s - SQRT_3_2 * c, -0.5 * s + SQRT_3_2 * c];
    (cos, sin)
}

/// Phase quantities (u, v, w) to power-invariant dq at electrical angle θe.
#[inline]
pub fn abc_to_dq(theta_e_rad: f64, abc: [f64; 3]) -> [f64; 2] {
    let (cos, sin) = three_phase_angles(theta_e_rad);
    let d = cos[0] * abc[0] + cos[1] * abc[1] + cos[2] * abc[2];
    let q = -(sin[0] * abc[0] + sin[1] * abc[1] + sin[2] * abc[2]);
    [SQRT_2_3 * d, SQRT_2_3 * q]
}

/// Power-invariant dq to phase quantities (u, v, w) at electrical angle θe.
#[inline]
pub fn dq_to_abc(theta_e_rad: f64, dq: [f64; 2]) -> [f64; 3] {
    let (cos, sin) = three_phase_angles(theta_e_rad);
    let [d, q] = dq;
    [
        SQRT_2_3 * (cos[0] * d - sin[0] * q),
        SQRT_2_3 * (cos[1] * d - sin[1] * q),
        SQRT_2_3 * (cos[2] * d - sin[2] * q),
    ]
}

/// The per-phase voltage error at one instant: ΔV_k = A tanh(i_k / i_knee) + r i_k.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PhaseError {
    /// A: dead-time error plus device threshold, V (the part that saturates).
    pub amplitude_v: f64,
    /// r: device slope resistance, Ω.
    pub slope_ohm: f64,
    /// i_knee, A; 0 gives a hard sign as in eq. (8).
    pub knee_current_a: f64,
}

impl PhaseError {
    /// The error model of the inverter at its present DC-link voltage, switching
    /// frequency and heatsink temperature, with the effect switches applied.
    pub fn new(
        inv: &InverterConfig,
        effects: &Effects,
        vdc_v: f64,
        f_sw_hz: f64,
        t_heatsink_c: f64,
    ) -> Self {
        let vdc_eff_v = inv.vdc_nominal_v + effects.vdc_dead_time * (vdc_v - inv.vdc_nominal_v);
        let f_sw_eff_hz =
            inv.f_sw_nominal_hz + effects.fsw_dead_time * (f_sw_hz - inv.f_sw_nominal_hz);
        let dead_time_v = inv.dead_time_s * f_sw_eff_hz * vdc_eff_v;
        // A device drop cannot turn negative however cold the heatsink.
        let device = (1.0
            + effects.heatsink_device_drop
                * inv.device_temp_coeff_per_k
                * (t_heatsink_c - inv.heatsink_ref_c))
            .max(0.0);
        Self {
            amplitude_v: effects.inverter_error * (dead_time_v + inv.threshold_v * device),
            slope_ohm: effects.inverter_error * inv.slope_ohm * device,
            knee_current_a: inv.knee_current_a,
        }
    }

    /// ΔV of one phase carrying `i_a`, V.
    #[inline]
    pub fn phase_v(&self, i_a: f64) -> f64 {
        let shape = if self.knee_current_a > 0.0 {
            (i_a / self.knee_current_a).tanh()
        } else if i_a > 0.0 {
            1.0
        } else if i_a < 0.0 {
            -1.0
        } else {
            0.0
        };
        self.amplitude_v * shape + self.slope_ohm * i_a
    }

    /// [ΔVd, ΔVq] at rotor angle θe with dq current (id, iq): eq. (7)(8), with the phase
    /// currents taken from the dq current at the actual angle.
    #[inline]
    pub fn dq_v(&self, theta_e_rad: f64, id_a: f64, iq_a: f64) -> [f64; 2] {
        let (cos, sin) = three_phase_angles(theta_e_rad);
        let mut d = 0.0;
        let mut q = 0.0;
        for k in 0..3 {
            let i_k = SQRT_2_3 * (cos[k] * id_a - sin[k] * iq_a);
            let dv = self.phase_v(i_k);
            d += cos[k] * dv;
            q -= sin[k] * dv;
        }
        [SQRT_2_3 * d, SQRT_2_3 * q]
    }

    /// [ΔVd, ΔVq] averaged over one electrical period at constant (id, iq), fast.
    ///
    /// Averaged over θe the ripple cancels and the error lies along the current vector:
    /// mean = (A g(|i| / i_knee) + r |i|) i / |i|, with
    /// g(x) = 6√(2/3)/π ∫₀^{π/2} cos φ tanh(√(2/3) x cos φ) dφ (g(x) ≈ x for small x,
    /// → 6√(2/3)/π = 1.559 for large x: the hard-sign value). g is tabulated once per
    /// process; the result agrees with [`PhaseError::mean_dq_v`] to about 1e-6 relative.
    #[inline]
    pub fn period_mean_dq_v(&self, id_a: f64, iq_a: f64) -> [f64; 2] {
        let i_abs = id_a.hypot(iq_a);
        if i_abs == 0.0 {
            return [0.0, 0.0];
        }
        let g = if self.knee_current_a > 0.0 {
            mean_shape(i_abs / self.knee_current_a)
        } else {
            MEAN_SHAPE_LIMIT
        };
        let along = self.amplitude_v * g + self.slope_ohm * i_abs;
        [along * id_a / i_abs, along * iq_a / i_abs]
    }

    /// [ΔVd, ΔVq] averaged over one electrical period at constant (id, iq), by the
    /// midpoint rule on `points` angles (the error repeats every π/3, so 600 points give
    /// 100 per ripple period).
    pub fn mean_dq_v(&self, id_a: f64, iq_a: f64, points: usize) -> [f64; 2] {
        let n = points.max(1);
        let mut sum = [0.0; 2];
        for j in 0..n {
            let theta = std::f64::consts::TAU * (j as f64 + 0.5) / n as f64;
            let [d, q] = self.dq_v(theta, id_a, iq_a);
            sum[0] += d;
            sum[1] += q;
        }
        [sum[0] / n as f64, sum[1] / n as f64]
    }
}

/// 6√(2/3)/π: the period-mean shape g(x) of a hard sign.
const MEAN_SHAPE_LIMIT: f64 = 6.0 * SQRT_2_3 / std::f64::consts::PI;
/// Intervals of the g table in u = 1 / (1 + x), which maps x in [0, ∞) onto (0, 1].
const MEAN_SHAPE_INTERVALS: usize = 2000;

fn mean_shape_integral(x: f64) -> f64 {
    // Midpoint rule on [0, π/2]; the tanh turns sharp near φ = π/2 for large x (width
    // about 1/x), so the points grow with x to keep ~15 inside that width.
    let n = (400.0 + 20.0 * x).min(20_000.0) as usize;
    let h = FRAC_PI_2 / n as f64;
    let b = SQRT_2_3 * x;
    let sum: f64 = (0..n)
        .map(|j| {
            let c = ((j as f64 + 0.5) * h).cos();
            c * (b * c).tanh()
        })
        .sum();
    MEAN_SHAPE_LIMIT * sum * h
}

/// g(x) of [`PhaseError::period_mean_dq_v`], linear interpolation in u = 1 / (1 + x).
fn mean_shape(x: f64) -> f64 {
    static TABLE: OnceLock<Vec<f64>> = OnceLock::new();
    let table = TABLE.get_or_init(|| {
        (0..=MEAN_SHAPE_INTERVALS)
            .map(|j| {
                let u = j as f64 / MEAN_SHAPE_INTERVALS as f64;
                if j == 0 {
                    MEAN_SHAPE_LIMIT
                } else {
                    mean_shape_integral((1.0 - u) / u)
                }
            })
            .collect()
    });
    let pos = MEAN_SHAPE_INTERVALS as f64 / (1.0 + x.abs());
    let j = (pos.floor() as usize).min(MEAN_SHAPE_INTERVALS - 1);
    let f = pos - j as f64;
    table[j] + f * (table[j + 1] - table[j])
}

/// Magnet flux linkage at zero current, Wb: Φn (1 + β ΔT + β2 ΔT²).
#[inline]
pub fn magnet_flux_wb(m: &MotorConfig, effects: &Effects, t_magnet_c: f64) -> f64 {
    let dt = t_magnet_c - m.t0_c;
    m.flux_wb * (1.0 + m.beta_per_k * dt + effects.flux_second_order * m.beta2_per_k2 * dt * dt)
}

/// Phase resistance at the winding temperature, Ω.
#[inline]
pub fn resistance_ohm(m: &MotorConfig, effects: &Effects, t_winding_c: f64) -> f64 {
    m.ra_ohm * (1.0 + effects.ra_winding * m.ra_alpha_per_k * (t_winding_c - m.t0_c))
}

/// Flux linkages and inductances at one operating point.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FluxLinkage {
    /// ψd = Ld(id) id + Φeff, Wb.
    pub psi_d_wb: f64,
    /// ψq = Lq(iq) iq, Wb.
    pub psi_q_wb: f64,
    /// Magnet part of ψd (temperature law and cross-saturation), Wb.
    pub flux_wb: f64,
    /// Apparent (secant) inductances ψ/i, H: what eq. (1) calls Ld and Lq.
    pub ld_h: f64,
    /// Apparent q-axis inductance ψq/iq, H.
    pub lq_h: f64,
    /// Differential inductances ∂ψd/∂id and ∂ψq/∂iq, H (they multiply di/dt).
    pub ldd_h: f64,
    /// ∂ψq/∂iq, H.
    pub lqq_h: f64,
    /// ∂ψd/∂iq from cross-saturation, H.
    pub ldq_h: f64,
}

/// (ψ / L0, ∂ψ/∂i / L0) of the saturation law ψ = L0 ((1 − s) i + s i_k tanh(i / i_k)).
#[inline]
fn saturated(i_a: f64, s: f64, knee_a: f64) -> (f64, f64, f64) {
    let th = (i_a / knee_a).tanh();
    let psi = (1.0 - s) * i_a + s * knee_a * th;
    let dpsi = ((1.0 - s) + s * (1.0 - th * th)).max(MIN_INDUCTANCE_FRACTION);
    (psi, dpsi, th)
}

/// Flux linkages at (id, iq) and magnet temperature.
#[inline]
pub fn flux_linkage(
    m: &MotorConfig,
    effects: &Effects,
    id_a: f64,
    iq_a: f64,
    t_magnet_c: f64,
) -> FluxLinkage {
    let knee = m.saturation_current_a;
    let sd = (effects.saturation * m.ld_saturation).clamp(0.0, 1.0);
    let sq = (effects.saturation * m.lq_saturation).clamp(0.0, 1.0);
    let (psi_d_i, dpsi_d, _) = saturated(id_a, sd, knee);
    let (psi_q_i, dpsi_q, th_q) = saturated(iq_a, sq, knee);
    let phi_t = magnet_flux_wb(m, effects, t_magnet_c);
    let c = (effects.cross_saturation * m.cross_saturation).clamp(0.0, 1.0);
    let flux_wb = phi_t * (1.0 - c * th_q * th_q);
    let dflux_diq = -phi_t * c * 2.0 * th_q * (1.0 - th_q * th_q) / knee;
    let secant = |psi: f64, i: f64, l0: f64, dpsi: f64| {
        if i.abs() > 1e-9 {
            l0 * psi / i
        } else {
            l0 * dpsi
        }
    };
    FluxLinkage {
        psi_d_wb: m.ld_h * psi_d_i + flux_wb,
        psi_q_wb: m.lq_h * psi_q_i,
        flux_wb,
        ld_h: secant(psi_d_i, id_a, m.ld_h, dpsi_d),
        lq_h: secant(psi_q_i, iq_a, m.lq_h, dpsi_q),
        ldd_h: m.ld_h * dpsi_d,
        lqq_h: m.lq_h * dpsi_q,
        ldq_h: dflux_diq,
    }
}

/// Voltage the motor terminals need, without the inverter error, [vd, vq] in V:
/// vd = Ra id + dψd/dt − ωe ψq, vq = Ra iq + dψq/dt + ωe ψd.
#[inline]
pub fn terminal_voltage(
    fl: &FluxLinkage,
    ra_ohm: f64,
    omega_e_rad_s: f64,
    id_a: f64,
    iq_a: f64,
    did_dt_a_s: f64,
    diq_dt_a_s: f64,
) -> [f64; 2] {
    let dpsi_d = fl.ldd_h * did_dt_a_s + fl.ldq_h * diq_dt_a_s;
    let dpsi_q = fl.lqq_h * diq_dt_a_s;
    [
        ra_ohm * id_a + dpsi_d - omega_e_rad_s * fl.psi_q_wb,
        ra_ohm * iq_a + dpsi_q + omega_e_rad_s * fl.psi_d_wb,
    ]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn park_round_trip_and_power_invariance() {
        let theta = 1.234;
        let abc = dq_to_abc(theta, [30.0, -40.0]);
        let dq = abc_to_dq(theta, abc);
        assert!((dq[0] - 30.0).abs() < 1e-12 && (dq[1] + 40.0).abs() < 1e-12);
        let p_abc: f64 = abc.iter().map(|i| i * i).sum();
        assert!((p_abc - (30.0f64.powi(2) + 40.0f64.powi(2))).abs() < 1e-9);
        assert!(abc.iter().sum::<f64>().abs() < 1e-12);
    }

    #[test]
    fn saturation_lowers_inductance_monotonically() {
        let m = MotorConfig::default();
        let e = Effects::default();
        let mut last = f64::INFINITY;
        for iq in [1.0, 50.0, 100.0, 200.0, 400.0] {
            let fl = flux_linkage(&m, &e, 0.0, iq, 20.0);
            assert!(fl.lq_h < last);
            assert!(fl.lqq_h <= fl.lq_h);
            last = fl.lq_h;
        }
        let off = Effects {
            saturation: 0.0,
            cross_saturation: 0.0,
            ..Effects::default()
        };
        let fl = flux_linkage(&m, &off, -300.0, 300.0, 20.0);
        assert!((fl.ld_h - m.ld_h).abs() < 1e-15 && (fl.lq_h - m.lq_h).abs() < 1e-15);
        assert_eq!(fl.flux_wb, m.flux_wb);
    }

    #[test]
    fn fast_period_mean_matches_brute_force() {
        for knee in [0.0, 0.5, 5.0, 40.0] {
            let pe = PhaseError {
                amplitude_v: 4.5,
                slope_ohm: 2e-3,
                knee_current_a: knee,
            };
            for (id, iq) in [
                (0.1, 0.0),
                (-3.0, 4.0),
                (-40.0, 60.0),
                (0.0, -200.0),
                (-150.0, 200.0),
                (700.0, 1.0),
            ] {
                let fast = pe.period_mean_dq_v(id, iq);
                let slow = pe.mean_dq_v(id, iq, 36_000);
                let scale = slow[0].hypot(slow[1]);
                // A hard sign jumps, so the brute-force reference itself is coarser.
                let tolerance = if knee == 0.0 { 1e-4 } else { 2e-5 };
                for k in 0..2 {
                    assert!(
                        (fast[k] - slow[k]).abs() < tolerance * scale.max(1e-3),
                        "knee {knee} ({id}, {iq}): {fast:?} vs {slow:?}"
                    );
                }
            }
        }
        assert_eq!(
            PhaseError {
                amplitude_v: 1.0,
                slope_ohm: 1.0,
                knee_current_a: 5.0
            }
            .period_mean_dq_v(0.0, 0.0),
            [0.0, 0.0]
        );
    }

    #[test]
    fn hard_sign_matches_eq8() {
        let pe = PhaseError {
            amplitude_v: 2.0,
            slope_ohm: 0.0,
            knee_current_a: 0.0,
        };
        let theta = 0.3;
        let (id, iq) = (-20.0, 50.0);
        let [iu, iv, iw] = dq_to_abc(theta, [id, iq]);
        let expected = abc_to_dq(
            theta,
            [2.0 * iu.signum(), 2.0 * iv.signum(), 2.0 * iw.signum()],
        );
        let got = pe.dq_v(theta, id, iq);
        assert!((got[0] - expected[0]).abs() < 1e-12 && (got[1] - expected[1]).abs() < 1e-12);
    }
}
