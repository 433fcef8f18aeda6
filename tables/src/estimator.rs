//! The per-sample magnet temperature estimator: input checks, eq. (3) with every
//! table, table selection, gating and the output filter.
//!
//! [`Estimator::step`] takes one [`InverterSample`] and returns one
//! [`TemperatureEstimate`]. It never allocates, never panics, and never reads the
//! magnet thermocouple (`t_magnet_c`).
//!
//! ## Per sample
//! 1. **Order.** A timestamp that does not increase sets `OUT_OF_ORDER`. An equal one
//!    (a repeated sample) changes nothing. An earlier one re-anchors the time base to
//!    it and starts a transient hold-off, since nothing is known about what happened in
//!    between. A gap longer than `max_sample_gap_s` restarts the slew detector, the
//!    current derivative and the voltage model's filters; the fusion filter predicts
//!    across the gap (its uncertainty grows with it) and is restarted only after
//!    `max_prediction_gap_s`.
//! 2. **Input.** Currents, voltage references and speed must be finite and within the
//!    plausibility limits; otherwise `BAD_INPUT`. The measured currents are checked
//!    either way.
//! 3. **Dynamics and transients.** The measured current's derivative comes from the
//!    last two samples; eq. (3) is evaluated at their midpoint, with vq* read
//!    `voltage_ref_delay_samples` earlier (a digital controller applies its reference
//!    about 1.5 periods after it sampled the current; 0 for the simulator). A dirty
//!    derivative (time constant `slew_filter_time_constant_s`) of the measured current
//!    vector and of the speed is compared with `max_current_slew_a_per_s` and
//!    `max_speed_slew_rad_s2`: beyond them the backward difference no longer stands
//!    for the derivative the voltage saw, and the sample is `TRANSIENT` for
//!    `transient_holdoff_s` after the last excess.
//! 4. **Operating point.** The current references id*, iq* when `channel::CURRENT_REF`
//!    is set and the measured currents (smoothed by the slew detector) are within
//!    `current_tracking_tolerance_a` of them (eq. 4: the calibration used them); else
//!    the measured currents, so a current that moves under a constant reference
//!    (start-up, a saturated controller) is seen as it is.
//! 5. **Low speed.** |ωe| < `min_speed_rad_s` sets `LOW_SPEED`; eq. (3) divides by ωe
//!    and is not evaluated.
//! 6. **Eq. (3)** with the dynamic q-axis term, vq* − Ra iq − Lq diq/dt − (Ld id + Φn)
//!    ωe − ΔVq, the parameter set of the present (id, iq), each table's ΔVq and, when
//!    the model has an extension ([`crate::extension`]), each table's extension terms.
//!    A sample that lacks a channel a term reads, or carries a non-finite value there,
//!    is `BAD_INPUT`: falling back to the model without the term would be silently
//!    wrong by the very effect the term describes. `OUT_OF_RANGE` is set when a lookup
//!    lies more than `speed_axis_tolerance_rad_s` beyond the speed axis or more than
//!    1 A beyond a current axis (speed noise at an edge node is not "out of range").
//!    Only more than `speed_range_margin_rad_s` / `current_range_margin_a` outside
//!    makes the sample unusable.
//! 7. **Selection** among tables by [`SelectionMode`]: [`select_nearest`] (paper,
//!    Fig. 6) or [`blend`] (continuous, width `blend_width_c`).
//! 8. **Plausibility** is judged on a pre-filtered value (time constant
//!    `plausibility_filter_time_constant_s`): one raw sample carries the 6·fe
//!    dead-time ripple, tens of kelvin at low speed, and cutting one side of it would
//!    bias everything after. A pre-filtered value outside
//!    `[min_plausible_temp_c, max_plausible_temp_c]` sets `BAD_INPUT`, except under
//!    `TRANSIENT`.
//! 9. **Voltage-model filter.** A usable raw value enters a first-order low-pass of
//!    time constant `filter_time_constant_s` that starts as a growing-window mean
//!    (gain max(dt/(τ+dt), 1/n)), so no single noisy sample seeds it.
//! 10. **Fusion** (`fusion = true`, the default; [`crate::fusion`]). Every
//!     `fusion_interval_s` the usable raw values of the block are averaged into one
//!     measurement of the magnet temperature, with the scatter of successive block
//!     means as its random variance and the mean per-sample systematic sigma (below)
//!     as its systematic one; a Kalman filter over the thermal model of the table file
//!     (or a random walk when there is none) predicts across the block and takes the
//!     measurement, and the winding sensor when the drive has one. The systematic part
//!     is a consider parameter of the filter whose local share decorrelates with the
//!     distance between operating points (`SYSTEMATIC_SPEED_LENGTH_RAD_S`,
//!     `SYSTEMATIC_CURRENT_LENGTH_A`, about a table cell): staying at one point does not
//!     average it away, moving to a better point replaces it. The mean innovation
//!     over `TRACKING_WINDOW_S` (4 s) measures the filter's lag behind a heating the thermal
//!     model did not foresee; it is added to the error bar and, as process noise, lets
//!     the filter catch up. At standstill, at low speed, in transients and across gaps
//!     the thermal model carries the estimate alone (`PREDICTED`), and its variance
//!     grows.
//!
//! ## What is output
//! * `flags`: every reason that applies to this sample, and `VALID` when the output
//!   may be used. With fusion: the filter has started, `uncertainty_c` is at most
//!   `max_valid_uncertainty_c`, the sample itself is not `BAD_INPUT` or
//!   `OUT_OF_ORDER`, and the filter still fits its measurements
//!   ([`crate::consistency`]: `INCONSISTENT` while the latest measurement, or the block
//!   being collected, lies beyond 3σ of the estimate; after a pause in the samples
//!   longer than a block, not `VALID` until a measurement agrees); a `TRANSIENT`,
//!   `LOW_SPEED` or `PREDICTED` sample can be `VALID`.
//!   `SETTLING` until the fusion filter has its first measurement. Without fusion:
//!   `VALID` exactly when this sample was usable and the low-pass has had
//!   `settle_time_s` of usable input since its (re)start. `STALE_INPUT` is never set
//!   here (the daemon owns the staleness timeout).
//! * `t_magnet_filtered_c`: the fused estimate (without fusion: the low-pass); NaN
//!   until the first measurement after construction or [`Estimator::reset`].
//! * `uncertainty_c`: one sigma. The voltage model's systematic part is the
//!   sensitivity of eq. (3) at the operating point times the model's sigmas (the
//!   table's `sigma_v` — cross-validated by calibration, raised by `pmtemp diagnose` to
//!   the error held out on other recordings — weighted in blend mode, doubled between
//!   nodes that calibration filled without data (by the share of the interpolation
//!   weight on them) and, beyond an axis, grown with the extrapolation distance by as
//!   much again at the range margin; and the parameter set's `parameter_sigma_pct`) in
//!   quadrature. With fusion
//!   it is the filter's variance of Tm, which holds that systematic part as it was
//!   weighted into the estimate, plus the observed lag in quadrature; it grows while
//!   the thermal model predicts alone. Without fusion the systematic part is
//!   low-passed like the estimate.
//! * `t_magnet_raw_c`, `t_magnet_per_table_c[..table_count]`: eq. (3) of this sample,
//!   also under `TRANSIENT` and `OUT_OF_RANGE` (for diagnosis); NaN when eq. (3) was not
//!   evaluated (`OUT_OF_ORDER`, `BAD_INPUT` from the sample's own values, `LOW_SPEED`);
//!   a raw estimate refused as implausible is kept. Entries beyond `table_count` are NaN.
//! * `table_in_use`, `parameter_set`: of this sample when eq. (3) was evaluated, else
//!   those of the last evaluated sample (0 before any).
//! * `sequence` and `publish_timestamp_ns` are left 0 for the daemon to set.

use crate::consistency::{ConsistencyMonitor, PROVISIONAL_MIN_SAMPLES, Verdict};
use crate::extension::{ExtensionDvq, ExtensionError, ResolvedExtension, dead_time_dvq_v};
use crate::fusion::{DEFAULT_RATE_PRIOR_K_PER_S, FusionFilter, ProcessNoise, ThermalInputs};
use crate::model::{CalibratedModel, ModelError, ParameterSigma};
use crate::params::PARAMETER_SET_COUNT;
use crate::selection::{blend, select_nearest};
use crate::sensitivity::sensitivity_with_inverses;
use crate::voltage_error::Stencil;
use pmtemp_shared::{
    InverterSample, MAX_TABLES, SelectionMode, TemperatureEstimate, channel, flags,
};
use serde::{Deserialize, Serialize};

/// Tuning of the [`Estimator`]. Every field has a default for the paper's 75 kW motor
/// (Φn ≈ 0.068 Wb, 4 pole pairs, up to 6640 min⁻¹ ≈ 2780 rad/s electrical, about
/// ±300 A); a configuration file may set any subset.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EstimatorConfig {
    /// Below this |ωe| no estimate (default 200 rad/s electrical ≈ 480 min⁻¹; there a
    /// 1 V ΔVq error is already ≈ 70 °C).
    pub min_speed_rad_s: f64,
    /// Measured current-vector slew above which the sample is a transient (default
    /// 10 000 A/s). Below it the dynamic term Lq·diq/dt from two samples stands for
    /// the derivative the voltage saw; above it, at a current step's first
    /// milliseconds, the difference between a sampled and the true derivative is
    /// tens of kelvin.
    pub max_current_slew_a_per_s: f64,
    /// Speed slew above which the sample is a transient (default 3000 rad/s²,
    /// electrical; ≈ 7200 min⁻¹/s mechanical with 4 pole pairs: eq. (3) has no dω/dt
    /// term, so only a speed measurement that jumps is refused).
    pub max_speed_slew_rad_s2: f64,
    /// Smoothing of the slew detector, so that measurement noise is not a slew
    /// (default 2 ms: 0.2 A of current noise reads as about 100 A/s).
    pub slew_filter_time_constant_s: f64,
    /// Time after the last excessive slew during which samples stay transient
    /// (default 20 ms: about 20 time constants of a 1 ms current loop).
    pub transient_holdoff_s: f64,
    /// Include Lq·diq/dt from the measured currents in eq. (3) (default true).
    pub dynamic_q_axis: bool,
    /// Delay of the voltage reference behind the current samples, in sample periods
    /// (default 0, the simulator; about 1.5 for a digital controller that applies its
    /// reference one period after sampling, plus half a PWM period). At most 2.5.
    pub voltage_ref_delay_samples: f64,
    /// The current references are the operating point only while the smoothed
    /// measured currents are within this of them (default 5 A); otherwise the
    /// measured currents are.
    pub current_tracking_tolerance_a: f64,
    /// Speed this far beyond the speed axis is still in range (default 10 rad/s ≈
    /// 24 min⁻¹ with 4 pole pairs: speed noise at an edge node).
    pub speed_axis_tolerance_rad_s: f64,
    /// Pre-filter of the plausibility check (default 10 ms: several periods of the
    /// 6·fe ripple at the minimum speed).
    pub plausibility_filter_time_constant_s: f64,
    /// Fuse the voltage model with the thermal model in a Kalman filter (default
    /// true); false: the low-pass alone, valid only while the voltage model is.
    pub fusion: bool,
    /// Measurement interval of the fusion filter (default 20 ms).
    pub fusion_interval_s: f64,
    /// Ratio of the voltage model's error where the estimator works to the table's
    /// cross-validated `sigma_v` (default 1). Calibration measures `sigma_v` at a
    /// node left out of the table, an interpolation across twice the node spacing;
    /// between nodes that are all present the error is smaller.
    pub held_out_sigma_ratio: f64,
    /// Largest one-sigma uncertainty with which a fused estimate is still `VALID`
    /// (default 2 °C: a `VALID` estimate is then within about 4 °C at two sigma).
    pub max_valid_uncertainty_c: f64,
    /// Random-walk noise of the magnet temperature when the table file has no
    /// thermal model, K²/s (default 0.05: the error bar grows by 1.7 °C in 60 s).
    pub prediction_noise_k2_per_s: f64,
    /// Random-walk noise of the magnet heating rate the filter learns, K²/s³
    /// (default 1e-4).
    pub heating_rate_noise_k2_per_s3: f64,
    /// Correlation time of the learnt heating rate, s (default 30 s): a rate learnt
    /// before a standstill decays instead of being extrapolated for minutes.
    pub heating_rate_correlation_s: f64,
    /// Variance of the winding temperature sensor, K² (default 1).
    pub winding_sensor_var_k2: f64,
    /// After a gap longer than this the fusion filter restarts instead of predicting
    /// (default 600 s).
    pub max_prediction_gap_s: f64,
    /// One-sigma of the start before the first voltage-model measurement, °C: until the
    /// drive moves fast enough for eq. (3), the magnet is taken to be at the winding
    /// sensor's temperature (else the coolant's) within this, and the thermal model
    /// predicts from there (`PREDICTED`, never `VALID` with the default: protection
    /// sees a number with an honest, wide error bar instead of none). Default 20 °C:
    /// the magnet within 40 °C of the winding at two sigma. 0: no estimate before the
    /// first measurement.
    pub start_prior_sigma_c: f64,
    /// Output low-pass time constant τ (default 0.3 s: it still attenuates the 6·fe
    /// dead-time ripple about 350-fold at the minimum speed, while its lag behind a magnet
    /// heating at 1.5 K/s stays under 0.5 °C).
    pub filter_time_constant_s: f64,
    /// Usable input time after a (re)start before the output is valid (default 1 s ≈ 3τ:
    /// 95 % of the initial error gone).
    pub settle_time_s: f64,
    /// A larger gap between samples restarts slew detection and the filter (default 0.5 s).
    pub max_sample_gap_s: f64,
    /// How tables are combined (default: the paper's nearest rule).
    pub selection: SelectionMode,
    /// Blend mode: how much farther from its own calibration temperature than the
    /// nearest table a table may be and still get weight (default 10 °C).
    pub blend_width_c: f64,
    /// Speeds this far outside a table's speed axis still give a valid estimate
    /// (default 100 rad/s ≈ 240 min⁻¹).
    pub speed_range_margin_rad_s: f64,
    /// Currents this far outside a table's id or iq axis still give a valid estimate
    /// (default 30 A).
    pub current_range_margin_a: f64,
    /// Plausibility limit of every current (default 600 A, twice the rated ±300 A).
    pub max_abs_current_a: f64,
    /// Plausibility limit of vd*, vq* (default 1000 V; a 650 V DC link allows ≈ 460 V).
    pub max_abs_voltage_v: f64,
    /// Plausibility limit of |ωe| (default 4200 rad/s, 1.5 × maximum speed).
    pub max_abs_speed_rad_s: f64,
    /// Raw estimates below this are implausible (default −60 °C).
    pub min_plausible_temp_c: f64,
    /// Raw estimates above this are implausible (default 300 °C; NdFeB is ruined far below).
    pub max_plausible_temp_c: f64,
}

impl Default for EstimatorConfig {
    fn default() -> Self {
        Self {
            min_speed_rad_s: 200.0,
            max_current_slew_a_per_s: 10_000.0,
            max_speed_slew_rad_s2: 3000.0,
            slew_filter_time_constant_s: 0.002,
            transient_holdoff_s: 0.02,
            dynamic_q_axis: true,
            voltage_ref_delay_samples: 0.0,
            current_tracking_tolerance_a: 5.0,
            speed_axis_tolerance_rad_s: 10.0,
            plausibility_filter_time_constant_s: 0.01,
            fusion: true,
            fusion_interval_s: 0.02,
            held_out_sigma_ratio: 1.0,
            max_valid_uncertainty_c: 2.0,
            prediction_noise_k2_per_s: 0.05,
            heating_rate_noise_k2_per_s3: 1e-4,
            heating_rate_correlation_s: 30.0,
            winding_sensor_var_k2: 1.0,
            max_prediction_gap_s: 600.0,
            start_prior_sigma_c: 20.0,
            filter_time_constant_s: 0.3,
            settle_time_s: 1.0,
            max_sample_gap_s: 0.5,
            selection: SelectionMode::Nearest,
            blend_width_c: 10.0,
            speed_range_margin_rad_s: 100.0,
            current_range_margin_a: 30.0,
            max_abs_current_a: 600.0,
            max_abs_voltage_v: 1000.0,
            max_abs_speed_rad_s: 4200.0,
            min_plausible_temp_c: -60.0,
            max_plausible_temp_c: 300.0,
        }
    }
}

/// Why an [`Estimator`] cannot be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ConfigError {
    #[error("estimator setting `{field}` = {value}: {reason}")]
    Setting {
        field: &'static str,
        value: f64,
        reason: &'static str,
    },
    /// A plausibility limit or range margin that is not finite or lies outside what a
    /// drive can physically reach (see [`EstimatorConfig::PHYSICAL_LIMITS`]): such a limit
    /// switches its check off.
    #[error(
        "estimator setting `{field}` = {value}: must be a finite number between {min} and \
         {max} (a limit beyond what a drive can reach switches its plausibility check off)"
    )]
    OutOfRange {
        field: &'static str,
        value: f64,
        min: f64,
        max: f64,
    },
    #[error("the model cannot be used: {0}")]
    Model(#[from] ModelError),
    #[error("the model's extension cannot be run on this drive: {0}")]
    Extension(#[from] ExtensionError),
}

/// Longest hold-off or gap accepted (one hour), so nanosecond arithmetic stays exact.
const MAX_DURATION_S: f64 = 3600.0;
/// Longest voltage reference delay: the history holds four samples.
const MAX_DELAY_SAMPLES: f64 = 2.5;
const VQ_HISTORY: usize = 4;

/// One physical bound of [`EstimatorConfig::PHYSICAL_LIMITS`]: `field` must be finite and
/// within `min..=max`.
#[derive(Debug, Clone, Copy)]
pub struct PhysicalLimit {
    pub field: &'static str,
    pub min: f64,
    pub max: f64,
    value: fn(&EstimatorConfig) -> f64,
}

impl PhysicalLimit {
    /// This limit's field in `config`.
    pub fn value(&self, config: &EstimatorConfig) -> f64 {
        (self.value)(config)
    }
}

impl EstimatorConfig {
    /// Physical bounds of the plausibility limits and range margins. A limit that is not
    /// finite, or beyond anything a drive can reach, switches its check off, so
    /// [`EstimatorConfig::validate`] refuses it ([`ConfigError::OutOfRange`]); the daemon
    /// checks its configuration file against the same table.
    pub const PHYSICAL_LIMITS: [PhysicalLimit; 7] = [
        // A traction inverter's phase current stays well below 10 kA.
        PhysicalLimit {
            field: "max_abs_current_a",
            min: 1.0,
            max: 10_000.0,
            value: |c| c.max_abs_current_a,
        },
        // DC links up to 1500 V; the voltage vector never exceeds it.
        PhysicalLimit {
            field: "max_abs_voltage_v",
            min: 1.0,
            max: 5_000.0,
            value: |c| c.max_abs_voltage_v,
        },
        // 100 000 rad/s electrical: 240 000 min⁻¹ with 4 pole pairs.
        PhysicalLimit {
            field: "max_abs_speed_rad_s",
            min: 1.0,
            max: 100_000.0,
            value: |c| c.max_abs_speed_rad_s,
        },
        PhysicalLimit {
            field: "speed_range_margin_rad_s",
            min: 0.0,
            max: 10_000.0,
            value: |c| c.speed_range_margin_rad_s,
        },
        PhysicalLimit {
            field: "current_range_margin_a",
            min: 0.0,
            max: 1_000.0,
            value: |c| c.current_range_margin_a,
        },
        // Absolute zero; and above SmCo's Curie temperature (800 °C) no magnet is left.
        PhysicalLimit {
            field: "min_plausible_temp_c",
            min: -273.15,
            max: 800.0,
            value: |c| c.min_plausible_temp_c,
        },
        PhysicalLimit {
            field: "max_plausible_temp_c",
            min: -273.15,
            max: 800.0,
            value: |c| c.max_plausible_temp_c,
        },
    ];

    pub fn validate(&self) -> Result<(), ConfigError> {
        let setting = |field, value, reason| {
            Err(ConfigError::Setting {
                field,
                value,
                reason,
            })
        };
        let positive = [
            ("min_speed_rad_s", self.min_speed_rad_s),
            ("max_current_slew_a_per_s", self.max_current_slew_a_per_s),
            ("max_speed_slew_rad_s2", self.max_speed_slew_rad_s2),
            ("max_sample_gap_s", self.max_sample_gap_s),
            ("blend_width_c", self.blend_width_c),
            ("fusion_interval_s", self.fusion_interval_s),
            ("held_out_sigma_ratio", self.held_out_sigma_ratio),
            ("max_valid_uncertainty_c", self.max_valid_uncertainty_c),
            ("winding_sensor_var_k2", self.winding_sensor_var_k2),
            ("max_prediction_gap_s", self.max_prediction_gap_s),
            (
                "heating_rate_correlation_s",
                self.heating_rate_correlation_s,
            ),
        ];
        for (field, value) in positive {
            if !(value.is_finite() && value > 0.0) {
                return setting(field, value, "must be a positive number");
            }
        }
        let non_negative = [
            (
                "slew_filter_time_constant_s",
                self.slew_filter_time_constant_s,
            ),
            ("transient_holdoff_s", self.transient_holdoff_s),
            ("filter_time_constant_s", self.filter_time_constant_s),
            ("settle_time_s", self.settle_time_s),
            ("voltage_ref_delay_samples", self.voltage_ref_delay_samples),
            (
                "current_tracking_tolerance_a",
                self.current_tracking_tolerance_a,
            ),
            (
                "speed_axis_tolerance_rad_s",
                self.speed_axis_tolerance_rad_s,
            ),
            (
                "plausibility_filter_time_constant_s",
                self.plausibility_filter_time_constant_s,
            ),
            ("prediction_noise_k2_per_s", self.prediction_noise_k2_per_s),
            ("start_prior_sigma_c", self.start_prior_sigma_c),
            (
                "heating_rate_noise_k2_per_s3",
                self.heating_rate_noise_k2_per_s3,
            ),
        ];
        for (field, value) in non_negative {
            if !(value.is_finite() && value >= 0.0) {
                return setting(field, value, "must be a finite number, zero or more");
            }
        }
        if self.voltage_ref_delay_samples > MAX_DELAY_SAMPLES {
            return setting(
                "voltage_ref_delay_samples",
                self.voltage_ref_delay_samples,
                "must not exceed 2.5 sample periods",
            );
        }
        if self.fusion_interval_s > 1.0 {
            return setting(
                "fusion_interval_s",
                self.fusion_interval_s,
                "must not exceed 1 s",
            );
        }
        for (field, value) in [
            ("transient_holdoff_s", self.transient_holdoff_s),
            ("max_sample_gap_s", self.max_sample_gap_s),
            ("max_prediction_gap_s", self.max_prediction_gap_s),
        ] {
            if value > MAX_DURATION_S {
                return setting(field, value, "must not exceed 3600 s");
            }
        }
        // Finite and physical: `inf` or 1e9 would switch a plausibility check off.
        for limit in Self::PHYSICAL_LIMITS {
            let value = limit.value(self);
            if !(value.is_finite() && (limit.min..=limit.max).contains(&value)) {
                return Err(ConfigError::OutOfRange {
                    field: limit.field,
                    value,
                    min: limit.min,
                    max: limit.max,
                });
            }
        }
        if self.max_abs_speed_rad_s <= self.min_speed_rad_s {
            return setting(
                "max_abs_speed_rad_s",
                self.max_abs_speed_rad_s,
                "must exceed min_speed_rad_s",
            );
        }
        if self.min_plausible_temp_c.is_nan()
            || self.max_plausible_temp_c.is_nan()
            || self.min_plausible_temp_c >= self.max_plausible_temp_c
        {
            return setting(
                "max_plausible_temp_c",
                self.max_plausible_temp_c,
                "must exceed min_plausible_temp_c",
            );
        }
        Ok(())
    }
}

/// Mutable state between samples; `Default` is the state after [`Estimator::reset`]
/// (the fusion filter is reset separately: it lives in [`Estimator`]).
#[derive(Debug, Clone, Copy)]
struct State {
    /// `last_timestamp_ns` holds a sample's timestamp.
    time_ready: bool,
    last_timestamp_ns: u64,
    /// The slew detector's filters hold values.
    slew_ready: bool,
    id_smooth_a: f64,
    iq_smooth_a: f64,
    omega_smooth_rad_s: f64,
    transient_until_ns: u64,
    /// The previous sample's measured currents (for the derivative) are held.
    previous_ready: bool,
    previous_id_a: f64,
    previous_iq_a: f64,
    /// vq* of the last samples, newest at `vq_head`.
    vq_history_v: [f64; VQ_HISTORY],
    vq_head: usize,
    vq_count: usize,
    /// Pre-filter of the plausibility check.
    plausibility_count: u32,
    plausibility_c: f64,
    filter_ready: bool,
    filter_count: u32,
    filtered_c: f64,
    uncertainty_c: f64,
    usable_time_s: f64,
    table_in_use: u8,
    parameter_set: u8,
    /// The sample interval the rates below were computed for (samples usually come
    /// at a fixed rate, so this saves divisions per step).
    rates_dt_s: f64,
    /// `1/(τ_slew + dt)`.
    slew_inv_per_s: f64,
    /// `dt/(τ + dt)`, the low-pass's gain.
    filter_alpha: f64,
    /// `dt/(τ_plausibility + dt)`.
    plausibility_alpha: f64,
    /// Table 0's cells of the last sample, where the next search starts.
    cell_hints: [usize; 3],
}

impl Default for State {
    fn default() -> Self {
        Self {
            time_ready: false,
            last_timestamp_ns: 0,
            slew_ready: false,
            id_smooth_a: 0.0,
            iq_smooth_a: 0.0,
            omega_smooth_rad_s: 0.0,
            transient_until_ns: 0,
            previous_ready: false,
            previous_id_a: 0.0,
            previous_iq_a: 0.0,
            vq_history_v: [0.0; VQ_HISTORY],
            vq_head: 0,
            vq_count: 0,
            plausibility_count: 0,
            plausibility_c: f64::NAN,
            filter_ready: false,
            filter_count: 0,
            filtered_c: f64::NAN,
            uncertainty_c: f64::NAN,
            usable_time_s: 0.0,
            table_in_use: 0,
            parameter_set: 0,
            rates_dt_s: f64::NAN,
            slew_inv_per_s: 0.0,
            filter_alpha: 1.0,
            plausibility_alpha: 1.0,
            cell_hints: [0; 3],
        }
    }
}

/// Without a thermal model, a change of |ωe| or |i|² by more than this share of the
/// operating point where the heating rate was learnt makes it unknown again.
const RATE_OPERATING_POINT_SHARE: f64 = 0.1;

/// |i|² below which a change of current counts against this floor instead, A² (50 A:
/// copper losses there are a small part of the heating).
const RATE_CURRENT_FLOOR_A2: f64 = 2500.0;

/// One fusion block: sums over `fusion_interval_s` of samples.
#[derive(Debug, Clone, Copy, Default)]
struct Block {
    started: bool,
    start_ns: u64,
    last_ns: u64,
    samples: u32,
    usable: u32,
    raw_sum_c: f64,
    raw_sq_sum_c2: f64,
    sigma_sum_c: f64,
    omega_abs_sum_rad_s: f64,
    current_sq_sum_a2: f64,
    /// Operating point of the usable samples (where the voltage model measured).
    usable_omega_sum_rad_s: f64,
    usable_id_sum_a: f64,
    usable_iq_sum_a: f64,
    winding_sum_c: f64,
    winding_count: u32,
    coolant_sum_c: f64,
    coolant_count: u32,
    /// A sample of the block was in a current or speed transient.
    transient: bool,
}

/// The fusion side of the estimator: the filter, the block being collected and what
/// is known about the measurements' noise.
#[derive(Debug, Clone, Copy)]
struct Fusion {
    filter: FusionFilter,
    block: Block,
    /// Time of the filter's state.
    filter_time_ns: u64,
    /// Time of the last measurement that entered the filter.
    last_measurement_ns: u64,
    /// Mean of the previous measured block (NaN: none adjacent).
    previous_block_mean_c: f64,
    /// Variance of one block mean, from the scatter of successive ones, K².
    block_var_k2: f64,
    /// Operating point (|ωe|, id, iq) of the last measurement (NaN: none).
    measured_at: [f64; 3],
    /// Mean innovation of the recent measurements, K: zero while the filter follows
    /// the magnet; a lag behind a heating the thermal model did not foresee shows here
    /// before anywhere else, and is part of the error bar.
    innovation_mean_c: f64,
    /// Last coolant temperature seen (NaN: none yet).
    coolant_c: f64,
    /// Mean |ωe| (rad/s) and |i|² (A²) of the block where the heating rate was last
    /// forgotten (NaN: not yet): the losses the learnt rate belongs to.
    rate_learnt_at: [f64; 2],
    output_c: f64,
    output_sigma_c: f64,
    /// Whether the filter still fits its measurements.
    consistency: ConsistencyMonitor,
    /// Time of the last sample that reached the fusion side (0: none).
    last_sample_ns: u64,
}

impl Fusion {
    fn new(filter: FusionFilter) -> Self {
        Self {
            filter,
            block: Block::default(),
            filter_time_ns: 0,
            last_measurement_ns: 0,
            previous_block_mean_c: f64::NAN,
            block_var_k2: f64::NAN,
            measured_at: [f64::NAN; 3],
            innovation_mean_c: 0.0,
            coolant_c: f64::NAN,
            rate_learnt_at: [f64::NAN; 2],
            output_c: f64::NAN,
            output_sigma_c: f64::NAN,
            consistency: ConsistencyMonitor::new(),
            last_sample_ns: 0,
        }
    }
}

/// Floor of a block mean's variance, K²: quantisation and what successive means
/// cannot see.
const MIN_BLOCK_VAR_K2: f64 = 0.01;
/// A block is a measurement only when at least this share of its samples was usable.
const MIN_USABLE_SHARE: f64 = 0.5;

/// Magnet temperature estimator for one drive.
#[derive(Debug, Clone)]
pub struct Estimator {
    model: CalibratedModel,
    config: EstimatorConfig,
    table_count: usize,
    calibration_temps_c: [f64; MAX_TABLES],
    /// Per table: same grid as table 0, so its cell search is reused.
    shares_first_grid: [bool; MAX_TABLES],
    /// Per table: `sigma_v`.
    sigma_v: [f64; MAX_TABLES],
    /// Per table: its `filled_mask`; table 0's also holds those of the tables that
    /// share its grid (theirs stay empty), so that one weighting serves them all.
    filled_masks: [Vec<f64>; MAX_TABLES],
    /// `1/(Φn β)` per parameter set, so that a step divides only by ωe.
    inv_flux_beta: [f64; PARAMETER_SET_COUNT],
    /// Parameter sigmas per set.
    sigma_pct: [ParameterSigma; PARAMETER_SET_COUNT],
    /// Plausibility limits capped at `f64::MAX`, so that one comparison also refuses
    /// NaN and infinities.
    current_limit_a: f64,
    voltage_limit_v: f64,
    speed_limit_rad_s: f64,
    holdoff_ns: u64,
    max_gap_ns: u64,
    /// The model's extension with its channels mapped onto sample fields.
    extension: ResolvedExtension,
    fusion_interval_ns: u64,
    max_prediction_gap_ns: u64,
    /// Per table: mean winding temperature of its calibration data (NaN: unknown, or
    /// the model's extension already describes Ra(T)). A winding away from it moves Ra
    /// by 0.393 %/K, which the uncertainty must carry.
    winding_reference_c: [f64; MAX_TABLES],
    state: State,
    fusion: Fusion,
}

impl Estimator {
    /// Validates the model and the configuration. A model whose extension reads an
    /// auxiliary channel needs [`Estimator::with_aux_channels`].
    pub fn new(model: CalibratedModel, config: EstimatorConfig) -> Result<Self, ConfigError> {
        Self::with_aux_channels(model, config, &[])
    }

    /// [`Estimator::new`] for a drive whose samples carry the auxiliary channels
    /// `aux_channels` (slot k is `aux_channels[k]`, the daemon's `[[drives]]
    /// aux_channels`): the model's extension terms find their channels there by name.
    pub fn with_aux_channels(
        model: CalibratedModel,
        config: EstimatorConfig,
        aux_channels: &[String],
    ) -> Result<Self, ConfigError> {
        config.validate()?;
        model.validate()?;
        let extension =
            ResolvedExtension::resolve(&model.extension, aux_channels, model.tables.len())?;
        let table_count = model.tables.len();
        let mut calibration_temps_c = [f64::NAN; MAX_TABLES];
        for (slot, table) in calibration_temps_c.iter_mut().zip(&model.tables) {
            *slot = table.calibration_temp_c;
        }
        let mut inv_flux_beta = [0.0; PARAMETER_SET_COUNT];
        for (index, slot) in inv_flux_beta.iter_mut().enumerate() {
            if let Some(p) = model.parameters.by_index(index) {
                *slot = 1.0 / (p.flux_wb * p.beta_per_k);
            }
        }
        let mut shares_first_grid = [false; MAX_TABLES];
        let mut sigma_v = [0.0; MAX_TABLES];
        let mut filled_masks: [Vec<f64>; MAX_TABLES] = Default::default();
        for (k, table) in model.tables.iter().enumerate().take(MAX_TABLES) {
            shares_first_grid[k] = k > 0 && model.tables[0].same_grid(table);
            sigma_v[k] = table.sigma_v;
            let mask = table.filled_mask();
            if shares_first_grid[k] {
                for (first, own) in filled_masks[0].iter_mut().zip(mask) {
                    *first = first.max(own);
                }
            } else {
                filled_masks[k] = mask;
            }
        }
        let mut sigma_pct = [ParameterSigma::ZERO; PARAMETER_SET_COUNT];
        for (index, slot) in sigma_pct.iter_mut().enumerate() {
            *slot = model.sigma_for_set(index);
        }
        let noise = match (&model.thermal, &model.heating_rate) {
            (Some(t), _) => ProcessNoise {
                magnet_k2_per_s: t.magnet_process_noise_k2_per_s,
                winding_k2_per_s: t.winding_process_noise_k2_per_s,
                rate_k2_per_s3: config.heating_rate_noise_k2_per_s3,
                rate_correlation_s: config.heating_rate_correlation_s,
                rate_prior_k_per_s: DEFAULT_RATE_PRIOR_K_PER_S,
            },
            // Without a thermal model the learnt rate is the only prediction of a
            // heating: it must expect the rates the calibration bench had (a
            // time-compressed bench 1–3 K/s), never less than the configured ones.
            (None, rate) => {
                let rms_k_per_s = rate.map_or(0.0, |r| r.rms_k_per_s);
                ProcessNoise {
                    magnet_k2_per_s: config.prediction_noise_k2_per_s,
                    winding_k2_per_s: config.prediction_noise_k2_per_s,
                    rate_k2_per_s3: config.heating_rate_noise_k2_per_s3.max(
                        rate.map_or(0.0, |r| {
                            r.rate_noise_k2_per_s3(config.heating_rate_correlation_s)
                        }),
                    ),
                    rate_correlation_s: config.heating_rate_correlation_s,
                    rate_prior_k_per_s: DEFAULT_RATE_PRIOR_K_PER_S.max(rms_k_per_s),
                }
            }
        };
        let filter = FusionFilter::new(model.thermal.as_ref().map(|t| t.dynamics), noise);
        let mut winding_reference_c = [f64::NAN; MAX_TABLES];
        if !model.extension.effects().contains(&"ra_winding")
            && let Some(r) = model
                .channel_references
                .iter()
                .find(|r| r.channel == crate::recording::names::T_WINDING_C)
        {
            for (slot, &v) in winding_reference_c.iter_mut().zip(&r.per_table) {
                *slot = v;
            }
        }
        Ok(Self {
            table_count,
            calibration_temps_c,
            shares_first_grid,
            sigma_v,
            filled_masks,
            inv_flux_beta,
            sigma_pct,
            current_limit_a: config.max_abs_current_a.min(f64::MAX),
            voltage_limit_v: config.max_abs_voltage_v.min(f64::MAX),
            speed_limit_rad_s: config.max_abs_speed_rad_s.min(f64::MAX),
            holdoff_ns: (config.transient_holdoff_s * 1e9) as u64,
            max_gap_ns: (config.max_sample_gap_s * 1e9) as u64,
            fusion_interval_ns: (config.fusion_interval_s * 1e9) as u64,
            max_prediction_gap_ns: (config.max_prediction_gap_s * 1e9) as u64,
            winding_reference_c,
            extension,
            model,
            config,
            state: State::default(),
            fusion: Fusion::new(filter),
        })
    }

    pub fn model(&self) -> &CalibratedModel {
        &self.model
    }

    pub fn config(&self) -> &EstimatorConfig {
        &self.config
    }

    /// Forgets every sample: the next one is treated like the first.
    pub fn reset(&mut self) {
        self.state = State::default();
        let mut filter = self.fusion.filter;
        filter.reset();
        self.fusion = Fusion::new(filter);
    }

    /// Processes one sample (see the module docs for exactly what is output).
    pub fn step(&mut self, sample: &InverterSample) -> TemperatureEstimate {
        let mut out = TemperatureEstimate {
            drive_id: sample.drive_id,
            sample_sequence: sample.sequence,
            sample_timestamp_ns: sample.timestamp_ns,
            t_magnet_raw_c: f64::NAN,
            t_magnet_per_table_c: [f64::NAN; MAX_TABLES],
            table_count: self.table_count as u8,
            selection_mode: self.config.selection as u8,
            ..TemperatureEstimate::default()
        };
        let evaluated = self.evaluate(sample, &mut out);
        if self.config.fusion && evaluated.flags & flags::OUT_OF_ORDER == 0 {
            self.fuse(sample, &evaluated);
        }
        self.finish(&mut out, &evaluated, sample.timestamp_ns);
        out
    }

    /// Steps 1-9 of the module docs, one function per step: the flags that depend on
    /// this sample, and what the fusion filter needs of it.
    #[inline]
    fn evaluate(&mut self, sample: &InverterSample, out: &mut TemperatureEstimate) -> Evaluated {
        let mut result = Evaluated::default();
        let dt_s = match self.check_order(sample.timestamp_ns) {
            Ok(dt_s) => dt_s,
            Err(bits) => {
                result.flags = bits;
                return result;
            }
        };
        if !self.input_plausible(sample) {
            self.state.previous_ready = false;
            self.state.vq_count = 0;
            result.flags = flags::BAD_INPUT;
            return result;
        }
        let omega = sample.omega_e_rad_s;
        result.thermal_ok = true;
        result.omega_abs_rad_s = omega.abs();
        result.current_sq_a2 = sample.id_a * sample.id_a + sample.iq_a * sample.iq_a;
        self.update_rates(dt_s);
        let dynamics = self.q_axis_dynamics(sample, dt_s);
        let mut flag_bits = self.detect_transient(sample, dt_s);
        let (id_a, iq_a) = self.operating_point(sample, &dynamics);
        let Some(extension) = self.extension_terms(sample, id_a, iq_a) else {
            result.flags = flag_bits | flags::BAD_INPUT;
            return result;
        };
        if omega.abs() < self.config.min_speed_rad_s {
            result.flags = flag_bits | flags::LOW_SPEED;
            return result;
        }
        let eq3 = self.equation_3(omega, id_a, iq_a, &dynamics, &extension, out);
        flag_bits |= eq3.flags;
        let (raw_c, uncertainty_c) = self.select_table(sample, &eq3, out);
        if raw_c.is_nan() {
            result.flags = flag_bits | flags::BAD_INPUT;
            return result;
        }
        flag_bits |= self.check_plausibility(raw_c, flag_bits, eq3.far_out);
        let usable = flag_bits & (flags::TRANSIENT | flags::BAD_INPUT) == 0 && !eq3.far_out;
        if usable {
            self.low_pass(raw_c, uncertainty_c, dt_s);
            result.usable = true;
            result.raw_c = raw_c;
            result.sigma_c = uncertainty_c;
            result.id_a = id_a;
            result.iq_a = iq_a;
        }
        result.flags = flag_bits;
        result
    }

    /// Step 1: the interval since the last sample, or the flags that end this one. A
    /// gap restarts the slew detector, the derivative and the voltage-model filters.
    #[inline(always)]
    fn check_order(&mut self, ts: u64) -> Result<f64, u32> {
        let st = &mut self.state;
        let mut dt_s = 0.0;
        if st.time_ready {
            if ts == st.last_timestamp_ns {
                return Err(flags::OUT_OF_ORDER);
            }
            if ts < st.last_timestamp_ns {
                st.last_timestamp_ns = ts;
                st.slew_ready = false;
                st.previous_ready = false;
                st.vq_count = 0;
                st.transient_until_ns = ts.saturating_add(self.holdoff_ns);
                return Err(flags::OUT_OF_ORDER);
            }
            let gap_ns = ts - st.last_timestamp_ns;
            if gap_ns > self.max_gap_ns {
                st.slew_ready = false;
                st.previous_ready = false;
                st.vq_count = 0;
                st.filter_ready = false;
                st.filter_count = 0;
                st.plausibility_count = 0;
                st.usable_time_s = 0.0;
            } else {
                dt_s = gap_ns as f64 * 1e-9;
            }
        }
        st.last_timestamp_ns = ts;
        st.time_ready = true;
        Ok(dt_s)
    }

    /// Step 2. `abs() <= limit` is false for NaN, and the limits are finite, so
    /// infinities fail too.
    #[inline(always)]
    fn input_plausible(&self, sample: &InverterSample) -> bool {
        let current_limit = self.current_limit_a;
        let voltage_limit = self.voltage_limit_v;
        sample.id_a.abs() <= current_limit
            && sample.iq_a.abs() <= current_limit
            && (!sample.has(channel::CURRENT_REF)
                || (sample.id_ref_a.abs() <= current_limit
                    && sample.iq_ref_a.abs() <= current_limit))
            && sample.vd_ref_v.abs() <= voltage_limit
            && sample.vq_ref_v.abs() <= voltage_limit
            && sample.omega_e_rad_s.abs() <= self.speed_limit_rad_s
    }

    /// The filter gains for this sample interval (recomputed only when it changes).
    #[inline(always)]
    fn update_rates(&mut self, dt_s: f64) {
        let st = &mut self.state;
        let cfg = &self.config;
        if dt_s > 0.0 && dt_s != st.rates_dt_s {
            st.rates_dt_s = dt_s;
            st.slew_inv_per_s = 1.0 / (cfg.slew_filter_time_constant_s + dt_s);
            // dt > 0, so τ + dt > 0.
            st.filter_alpha = dt_s / (cfg.filter_time_constant_s + dt_s);
            st.plausibility_alpha = dt_s / (cfg.plausibility_filter_time_constant_s + dt_s);
        }
    }

    /// Step 3, dynamics: the measured current's derivative over the last interval,
    /// and vq* at that interval's midpoint less the controller's delay.
    #[inline(always)]
    fn q_axis_dynamics(&mut self, sample: &InverterSample, dt_s: f64) -> QAxisDynamics {
        let st = &mut self.state;
        let cfg = &self.config;
        st.vq_head = (st.vq_head + 1) % VQ_HISTORY;
        st.vq_history_v[st.vq_head] = sample.vq_ref_v;
        st.vq_count = (st.vq_count + 1).min(VQ_HISTORY);
        let dynamics = if cfg.dynamic_q_axis && st.previous_ready && dt_s > 0.0 {
            let back = 0.5 + cfg.voltage_ref_delay_samples;
            QAxisDynamics {
                id_a: 0.5 * (sample.id_a + st.previous_id_a),
                iq_a: 0.5 * (sample.iq_a + st.previous_iq_a),
                diq_dt_a_s: (sample.iq_a - st.previous_iq_a) / dt_s,
                vq_v: delayed(&st.vq_history_v, st.vq_head, st.vq_count, back),
            }
        } else {
            QAxisDynamics {
                id_a: sample.id_a,
                iq_a: sample.iq_a,
                diq_dt_a_s: 0.0,
                vq_v: sample.vq_ref_v,
            }
        };
        st.previous_ready = true;
        st.previous_id_a = sample.id_a;
        st.previous_iq_a = sample.iq_a;
        dynamics
    }

    /// Step 3, transients: a dirty derivative of the measured currents and the speed
    /// against the slew limits; `TRANSIENT` until the hold-off after the last excess.
    #[inline(always)]
    fn detect_transient(&mut self, sample: &InverterSample, dt_s: f64) -> u32 {
        let st = &mut self.state;
        let cfg = &self.config;
        let ts = sample.timestamp_ns;
        let omega = sample.omega_e_rad_s;
        let mut flag_bits = 0;
        if st.slew_ready && dt_s > 0.0 {
            let inv = st.slew_inv_per_s;
            let did = sample.id_a - st.id_smooth_a;
            let diq = sample.iq_a - st.iq_smooth_a;
            let dw = omega - st.omega_smooth_rad_s;
            // Compared squared: no square root per sample.
            let current_slew_sq = (did * did + diq * diq) * (inv * inv);
            let speed_slew = dw.abs() * inv;
            let alpha = dt_s * inv;
            st.id_smooth_a += alpha * did;
            st.iq_smooth_a += alpha * diq;
            st.omega_smooth_rad_s += alpha * dw;
            let max_current_slew = cfg.max_current_slew_a_per_s;
            if current_slew_sq > max_current_slew * max_current_slew
                || speed_slew > cfg.max_speed_slew_rad_s2
            {
                st.transient_until_ns = ts.saturating_add(self.holdoff_ns);
                flag_bits |= flags::TRANSIENT;
            }
        } else {
            st.id_smooth_a = sample.id_a;
            st.iq_smooth_a = sample.iq_a;
            st.omega_smooth_rad_s = omega;
            st.slew_ready = true;
        }
        // The first sample after a start, gap or bad sample has no derivative; like the
        // slew detector, it is taken as steady (a step then shows on the next one).
        if ts < st.transient_until_ns {
            flag_bits |= flags::TRANSIENT;
        }
        flag_bits
    }

    /// Step 4: the references when the measured currents track them (eq. 4: the
    /// calibration used them), else the measured currents.
    #[inline(always)]
    fn operating_point(&self, sample: &InverterSample, dynamics: &QAxisDynamics) -> (f64, f64) {
        let st = &self.state;
        let tolerance = self.config.current_tracking_tolerance_a;
        let tracking = sample.has(channel::CURRENT_REF)
            && (sample.id_ref_a - st.id_smooth_a).abs() <= tolerance
            && (sample.iq_ref_a - st.iq_smooth_a).abs() <= tolerance;
        if tracking {
            (sample.id_ref_a, sample.iq_ref_a)
        } else {
            (dynamics.id_a, dynamics.iq_a)
        }
    }

    /// The extension's terms at this operating point; `None` when the sample lacks a
    /// channel they read (the sample is then `BAD_INPUT`).
    #[inline(always)]
    fn extension_terms(
        &self,
        sample: &InverterSample,
        id_a: f64,
        iq_a: f64,
    ) -> Option<ExtensionDvq> {
        if self.extension.is_empty() {
            Some(ExtensionDvq::default())
        } else {
            self.extension
                .evaluate(sample, sample.omega_e_rad_s, id_a, iq_a)
        }
    }

    /// Step 6: eq. (3) with the dynamic q-axis term and every table, into
    /// `out.t_magnet_per_table_c`.
    #[inline(always)]
    fn equation_3(
        &mut self,
        omega: f64,
        id_a: f64,
        iq_a: f64,
        dynamics: &QAxisDynamics,
        extension: &ExtensionDvq,
        out: &mut TemperatureEstimate,
    ) -> Equation3 {
        let cfg = &self.config;
        let st = &mut self.state;
        let (set_index, p) = self.model.parameters.select(id_a, iq_a);
        let set = set_index as usize % PARAMETER_SET_COUNT;
        let inv_flux_beta = self.inv_flux_beta[set];
        let inv_omega = 1.0 / omega;
        let inv_denominator = inv_flux_beta * inv_omega;
        let numerator_without_dvq = dynamics.vq_v
            - p.ra_ohm * iq_a
            - p.lq_h * dynamics.diq_dt_a_s
            - (p.ld_h * id_a + p.flux_wb) * omega;
        let has_extension = !self.extension.is_empty();
        let mut result = Equation3 {
            flags: 0,
            far_out: false,
            extrapolation: 0.0,
            set_index,
            id_a,
            iq_a,
            inv_flux_beta,
            inv_omega,
        };
        let mut first_cells = Stencil::default();
        let mut own_cells;
        for (k, table) in self.model.tables.iter().take(MAX_TABLES).enumerate() {
            let cells = if k == 0 {
                first_cells = table.locate_hinted(omega, id_a, iq_a, &mut st.cell_hints);
                &first_cells
            } else if self.shares_first_grid[k] {
                &first_cells
            } else {
                own_cells = table.locate(omega, id_a, iq_a);
                &own_cells
            };
            let look = table.interpolate(cells, id_a, iq_a);
            let mut extrapolation = if self.shares_first_grid[k] {
                0.0
            } else {
                cells.weighted(&self.filled_masks[k])
            };
            if look.out_of_range {
                if look.speed_excess_rad_s > cfg.speed_axis_tolerance_rad_s
                    || look.current_excess_a > CURRENT_AXIS_TOLERANCE_A
                {
                    result.flags |= flags::OUT_OF_RANGE;
                }
                result.far_out |= look.speed_excess_rad_s > cfg.speed_range_margin_rad_s
                    || look.current_excess_a > cfg.current_range_margin_a;
                extrapolation += look.speed_excess_rad_s / cfg.speed_range_margin_rad_s
                    + look.current_excess_a / cfg.current_range_margin_a;
            }
            result.extrapolation = result.extrapolation.max(extrapolation);
            let extension_v = if has_extension {
                let dead_time_v = if self.extension.needs_dead_time() {
                    dead_time_dvq_v(table, id_a, iq_a, look.dvq_v)
                } else {
                    0.0
                };
                extension.for_table(k, look.dvq_v, dead_time_v)
            } else {
                0.0
            };
            let mut t_k =
                p.t0_c + (numerator_without_dvq - look.dvq_v - extension_v) * inv_denominator;
            if has_extension && self.extension.has_temperature_terms() {
                // One explicit step: the terms at the estimate with the other terms,
                // on their tangent about the low-pass (see `temperature_v_about`).
                let deviation_k = t_k - self.calibration_temps_c[k];
                let about_k = if st.filter_ready && st.filtered_c.is_finite() {
                    st.filtered_c - self.calibration_temps_c[k]
                } else {
                    deviation_k
                };
                let calibration_offset_k = self.calibration_temps_c[k] - p.t0_c;
                t_k -= extension.temperature_v_about(
                    k,
                    omega,
                    deviation_k,
                    about_k,
                    calibration_offset_k,
                ) * inv_denominator;
            }
            out.t_magnet_per_table_c[k] = t_k;
        }
        result
    }

    /// Step 7: the raw estimate among the tables by the selection mode, and its
    /// one-sigma uncertainty at this operating point (paper, Table 1).
    #[inline(always)]
    fn select_table(
        &mut self,
        sample: &InverterSample,
        eq3: &Equation3,
        out: &mut TemperatureEstimate,
    ) -> (f64, f64) {
        let n = self.table_count.min(MAX_TABLES);
        let estimates = &out.t_magnet_per_table_c[..n];
        let temps = &self.calibration_temps_c[..n];
        let (table_in_use, raw_c, sigma_dvq_v) = match self.config.selection {
            SelectionMode::Nearest => {
                let (k, t) = select_nearest(estimates, temps);
                (k, t, self.sigma_v[k % MAX_TABLES])
            }
            SelectionMode::Blend => {
                let b = blend(estimates, temps, self.config.blend_width_c);
                let sigma = self
                    .sigma_v
                    .iter()
                    .zip(&b.weights)
                    .map(|(s, w)| s * w)
                    .sum();
                (b.heaviest, b.value_c, sigma)
            }
        };
        // The held-out sigma was measured where the tables have data. Between nodes
        // that calibration filled without a measured point nearby it doubles, and
        // beyond an axis it grows with the distance, to twice that sigma again at the
        // margin where the sample stops being used: the second motor's regenerative
        // braking (iq −110 A at 450-600 rad/s, a third of the weight on such nodes)
        // reads 2 °C high where the error bar said 0.8 °C.
        let sigma_dvq_v =
            sigma_dvq_v * self.config.held_out_sigma_ratio * (1.0 + eq3.extrapolation);
        out.t_magnet_raw_c = raw_c;
        self.state.table_in_use = table_in_use as u8;
        self.state.parameter_set = eq3.set_index;
        let set = eq3.set_index as usize % PARAMETER_SET_COUNT;
        let mut sigma_pct = self.sigma_pct[set];
        let winding_reference_c = self.winding_reference_c[table_in_use % MAX_TABLES];
        if sample.has(channel::WINDING) && winding_reference_c.is_finite() {
            let ra_shift_pct = 100.0
                * crate::thermal::COPPER_ALPHA_PER_K
                * (sample.t_winding_c - winding_reference_c).abs();
            if ra_shift_pct.is_finite() {
                sigma_pct.ra_pct = sigma_pct.ra_pct.hypot(ra_shift_pct);
            }
        }
        // `set_index` came from `select`, so the set exists.
        let Some(p) = self.model.parameters.by_index(set) else {
            return (f64::NAN, f64::NAN);
        };
        let uncertainty_c = sensitivity_with_inverses(
            p,
            eq3.inv_flux_beta,
            eq3.inv_omega,
            eq3.id_a,
            eq3.iq_a,
            raw_c,
        )
        .combine(sigma_dvq_v, &sigma_pct);
        (raw_c, uncertainty_c)
    }

    /// Step 8: plausibility on the pre-filtered value. In a transient the raw value
    /// says nothing about the sample (L·di/dt beyond what two samples resolve), so it
    /// neither enters nor is judged.
    #[inline(always)]
    fn check_plausibility(&mut self, raw_c: f64, flag_bits: u32, far_out: bool) -> u32 {
        if flag_bits & flags::TRANSIENT != 0 || far_out {
            return 0;
        }
        let st = &mut self.state;
        st.plausibility_count = st.plausibility_count.saturating_add(1);
        let gain = growing_gain(st.plausibility_alpha, st.plausibility_count);
        st.plausibility_c = if st.plausibility_count == 1 {
            raw_c
        } else {
            st.plausibility_c + gain * (raw_c - st.plausibility_c)
        };
        let pre = st.plausibility_c;
        if pre >= self.config.min_plausible_temp_c && pre <= self.config.max_plausible_temp_c {
            0
        } else {
            flags::BAD_INPUT
        }
    }

    /// Step 9: the voltage-model low-pass, a growing-window mean at first.
    #[inline(always)]
    fn low_pass(&mut self, raw_c: f64, uncertainty_c: f64, dt_s: f64) {
        let st = &mut self.state;
        st.filter_count = st.filter_count.saturating_add(1);
        if st.filter_ready {
            let gain = growing_gain(st.filter_alpha, st.filter_count);
            st.filtered_c += gain * (raw_c - st.filtered_c);
            st.uncertainty_c += gain * (uncertainty_c - st.uncertainty_c);
            st.usable_time_s += dt_s;
        } else {
            st.filtered_c = raw_c;
            st.uncertainty_c = uncertainty_c;
            st.usable_time_s = 0.0;
            st.filter_ready = true;
        }
    }

    /// Step 10: collects the sample into the fusion block and, when the block is
    /// complete, runs the filter on it.
    #[inline]
    fn fuse(&mut self, sample: &InverterSample, e: &Evaluated) {
        let ts = sample.timestamp_ns;
        let period_ns = self.sample_period_hint_ns();
        // A break: a pause in the samples longer than a block. The block ends at its
        // own last sample, so a measurement taken before the break is never dated
        // after it, nor taken to confirm what follows.
        let break_ns = self.fusion_interval_ns.min(self.max_gap_ns);
        if self.fusion.block.started && ts > self.fusion.block.last_ns.saturating_add(break_ns) {
            let block = self.fusion.block;
            self.fusion.block = Block::default();
            self.run_filter(block.last_ns, &block);
        }
        let fu = &mut self.fusion;
        if fu.last_sample_ns != 0 && ts > fu.last_sample_ns.saturating_add(break_ns) {
            fu.consistency.after_break();
        }
        fu.last_sample_ns = ts;
        if fu.block.started && ts < fu.block.start_ns {
            // Time went backwards: this block's times mean nothing.
            fu.block = Block::default();
        }
        if !fu.block.started {
            fu.block = Block {
                started: true,
                start_ns: ts,
                ..Block::default()
            };
            fu.consistency.block_started();
        }
        let b = &mut fu.block;
        b.samples += 1;
        b.last_ns = ts;
        b.transient |= e.flags & flags::TRANSIENT != 0;
        if e.usable {
            b.usable += 1;
            b.raw_sum_c += e.raw_c;
            b.raw_sq_sum_c2 += e.raw_c * e.raw_c;
            b.sigma_sum_c += e.sigma_c;
            b.usable_omega_sum_rad_s += e.omega_abs_rad_s;
            b.usable_id_sum_a += e.id_a;
            b.usable_iq_sum_a += e.iq_a;
            let full_block_samples = self.fusion_interval_ns / period_ns.max(1);
            if b.usable >= PROVISIONAL_MIN_SAMPLES.max((full_block_samples / 4) as u32)
                && fu.filter.has_measured()
            {
                let block_var_k2 = fu.block_var_k2 * full_block_samples as f64 / b.usable as f64;
                judge_running_mean(&fu.filter, block_var_k2, &mut fu.consistency, b);
            }
        }
        if e.thermal_ok {
            b.omega_abs_sum_rad_s += e.omega_abs_rad_s;
            b.current_sq_sum_a2 += e.current_sq_a2;
        }
        if sample.has(channel::WINDING) && sample.t_winding_c.is_finite() {
            b.winding_sum_c += sample.t_winding_c;
            b.winding_count += 1;
        }
        if sample.has(channel::COOLANT) && sample.t_coolant_c.is_finite() {
            b.coolant_sum_c += sample.t_coolant_c;
            b.coolant_count += 1;
        }
        if ts.saturating_sub(b.start_ns) + period_ns < self.fusion_interval_ns {
            return;
        }
        let block = *b;
        fu.block = Block::default();
        self.run_filter(ts, &block);
    }

    /// The sample period the block length is rounded with (one period, so a 20 ms block
    /// at 2 kHz holds 40 samples, not 41).
    #[inline]
    fn sample_period_hint_ns(&self) -> u64 {
        let dt = self.state.rates_dt_s;
        if dt.is_finite() { (dt * 1e9) as u64 } else { 0 }
    }

    fn run_filter(&mut self, ts: u64, block: &Block) {
        let cfg = &self.config;
        let fu = &mut self.fusion;
        if block.coolant_count > 0 {
            fu.coolant_c = block.coolant_sum_c / block.coolant_count as f64;
        }
        let samples = block.samples.max(1) as f64;
        let inputs = ThermalInputs {
            omega_abs_rad_s: block.omega_abs_sum_rad_s / samples,
            current_sq_a2: block.current_sq_sum_a2 / samples,
            coolant_c: fu.coolant_c,
        };
        if self.model.thermal.is_none() {
            // Without a thermal model the learnt rate is the heating that the losses of
            // one operating point caused; a step or a drift of speed or current changes
            // the losses, so that rate is no longer known (a magnet heating at 1.4 K/s
            // at 3000 min⁻¹ and 0.4 K/s at 1800 min⁻¹ otherwise overshoots by 1 °C
            // for seconds after the change, `validate-constant`). With a thermal model
            // the losses are modelled and the rate is only what the model lacks.
            let [omega_then, current_sq_then] = fu.rate_learnt_at;
            let moved = |now: f64, then: f64, floor: f64| {
                !((now - then).abs() <= RATE_OPERATING_POINT_SHARE * then.max(floor))
            };
            if block.transient
                || moved(inputs.omega_abs_rad_s, omega_then, cfg.min_speed_rad_s)
                || moved(inputs.current_sq_a2, current_sq_then, RATE_CURRENT_FLOOR_A2)
            {
                fu.filter.forget_rate();
                fu.rate_learnt_at = [inputs.omega_abs_rad_s, inputs.current_sq_a2];
            }
        }
        let winding =
            (block.winding_count > 0).then(|| block.winding_sum_c / block.winding_count as f64);
        let measured =
            block.usable >= 2 && block.usable as f64 >= MIN_USABLE_SHARE * block.samples as f64;
        let mean_c = if measured {
            block.raw_sum_c / block.usable as f64
        } else {
            f64::NAN
        };
        if fu.filter.is_ready() && ts.saturating_sub(fu.filter_time_ns) > self.max_prediction_gap_ns
        {
            fu.filter.reset();
            fu.previous_block_mean_c = f64::NAN;
        }
        if measured {
            let n = block.usable as f64;
            let sample_var = (block.raw_sq_sum_c2 / n - mean_c * mean_c).max(0.0) / n;
            let block_sigma = block.sigma_sum_c / n;
            // Successive block means scatter by the noise and the ripple left in them;
            // their half squared difference estimates a block mean's variance. A pair
            // across a disagreement (a jump) says nothing about that noise: it is
            // taken only once the measurement is known to agree (below).
            let pair_var_k2 = if fu.previous_block_mean_c.is_finite() {
                let d = mean_c - fu.previous_block_mean_c;
                0.5 * d * d
            } else {
                f64::NAN
            };
            // The random part only: the voltage model's systematic error at this
            // operating point (`block_sigma`) is carried by the filter's consider
            // parameters, because it does not average away.
            let r = sample_var
                .max(if fu.block_var_k2.is_finite() {
                    fu.block_var_k2
                } else {
                    sample_var
                })
                .max(MIN_BLOCK_VAR_K2);
            let at = [
                block.usable_omega_sum_rad_s / n,
                block.usable_id_sum_a / n,
                block.usable_iq_sum_a / n,
            ];
            if fu.filter.is_ready() {
                let dt_s = ts.saturating_sub(fu.filter_time_ns) as f64 * 1e-9;
                fu.filter.predict(dt_s, &inputs);
                if let Some(w) = winding {
                    fu.filter.update_winding(w, cfg.winding_sensor_var_k2);
                }
                // The tables' error is a smooth function of the operating point: the
                // same at the same point however long the drive stays there, unrelated
                // a few grid cells away.
                let distance = (at[0] - fu.measured_at[0]).abs() / SYSTEMATIC_SPEED_LENGTH_RAD_S
                    + (at[1] - fu.measured_at[1]).abs() / SYSTEMATIC_CURRENT_LENGTH_A
                    + (at[2] - fu.measured_at[2]).abs() / SYSTEMATIC_CURRENT_LENGTH_A;
                let rho = if distance.is_finite() {
                    (-distance).exp()
                } else {
                    0.0
                };
                let innovation = mean_c - fu.filter.magnet_c();
                let gain = (cfg.fusion_interval_s / TRACKING_WINDOW_S).min(1.0);
                fu.innovation_mean_c += gain * (innovation - fu.innovation_mean_c);
                // A lag of m kelvin over the window asks for LAG_NOISE_GAIN·m²/window of
                // process noise: the filter then follows a heating its thermal model does
                // not foresee, and lets go of the extra noise once it has caught up.
                fu.filter.set_lag_noise(
                    LAG_NOISE_GAIN * fu.innovation_mean_c * fu.innovation_mean_c
                        / TRACKING_WINDOW_S,
                );
                let first = !fu.filter.has_measured();
                let normalised = fu.filter.update_magnet(mean_c, r, block_sigma, rho);
                let verdict = if first {
                    Verdict::Keep
                } else {
                    fu.consistency.on_measurement(normalised)
                };
                if verdict == Verdict::Reseed {
                    // The state no longer fits: start again from this measurement
                    // rather than defend the old state against every new one.
                    fu.filter.reseed_magnet(mean_c, r, block_sigma);
                    fu.consistency.reseeded();
                    fu.block_var_k2 = f64::NAN;
                } else if fu.consistency.last_agreed() && pair_var_k2.is_finite() {
                    fu.block_var_k2 = if fu.block_var_k2.is_finite() {
                        fu.block_var_k2 + BLOCK_VAR_GAIN * (pair_var_k2 - fu.block_var_k2)
                    } else {
                        pair_var_k2
                    };
                }
                if first || verdict == Verdict::Reseed {
                    // The prior's (or the old state's) error is not a lag of the
                    // thermal model.
                    fu.innovation_mean_c = 0.0;
                    fu.filter.set_lag_noise(0.0);
                }
            } else {
                fu.filter.start(mean_c, r, block_sigma, winding);
                fu.innovation_mean_c = 0.0;
                fu.consistency = ConsistencyMonitor::new();
            }
            fu.measured_at = at;
            fu.filter_time_ns = ts;
            fu.last_measurement_ns = ts;
            fu.previous_block_mean_c = mean_c;
        } else {
            fu.previous_block_mean_c = f64::NAN;
            let prior_c = winding.or((block.coolant_count > 0).then_some(fu.coolant_c));
            if let Some(prior_c) = prior_c.filter(|t| t.is_finite())
                && !fu.filter.is_ready()
                && cfg.start_prior_sigma_c > 0.0
            {
                let sigma = cfg.start_prior_sigma_c;
                fu.filter.start_from_prior(prior_c, sigma * sigma, winding);
                fu.innovation_mean_c = 0.0;
                fu.measured_at = [f64::NAN; 3];
                fu.filter_time_ns = ts;
            } else if fu.filter.is_ready() {
                // Without measurements there is no lag to follow.
                fu.filter.set_lag_noise(0.0);
                let dt_s = ts.saturating_sub(fu.filter_time_ns) as f64 * 1e-9;
                fu.filter.predict(dt_s, &inputs);
                if let Some(w) = winding {
                    fu.filter.update_winding(w, cfg.winding_sensor_var_k2);
                }
                fu.filter_time_ns = ts;
            }
        }
        if fu.filter.is_ready() {
            fu.output_c = fu.filter.magnet_c();
            let lag = fu.innovation_mean_c;
            fu.output_sigma_c = (fu.filter.magnet_var_k2().max(0.0) + lag * lag).sqrt();
        }
    }

    /// Fills the output and the state-dependent flags.
    #[inline]
    fn finish(&self, out: &mut TemperatureEstimate, e: &Evaluated, ts: u64) {
        let st = &self.state;
        let mut bits = e.flags;
        if self.config.fusion {
            let fu = &self.fusion;
            if !fu.filter.is_ready() {
                bits |= flags::SETTLING;
            } else {
                if ts.saturating_sub(fu.last_measurement_ns) > 2 * self.fusion_interval_ns {
                    bits |= flags::PREDICTED;
                }
                if fu.consistency.inconsistent() {
                    bits |= flags::INCONSISTENT;
                }
                if fu.output_sigma_c <= self.config.max_valid_uncertainty_c
                    && bits & (flags::BAD_INPUT | flags::OUT_OF_ORDER) == 0
                    && fu.consistency.allows_valid()
                {
                    bits |= flags::VALID;
                }
            }
            out.t_magnet_filtered_c = fu.output_c;
            out.uncertainty_c = fu.output_sigma_c;
        } else {
            let settling = !st.filter_ready || st.usable_time_s < self.config.settle_time_s;
            if settling {
                bits |= flags::SETTLING;
            } else if e.usable {
                bits |= flags::VALID;
            }
            out.t_magnet_filtered_c = st.filtered_c;
            out.uncertainty_c = st.uncertainty_c;
        }
        out.flags = bits;
        out.table_in_use = st.table_in_use;
        out.parameter_set = st.parameter_set;
    }
}

/// Step 3's currents and voltage for eq. (3): at the last interval's midpoint with the
/// dynamic q-axis term, else this sample's.
#[derive(Debug, Clone, Copy)]
struct QAxisDynamics {
    id_a: f64,
    iq_a: f64,
    diq_dt_a_s: f64,
    vq_v: f64,
}

/// What step 6 found beyond the per-table temperatures.
#[derive(Debug, Clone, Copy)]
struct Equation3 {
    flags: u32,
    /// A lookup lay beyond a range margin: the sample is not usable.
    far_out: bool,
    /// Largest distance beyond the axes, in range margins (speed plus current).
    extrapolation: f64,
    set_index: u8,
    id_a: f64,
    iq_a: f64,
    inv_flux_beta: f64,
    inv_omega: f64,
}

/// What `evaluate` found about one sample, for the filters.
#[derive(Debug, Clone, Copy, Default)]
struct Evaluated {
    flags: u32,
    /// The raw value entered the voltage-model filter.
    usable: bool,
    raw_c: f64,
    sigma_c: f64,
    /// The operating point is known (inputs plausible), for the thermal model.
    thermal_ok: bool,
    omega_abs_rad_s: f64,
    current_sq_a2: f64,
    /// The operating point's currents (when usable).
    id_a: f64,
    iq_a: f64,
}

/// Current beyond a table's id or iq axis that still counts as in range, A.
const CURRENT_AXIS_TOLERANCE_A: f64 = 1.0;
/// Distances in speed and current over which the voltage model's systematic error
/// decorrelates (about a grid cell of the tables).
const SYSTEMATIC_SPEED_LENGTH_RAD_S: f64 = 250.0;
const SYSTEMATIC_CURRENT_LENGTH_A: f64 = 40.0;
/// Window of the mean innovation that measures the filter's lag, s.
const TRACKING_WINDOW_S: f64 = 4.0;
/// Process noise per squared lag and window (see `run_filter`). Measured on the
/// fast heat-ups: without a thermal model `validate-wide` (heating 1.5 K/s) ended 3.4 °C
/// behind with gain 1 and 2.85 °C with 5, and `validate-fsw` held out after its
/// diagnosis 3.47 → 2.93 °C; with the window halved to 2 s instead, the drive cycle's
/// operating-point jumps pass for lag (coverage at 10 kHz 95.5 → 93.6 %).
const LAG_NOISE_GAIN: f64 = 5.0;
/// Gain of the block-variance average (about 20 blocks).
const BLOCK_VAR_GAIN: f64 = 0.05;

/// Judges the running mean of the block being collected against the filter's state,
/// so that a jump is not `VALID` for the rest of the block it falls in.
/// `block_var_k2` is the variance of a mean of as many samples as the block has so far
/// (a part of a block averages less of the ripple than a whole one).
#[inline]
fn judge_running_mean(
    filter: &FusionFilter,
    block_var_k2: f64,
    consistency: &mut ConsistencyMonitor,
    b: &Block,
) {
    let n = b.usable as f64;
    let mean_c = b.raw_sum_c / n;
    let sample_var = (b.raw_sq_sum_c2 / n - mean_c * mean_c).max(0.0) / n;
    let block_var = if block_var_k2.is_finite() {
        block_var_k2
    } else {
        sample_var
    };
    let r = sample_var.max(block_var).max(MIN_BLOCK_VAR_K2);
    let innovation_var = filter.magnet_innovation_var_k2(r, b.sigma_sum_c / n);
    consistency.judge_running_mean(mean_c - filter.magnet_c(), innovation_var);
}

/// Gain of a low-pass that starts as a growing-window mean: the n-th value gets
/// weight 1/n until the low-pass's own gain is larger.
#[inline]
fn growing_gain(alpha: f64, count: u32) -> f64 {
    alpha.max(1.0 / count.max(1) as f64)
}

/// vq* `back` sample periods before the newest, linearly interpolated in the history
/// (clamped to the oldest value held).
#[inline]
fn delayed(history: &[f64; VQ_HISTORY], head: usize, count: usize, back: f64) -> f64 {
    let max_back = (count.max(1) - 1) as f64;
    let back = back.min(max_back).max(0.0);
    let whole = back.floor() as usize;
    let frac = back - whole as f64;
    let at = |k: usize| history[(head + VQ_HISTORY - k.min(VQ_HISTORY - 1)) % VQ_HISTORY];
    let newer = at(whole);
    if frac == 0.0 {
        newer
    } else {
        newer + frac * (at(whole + 1) - newer)
    }
}
