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
//!    between. A gap longer than `max_sample_gap_s` restarts the slew detector and the
//!    filter: the held value stays on the output, flagged `SETTLING`, and the next
//!    usable raw value re-initialises the filter.
//! 2. **Input.** Currents, voltage references and speed must be finite and within the
//!    plausibility limits; otherwise `BAD_INPUT`. The currents are the references
//!    id*, iq* when `channel::CURRENT_REF` is set (eq. 4: the calibration used them
//!    too), else the measured id, iq. The measured currents are checked either way.
//! 3. **Transient.** A first-order "dirty derivative" (time constant
//!    `slew_filter_time_constant_s`) of the current vector and of the speed is compared
//!    with `max_current_slew_a_per_s` and `max_speed_slew_rad_s2`. Exceeding either sets
//!    `TRANSIENT` for this sample and for `transient_holdoff_s` after the last excess.
//! 4. **Low speed.** |ωe| < `min_speed_rad_s` sets `LOW_SPEED`; eq. (3) divides by ωe
//!    and is not evaluated.
//! 5. **Eq. (3)** with the parameter set of the present (id, iq), each table's ΔVq
//!    and, when the model has an extension ([`crate::extension`]), each table's
//!    extension terms. A sample that lacks a channel a term reads (validity bit clear)
//!    or carries a non-finite value there is `BAD_INPUT`: the extended model cannot be
//!    evaluated, and falling back to the model without the term would be silently
//!    wrong by the very effect the term describes. Temperature terms are evaluated at
//!    the table's estimate with the other terms, in one step.
//!    A table lookup that clamps sets `OUT_OF_RANGE`. That alone does not invalidate:
//!    tables are smooth near their edges and the inverter model extrapolates. Only a
//!    speed more than `speed_range_margin_rad_s` or a current more than
//!    `current_range_margin_a` outside a table's grid makes the sample unusable. A raw
//!    estimate outside `[min_plausible_temp_c, max_plausible_temp_c]` sets `BAD_INPUT`,
//!    except under `TRANSIENT`: eq. (3) holds in the steady state only, so at a current
//!    step the raw estimate is far off by nature (L·di/dt, the current controller's vq*
//!    swing); the sample is then `TRANSIENT` alone and is not used either.
//! 6. **Selection** among tables by [`SelectionMode`]: [`select_nearest`] (paper,
//!    Fig. 6) or [`blend`] (continuous, width `blend_width_c`).
//! 7. **Filter.** A usable raw value enters a first-order low-pass,
//!    `y += dt/(τ + dt) · (raw − y)`, with dt from the timestamps; the first usable value
//!    initialises it. τ = `filter_time_constant_s` must be long against the dead-time
//!    ripple at 6·fe (191 Hz at the default minimum speed of 200 rad/s, which the 1 s
//!    default attenuates about 1200-fold, more at higher speed), and short against the
//!    magnet's thermal time constant (minutes). `SETTLING` stays set until `settle_time_s` of usable input
//!    has passed through the filter since its (re)start.
//!
//! ## What is output
//! * `flags`: every reason that applies; `VALID` exactly when this sample was usable,
//!   the filter is initialised and settled. `STALE_INPUT` is never set here (the daemon
//!   owns the staleness timeout).
//! * `t_magnet_filtered_c`, `uncertainty_c`: the filter state after this sample; held
//!   unchanged by unusable samples; NaN until the first usable sample after
//!   construction or [`Estimator::reset`].
//! * `t_magnet_raw_c`, `t_magnet_per_table_c[..table_count]`: eq. (3) of this sample,
//!   also under `TRANSIENT` and `OUT_OF_RANGE` (for diagnosis); NaN when eq. (3) was not
//!   evaluated (`OUT_OF_ORDER`, `BAD_INPUT` from the sample's own values, `LOW_SPEED`);
//!   a raw estimate refused as implausible is kept. Entries beyond `table_count` are NaN.
//! * `table_in_use`, `parameter_set`: of this sample when eq. (3) was evaluated, else
//!   those of the last evaluated sample (0 before any).
//! * `uncertainty_c`: one sigma, `sensitivity` of eq. (3) at the operating point and
//!   raw estimate, times the model's sigmas (the table's `sigma_v`, weighted in blend
//!   mode, and the parameter set's `parameter_sigma_pct`), in quadrature, then filtered
//!   like the estimate: the errors it describes are systematic, so they do not average
//!   out.
//! * `sequence` and `publish_timestamp_ns` are left 0 for the daemon to set.

use crate::extension::{ExtensionDvq, ExtensionError, ResolvedExtension, dead_time_dvq_v};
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
    /// Current-vector slew above which the sample is a transient (default 500 A/s:
    /// Lq·di/dt then stays below 0.15 V, a few °C before filtering).
    pub max_current_slew_a_per_s: f64,
    /// Speed slew above which the sample is a transient (default 300 rad/s², electrical;
    /// ≈ 720 min⁻¹/s mechanical).
    pub max_speed_slew_rad_s2: f64,
    /// Smoothing of the slew detector, so that measurement noise is not a slew
    /// (default 10 ms: 1 A noise reads as about 100 A/s).
    pub slew_filter_time_constant_s: f64,
    /// Time after the last excessive slew during which samples stay transient
    /// (default 0.2 s: current controller and ΔVq settle well within it).
    pub transient_holdoff_s: f64,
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
            max_current_slew_a_per_s: 500.0,
            max_speed_slew_rad_s2: 300.0,
            slew_filter_time_constant_s: 0.01,
            transient_holdoff_s: 0.2,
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
    #[error("the model cannot be used: {0}")]
    Model(#[from] ModelError),
    #[error("the model's extension cannot be run on this drive: {0}")]
    Extension(#[from] ExtensionError),
}

/// Longest hold-off or gap accepted (one hour), so nanosecond arithmetic stays exact.
const MAX_DURATION_S: f64 = 3600.0;

impl EstimatorConfig {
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
        ];
        for (field, value) in non_negative {
            if !(value.is_finite() && value >= 0.0) {
                return setting(field, value, "must be a finite number, zero or more");
            }
        }
        for (field, value) in [
            ("transient_holdoff_s", self.transient_holdoff_s),
            ("max_sample_gap_s", self.max_sample_gap_s),
        ] {
            if value > MAX_DURATION_S {
                return setting(field, value, "must not exceed 3600 s");
            }
        }
        // Limits may be +inf ("no limit"), never NaN or negative.
        let limits = [
            ("speed_range_margin_rad_s", self.speed_range_margin_rad_s),
            ("current_range_margin_a", self.current_range_margin_a),
            ("max_abs_current_a", self.max_abs_current_a),
            ("max_abs_voltage_v", self.max_abs_voltage_v),
            ("max_abs_speed_rad_s", self.max_abs_speed_rad_s),
        ];
        for (field, value) in limits {
            if value.is_nan() || value < 0.0 {
                return setting(field, value, "must be zero or more (inf for no limit)");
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

/// Mutable state between samples; `Default` is the state after [`Estimator::reset`].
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
    filter_ready: bool,
    filtered_c: f64,
    uncertainty_c: f64,
    usable_time_s: f64,
    table_in_use: u8,
    parameter_set: u8,
    /// The sample interval the two rates below were computed for (samples usually
    /// come at a fixed rate, so this saves two divisions per step).
    rates_dt_s: f64,
    /// `1/(τ_slew + dt)`.
    slew_inv_per_s: f64,
    /// `dt/(τ + dt)`, the output filter's gain.
    filter_alpha: f64,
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
            filter_ready: false,
            filtered_c: f64::NAN,
            uncertainty_c: f64::NAN,
            usable_time_s: 0.0,
            table_in_use: 0,
            parameter_set: 0,
            rates_dt_s: f64::NAN,
            slew_inv_per_s: 0.0,
            filter_alpha: 1.0,
            cell_hints: [0; 3],
        }
    }
}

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
    state: State,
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
        for (k, table) in model.tables.iter().enumerate().take(MAX_TABLES) {
            shares_first_grid[k] = k > 0 && model.tables[0].same_grid(table);
            sigma_v[k] = table.sigma_v;
        }
        let mut sigma_pct = [ParameterSigma::ZERO; PARAMETER_SET_COUNT];
        for (index, slot) in sigma_pct.iter_mut().enumerate() {
            *slot = model.sigma_for_set(index);
        }
        Ok(Self {
            table_count,
            calibration_temps_c,
            shares_first_grid,
            sigma_v,
            inv_flux_beta,
            sigma_pct,
            current_limit_a: config.max_abs_current_a.min(f64::MAX),
            voltage_limit_v: config.max_abs_voltage_v.min(f64::MAX),
            speed_limit_rad_s: config.max_abs_speed_rad_s.min(f64::MAX),
            holdoff_ns: (config.transient_holdoff_s * 1e9) as u64,
            max_gap_ns: (config.max_sample_gap_s * 1e9) as u64,
            extension,
            model,
            config,
            state: State::default(),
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
        let flag_bits = self.evaluate(sample, &mut out);
        self.finish(&mut out, flag_bits);
        out
    }

    /// Steps 1-7 of the module docs; returns the flags that depend on this sample.
    #[inline]
    fn evaluate(&mut self, sample: &InverterSample, out: &mut TemperatureEstimate) -> u32 {
        let ts = sample.timestamp_ns;
        let st = &mut self.state;

        // 1. Order and timing.
        let mut dt_s = 0.0;
        if st.time_ready {
            if ts == st.last_timestamp_ns {
                return flags::OUT_OF_ORDER;
            }
            if ts < st.last_timestamp_ns {
                st.last_timestamp_ns = ts;
                st.slew_ready = false;
                st.transient_until_ns = ts.saturating_add(self.holdoff_ns);
                return flags::OUT_OF_ORDER;
            }
            let gap_ns = ts - st.last_timestamp_ns;
            if gap_ns > self.max_gap_ns {
                st.slew_ready = false;
                st.filter_ready = false;
                st.usable_time_s = 0.0;
            } else {
                dt_s = gap_ns as f64 * 1e-9;
            }
        }
        st.last_timestamp_ns = ts;
        st.time_ready = true;

        // 2. Input. `abs() <= limit` is false for NaN, and the limits are finite, so
        // infinities fail too.
        let cfg = &self.config;
        let (id_a, iq_a) = if sample.has(channel::CURRENT_REF) {
            (sample.id_ref_a, sample.iq_ref_a)
        } else {
            (sample.id_a, sample.iq_a)
        };
        let omega = sample.omega_e_rad_s;
        let current_limit = self.current_limit_a;
        let voltage_limit = self.voltage_limit_v;
        let input_ok = id_a.abs() <= current_limit
            && iq_a.abs() <= current_limit
            && sample.id_a.abs() <= current_limit
            && sample.iq_a.abs() <= current_limit
            && sample.vd_ref_v.abs() <= voltage_limit
            && sample.vq_ref_v.abs() <= voltage_limit
            && omega.abs() <= self.speed_limit_rad_s;
        if !input_ok {
            return flags::BAD_INPUT;
        }
        let has_extension = !self.extension.is_empty();
        let extension = if has_extension {
            match self.extension.evaluate(sample, omega, id_a, iq_a) {
                Some(e) => e,
                None => return flags::BAD_INPUT,
            }
        } else {
            ExtensionDvq::default()
        };

        if dt_s > 0.0 && dt_s != st.rates_dt_s {
            st.rates_dt_s = dt_s;
            st.slew_inv_per_s = 1.0 / (cfg.slew_filter_time_constant_s + dt_s);
            // dt > 0, so τ + dt > 0.
            st.filter_alpha = dt_s / (cfg.filter_time_constant_s + dt_s);
        }

        // 3. Transient detection.
        let mut flag_bits = 0;
        if st.slew_ready && dt_s > 0.0 {
            let inv = st.slew_inv_per_s;
            let did = id_a - st.id_smooth_a;
            let diq = iq_a - st.iq_smooth_a;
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
            st.id_smooth_a = id_a;
            st.iq_smooth_a = iq_a;
            st.omega_smooth_rad_s = omega;
            st.slew_ready = true;
        }
        if ts < st.transient_until_ns {
            flag_bits |= flags::TRANSIENT;
        }

        // 4. Low speed.
        if omega.abs() < cfg.min_speed_rad_s {
            return flag_bits | flags::LOW_SPEED;
        }

        // 5. Eq. (3) with every table.
        let (set_index, p) = self.model.parameters.select(id_a, iq_a);
        let set = set_index as usize % PARAMETER_SET_COUNT;
        let inv_flux_beta = self.inv_flux_beta[set];
        let inv_omega = 1.0 / omega;
        let inv_denominator = inv_flux_beta * inv_omega;
        let numerator_without_dvq =
            sample.vq_ref_v - p.ra_ohm * iq_a - (p.ld_h * id_a + p.flux_wb) * omega;
        let mut far_out = false;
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
            if look.out_of_range {
                flag_bits |= flags::OUT_OF_RANGE;
                far_out |= look.speed_excess_rad_s > cfg.speed_range_margin_rad_s
                    || look.current_excess_a > cfg.current_range_margin_a;
            }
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
                // One explicit step: the terms at the estimate with the other terms.
                let deviation_k = t_k - self.calibration_temps_c[k];
                t_k -= extension.temperature_v(k, omega, deviation_k) * inv_denominator;
            }
            out.t_magnet_per_table_c[k] = t_k;
        }

        // 6. Selection.
        let n = self.table_count.min(MAX_TABLES);
        let estimates = &out.t_magnet_per_table_c[..n];
        let temps = &self.calibration_temps_c[..n];
        let (table_in_use, raw_c, sigma_dvq_v) = match cfg.selection {
            SelectionMode::Nearest => {
                let (k, t) = select_nearest(estimates, temps);
                (k, t, self.sigma_v[k % MAX_TABLES])
            }
            SelectionMode::Blend => {
                let b = blend(estimates, temps, cfg.blend_width_c);
                let sigma = self
                    .sigma_v
                    .iter()
                    .zip(&b.weights)
                    .map(|(s, w)| s * w)
                    .sum();
                (b.heaviest, b.value_c, sigma)
            }
        };
        out.t_magnet_raw_c = raw_c;
        st.table_in_use = table_in_use as u8;
        st.parameter_set = set_index;
        let uncertainty_c =
            sensitivity_with_inverses(p, inv_flux_beta, inv_omega, id_a, iq_a, raw_c)
                .combine(sigma_dvq_v, &self.sigma_pct[set]);

        // Eq. (3) describes the steady state: it leaves out L·di/dt, and vq* swings while
        // the current controller acts. A transient's raw estimate is therefore expected to
        // be far off, hundreds of °C at a current step, and says nothing about the sample
        // itself; it is TRANSIENT (and not used) only. Should the sample really be bad,
        // the raw estimate stays implausible after the hold-off and is refused then.
        // NaN has no such excuse.
        let plausible = raw_c >= cfg.min_plausible_temp_c && raw_c <= cfg.max_plausible_temp_c;
        if raw_c.is_nan() || (!plausible && flag_bits & flags::TRANSIENT == 0) {
            flag_bits |= flags::BAD_INPUT;
        }

        // 7. Filter.
        let usable = flag_bits & (flags::TRANSIENT | flags::BAD_INPUT) == 0 && !far_out;
        if usable {
            if st.filter_ready {
                // Once the filter runs, dt_s > 0 and the rates are those of this dt.
                let alpha = st.filter_alpha;
                st.filtered_c += alpha * (raw_c - st.filtered_c);
                st.uncertainty_c += alpha * (uncertainty_c - st.uncertainty_c);
                st.usable_time_s += dt_s;
            } else {
                st.filtered_c = raw_c;
                st.uncertainty_c = uncertainty_c;
                st.usable_time_s = 0.0;
                st.filter_ready = true;
            }
            flag_bits |= USABLE;
        }
        flag_bits
    }

    /// Fills the held filter output and the state-dependent flags.
    #[inline]
    fn finish(&self, out: &mut TemperatureEstimate, flag_bits: u32) {
        let st = &self.state;
        let settling = !st.filter_ready || st.usable_time_s < self.config.settle_time_s;
        let mut bits = flag_bits & !USABLE;
        if settling {
            bits |= flags::SETTLING;
        } else if flag_bits & USABLE != 0 {
            bits |= flags::VALID;
        }
        out.flags = bits;
        out.t_magnet_filtered_c = st.filtered_c;
        out.uncertainty_c = st.uncertainty_c;
        out.table_in_use = st.table_in_use;
        out.parameter_set = st.parameter_set;
    }
}

/// Internal marker from `evaluate` to `finish`: the sample entered the filter. Bit 31
/// is not a published flag.
const USABLE: u32 = 1 << 31;
