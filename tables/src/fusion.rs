//! Kalman filter fusing the thermal model ([`crate::thermal`]) with the voltage
//! model's measurements of the magnet temperature.
//!
//! State: magnet temperature Tm, winding temperature Tw, and a heating-rate
//! disturbance d (K/s) on the magnet node: dTm/dt = model + d. d is what the thermal
//! network does not know (a loss law that is off, a cooling path that changed); while
//! the voltage model measures, the filter learns it, so a prediction after the
//! measurements stop continues at the rate the magnet really had. d is first-order
//! Gauss-Markov (correlation time `rate_correlation_s`): a rate learnt from slightly
//! biased measurements is not extrapolated over a long standstill.
//!
//! * **Predict** over dt with the block's mean operating point and coolant: Euler
//!   steps of at most [`MAX_PREDICT_STEP_S`], P ← F P Fᵀ + Q dt.
//! * **Update** with a voltage-model measurement of Tm (a block mean of eq. 3) of
//!   variance R, and with the winding sensor when the drive has one.
//! * **Model mismatch** is carried by d and by the process noise the identification
//!   measured. (Covariance matching was tried and dropped: it booked the voltage
//!   model's systematic jumps between operating points as thermal-model error, and a
//!   standstill after them then had an error bar of 13 °C around an estimate within
//!   2 °C of the truth.)
//!
//! Without a thermal model the same filter runs with zero dynamics: the magnet
//! temperature is a random walk plus the learnt rate, with the configured noise.
//!
//! No allocation, no panic: 3×3 stack matrices (nalgebra).

use crate::thermal::ThermalDynamics;
use nalgebra::{Matrix3, Vector3};

/// Longest Euler step of a prediction, s (the fastest node's time constant is
/// minutes; a gap of an hour is then 3600 cheap steps).
pub const MAX_PREDICT_STEP_S: f64 = 1.0;

/// Process noise densities.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ProcessNoise {
    /// Magnet node, K²/s.
    pub magnet_k2_per_s: f64,
    /// Winding node, K²/s.
    pub winding_k2_per_s: f64,
    /// Heating-rate disturbance, K²/s³.
    pub rate_k2_per_s3: f64,
    /// Correlation time of the heating-rate disturbance, s (first-order Gauss-Markov).
    pub rate_correlation_s: f64,
}

/// The operating point over a prediction interval.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ThermalInputs {
    /// Mean |ωe|, rad/s.
    pub omega_abs_rad_s: f64,
    /// Mean dq current magnitude squared, A².
    pub current_sq_a2: f64,
    /// Coolant temperature, °C; NaN: the model's reference coolant.
    pub coolant_c: f64,
}

/// The fusion filter's state.
#[derive(Debug, Clone, Copy)]
pub struct FusionFilter {
    dynamics: Option<ThermalDynamics>,
    noise: ProcessNoise,
    x: Vector3<f64>,
    p: Matrix3<f64>,
    ready: bool,
}

/// Prior standard deviation of the heating-rate disturbance, K/s.
const RATE_PRIOR_K_PER_S: f64 = 0.05;

impl FusionFilter {
    pub fn new(dynamics: Option<ThermalDynamics>, noise: ProcessNoise) -> Self {
        Self {
            dynamics,
            noise,
            x: Vector3::zeros(),
            p: Matrix3::zeros(),
            ready: false,
        }
    }

    pub fn is_ready(&self) -> bool {
        self.ready
    }

    /// Forgets the state (not the model).
    pub fn reset(&mut self) {
        *self = Self::new(self.dynamics, self.noise);
    }

    /// Starts the filter at a magnet temperature and variance; the winding starts at
    /// its measurement when there is one, else at the magnet's value with a wide prior.
    pub fn start(&mut self, tm_c: f64, tm_var_k2: f64, winding_c: Option<f64>) {
        let (tw, tw_var) = match winding_c {
            Some(w) => (w, 1.0),
            None => (tm_c, 400.0),
        };
        self.x = Vector3::new(tm_c, tw, 0.0);
        self.p = Matrix3::from_diagonal(&Vector3::new(
            tm_var_k2,
            tw_var,
            RATE_PRIOR_K_PER_S * RATE_PRIOR_K_PER_S,
        ));
        self.ready = true;
    }

    pub fn magnet_c(&self) -> f64 {
        self.x[0]
    }

    /// Variance of the magnet temperature, K².
    pub fn magnet_var_k2(&self) -> f64 {
        self.p[(0, 0)]
    }

    /// Advances the state by `dt_s` at the given operating point.
    pub fn predict(&mut self, dt_s: f64, inputs: &ThermalInputs) {
        if !self.ready || !(dt_s > 0.0) {
            return;
        }
        let q_magnet = self.noise.magnet_k2_per_s;
        let q = Matrix3::from_diagonal(&Vector3::new(
            q_magnet,
            self.noise.winding_k2_per_s,
            self.noise.rate_k2_per_s3,
        ));
        let mut left = dt_s;
        // Bounded: a gap of an hour is 3600 steps; longer gaps restart the filter.
        let mut steps = 0u32;
        while left > 0.0 && steps < 4000 {
            let h = left.min(MAX_PREDICT_STEP_S);
            left -= h;
            steps += 1;
            let (tm, tw, d) = (self.x[0], self.x[1], self.x[2]);
            let mut a = Matrix3::zeros();
            a[(0, 2)] = 1.0;
            let rate_decay_per_s = 1.0 / self.noise.rate_correlation_s;
            a[(2, 2)] = -rate_decay_per_s;
            let (rate_m, rate_w) = match &self.dynamics {
                Some(dy) => {
                    let tc = if inputs.coolant_c.is_finite() {
                        inputs.coolant_c
                    } else {
                        dy.reference_coolant_c
                    };
                    let f = dy.features(inputs.omega_abs_rad_s, inputs.current_sq_a2);
                    a[(0, 0)] = -(dy.magnet.to_winding_per_s + dy.magnet.to_coolant_per_s);
                    a[(0, 1)] = dy.magnet.to_winding_per_s;
                    a[(1, 0)] = dy.winding.to_magnet_per_s;
                    a[(1, 1)] = dy.winding_self_per_s(&f);
                    (
                        dy.magnet_rate(tm, tw, tc, &f),
                        dy.winding_rate(tm, tw, tc, &f),
                    )
                }
                None => (0.0, 0.0),
            };
            self.x[0] = tm + h * (rate_m + d);
            self.x[1] = tw + h * rate_w;
            self.x[2] = d * (1.0 - h * rate_decay_per_s).max(0.0);
            let f = Matrix3::identity() + a * h;
            self.p = f * self.p * f.transpose() + q * h;
        }
    }

    /// Measurement of the magnet temperature with variance `r_k2`.
    pub fn update_magnet(&mut self, z_c: f64, r_k2: f64) {
        let innovation = z_c - self.x[0];
        let s = self.p[(0, 0)] + r_k2;
        if s > 0.0 && innovation.is_finite() {
            self.scalar_update(0, innovation, s);
        }
    }

    /// Measurement of the winding temperature with variance `r_k2`.
    pub fn update_winding(&mut self, z_c: f64, r_k2: f64) {
        let innovation = z_c - self.x[1];
        let s = self.p[(1, 1)] + r_k2;
        if s > 0.0 && innovation.is_finite() {
            self.scalar_update(1, innovation, s);
        }
    }

    fn scalar_update(&mut self, row: usize, innovation: f64, s: f64) {
        let k: Vector3<f64> = self.p.column(row) / s;
        self.x += k * innovation;
        let h_p = self.p.row(row).into_owned();
        self.p -= k * h_p;
        // Keep P symmetric against rounding.
        self.p = (self.p + self.p.transpose()) * 0.5;
    }
}
