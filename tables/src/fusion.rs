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
//!   random variance R and systematic one-sigma s, and with the winding sensor when
//!   the drive has one.
//! * **The voltage model's systematic error is not noise.** A table that reads 4 K
//!   low at one operating point reads 4 K low there for as long as the drive stays:
//!   averaging a hundred blocks there does not make it a hundred times more certain.
//!   Each measurement's systematic one-sigma s is split into a shared bias g (share γ
//!   = [`SYSTEMATIC_SHARED_SHARE`] of s², common to every operating point: an effect
//!   the model lacks moves all of them alike) and a local bias l (the rest, correlated
//!   with the last measurement's by ρ, which falls with the distance between their
//!   operating points). Both are Schmidt *consider* parameters, in kelvin: never
//!   estimated, only their correlation with the state is kept, so the filter cannot
//!   talk itself into knowing the model's error. Between two operating points of
//!   different s only the smaller one's variance is common (the rest is new), which
//!   keeps every gain on Tm non-negative: a measurement that reads higher never moves
//!   the estimate down. What follows: the error bar of Tm does not fall below what
//!   the measurements' systematic error allows, and a measurement at a better
//!   operating point replaces earlier, worse ones at once instead of being averaged
//!   with them.
//! * **Model mismatch** is carried by d and by the process noise the identification
//!   measured. (Covariance matching was tried and dropped: it booked the voltage
//!   model's systematic jumps between operating points as thermal-model error, and a
//!   standstill after them then had an error bar of 13 °C around an estimate within
//!   2 °C of the truth.)
//!
//! Without a thermal model the same filter runs with zero dynamics: the magnet
//! temperature is a random walk plus the learnt rate, with the configured noise.
//!
//! No allocation, no panic: 5×5 stack matrices (nalgebra).

use crate::thermal::ThermalDynamics;
use nalgebra::{Matrix5, Vector5};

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
    /// Prior standard deviation of the heating-rate disturbance at a start, K/s.
    pub rate_prior_k_per_s: f64,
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
    /// [Tm, Tw, d, g, l]; g and l (the consider parameters) stay 0.
    x: Vector5<f64>,
    p: Matrix5<f64>,
    ready: bool,
    /// A voltage-model measurement has been taken since the start: before it, the
    /// state is a prior that no outlier rule may defend against the first measurement.
    measured: bool,
    /// Process noise the observed lag asks for on top of the identified one, K²/s.
    lag_noise_k2_per_s: f64,
}

/// Prior standard deviation of the heating-rate disturbance without better knowledge,
/// K/s.
pub const DEFAULT_RATE_PRIOR_K_PER_S: f64 = 0.05;

/// Share of the voltage model's systematic variance that all operating points have in
/// common (γ of the module docs). 0 would let the filter average the error of many
/// operating points away; 1 would make a better operating point no better.
pub const SYSTEMATIC_SHARED_SHARE: f64 = 0.5;

/// Innovations beyond this many sigmas are down-weighted (Huber).
const OUTLIER_SIGMAS: f64 = 3.0;

const TM: usize = 0;
const TW: usize = 1;
const RATE: usize = 2;
const SHARED: usize = 3;
const LOCAL: usize = 4;

impl FusionFilter {
    pub fn new(dynamics: Option<ThermalDynamics>, noise: ProcessNoise) -> Self {
        Self {
            dynamics,
            noise,
            x: Vector5::zeros(),
            p: Matrix5::zeros(),
            ready: false,
            measured: false,
            lag_noise_k2_per_s: 0.0,
        }
    }

    pub fn is_ready(&self) -> bool {
        self.ready
    }

    /// Forgets the state (not the model).
    pub fn reset(&mut self) {
        *self = Self::new(self.dynamics, self.noise);
    }

    /// Starts the filter at a magnet temperature measured with random variance
    /// `tm_var_k2` and systematic one-sigma `systematic_c`; the winding starts at its
    /// measurement when there is one, else at the magnet's value with a wide prior.
    pub fn start(&mut self, tm_c: f64, tm_var_k2: f64, systematic_c: f64, winding_c: Option<f64>) {
        let (tw, tw_var) = match winding_c {
            Some(w) => (w, 1.0),
            None => (tm_c, 400.0),
        };
        self.x = Vector5::new(tm_c, tw, 0.0, 0.0, 0.0);
        let (shared_var, local_var) = split_systematic(systematic_c);
        self.p = Matrix5::from_diagonal(&Vector5::new(
            tm_var_k2 + shared_var + local_var,
            tw_var,
            self.noise.rate_prior_k_per_s * self.noise.rate_prior_k_per_s,
            shared_var,
            local_var,
        ));
        // The start's error is minus the measurement's systematic error.
        self.p[(TM, SHARED)] = -shared_var;
        self.p[(SHARED, TM)] = -shared_var;
        self.p[(TM, LOCAL)] = -local_var;
        self.p[(LOCAL, TM)] = -local_var;
        self.ready = true;
        self.measured = true;
    }

    /// Starts the filter before any voltage-model measurement, from a prior of the
    /// magnet temperature (the winding sensor or the coolant) with variance
    /// `tm_var_k2`: the thermal model predicts from there, and the first measurement
    /// takes over nearly at once, since the prior is wide.
    pub fn start_from_prior(&mut self, tm_c: f64, tm_var_k2: f64, winding_c: Option<f64>) {
        let (tw, tw_var) = match winding_c {
            Some(w) => (w, 1.0),
            None => (tm_c, tm_var_k2),
        };
        self.x = Vector5::new(tm_c, tw, 0.0, 0.0, 0.0);
        self.p = Matrix5::from_diagonal(&Vector5::new(
            tm_var_k2,
            tw_var,
            self.noise.rate_prior_k_per_s * self.noise.rate_prior_k_per_s,
            0.0,
            0.0,
        ));
        self.ready = true;
        self.measured = false;
    }

    /// The heating rate is not known any more: its correlations with the rest of the
    /// state are dropped (which keeps the covariance positive semi-definite), its mean
    /// stays and its variance becomes the prior's plus a quarter of the old rate
    /// squared: the new rate may differ from the old one by half of it at one sigma.
    /// After a step from 3000 to 1800 min⁻¹ the magnet heats at a quarter of the rate
    /// before, and with the prior's variance alone the filter kept heating at the old
    /// rate for seconds. The mean stays because a reset to zero starts every step with
    /// a lag. (A sigma of the whole old rate: two tables' max error the same, one-table
    /// coverage lower; README, "The heating rate belongs to an operating point".)
    pub fn forget_rate(&mut self) {
        let prior_k2_per_s2 = self.noise.rate_prior_k_per_s * self.noise.rate_prior_k_per_s;
        if !self.ready || self.p[(RATE, RATE)] >= prior_k2_per_s2 {
            return;
        }
        for k in 0..5 {
            self.p[(RATE, k)] = 0.0;
            self.p[(k, RATE)] = 0.0;
        }
        let old_rate = self.x[RATE];
        self.p[(RATE, RATE)] = prior_k2_per_s2 + 0.25 * old_rate * old_rate;
    }

    /// A voltage-model measurement has been taken since the start.
    pub fn has_measured(&self) -> bool {
        self.measured
    }

    /// Extra process noise on the magnet node for the following predictions, K²/s.
    pub fn set_lag_noise(&mut self, k2_per_s: f64) {
        self.lag_noise_k2_per_s = if k2_per_s.is_finite() {
            k2_per_s.max(0.0)
        } else {
            0.0
        };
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
        let q_magnet = self.noise.magnet_k2_per_s + self.lag_noise_k2_per_s;
        let q = Matrix5::from_diagonal(&Vector5::new(
            q_magnet,
            self.noise.winding_k2_per_s,
            self.noise.rate_k2_per_s3,
            0.0,
            0.0,
        ));
        let mut left = dt_s;
        // Bounded: a gap of an hour is 3600 steps; longer gaps restart the filter.
        let mut steps = 0u32;
        while left > 0.0 && steps < 4000 {
            let h = left.min(MAX_PREDICT_STEP_S);
            left -= h;
            steps += 1;
            let (tm, tw, d) = (self.x[0], self.x[1], self.x[2]);
            let mut a = Matrix5::zeros();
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
            let f = Matrix5::identity() + a * h;
            self.p = f * self.p * f.transpose() + q * h;
        }
    }

    /// Measurement of the magnet temperature: z = Tm + g + l + noise of variance
    /// `r_k2`, where g + l has one-sigma `systematic_c` at this operating point and `rho`
    /// is the correlation of its local part with the last measurement's (1: the same
    /// point, 0: unrelated). Returns the normalised innovation, (z − Tm)/√S with S the
    /// innovation variance before any outlier down-weighting (NaN when it cannot be
    /// formed): about standard normal while the filter and its error bar are right.
    pub fn update_magnet(&mut self, z_c: f64, r_k2: f64, systematic_c: f64, rho: f64) -> f64 {
        let (shared_var, local_var) = split_systematic(systematic_c);
        self.move_consider(SHARED, shared_var, 1.0);
        self.move_consider(LOCAL, local_var, rho);
        let mut h = Vector5::zeros();
        h[TM] = 1.0;
        h[SHARED] = 1.0;
        h[LOCAL] = 1.0;
        let normalised = self.consider_update(&h, z_c - self.x[TM], r_k2, &[SHARED, LOCAL]);
        self.measured = true;
        normalised
    }

    /// Innovation variance of a magnet measurement of random variance `r_k2` and
    /// systematic one-sigma `systematic_c` at the last measurement's operating point,
    /// K²: what a measurement's distance from the state is judged against before the
    /// measurement is complete.
    pub fn magnet_innovation_var_k2(&self, r_k2: f64, systematic_c: f64) -> f64 {
        let (shared_var, local_var) = split_systematic(systematic_c);
        let p = &self.p;
        // Var(Tm + g + l) with the consider parameters of the new point, its local part
        // taken as unrelated to the old one's: the block may lie at another operating
        // point than the last measurement, and a smaller variance would call every
        // step to a new point a disagreement.
        p[(TM, TM)] + shared_var + local_var + 2.0 * p[(TM, SHARED)] + r_k2
    }

    /// A consider parameter at the new operating point: of variance `new_var`, of which
    /// the common part with the old one is ρ² min(old, new).
    fn move_consider(&mut self, index: usize, new_var: f64, rho: f64) {
        let old_var = self.p[(index, index)];
        let carried = if old_var > 0.0 {
            rho.clamp(0.0, 1.0) * (old_var.min(new_var) / old_var).sqrt()
        } else {
            0.0
        };
        for k in [TM, TW, RATE] {
            self.p[(k, index)] *= carried;
            self.p[(index, k)] *= carried;
        }
        self.p[(index, index)] = new_var;
    }

    /// Measurement of the winding temperature with variance `r_k2`.
    pub fn update_winding(&mut self, z_c: f64, r_k2: f64) {
        let mut h = Vector5::zeros();
        h[TW] = 1.0;
        self.consider_update(&h, z_c - self.x[TW], r_k2, &[SHARED, LOCAL, TM, RATE]);
    }

    /// Moves the magnet temperature to a measurement that the state no longer fits,
    /// keeping the rest of the state: Tm becomes `tm_c` with the measurement's random
    /// variance plus its systematic one, uncorrelated with the winding and the rate,
    /// and the learnt rate is forgotten. Used when the measurements have disagreed with
    /// the state for longer than an outlier lasts.
    pub fn reseed_magnet(&mut self, tm_c: f64, tm_var_k2: f64, systematic_c: f64) {
        if !self.ready {
            return;
        }
        let (shared_var, local_var) = split_systematic(systematic_c);
        for k in 0..5 {
            self.p[(TM, k)] = 0.0;
            self.p[(k, TM)] = 0.0;
        }
        self.x[TM] = tm_c;
        self.p[(TM, TM)] = tm_var_k2 + shared_var + local_var;
        self.move_consider(SHARED, shared_var, 0.0);
        self.move_consider(LOCAL, local_var, 0.0);
        self.p[(TM, SHARED)] = -shared_var;
        self.p[(SHARED, TM)] = -shared_var;
        self.p[(TM, LOCAL)] = -local_var;
        self.p[(LOCAL, TM)] = -local_var;
        self.x[RATE] = 0.0;
        self.forget_rate();
        self.measured = true;
    }

    /// Schmidt update: the optimal gain for the estimated states, none for the
    /// consider parameters, and the Joseph form, which is the right covariance for a
    /// gain that is not the full Kalman gain.
    fn consider_update(
        &mut self,
        h: &Vector5<f64>,
        innovation: f64,
        r_k2: f64,
        not_updated: &[usize],
    ) -> f64 {
        let ph = self.p * h;
        let mut s = h.dot(&ph) + r_k2;
        if !(s > 0.0) || !innovation.is_finite() {
            return f64::NAN;
        }
        let normalised = innovation / s.sqrt();
        // Huber: an innovation beyond OUTLIER_SIGMAS counts as if it were that far out,
        // by a larger R. One block that straddles a current zero crossing, where the
        // tables' ΔVq is steepest, can read 10 K off with a one-sigma of 1.5 K.
        let mut r_k2 = r_k2;
        let limit = OUTLIER_SIGMAS * OUTLIER_SIGMAS * s;
        if self.measured && innovation * innovation > limit {
            let grown = innovation * innovation / (OUTLIER_SIGMAS * OUTLIER_SIGMAS);
            r_k2 += grown - s;
            s = grown;
        }
        let mut k = ph / s;
        for &i in not_updated {
            k[i] = 0.0;
        }
        self.x += k * innovation;
        let a = Matrix5::identity() - k * h.transpose();
        self.p = a * self.p * a.transpose() + k * k.transpose() * r_k2;
        // Keep P symmetric against rounding.
        self.p = (self.p + self.p.transpose()) * 0.5;
        normalised
    }
}

/// The shared and the local variance of a systematic one-sigma, γ s² and (1−γ) s², K².
#[inline]
fn split_systematic(systematic_c: f64) -> (f64, f64) {
    let s = if systematic_c.is_finite() {
        systematic_c.max(0.0)
    } else {
        0.0
    };
    let g = SYSTEMATIC_SHARED_SHARE;
    (g * s * s, (1.0 - g) * s * s)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    const NOISE: ProcessNoise = ProcessNoise {
        magnet_k2_per_s: 0.01,
        winding_k2_per_s: 0.01,
        rate_k2_per_s3: 1e-6,
        rate_correlation_s: 60.0,
        rate_prior_k_per_s: DEFAULT_RATE_PRIOR_K_PER_S,
    };
    const BLOCK_S: f64 = 0.02;

    fn still() -> ThermalInputs {
        ThermalInputs {
            omega_abs_rad_s: 0.0,
            current_sq_a2: 0.0,
            coolant_c: f64::NAN,
        }
    }

    fn sigma(f: &FusionFilter) -> f64 {
        f.magnet_var_k2().sqrt()
    }

    #[test]
    fn a_systematic_error_does_not_average_away_at_one_operating_point() {
        let mut f = FusionFilter::new(None, NOISE);
        f.start(66.0, 1.0, 2.0, None);
        for _ in 0..500 {
            f.predict(BLOCK_S, &still());
            f.update_magnet(66.0, 1.0, 2.0, 1.0);
        }
        // Independent errors would give 2/√500 ≈ 0.09 K.
        assert!(sigma(&f) > 1.9, "sigma {}", sigma(&f));
    }

    /// A magnet heating at 1 K/s, then at none: with the rate forgotten at the change
    /// the estimate follows the new rate sooner, also when the prior is a third of the
    /// old rate (the prior's variance alone: worst error 0.49 of the kept rate's; with
    /// a quarter of the old rate squared added, 0.37), and the covariance stays a
    /// covariance.
    #[test]
    fn a_forgotten_rate_is_relearnt_sooner() {
        for prior_k_per_s in [1.0, 0.3] {
            forgotten_rate_is_relearnt_sooner(prior_k_per_s);
        }
    }

    fn forgotten_rate_is_relearnt_sooner(prior_k_per_s: f64) {
        let noise = ProcessNoise {
            rate_prior_k_per_s: prior_k_per_s,
            ..NOISE
        };
        let run = |forget: bool| {
            let mut f = FusionFilter::new(None, noise);
            let mut truth_c = 30.0;
            f.start(truth_c, 0.01, 0.1, None);
            for _ in 0..1500 {
                truth_c += BLOCK_S;
                f.predict(BLOCK_S, &still());
                f.update_magnet(truth_c, 0.01, 0.1, 1.0);
            }
            let learnt_k_per_s = f.x[RATE];
            if forget {
                f.forget_rate();
                assert!(f.p.cholesky().is_some(), "{}", f.p);
                assert_eq!(f.x[RATE], learnt_k_per_s);
            }
            let mut worst_c: f64 = 0.0;
            for _ in 0..250 {
                f.predict(BLOCK_S, &still());
                f.update_magnet(truth_c, 0.01, 0.1, 1.0);
                worst_c = worst_c.max((f.magnet_c() - truth_c).abs());
            }
            (learnt_k_per_s, worst_c)
        };
        let (rate_k_per_s, kept_c) = run(false);
        let (_, forgotten_c) = run(true);
        assert!(rate_k_per_s > 0.5, "learnt {rate_k_per_s} K/s");
        assert!(
            forgotten_c < 0.42 * kept_c,
            "prior {prior_k_per_s} K/s: {forgotten_c} vs {kept_c} °C"
        );
    }

    #[test]
    fn a_better_operating_point_replaces_earlier_biased_measurements() {
        let mut f = FusionFilter::new(None, NOISE);
        f.start(64.0, 1.0, 5.0, None);
        for _ in 0..100 {
            f.predict(BLOCK_S, &still());
            f.update_magnet(64.0, 1.0, 5.0, 1.0);
        }
        for _ in 0..5 {
            f.predict(BLOCK_S, &still());
            f.update_magnet(70.0, 0.2, 0.5, 0.0);
        }
        assert!(
            (f.magnet_c() - 70.0).abs() < 1.0,
            "estimate {}",
            f.magnet_c()
        );
        assert!(sigma(&f) < 1.0, "sigma {}", sigma(&f));
    }

    #[test]
    fn an_outlier_block_moves_the_estimate_by_at_most_a_few_sigma() {
        let mut f = FusionFilter::new(None, NOISE);
        f.start(70.0, 1.0, 1.0, None);
        for _ in 0..50 {
            f.predict(BLOCK_S, &still());
            f.update_magnet(70.0, 1.0, 1.0, 0.0);
        }
        let before = f.magnet_c();
        f.predict(BLOCK_S, &still());
        f.update_magnet(170.0, 1.0, 1.0, 0.0);
        // Without the Huber weight the gain of about 0.5 would move it by 50 K.
        let moved = f.magnet_c() - before;
        assert!(moved > 0.0 && moved < 5.0, "moved {moved}");
    }

    #[test]
    fn the_first_measurement_takes_over_from_a_wide_prior_however_far_off() {
        let mut f = FusionFilter::new(None, NOISE);
        // The winding sensor reads 60 °C; the magnet is really at 110 °C, 2.5 prior
        // sigmas away: no outlier rule may keep the prior.
        f.start_from_prior(60.0, 20.0 * 20.0, Some(60.0));
        assert!(!f.has_measured() && sigma(&f) >= 20.0);
        f.predict(BLOCK_S, &still());
        f.update_magnet(110.0, 1.0, 1.0, 0.0);
        assert!(f.has_measured());
        assert!((f.magnet_c() - 110.0).abs() < 0.5, "{}", f.magnet_c());
        assert!(sigma(&f) < 2.0, "sigma {}", sigma(&f));
    }

    #[test]
    fn the_winding_sensor_corrects_the_winding_node_only() {
        let mut f = FusionFilter::new(None, NOISE);
        f.start(70.0, 1.0, 1.0, Some(80.0));
        f.update_winding(90.0, 1.0);
        assert_eq!(f.magnet_c(), 70.0);
    }

    proptest! {
        /// Whatever the sequence of operating points, a measurement above the estimate
        /// never moves it down (nor one below it up), and the variance stays finite and
        /// positive.
        #[test]
        fn gains_on_the_magnet_are_never_negative(
            blocks in prop::collection::vec(
                (-20.0f64..20.0, 0.01f64..20.0, 0.0f64..10.0, 0.0f64..=1.0),
                1..200,
            )
        ) {
            let mut f = FusionFilter::new(None, NOISE);
            f.start(70.0, 1.0, 2.0, None);
            for (offset_k, r_k2, systematic_c, rho) in blocks {
                f.predict(BLOCK_S, &still());
                let before = f.magnet_c();
                f.update_magnet(before + offset_k, r_k2, systematic_c, rho);
                let moved = f.magnet_c() - before;
                prop_assert!(moved * offset_k >= -1e-9, "moved {moved} for {offset_k}");
                prop_assert!(f.magnet_var_k2().is_finite() && f.magnet_var_k2() > 0.0);
            }
        }
    }
}
