//! Scenarios: what the simulated bench does, written in TOML.
//!
//! Every key has a default (the default motor and bench of the crate documentation)
//! except the `[[steps]]` blocks, which say what the drive does. Unknown keys are
//! errors, and every error names its key (and, when it came from the text you gave,
//! the line).
//!
//! ## Layout
//!
//! ```
//! let s = pmtemp_sim::Scenario::from_toml_str(r#"
//! name = "my-bench"            # recording metadata `scenario=`
//! seed = 3
//! sample_rate_hz = 10000
//!
//! [motor]                      # MotorConfig: the true plant (defaults: the default motor)
//! flux_wb = 0.07
//!
//! [inverter]                   # InverterConfig: Vdc, f_sw, dead time, device drop
//! vdc_v = { value = 350, sine_amplitude = 20, sine_period_s = 4 }
//!
//! [thermal]                    # ThermalConfig: thermal network or scripted temperatures
//! time_scale = 30
//! magnet_c = 70                # scripted; leave out to let the network compute it
//!
//! [sensors]                    # SensorConfig: noise and quantisation
//! current_noise_a = 0.3
//!
//! [effects]                    # Effects: 1 = physical, 0 = off
//! vdc_dead_time = 0
//!
//! [[steps]]                    # 2 speeds x 2 id x 3 iq = 12 steps of 0.3 s
//! speed_rpm = [1200, 1800]
//! id_a = [0, -50]
//! iq_a = [0, 50, 100]
//! hold_s = 0.3
//! "#).unwrap();
//! assert_eq!(s.expand_steps().len(), 12);
//! ```
//!
//! ## Steps
//!
//! `[[steps]]` blocks run in file order. In a block, `speed_rpm`, `id_a` and `iq_a` are
//! each one number or a list; the block expands to one step per combination, speed
//! outermost and `iq_a` innermost, repeated `repeat` times. Each step first moves
//! linearly from the previous step's targets to its own (over `ramp_s`, or over
//! `max(ramp_s, speed_ramp_s)` when the speed changes), then holds them for `hold_s`.
//! The first step starts at its targets with the plant in steady state.
//!
//! `hold_s` and `ramp_s` are each a number, a list or a range ([`crate::Span`]): a list
//! draws one of its values per step (`ramp_s = [0, 0, 0.2, 1.0]`: half steps, half
//! ramps), `{ min = 0.1, max = 2 }` draws uniformly in the range. Draws come from the
//! seed.
//!
//! A block with `duration_s` is a random block: it does not run every combination but
//! draws steps (speed, `id_a` and `iq_a` each uniformly and independently from their
//! lists, hold and ramp from their spans) until it has lasted `duration_s`; a
//! remainder shorter than the shortest hold lengthens the last step. `repeat` and
//! `shuffle` do not apply to it.
//!
//! ```
//! let s = pmtemp_sim::Scenario::from_toml_str(r#"
//! [[steps]]
//! label = "random load, 30 s"
//! duration_s = 30
//! speed_rpm = [1200, 1800]
//! id_a = [0, -20, -60]
//! iq_a = [-50, 0, 50, 120]
//! hold_s = { min = 0.1, max = 2.0 }
//! ramp_s = [0, 0, 0.3, 1.0]
//! "#).unwrap();
//! assert!((s.duration_s() - 30.0).abs() < 1e-9);
//! ```
//!
//! ## Speed profile: `speed_profile_rpm`
//!
//! A top-level `speed_profile_rpm` (a [`Signal`](crate::Signal), usually `points`)
//! drives the speed over time, independent of the current steps, for drive cycles:
//! accelerations, decelerations and standstill while the currents step and ramp on
//! their own schedule. The steps then leave `speed_rpm` out (an error otherwise); the
//! speed holds its last knot after the end of the profile.
//!
//! ```
//! let s = pmtemp_sim::Scenario::from_toml_str(r#"
//! speed_profile_rpm = { points = [[0, 0], [2, 0], [8, 1800], [20, 1800], [26, 0]] }
//! [[steps]]
//! duration_s = 30
//! iq_a = [0, 40, 80]
//! hold_s = { min = 0.5, max = 1.5 }
//! "#).unwrap();
//! assert!(s.expand_steps().iter().all(|st| st.speed_rpm.is_nan()));
//! ```
//!
//! ## Logger gaps: `recording_gaps_s`
//!
//! `recording_gaps_s = [[start_s, length_s], ...]` drops the samples of those
//! stretches from the output while the plant runs on, as a logger or fieldbus dropout
//! does (`drive-cycle-gaps`).
//!
//! ```
//! let s = pmtemp_sim::Scenario::from_toml_str(r#"
//! recording_gaps_s = [[1.0, 0.5]]
//! [[steps]]
//! duration_s = 3
//! speed_rpm = 1200
//! iq_a = 50
//! hold_s = 3
//! "#).unwrap();
//! let sim = pmtemp_sim::Simulator::new(&s).unwrap();
//! assert_eq!(sim.len(), s.sample_count() - s.sample_rate_hz as u64 / 2);
//! ```
//!
//! ## Inheriting: `base`
//!
//! `base = "grid-30"` at the top of a file starts from that built-in scenario and
//! merges the file over it: tables merge key by key, everything else (numbers,
//! strings, lists, the `[[steps]]` array) replaces the base's value. A scripted
//! temperature in the base cannot be switched back to the thermal model this way.
//! [`Scenario::with_overrides`] applies the same merge to a scenario in memory, which
//! takes dotted keys too: `effects.vdc_dead_time = 0` or `seed = 7`.

use crate::signal::{Signal, Span, Values};
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// Why a scenario was rejected; every variant names the key at fault.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ScenarioError {
    /// The text is not TOML, or a key is unknown or has the wrong type.
    #[error("scenario{}{}: {message}", line.map(|l| format!(" line {l}")).unwrap_or_default(), key.as_ref().map(|k| format!(" key `{k}`")).unwrap_or_default())]
    Parse {
        /// Dotted path of the offending key (`steps[2].hold_s`), when it can be told.
        key: Option<String>,
        /// 1-based line in the text given, when the error is about that text.
        line: Option<usize>,
        /// What is wrong, from the TOML reader.
        message: String,
    },
    /// A value is out of its allowed range.
    #[error("scenario key `{key}`: {reason}")]
    Invalid {
        /// Dotted path of the key (`thermal.time_scale`, `steps[0].hold_s`).
        key: String,
        /// The allowed range and what was found.
        reason: String,
    },
    /// `base` names no built-in scenario.
    #[error("scenario key `base`: no built-in scenario `{name}`; built-ins are {known}")]
    UnknownBase {
        /// The name given.
        name: String,
        /// The built-in names, comma separated.
        known: String,
    },
}

impl ScenarioError {
    /// The dotted key the error is about, when known.
    pub fn key(&self) -> Option<&str> {
        match self {
            Self::Parse { key, .. } => key.as_deref(),
            Self::Invalid { key, .. } => Some(key),
            Self::UnknownBase { .. } => Some("base"),
        }
    }

    fn invalid(key: impl Into<String>, reason: impl Into<String>) -> Self {
        Self::Invalid {
            key: key.into(),
            reason: reason.into(),
        }
    }
}

/// The true plant: what the simulated motor really is. Deliberately a little off the
/// design values of [`crate::default_motor_design`], as a real motor is, so that
/// calibration has something to find.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MotorConfig {
    /// Pole pairs p; ωe = p × mechanical angular speed.
    pub pole_pairs: u32,
    /// Reference temperature T0 of `flux_wb` and `ra_ohm`, °C.
    pub t0_c: f64,
    /// Magnet flux linkage Φn at `t0_c` and zero current, Wb (power-invariant dq).
    pub flux_wb: f64,
    /// First-order flux temperature coefficient β, 1/K: Φ = Φn (1 + β ΔT + β2 ΔT²).
    pub beta_per_k: f64,
    /// Second-order flux temperature coefficient β2, 1/K² (eq. 2 of the paper has none;
    /// scaled by `effects.flux_second_order`).
    pub beta2_per_k2: f64,
    /// d-axis inductance at small current, H.
    pub ld_h: f64,
    /// q-axis inductance at small current, H.
    pub lq_h: f64,
    /// Phase resistance at `t0_c`, Ω (power-invariant dq: copper loss = Ra (id² + iq²)).
    pub ra_ohm: f64,
    /// Temperature coefficient of `ra_ohm`, 1/K (copper: 0.00393); applied with the
    /// winding temperature, scaled by `effects.ra_winding`.
    pub ra_alpha_per_k: f64,
    /// Knee current of the saturation curves, A: ψ = L0 ((1 − s) i + s i_k tanh(i / i_k)).
    pub saturation_current_a: f64,
    /// s of the d axis: fraction of ∂ψd/∂id lost far above the knee (0..1).
    pub ld_saturation: f64,
    /// s of the q axis: fraction of ∂ψq/∂iq lost far above the knee (0..1).
    pub lq_saturation: f64,
    /// Cross-saturation: fraction of magnet flux lost far above the knee in |iq|,
    /// Φeff = Φ(T) (1 − c tanh²(iq / i_k)).
    pub cross_saturation: f64,
}

impl Default for MotorConfig {
    fn default() -> Self {
        Self {
            pole_pairs: 4,
            t0_c: 20.0,
            flux_wb: 0.0686,
            beta_per_k: -1.04e-3,
            beta2_per_k2: -1.0e-6,
            ld_h: 0.127e-3,
            lq_h: 0.310e-3,
            ra_ohm: 8.3e-3,
            ra_alpha_per_k: 3.93e-3,
            saturation_current_a: 150.0,
            ld_saturation: 0.15,
            lq_saturation: 0.35,
            cross_saturation: 0.02,
        }
    }
}

/// The inverter and its voltage error, eq. (7)(8) of the paper.
///
/// Per phase k, with phase current i_k: ΔV_k = A tanh(i_k / i_knee) + r i_k, where
/// A = dead_time_s × f_sw × Vdc + threshold_v and r = slope_ohm (device drop scaled by
/// heatsink temperature). tanh instead of sgn stands for the current ripple and the
/// device capacitances that blur the dead-time error near zero current.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct InverterConfig {
    /// DC-link voltage, V (a [`Signal`]).
    pub vdc_v: Signal,
    /// DC-link voltage the dead-time error uses when `effects.vdc_dead_time` is 0, V.
    pub vdc_nominal_v: f64,
    /// Switching frequency, Hz (a [`Signal`]); recorded as auxiliary channel `f_sw_hz`.
    pub f_sw_hz: Signal,
    /// Switching frequency the dead-time error uses when `effects.fsw_dead_time` is 0, Hz.
    pub f_sw_nominal_hz: f64,
    /// Dead time per switching period, s.
    pub dead_time_s: f64,
    /// Device threshold (knee) voltage per phase, V.
    pub threshold_v: f64,
    /// Device on-state slope resistance, Ω.
    pub slope_ohm: f64,
    /// Phase current at which the error reaches tanh(1) = 76 % of its full value, A
    /// (0: a hard sign, as in eq. 8).
    pub knee_current_a: f64,
    /// Relative change of the device drop (threshold and slope) per K of heatsink
    /// temperature above `heatsink_ref_c`, 1/K; scaled by `effects.heatsink_device_drop`.
    pub device_temp_coeff_per_k: f64,
    /// Heatsink temperature at which the device drop is `threshold_v` / `slope_ohm`, °C.
    pub heatsink_ref_c: f64,
}

impl Default for InverterConfig {
    fn default() -> Self {
        Self {
            vdc_v: Signal::constant(350.0),
            vdc_nominal_v: 350.0,
            f_sw_hz: Signal::constant(10_000.0),
            f_sw_nominal_hz: 10_000.0,
            dead_time_s: 1.0e-6,
            threshold_v: 1.0,
            slope_ohm: 2.0e-3,
            knee_current_a: 5.0,
            device_temp_coeff_per_k: 4.0e-3,
            heatsink_ref_c: 40.0,
        }
    }
}

/// The current controller.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ControlConfig {
    /// Time constant of the closed current loop, s: the measured current follows its
    /// reference as a first-order lag.
    pub current_tau_s: f64,
}

impl Default for ControlConfig {
    fn default() -> Self {
        Self {
            current_tau_s: 1.0e-3,
        }
    }
}

/// Temperatures: a lumped thermal network (winding, magnet, heatsink nodes; coolant
/// and ambient as boundaries) driven by losses, or scripted per node.
///
/// Winding: C_w dT_w/dt = P_cu + P_fe − G_wc (T_w − T_c) − G_wm (T_w − T_m).
/// Magnet:  C_m dT_m/dt = P_rotor + G_wm (T_w − T_m) − G_mc (T_m − T_c) − G_ma (T_m − T_a).
/// Heatsink: C_h dT_h/dt = P_inv − G_hc (T_h − T_c).
/// P_cu = Ra (id² + iq²); P_fe = stator_iron_loss_w (n / n_ref)^1.5;
/// P_rotor = rotor_loss_w (n / n_ref)² (f0 + (1 − f0) (|i| / i_ref)²);
/// P_inv = threshold_v 2√6/π |i| + slope_ohm |i|² + switching_energy_j_per_va f_sw Vdc |i|.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ThermalConfig {
    /// Thermal clock speed-up: 1 s of samples advances the thermal network by
    /// `time_scale` s, so a 30 min heat-up fits in 30 s of samples with 60.
    pub time_scale: f64,
    /// Coolant temperature, °C (a [`Signal`]); recorded as `t_coolant_c`.
    pub coolant_c: Signal,
    /// Ambient air temperature, °C (a [`Signal`]); recorded as auxiliary `t_ambient_c`.
    pub ambient_c: Signal,
    /// Scripted magnet temperature, °C; absent: the thermal network computes it.
    pub magnet_c: Option<Signal>,
    /// Scripted winding temperature, °C; absent: the thermal network computes it.
    pub winding_c: Option<Signal>,
    /// Scripted heatsink temperature, °C; absent: the thermal network computes it.
    pub heatsink_c: Option<Signal>,
    /// Magnet temperature at t = 0 when computed, °C; absent: coolant at t = 0.
    pub initial_magnet_c: Option<f64>,
    /// Winding temperature at t = 0 when computed, °C; absent: coolant at t = 0.
    pub initial_winding_c: Option<f64>,
    /// Heatsink temperature at t = 0 when computed, °C; absent: coolant at t = 0.
    pub initial_heatsink_c: Option<f64>,
    /// Heat capacity of the winding node, J/K.
    pub winding_capacity_j_per_k: f64,
    /// Heat capacity of the magnet (rotor) node, J/K.
    pub magnet_capacity_j_per_k: f64,
    /// Heat capacity of the heatsink node, J/K.
    pub heatsink_capacity_j_per_k: f64,
    /// Conductance winding to coolant (water jacket), W/K.
    pub winding_coolant_w_per_k: f64,
    /// Conductance winding to magnet (across the air gap), W/K.
    pub winding_magnet_w_per_k: f64,
    /// Conductance magnet to coolant (through shaft and bearings), W/K.
    pub magnet_coolant_w_per_k: f64,
    /// Conductance magnet to ambient air, W/K.
    pub magnet_ambient_w_per_k: f64,
    /// Conductance heatsink to coolant, W/K.
    pub heatsink_coolant_w_per_k: f64,
    /// Stator iron loss at `loss_ref_speed_rpm`, W (heats the winding node).
    pub stator_iron_loss_w: f64,
    /// Rotor loss (magnet eddy currents, rotor iron) at `loss_ref_speed_rpm` and
    /// `loss_ref_current_a`, W.
    pub rotor_loss_w: f64,
    /// Fraction f0 of `rotor_loss_w` that remains at zero current.
    pub rotor_loss_no_load_fraction: f64,
    /// Reference mechanical speed of the loss coefficients, min⁻¹.
    pub loss_ref_speed_rpm: f64,
    /// Reference dq current magnitude of the rotor loss, A.
    pub loss_ref_current_a: f64,
    /// Switching loss per (Hz × V × A), J/(V·A).
    pub switching_energy_j_per_va: f64,
}

impl Default for ThermalConfig {
    fn default() -> Self {
        Self {
            time_scale: 1.0,
            coolant_c: Signal::constant(40.0),
            ambient_c: Signal::constant(25.0),
            magnet_c: None,
            winding_c: None,
            heatsink_c: None,
            initial_magnet_c: None,
            initial_winding_c: None,
            initial_heatsink_c: None,
            winding_capacity_j_per_k: 6000.0,
            magnet_capacity_j_per_k: 9000.0,
            heatsink_capacity_j_per_k: 3000.0,
            winding_coolant_w_per_k: 45.0,
            winding_magnet_w_per_k: 6.0,
            magnet_coolant_w_per_k: 4.0,
            magnet_ambient_w_per_k: 1.0,
            heatsink_coolant_w_per_k: 30.0,
            stator_iron_loss_w: 300.0,
            rotor_loss_w: 800.0,
            rotor_loss_no_load_fraction: 0.3,
            loss_ref_speed_rpm: 3000.0,
            loss_ref_current_a: 200.0,
            switching_energy_j_per_va: 4.0e-7,
        }
    }
}

/// Sensor noise (Gaussian, one sigma) and quantisation (0: none). Noise is scaled by
/// `effects.sensor_noise`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SensorConfig {
    /// Phase current sensors, seen on `id_a` / `iq_a`, A.
    pub current_noise_a: f64,
    /// Quantum of the current sensors, A.
    pub current_quantum_a: f64,
    /// Voltage references (current-loop jitter), V.
    pub voltage_noise_v: f64,
    /// Quantum of the voltage references, V.
    pub voltage_quantum_v: f64,
    /// Speed measurement, min⁻¹ (mechanical).
    pub speed_noise_rpm: f64,
    /// Quantum of the speed measurement, min⁻¹.
    pub speed_quantum_rpm: f64,
    /// Rotor angle quantisation, rad (electrical); default: a 12-bit resolver per pole pair.
    pub theta_quantum_rad: f64,
    /// DC-link voltage sensor, V.
    pub vdc_noise_v: f64,
    /// Quantum of the DC-link voltage sensor, V.
    pub vdc_quantum_v: f64,
    /// Temperature sensors (magnet thermocouple, winding, coolant, heatsink, ambient), °C.
    pub temperature_noise_c: f64,
    /// Quantum of the temperature sensors, °C.
    pub temperature_quantum_c: f64,
}

impl Default for SensorConfig {
    fn default() -> Self {
        Self {
            current_noise_a: 0.2,
            current_quantum_a: 0.05,
            voltage_noise_v: 0.03,
            voltage_quantum_v: 0.005,
            speed_noise_rpm: 0.2,
            speed_quantum_rpm: 0.1,
            theta_quantum_rad: std::f64::consts::TAU / 4096.0,
            vdc_noise_v: 0.5,
            vdc_quantum_v: 0.1,
            temperature_noise_c: 0.1,
            temperature_quantum_c: 0.1,
        }
    }
}

/// Switches and scales of the physical effects: 1 is the physics as configured, 0
/// removes the effect, other values scale it. Use them to make data containing an
/// effect the estimator's model does not declare (or to take one away).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Effects {
    /// The whole inverter voltage error ΔV of eq. (7)(8).
    pub inverter_error: f64,
    /// Dead-time error follows the actual DC-link voltage (0: uses `vdc_nominal_v`).
    pub vdc_dead_time: f64,
    /// Dead-time error follows the actual switching frequency `f_sw_hz`
    /// (0: uses `f_sw_nominal_hz`).
    pub fsw_dead_time: f64,
    /// Device drop follows the heatsink temperature `t_heatsink_c`.
    pub heatsink_device_drop: f64,
    /// Ra follows the winding temperature (0: Ra stays at its T0 value).
    pub ra_winding: f64,
    /// Ld and Lq saturation with current.
    pub saturation: f64,
    /// Magnet flux reduction with |iq|.
    pub cross_saturation: f64,
    /// The β2 term of the flux-temperature law.
    pub flux_second_order: f64,
    /// Sensor noise (quantisation stays).
    pub sensor_noise: f64,
}

impl Default for Effects {
    fn default() -> Self {
        Self {
            inverter_error: 1.0,
            vdc_dead_time: 1.0,
            fsw_dead_time: 1.0,
            heatsink_device_drop: 1.0,
            ra_winding: 1.0,
            saturation: 1.0,
            cross_saturation: 1.0,
            flux_second_order: 1.0,
            sensor_noise: 1.0,
        }
    }
}

impl Effects {
    /// `(name, scale)` of every effect, in a fixed order.
    pub fn list(&self) -> [(&'static str, f64); 9] {
        [
            ("inverter_error", self.inverter_error),
            ("vdc_dead_time", self.vdc_dead_time),
            ("fsw_dead_time", self.fsw_dead_time),
            ("heatsink_device_drop", self.heatsink_device_drop),
            ("ra_winding", self.ra_winding),
            ("saturation", self.saturation),
            ("cross_saturation", self.cross_saturation),
            ("flux_second_order", self.flux_second_order),
            ("sensor_noise", self.sensor_noise),
        ]
    }

    /// The effects switched on, as `name:scale` joined by commas (`none` if none).
    pub fn summary(&self) -> String {
        let on: Vec<String> = self
            .list()
            .iter()
            .filter(|(_, s)| *s != 0.0)
            .map(|(n, s)| format!("{n}:{s}"))
            .collect();
        if on.is_empty() {
            "none".into()
        } else {
            on.join(",")
        }
    }
}

/// One `[[steps]]` block. See the module documentation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StepBlock {
    /// Mechanical speed held by the load machine, min⁻¹: one value or a list. Left out
    /// (empty) when the scenario's `speed_profile_rpm` drives the speed instead.
    #[serde(default = "no_values")]
    pub speed_rpm: Values,
    /// d-axis current reference, A: one value or a list.
    #[serde(default)]
    pub id_a: Values,
    /// q-axis current reference, A: one value or a list.
    #[serde(default)]
    pub iq_a: Values,
    /// Time each step holds its targets after its transition, s: a number, a list to
    /// draw from, or `{ min, max }` (see [`Span`]).
    pub hold_s: Span,
    /// Transition time of the current references, s (0: a step; the current loop's lag
    /// still smooths it); a number, a list to draw from, or `{ min, max }`.
    #[serde(default)]
    pub ramp_s: Span,
    /// Transition time when the speed changes, s.
    #[serde(default = "default_speed_ramp_s")]
    pub speed_ramp_s: f64,
    /// How many times the block runs.
    #[serde(default = "one")]
    pub repeat: u32,
    /// Shuffle the (id, iq) combinations at each speed (seeded), instead of a staircase.
    #[serde(default)]
    pub shuffle: bool,
    /// Random block: instead of running every combination, draw steps (speed, id and
    /// iq each uniformly from their lists, hold and ramp from their spans) until the
    /// block has lasted this long, s. Excludes `repeat` and `shuffle`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub duration_s: Option<f64>,
    /// Free text for the reader; not used.
    #[serde(default, skip_serializing_if = "String::is_empty")]
    pub label: String,
}

fn no_values() -> Values {
    Values(Vec::new())
}

fn default_speed_ramp_s() -> f64 {
    0.5
}

fn one() -> u32 {
    1
}

/// An expanded step: targets and timing.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Step {
    /// Mechanical speed target, min⁻¹; NaN when `speed_profile_rpm` drives the speed.
    pub speed_rpm: f64,
    /// d-axis current reference target, A.
    pub id_a: f64,
    /// q-axis current reference target, A.
    pub iq_a: f64,
    /// Transition from the previous step's targets, s.
    pub transition_s: f64,
    /// Time the targets are held after the transition, s.
    pub hold_s: f64,
}

/// A whole simulated bench run. See [`crate::scenario`] for the TOML layout.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Scenario {
    /// Name written into the recording metadata (`scenario=`).
    pub name: String,
    /// What the scenario is for; not used by the simulator.
    pub description: String,
    /// Seed of every random choice (noise, random wander, shuffled steps).
    pub seed: u64,
    /// Samples per second, Hz.
    pub sample_rate_hz: f64,
    /// `[motor]`: the true plant.
    pub motor: MotorConfig,
    /// `[inverter]`: DC link, switching and the voltage error.
    pub inverter: InverterConfig,
    /// `[control]`: the current loop.
    pub control: ControlConfig,
    /// `[thermal]`: thermal network or scripted temperatures.
    pub thermal: ThermalConfig,
    /// `[sensors]`: noise and quantisation.
    pub sensors: SensorConfig,
    /// `[effects]`: switches and scales of the physical effects.
    pub effects: Effects,
    /// Mechanical speed over time, min⁻¹ (a [`Signal`], e.g. `{ points = [[0, 0],
    /// [8, 1800], ...] }`): a drive cycle's accelerations, decelerations and standstill,
    /// independent of the current steps. When given, the steps carry no `speed_rpm`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub speed_profile_rpm: Option<Signal>,
    /// Stretches the logger lost, `[[start_s, length_s], ...]`: the plant runs on
    /// through them but no sample is written, as when a logger or a fieldbus drops
    /// out. Sorted, non-overlapping, inside the run.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub recording_gaps_s: Vec<[f64; 2]>,
    /// What the drive does, block after block.
    pub steps: Vec<StepBlock>,
}

impl Default for Scenario {
    fn default() -> Self {
        Self {
            name: "custom".into(),
            description: String::new(),
            seed: 1,
            sample_rate_hz: 10_000.0,
            motor: MotorConfig::default(),
            inverter: InverterConfig::default(),
            control: ControlConfig::default(),
            thermal: ThermalConfig::default(),
            sensors: SensorConfig::default(),
            effects: Effects::default(),
            speed_profile_rpm: None,
            recording_gaps_s: Vec::new(),
            steps: Vec::new(),
        }
    }
}

/// Built-in scenarios: the files of `sim/scenarios/`, compiled in.
const BUILTINS: &[(&str, &str)] = &[
    ("backemf", include_str!("../scenarios/backemf.toml")),
    (
        "staircase-30",
        include_str!("../scenarios/staircase-30.toml"),
    ),
    (
        "staircase-70",
        include_str!("../scenarios/staircase-70.toml"),
    ),
    ("grid-30", include_str!("../scenarios/grid-30.toml")),
    ("grid-70", include_str!("../scenarios/grid-70.toml")),
    (
        "validate-constant",
        include_str!("../scenarios/validate-constant.toml"),
    ),
    (
        "validate-varying",
        include_str!("../scenarios/validate-varying.toml"),
    ),
    ("demo-heatup", include_str!("../scenarios/demo-heatup.toml")),
    (
        "validate-vdc",
        include_str!("../scenarios/validate-vdc.toml"),
    ),
    (
        "validate-winding",
        include_str!("../scenarios/validate-winding.toml"),
    ),
    (
        "validate-fsw",
        include_str!("../scenarios/validate-fsw.toml"),
    ),
    (
        "validate-heatsink",
        include_str!("../scenarios/validate-heatsink.toml"),
    ),
    (
        "validate-wide",
        include_str!("../scenarios/validate-wide.toml"),
    ),
    ("heat-run", include_str!("../scenarios/heat-run.toml")),
    ("thermal-id", include_str!("../scenarios/thermal-id.toml")),
    (
        "drive-cycle-2k",
        include_str!("../scenarios/drive-cycle-2k.toml"),
    ),
    (
        "drive-cycle-10k",
        include_str!("../scenarios/drive-cycle-10k.toml"),
    ),
    (
        "drive-cycle-gaps",
        include_str!("../scenarios/drive-cycle-gaps.toml"),
    ),
    ("standstill", include_str!("../scenarios/standstill.toml")),
    ("steps-2k", include_str!("../scenarios/steps-2k.toml")),
    (
        "steps-2k-400ms",
        include_str!("../scenarios/steps-2k-400ms.toml"),
    ),
    (
        "second-motor",
        include_str!("../scenarios/second-motor.toml"),
    ),
    (
        "second-motor-backemf",
        include_str!("../scenarios/second-motor-backemf.toml"),
    ),
    (
        "second-motor-staircase-30",
        include_str!("../scenarios/second-motor-staircase-30.toml"),
    ),
    (
        "second-motor-staircase-70",
        include_str!("../scenarios/second-motor-staircase-70.toml"),
    ),
    (
        "second-motor-grid-30",
        include_str!("../scenarios/second-motor-grid-30.toml"),
    ),
    (
        "second-motor-grid-70",
        include_str!("../scenarios/second-motor-grid-70.toml"),
    ),
    (
        "second-motor-cycle",
        include_str!("../scenarios/second-motor-cycle.toml"),
    ),
    (
        "second-motor-heat-run",
        include_str!("../scenarios/second-motor-heat-run.toml"),
    ),
    (
        "second-motor-thermal-id",
        include_str!("../scenarios/second-motor-thermal-id.toml"),
    ),
];

const BUILTIN_NAMES: &[&str] = &[
    "backemf",
    "staircase-30",
    "staircase-70",
    "grid-30",
    "grid-70",
    "validate-constant",
    "validate-varying",
    "demo-heatup",
    "validate-vdc",
    "validate-winding",
    "validate-fsw",
    "validate-heatsink",
    "validate-wide",
    "heat-run",
    "thermal-id",
    "drive-cycle-2k",
    "drive-cycle-10k",
    "drive-cycle-gaps",
    "standstill",
    "steps-2k",
    "steps-2k-400ms",
    "second-motor",
    "second-motor-backemf",
    "second-motor-staircase-30",
    "second-motor-staircase-70",
    "second-motor-grid-30",
    "second-motor-grid-70",
    "second-motor-cycle",
    "second-motor-heat-run",
    "second-motor-thermal-id",
];

/// Deepest chain of `base` references followed.
const MAX_BASE_DEPTH: usize = 8;

impl Scenario {
    /// Parses and checks a scenario. Resolves `base = "<built-in>"` (see module docs).
    pub fn from_toml_str(text: &str) -> Result<Scenario, ScenarioError> {
        Self::parse_at_depth(text, 0)
    }

    fn parse_at_depth(text: &str, depth: usize) -> Result<Scenario, ScenarioError> {
        let mut table: toml::Table = text.parse().map_err(|e| parse_error(text, &e, true))?;
        let scenario = match table.remove("base") {
            None => toml::from_str::<Scenario>(text).map_err(|e| parse_error(text, &e, true))?,
            Some(toml::Value::String(name)) => {
                if depth >= MAX_BASE_DEPTH {
                    return Err(ScenarioError::invalid(
                        "base",
                        format!("more than {MAX_BASE_DEPTH} nested `base` references"),
                    ));
                }
                let base_text = BUILTINS
                    .iter()
                    .find(|(n, _)| *n == name)
                    .map(|(_, t)| *t)
                    .ok_or_else(|| ScenarioError::UnknownBase {
                        name: name.clone(),
                        known: BUILTIN_NAMES.join(", "),
                    })?;
                let base = Self::parse_at_depth(base_text, depth + 1)?;
                base.merged(table)?
            }
            Some(other) => {
                return Err(ScenarioError::invalid(
                    "base",
                    format!(
                        "must be the name of a built-in scenario (a string), found {}",
                        other.type_str()
                    ),
                ));
            }
        };
        scenario.validate()?;
        Ok(scenario)
    }

    /// This scenario with `overrides` (TOML, dotted keys allowed) merged over it, as
    /// `base` does: `"effects.vdc_dead_time = 0\nseed = 9"`.
    pub fn with_overrides(&self, overrides: &str) -> Result<Scenario, ScenarioError> {
        let table: toml::Table = overrides
            .parse()
            .map_err(|e| parse_error(overrides, &e, true))?;
        if table.contains_key("base") {
            return Err(ScenarioError::invalid(
                "base",
                "not allowed in overrides; overrides apply to the scenario at hand",
            ));
        }
        let s = self.merged(table)?;
        s.validate()?;
        Ok(s)
    }

    fn merged(&self, over: toml::Table) -> Result<Scenario, ScenarioError> {
        let mut base = toml::Table::try_from(self).map_err(|e| ScenarioError::Parse {
            key: None,
            line: None,
            message: format!("cannot re-serialise the base scenario: {e}"),
        })?;
        merge_tables(&mut base, over);
        // Through text again so that errors carry spans, and so key paths can be told.
        let text = toml::to_string(&base).map_err(|e| ScenarioError::Parse {
            key: None,
            line: None,
            message: format!("cannot serialise the merged scenario: {e}"),
        })?;
        toml::from_str::<Scenario>(&text).map_err(|e| parse_error(&text, &e, false))
    }

    /// The built-in scenario `name` (one of [`Scenario::builtin_names`]).
    pub fn builtin(name: &str) -> Option<Scenario> {
        let text = BUILTINS.iter().find(|(n, _)| *n == name)?.1;
        // The built-ins are tested to parse; a failure here is a bug in this crate.
        Self::from_toml_str(text).ok()
    }

    /// The TOML text of the built-in scenario `name`.
    pub fn builtin_text(name: &str) -> Option<&'static str> {
        BUILTINS.iter().find(|(n, _)| *n == name).map(|(_, t)| *t)
    }

    /// The built-in bench recordings of the paper's calibration (stage 1 back-EMF,
    /// stages 2-3 staircases and (id, iq) grids at 30 and 70 °C), in the order
    /// `pmtemp calibrate` is given them; `second-motor-` before each name gives the
    /// second motor's. `scripts/make-default-tables.sh` lists the same five.
    pub const CALIBRATION_BENCH: [&'static str; 5] = [
        "backemf",
        "staircase-30",
        "staircase-70",
        "grid-30",
        "grid-70",
    ];

    /// Names of the built-in scenarios, in documentation order.
    pub fn builtin_names() -> &'static [&'static str] {
        BUILTIN_NAMES
    }

    /// Samples per second, Hz.
    pub fn sample_rate_hz(&self) -> f64 {
        self.sample_rate_hz
    }

    /// Total time of all steps, s.
    pub fn duration_s(&self) -> f64 {
        self.expand_steps()
            .iter()
            .map(|s| s.transition_s + s.hold_s)
            .sum()
    }

    /// Number of samples a run produces: one at every multiple of 1/`sample_rate_hz`
    /// in [0, duration).
    pub fn sample_count(&self) -> u64 {
        (self.duration_s() * self.sample_rate_hz - 1e-6)
            .ceil()
            .max(0.0) as u64
    }

    /// The steps in run order, after expanding lists, repeats and shuffles.
    pub fn expand_steps(&self) -> Vec<Step> {
        let mut rng = ChaCha8Rng::seed_from_u64(self.seed);
        rng.set_stream(STREAM_SHUFFLE);
        // Draws of random spans and random blocks have their own stream, so that the
        // shuffles of scenarios without them stay what they always were.
        let mut draws = ChaCha8Rng::seed_from_u64(self.seed);
        draws.set_stream(STREAM_DRAWS);
        let mut out: Vec<Step> = Vec::new();
        for block in &self.steps {
            // NaN stands for "the speed profile decides"; NaN never equals itself, so
            // speed changes are told by `same_speed`.
            let speeds: &[f64] = if block.speed_rpm.0.is_empty() {
                &[f64::NAN]
            } else {
                &block.speed_rpm.0
            };
            let same_speed = |a: f64, b: f64| a == b || (a.is_nan() && b.is_nan());
            let transition = |out: &[Step], speed_rpm: f64, draws: &mut ChaCha8Rng| {
                let ramp_s = block.ramp_s.draw(draws);
                match out.last() {
                    None => 0.0,
                    Some(prev) if !same_speed(prev.speed_rpm, speed_rpm) => {
                        ramp_s.max(block.speed_ramp_s)
                    }
                    Some(_) => ramp_s,
                }
            };
            if let Some(block_s) = block.duration_s {
                Self::expand_random_block(
                    block,
                    block_s,
                    speeds,
                    &mut out,
                    &mut draws,
                    |o, v, d| transition(o, v, d),
                );
                continue;
            }
            for _ in 0..block.repeat {
                for &speed_rpm in speeds {
                    let mut currents: Vec<(f64, f64)> = block
                        .id_a
                        .0
                        .iter()
                        .flat_map(|&id| block.iq_a.0.iter().map(move |&iq| (id, iq)))
                        .collect();
                    if block.shuffle {
                        currents.shuffle(&mut rng);
                    }
                    for (id_a, iq_a) in currents {
                        let transition_s = transition(&out, speed_rpm, &mut draws);
                        out.push(Step {
                            speed_rpm,
                            id_a,
                            iq_a,
                            transition_s,
                            hold_s: block.hold_s.draw(&mut draws),
                        });
                    }
                }
            }
        }
        out
    }

    /// Steps drawn at random until `block_s` is filled. A remainder shorter than the
    /// shortest hold is given to the step before rather than made a step of its own,
    /// so every hold stays within the block's `hold_s`.
    fn expand_random_block(
        block: &StepBlock,
        block_s: f64,
        speeds: &[f64],
        out: &mut Vec<Step>,
        draws: &mut ChaCha8Rng,
        transition: impl Fn(&[Step], f64, &mut ChaCha8Rng) -> f64,
    ) {
        let pick = |vs: &[f64], draws: &mut ChaCha8Rng| match vs {
            [] => 0.0,
            [v] => *v,
            vs => vs[draws.random_range(0..vs.len())],
        };
        let first_in_block = out.len();
        let mut t_s = 0.0;
        while t_s < block_s {
            let speed_rpm = pick(speeds, draws);
            let id_a = pick(&block.id_a.0, draws);
            let iq_a = pick(&block.iq_a.0, draws);
            let transition_s = transition(out, speed_rpm, draws).min(block_s - t_s);
            let hold_s = block.hold_s.draw(draws);
            let left_s = block_s - t_s - transition_s;
            let hold_s = if hold_s >= left_s || hold_s <= 0.0 {
                left_s
            } else {
                hold_s
            };
            if hold_s < block.hold_s.min_s() && out.len() > first_in_block {
                if let Some(prev) = out.last_mut() {
                    prev.hold_s += block_s - t_s;
                }
                break;
            }
            out.push(Step {
                speed_rpm,
                id_a,
                iq_a,
                transition_s,
                hold_s,
            });
            t_s += transition_s + hold_s;
        }
    }

    /// Checks every value against its allowed range; errors name the key.
    pub fn validate(&self) -> Result<(), ScenarioError> {
        let positive = |key: &str, v: f64| -> Result<(), ScenarioError> {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(ScenarioError::invalid(
                    key,
                    format!("must be a finite number > 0, found {v}"),
                ))
            }
        };
        let non_negative = |key: &str, v: f64| -> Result<(), ScenarioError> {
            if v.is_finite() && v >= 0.0 {
                Ok(())
            } else {
                Err(ScenarioError::invalid(
                    key,
                    format!("must be a finite number >= 0, found {v}"),
                ))
            }
        };
        let finite = |key: &str, v: f64| -> Result<(), ScenarioError> {
            if v.is_finite() {
                Ok(())
            } else {
                Err(ScenarioError::invalid(
                    key,
                    format!("must be a finite number, found {v}"),
                ))
            }
        };
        let fraction = |key: &str, v: f64| -> Result<(), ScenarioError> {
            if (0.0..1.0).contains(&v) {
                Ok(())
            } else {
                Err(ScenarioError::invalid(
                    key,
                    format!("must be in [0, 1), found {v}"),
                ))
            }
        };
        let signal = |key: &str, s: &Signal| -> Result<(), ScenarioError> {
            s.validate(key)
                .map_err(|(key, reason)| ScenarioError::Invalid { key, reason })
        };

        if !(self.sample_rate_hz.is_finite() && (1.0..=1.0e6).contains(&self.sample_rate_hz)) {
            return Err(ScenarioError::invalid(
                "sample_rate_hz",
                format!(
                    "must be between 1 and 1e6 Hz, found {}",
                    self.sample_rate_hz
                ),
            ));
        }

        let m = &self.motor;
        if m.pole_pairs == 0 || m.pole_pairs > 64 {
            return Err(ScenarioError::invalid(
                "motor.pole_pairs",
                format!("must be between 1 and 64, found {}", m.pole_pairs),
            ));
        }
        finite("motor.t0_c", m.t0_c)?;
        positive("motor.flux_wb", m.flux_wb)?;
        finite("motor.beta_per_k", m.beta_per_k)?;
        finite("motor.beta2_per_k2", m.beta2_per_k2)?;
        positive("motor.ld_h", m.ld_h)?;
        positive("motor.lq_h", m.lq_h)?;
        positive("motor.ra_ohm", m.ra_ohm)?;
        finite("motor.ra_alpha_per_k", m.ra_alpha_per_k)?;
        positive("motor.saturation_current_a", m.saturation_current_a)?;
        fraction("motor.ld_saturation", m.ld_saturation)?;
        fraction("motor.lq_saturation", m.lq_saturation)?;
        fraction("motor.cross_saturation", m.cross_saturation)?;

        let inv = &self.inverter;
        signal("inverter.vdc_v", &inv.vdc_v)?;
        positive("inverter.vdc_nominal_v", inv.vdc_nominal_v)?;
        signal("inverter.f_sw_hz", &inv.f_sw_hz)?;
        positive("inverter.f_sw_nominal_hz", inv.f_sw_nominal_hz)?;
        non_negative("inverter.dead_time_s", inv.dead_time_s)?;
        if inv.dead_time_s * inv.f_sw_nominal_hz >= 0.2 {
            return Err(ScenarioError::invalid(
                "inverter.dead_time_s",
                "dead time must be well under a switching period (dead_time_s × f_sw_nominal_hz < 0.2)",
            ));
        }
        non_negative("inverter.threshold_v", inv.threshold_v)?;
        non_negative("inverter.slope_ohm", inv.slope_ohm)?;
        non_negative("inverter.knee_current_a", inv.knee_current_a)?;
        finite(
            "inverter.device_temp_coeff_per_k",
            inv.device_temp_coeff_per_k,
        )?;
        finite("inverter.heatsink_ref_c", inv.heatsink_ref_c)?;

        positive("control.current_tau_s", self.control.current_tau_s)?;

        let th = &self.thermal;
        positive("thermal.time_scale", th.time_scale)?;
        signal("thermal.coolant_c", &th.coolant_c)?;
        signal("thermal.ambient_c", &th.ambient_c)?;
        for (key, s) in [
            ("thermal.magnet_c", &th.magnet_c),
            ("thermal.winding_c", &th.winding_c),
            ("thermal.heatsink_c", &th.heatsink_c),
        ] {
            if let Some(s) = s {
                signal(key, s)?;
            }
        }
        for (key, v) in [
            ("thermal.initial_magnet_c", th.initial_magnet_c),
            ("thermal.initial_winding_c", th.initial_winding_c),
            ("thermal.initial_heatsink_c", th.initial_heatsink_c),
        ] {
            if let Some(v) = v {
                finite(key, v)?;
            }
        }
        let capacities = [
            (
                "thermal.winding_capacity_j_per_k",
                th.winding_capacity_j_per_k,
            ),
            (
                "thermal.magnet_capacity_j_per_k",
                th.magnet_capacity_j_per_k,
            ),
            (
                "thermal.heatsink_capacity_j_per_k",
                th.heatsink_capacity_j_per_k,
            ),
        ];
        for (key, v) in capacities {
            positive(key, v)?;
        }
        for (key, v) in [
            (
                "thermal.winding_coolant_w_per_k",
                th.winding_coolant_w_per_k,
            ),
            ("thermal.winding_magnet_w_per_k", th.winding_magnet_w_per_k),
            ("thermal.magnet_coolant_w_per_k", th.magnet_coolant_w_per_k),
            ("thermal.magnet_ambient_w_per_k", th.magnet_ambient_w_per_k),
            (
                "thermal.heatsink_coolant_w_per_k",
                th.heatsink_coolant_w_per_k,
            ),
            ("thermal.stator_iron_loss_w", th.stator_iron_loss_w),
            ("thermal.rotor_loss_w", th.rotor_loss_w),
            (
                "thermal.switching_energy_j_per_va",
                th.switching_energy_j_per_va,
            ),
        ] {
            non_negative(key, v)?;
        }
        if !(0.0..=1.0).contains(&th.rotor_loss_no_load_fraction) {
            return Err(ScenarioError::invalid(
                "thermal.rotor_loss_no_load_fraction",
                format!(
                    "must be in [0, 1], found {}",
                    th.rotor_loss_no_load_fraction
                ),
            ));
        }
        positive("thermal.loss_ref_speed_rpm", th.loss_ref_speed_rpm)?;
        positive("thermal.loss_ref_current_a", th.loss_ref_current_a)?;
        // Explicit Euler on the thermal network: keep each step far below the fastest
        // node time constant, or the temperatures would oscillate.
        let thermal_dt_s = th.time_scale / self.sample_rate_hz;
        let fastest_tau_s = [
            th.winding_capacity_j_per_k
                / (th.winding_coolant_w_per_k + th.winding_magnet_w_per_k).max(1e-12),
            th.magnet_capacity_j_per_k
                / (th.winding_magnet_w_per_k
                    + th.magnet_coolant_w_per_k
                    + th.magnet_ambient_w_per_k)
                    .max(1e-12),
            th.heatsink_capacity_j_per_k / th.heatsink_coolant_w_per_k.max(1e-12),
        ]
        .into_iter()
        .fold(f64::INFINITY, f64::min);
        if thermal_dt_s > 0.01 * fastest_tau_s {
            return Err(ScenarioError::invalid(
                "thermal.time_scale",
                format!(
                    "time_scale / sample_rate_hz = {thermal_dt_s} s per sample is too coarse for \
                     the fastest thermal time constant ({fastest_tau_s:.1} s); lower time_scale \
                     or raise sample_rate_hz"
                ),
            ));
        }

        let se = &self.sensors;
        for (key, v) in [
            ("sensors.current_noise_a", se.current_noise_a),
            ("sensors.current_quantum_a", se.current_quantum_a),
            ("sensors.voltage_noise_v", se.voltage_noise_v),
            ("sensors.voltage_quantum_v", se.voltage_quantum_v),
            ("sensors.speed_noise_rpm", se.speed_noise_rpm),
            ("sensors.speed_quantum_rpm", se.speed_quantum_rpm),
            ("sensors.theta_quantum_rad", se.theta_quantum_rad),
            ("sensors.vdc_noise_v", se.vdc_noise_v),
            ("sensors.vdc_quantum_v", se.vdc_quantum_v),
            ("sensors.temperature_noise_c", se.temperature_noise_c),
            ("sensors.temperature_quantum_c", se.temperature_quantum_c),
        ] {
            non_negative(key, v)?;
        }

        for (name, v) in self.effects.list() {
            finite(&format!("effects.{name}"), v)?;
        }
        non_negative("effects.sensor_noise", self.effects.sensor_noise)?;

        if self.steps.is_empty() {
            return Err(ScenarioError::invalid(
                "steps",
                "at least one [[steps]] block is needed to say what the drive does",
            ));
        }
        let span = |key: &str, s: &Span| -> Result<(), ScenarioError> {
            s.validate(key)
                .map_err(|(key, reason)| ScenarioError::Invalid { key, reason })
        };
        if let Some(p) = &self.speed_profile_rpm {
            signal("speed_profile_rpm", p)?;
            if let Some([_, v]) = p.points.iter().find(|[_, v]| v.abs() > 100_000.0) {
                return Err(ScenarioError::invalid(
                    "speed_profile_rpm.points",
                    format!("{v} min^-1 is beyond any motor (limit ±100000)"),
                ));
            }
        }
        let mut previous_gap_end_s = 0.0;
        for (i, &[start_s, length_s]) in self.recording_gaps_s.iter().enumerate() {
            let key = format!("recording_gaps_s[{i}]");
            if !(start_s.is_finite() && length_s.is_finite() && length_s > 0.0) {
                return Err(ScenarioError::invalid(
                    key,
                    format!(
                        "needs [start_s, length_s], finite, length > 0; found [{start_s}, {length_s}]"
                    ),
                ));
            }
            if start_s < previous_gap_end_s {
                return Err(ScenarioError::invalid(
                    key,
                    format!(
                        "starts at {start_s} s, before the previous gap ends ({previous_gap_end_s} s): give gaps sorted and apart"
                    ),
                ));
            }
            previous_gap_end_s = start_s + length_s;
        }
        for (i, b) in self.steps.iter().enumerate() {
            let key = |k: &str| format!("steps[{i}].{k}");
            match (&self.speed_profile_rpm, b.speed_rpm.0.is_empty()) {
                (Some(_), false) => {
                    return Err(ScenarioError::invalid(
                        key("speed_rpm"),
                        "leave it out: speed_profile_rpm gives the speed of every step",
                    ));
                }
                (None, true) => {
                    return Err(ScenarioError::invalid(
                        key("speed_rpm"),
                        "needs at least one value (or give speed_profile_rpm)",
                    ));
                }
                _ => {}
            }
            for (k, values) in [("id_a", &b.id_a), ("iq_a", &b.iq_a)] {
                if values.0.is_empty() {
                    return Err(ScenarioError::invalid(key(k), "needs at least one value"));
                }
            }
            for (k, values) in [
                ("speed_rpm", &b.speed_rpm),
                ("id_a", &b.id_a),
                ("iq_a", &b.iq_a),
            ] {
                if let Some(v) = values.0.iter().find(|v| !v.is_finite()) {
                    return Err(ScenarioError::invalid(
                        key(k),
                        format!("{v} is not a finite number"),
                    ));
                }
            }
            if let Some(v) = b.speed_rpm.0.iter().find(|v| v.abs() > 100_000.0) {
                return Err(ScenarioError::invalid(
                    key("speed_rpm"),
                    format!("{v} min^-1 is beyond any motor (limit ±100000)"),
                ));
            }
            span(&key("hold_s"), &b.hold_s)?;
            span(&key("ramp_s"), &b.ramp_s)?;
            non_negative(&key("speed_ramp_s"), b.speed_ramp_s)?;
            if b.repeat == 0 {
                return Err(ScenarioError::invalid(key("repeat"), "must be at least 1"));
            }
            if let Some(block_s) = b.duration_s {
                positive(&key("duration_s"), block_s)?;
                if b.repeat != 1 || b.shuffle {
                    return Err(ScenarioError::invalid(
                        key("duration_s"),
                        "a random block (duration_s) draws its steps; leave out repeat and shuffle",
                    ));
                }
                let shortest_s = b.hold_s.min_s();
                if shortest_s <= 0.0 {
                    return Err(ScenarioError::invalid(
                        key("hold_s"),
                        "a random block (duration_s) needs holds > 0",
                    ));
                }
                if block_s / shortest_s > 1.0e7 {
                    return Err(ScenarioError::invalid(
                        key("duration_s"),
                        format!(
                            "{block_s} s of holds down to {shortest_s} s is more than 1e7 steps"
                        ),
                    ));
                }
            }
        }
        let duration_s = self.duration_s();
        if duration_s.is_nan() || duration_s <= 0.0 {
            return Err(ScenarioError::invalid(
                "steps",
                "the steps last no time at all; give hold_s > 0",
            ));
        }
        let samples = duration_s * self.sample_rate_hz;
        if samples > 1.0e10 {
            return Err(ScenarioError::invalid(
                "steps",
                format!("{samples:.3e} samples is more than this simulator will make (1e10)"),
            ));
        }
        Ok(())
    }
}

/// Random stream used for shuffling steps (others: crate::simulator).
pub(crate) const STREAM_SHUFFLE: u64 = 1;
/// Random stream of per-step span draws and random blocks.
pub(crate) const STREAM_DRAWS: u64 = 2;

/// `over` merged into `base`: tables key by key, anything else replaced.
fn merge_tables(base: &mut toml::Table, over: toml::Table) {
    for (k, v) in over {
        match (base.get_mut(&k), v) {
            (Some(toml::Value::Table(b)), toml::Value::Table(o)) => merge_tables(b, o),
            (_, v) => {
                base.insert(k, v);
            }
        }
    }
}

fn parse_error(text: &str, e: &toml::de::Error, own_text: bool) -> ScenarioError {
    let (key, line) = match e.span() {
        Some(span) => {
            let (key, line) = key_path_at(text, span.start);
            (key, own_text.then_some(line))
        }
        None => (None, None),
    };
    ScenarioError::Parse {
        key,
        line,
        message: e.message().trim().to_string(),
    }
}

/// The dotted key path and 1-based line of byte `offset` in TOML `text`, told from the
/// enclosing `[table]` / `[[array]]` header and the `key =` on the offset's line.
fn key_path_at(text: &str, offset: usize) -> (Option<String>, usize) {
    let mut offset = offset.min(text.len());
    while !text.is_char_boundary(offset) {
        offset -= 1;
    }
    let line_no = text[..offset].matches('\n').count() + 1;
    let line_start = text[..offset].rfind('\n').map_or(0, |i| i + 1);
    let line_end = text[offset..].find('\n').map_or(text.len(), |i| offset + i);
    let line = text[line_start..line_end].trim();

    let header = |l: &str| -> Option<(String, bool)> {
        let l = l.split('#').next().unwrap_or("").trim();
        if let Some(inner) = l.strip_prefix("[[").and_then(|r| r.strip_suffix("]]")) {
            Some((inner.trim().to_string(), true))
        } else {
            l.strip_prefix('[')
                .and_then(|r| r.strip_suffix(']'))
                .map(|inner| (inner.trim().to_string(), false))
        }
    };

    let (table, key_on_line) = if let Some(h) = header(line) {
        (Some((h, line_start)), None)
    } else {
        let mut found = None;
        let mut pos = 0;
        for l in text[..line_start].split_inclusive('\n') {
            if let Some(h) = header(l) {
                found = Some((h, pos));
            }
            pos += l.len();
        }
        let key = line
            .split_once('=')
            .map(|(k, _)| k.trim().trim_matches('"').to_string())
            .filter(|k| !k.is_empty() && !k.starts_with('#') && !k.starts_with('['));
        (found, key)
    };

    let mut path = String::new();
    if let Some(((name, is_array), at)) = table {
        path.push_str(&name);
        if is_array {
            let marker = format!("[[{name}]]");
            let index = text[..at]
                .lines()
                .filter(|l| l.trim().starts_with(&marker))
                .count();
            path.push_str(&format!("[{index}]"));
        }
    }
    if let Some(k) = key_on_line {
        if !path.is_empty() {
            path.push('.');
        }
        path.push_str(&k);
    }
    ((!path.is_empty()).then_some(path), line_no)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn key_path_from_tables_and_arrays() {
        let text = "seed = 1\n[motor]\nld_h = 1\n[[steps]]\nhold_s = 1\n[[steps]]\nhold_s = 2\n";
        let at = |needle: &str, nth: usize| text.match_indices(needle).nth(nth).unwrap().0;
        assert_eq!(key_path_at(text, 0).0.as_deref(), Some("seed"));
        assert_eq!(
            key_path_at(text, at("ld_h", 0)).0.as_deref(),
            Some("motor.ld_h")
        );
        assert_eq!(
            key_path_at(text, at("hold_s", 0)).0.as_deref(),
            Some("steps[0].hold_s")
        );
        assert_eq!(
            key_path_at(text, at("hold_s", 1)).0.as_deref(),
            Some("steps[1].hold_s")
        );
        assert_eq!(key_path_at(text, at("hold_s", 1)).1, 7);
    }
}
