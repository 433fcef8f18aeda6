//! The software test bench: an interior-PM synchronous motor under current control,
//! spun by a speed-controlled load machine, fed by an inverter with the voltage error
//! of eq. (7)(8), with a lumped thermal model and noisy, quantised sensors.
//!
//! It knows nothing of the estimator's model: it produces what a bench logger would
//! record (and the truth behind it), so calibration and diagnosis can be tested on data
//! whose physics is richer than the model they fit.
//!
//! ```no_run
//! let scenario = pmtemp_sim::Scenario::builtin("grid-30").unwrap();
//! let recording = pmtemp_sim::simulate(&scenario).unwrap();
//! assert_eq!(recording.metadata("scenario"), Some("grid-30"));
//! ```
//!
//! # The default motor (true plant, [`MotorConfig::default`])
//!
//! Shaped like the paper's 75 kW, 6640 min⁻¹ IPM and consistent with its Table 1:
//! 4 pole pairs, Φn = 0.0686 Wb at 20 °C, β = −0.104 %/K with β2 = −1e-6 /K²,
//! Ld = 0.127 mH, Lq = 0.310 mH at small current (saturating: ∂ψ/∂i loses 15 % / 35 %
//! far above a 150 A knee; magnet flux loses up to 2 % with |iq|), Ra = 8.3 mΩ at 20 °C
//! (copper, 0.393 %/K with the winding temperature). The *design* values a user would
//! put in a motor file ([`default_motor_design`]) are the round numbers Φn = 0.068 Wb,
//! β = −0.1 %/K, Ld = 0.13 mH, Lq = 0.30 mH, Ra = 8 mΩ: a real motor never matches its
//! design exactly, and calibration has to find the difference.
//!
//! Inverter: Vdc 350 V, 10 kHz, 1 µs dead time (3.5 V per phase), 1.0 V threshold and
//! 2 mΩ slope per device, blurred near zero current by tanh(i / 5 A).
//!
//! # Equations
//!
//! Voltage references (what the current controller commands), power-invariant dq:
//! vd* = Ra id + dψd/dt − ωe ψq + ΔVd, vq* = Ra iq + dψq/dt + ωe ψd + ΔVq with
//! ψd = Ld(id) id + Φ(T, iq), ψq = Lq(iq) iq; in steady state this is eq. (1) with the
//! secant inductances. [ΔVd, ΔVq] = Park(θe) [ΔVu, ΔVv, ΔVw], the phase errors taken at
//! the phase currents Park(θe)ᵀ [id, iq] at the actual rotor angle, so the dq error
//! carries its 6 × fe ripple. The measured current follows its reference as a
//! first-order lag (`control.current_tau_s`). See [`plant`] for the functions.
//!
//! # Scenarios
//!
//! [`Scenario`] (TOML; see [`scenario`] for steps, inheritance and overrides).
//! The built-ins ([`Scenario::builtin_names`]) are the files in `sim/scenarios/`:
//!
//! | name | for | rate | length | rows |
//! |---|---|---|---|---|
//! | `backemf` | stage 1: zero current, 4 speeds, magnet 20 → 90 °C | 5 kHz | 38.2 s | 191 k |
//! | `staircase-30`, `staircase-70` | stages 2-3: three sign conditions, 1200..3600 min⁻¹, magnet near 30 / 70 °C | 5 kHz | 53.5 s | 268 k |
//! | `grid-30`, `grid-70` | ΔVq tables: (id, iq) grids at 1200..3600 min⁻¹, magnet near 30 / 70 °C | 5 kHz | 61.5 s | 308 k |
//! | `validate-constant` | Fig. 3: constant current while the magnet heats 30 → 90 °C; 1800 and 3000 min⁻¹ | 10 kHz | 79.5 s | 795 k |
//! | `validate-varying` | Fig. 4: varying current while the magnet heats 30 → 90 °C; 1800 and 3000 min⁻¹ | 10 kHz | 79.5 s | 795 k |
//! | `demo-heatup` | the live demo: heavy load at 2400..3600 min⁻¹, magnet 85 °C → past 110 °C after ~40 s (0.3–1.3 K/s), 114 °C at the end | 20 kHz | 44.2 s | 884 k |
//! | `validate-vdc` | `validate-varying` with Vdc wandering 290..410 V | 10 kHz | 79.5 s | 795 k |
//! | `validate-winding` | winding temperature scripted 30..160 °C, independent of the magnet | 10 kHz | 79.5 s | 795 k |
//! | `validate-fsw` | switching frequency stepping 7..12 kHz | 10 kHz | 79.5 s | 795 k |
//! | `validate-heatsink` | heatsink temperature wandering 25..105 °C, device drop 0.8 %/K | 10 kHz | 79.5 s | 795 k |
//! | `validate-wide` | `validate-varying` at 1200, 2400, 3000 and 3600 min⁻¹ | 10 kHz | 79.5 s | 795 k |
//! | `heat-run` | diagnosis run: `validate-wide`'s steps while the heatsink wanders 25..105 °C at the real device drop (0.4 %/K) | 5 kHz | 79.5 s | 398 k |
//! | `thermal-id` | thermal-model identification: random blocks of 20..120 s (0 and 600..3600 min⁻¹, id 0..−150 A, iq ±200 A), coolant 35 → 55 °C, magnet 42 → 79 °C and back, real time | 1 kHz | 2400 s | 2.4 M |
//! | `drive-cycle-2k`, `drive-cycle-10k` | drive cycle: speed profile 0..3400 min⁻¹ with standstill, current changing every 0.1..2 s (steps and ramps), magnet ~70 °C heating from losses, real time | 2 / 10 kHz | 155 s | 310 k / 1.55 M |
//! | `drive-cycle-gaps` | `drive-cycle-2k` with eight logger gaps of 0.3..10 s (the plant runs on), other seed | 2 kHz | 155 s (132.5 s recorded) | 265 k |
//! | `standstill` | 20 s at 1200..1800 min⁻¹, 60 s at standstill holding iq 150 A, 20 s at 100..300 min⁻¹, 20 s of motion | 2 kHz | 132.5 s | 265 k |
//! | `steps-2k`, `steps-2k-400ms` | `validate-varying`'s steps at 2 kHz with 0.5 s / 0.4 s holds, magnet ~50 °C, real time | 2 kHz | 61.5 / 49.5 s | 123 k / 99 k |
//! | `second-motor` | another motor (3 pole pairs, Φn 0.0815 Wb, Ld 0.185 mH, Lq 0.52 mH, Ra 12.6 mΩ): shuffled steps at 1200..3600 min⁻¹, magnet ~50 °C | 10 kHz | 80 s | 800 k |
//! | `second-motor-backemf`, `-staircase-30/70`, `-grid-30/70` | the calibration scenarios on the second motor (design file `sim/motors/second-motor.toml`) | 5 kHz | as the originals | |
//! | `second-motor-cycle` | `drive-cycle-2k` on the second motor, other seed | 2 kHz | 155 s | 310 k |
//! | `second-motor-heat-run`, `-thermal-id` | its diagnosis and thermal-identification runs | as the originals | as the originals | |
//!
//! In memory a recording takes 16 channels × 8 bytes = 128 bytes per row.
//!
//! # Effects
//!
//! `[effects]` switches and scales each physical effect ([`Effects`]). Four live in
//! channels the paper's model does not declare: `vdc_dead_time` (dead-time error ∝
//! `vdc_v`), `ra_winding` (Ra follows `t_winding_c`), and, in auxiliary channels,
//! `fsw_dead_time` (dead-time error ∝ `f_sw_hz`) and `heatsink_device_drop` (device drop
//! follows `t_heatsink_c`). All are on at their physical size, but the calibration
//! scenarios and `validate-constant` / `validate-varying` hold Vdc (350 V), f_sw
//! (10 kHz) and the heatsink (40 °C) constant, so only Ra moves there (with the winding
//! temperature of the thermal network); each `validate-<channel>` variant makes one
//! channel move. Set a scale to 0 (`--set effects.ra_winding=0` in `pmtemp simulate`,
//! or [`Scenario::with_overrides`]) for data without that effect.
//!
//! # Truth
//!
//! Every [`SimSample`] carries the plant's [`Truth`]: true temperatures, flux linkage,
//! resistance, inductances, the instantaneous dq inverter error and its period mean
//! (`dvq_mean_v`, what a ΔVq table should hold), and whether the step has settled.
//! [`simulate_with_truth`] returns the main truth columns next to the recording; the
//! recording itself holds only what a bench logger would.

#![deny(unsafe_code)]
#![warn(missing_docs)]

pub mod family;
pub mod plant;
pub mod scenario;
pub mod signal;
pub mod simulator;

pub use scenario::{
    ControlConfig, Effects, InverterConfig, MotorConfig, Scenario, ScenarioError, SensorConfig,
    Step, StepBlock, ThermalConfig,
};
pub use signal::{Signal, Span, Values};
pub use simulator::{AUX_COUNT, AUX_NAMES, SimSample, Simulator, Truth};

use pmtemp_tables::recording::{AuxChannel, Recording};
use serde::{Deserialize, Serialize};

/// The design values of the default motor, as a user would write them in a motor file
/// before any calibration (the plant deviates from them; see the crate docs).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MotorDesign {
    /// Pole pairs.
    pub pole_pairs: u32,
    /// Reference temperature T0, °C.
    pub t0_c: f64,
    /// Φn at T0, Wb.
    pub flux_wb: f64,
    /// β, 1/K (eq. 2).
    pub beta_per_k: f64,
    /// d-axis inductance, H.
    pub ld_h: f64,
    /// q-axis inductance, H.
    pub lq_h: f64,
    /// Ra at T0, Ω.
    pub ra_ohm: f64,
}

/// The default motor's design values.
pub fn default_motor_design() -> MotorDesign {
    MotorDesign {
        pole_pairs: 4,
        t0_c: 20.0,
        flux_wb: 0.068,
        beta_per_k: -1.0e-3,
        ld_h: 0.13e-3,
        lq_h: 0.30e-3,
        ra_ohm: 8.0e-3,
    }
}

/// True-state columns recorded next to a [`Recording`] by [`simulate_with_truth`].
#[derive(Debug, Clone, Default, PartialEq)]
pub struct TruthTrace {
    /// True magnet temperature, °C.
    pub t_magnet_c: Vec<f64>,
    /// True winding temperature, °C.
    pub t_winding_c: Vec<f64>,
    /// True heatsink temperature, °C.
    pub t_heatsink_c: Vec<f64>,
    /// Instantaneous d-axis inverter error, V.
    pub dvd_v: Vec<f64>,
    /// Instantaneous q-axis inverter error, V.
    pub dvq_v: Vec<f64>,
    /// dq inverter error averaged over an electrical period, V.
    pub dvq_mean_v: Vec<f64>,
    /// Magnet flux linkage in ψd (temperature and cross-saturation), Wb.
    pub flux_wb: Vec<f64>,
    /// Phase resistance, Ω.
    pub ra_ohm: Vec<f64>,
    /// Index of the expanded step.
    pub step_index: Vec<usize>,
    /// Transition over and currents settled (see [`Truth::settled`]).
    pub settled: Vec<bool>,
}

/// Runs the whole scenario into a recording: the standard channels (`id_a`, `iq_a`,
/// `vd_ref_v`, `vq_ref_v`, `omega_e_rad_s`, `id_ref_a`, `iq_ref_a`, `theta_e_rad`,
/// `vdc_v`, `t_magnet_c` (thermocouple), `t_winding_c`, `t_coolant_c`), the auxiliary
/// channels of [`AUX_NAMES`], and metadata `generator`, `scenario`, `description`,
/// `seed`, `pole_pairs`, `sample_rate_hz`, `duration_s`, `effects` (`name:scale` of each
/// effect switched on).
pub fn simulate(s: &Scenario) -> Result<Recording, ScenarioError> {
    run(s, false).map(|(r, _)| r)
}

/// [`simulate`], plus the true state behind every row.
pub fn simulate_with_truth(s: &Scenario) -> Result<(Recording, TruthTrace), ScenarioError> {
    run(s, true)
}

fn run(s: &Scenario, keep_truth: bool) -> Result<(Recording, TruthTrace), ScenarioError> {
    let mut sim = Simulator::new(s)?;
    let n = usize::try_from(sim.len()).map_err(|_| ScenarioError::Invalid {
        key: "steps".into(),
        reason: "too many samples for this machine's memory".into(),
    })?;
    let mut r = empty_recording(recording_metadata(s, s.duration_s()), n);
    let mut truth = TruthTrace::default();
    if keep_truth {
        let c = || Vec::with_capacity(n);
        truth = TruthTrace {
            t_magnet_c: c(),
            t_winding_c: c(),
            t_heatsink_c: c(),
            dvd_v: c(),
            dvq_v: c(),
            dvq_mean_v: c(),
            flux_wb: c(),
            ra_ohm: c(),
            step_index: Vec::with_capacity(n),
            settled: Vec::with_capacity(n),
        };
    }
    let push = |v: &mut Option<Vec<f64>>, x: f64| {
        if let Some(v) = v.as_mut() {
            v.push(x);
        }
    };
    while let Some(x) = sim.next_sample() {
        let p = &x.sample;
        r.t_s.push(x.t_s);
        r.id_a.push(p.id_a);
        r.iq_a.push(p.iq_a);
        r.vd_ref_v.push(p.vd_ref_v);
        r.vq_ref_v.push(p.vq_ref_v);
        r.omega_e_rad_s.push(p.omega_e_rad_s);
        push(&mut r.id_ref_a, p.id_ref_a);
        push(&mut r.iq_ref_a, p.iq_ref_a);
        push(&mut r.theta_e_rad, p.theta_e_rad);
        push(&mut r.vdc_v, p.vdc_v);
        push(&mut r.t_magnet_c, p.t_magnet_c);
        push(&mut r.t_winding_c, p.t_winding_c);
        push(&mut r.t_coolant_c, p.t_coolant_c);
        for (a, v) in r.aux.iter_mut().zip(x.aux) {
            a.values.push(v);
        }
        if keep_truth {
            let t = &x.truth;
            truth.t_magnet_c.push(t.t_magnet_c);
            truth.t_winding_c.push(t.t_winding_c);
            truth.t_heatsink_c.push(t.t_heatsink_c);
            truth.dvd_v.push(t.dvd_v);
            truth.dvq_v.push(t.dvq_v);
            truth.dvq_mean_v.push(t.dvq_mean_v);
            truth.flux_wb.push(t.flux_wb);
            truth.ra_ohm.push(t.ra_ohm);
            truth.step_index.push(t.step_index);
            truth.settled.push(t.settled);
        }
    }
    Ok((r, truth))
}

/// A simulated recording with no rows yet: every channel present, room for `rows`.
fn empty_recording(metadata: Vec<(String, String)>, rows: usize) -> Recording {
    let col = || Vec::with_capacity(rows);
    Recording {
        metadata,
        t_s: col(),
        id_a: col(),
        iq_a: col(),
        vd_ref_v: col(),
        vq_ref_v: col(),
        omega_e_rad_s: col(),
        id_ref_a: Some(col()),
        iq_ref_a: Some(col()),
        theta_e_rad: Some(col()),
        vdc_v: Some(col()),
        t_magnet_c: Some(col()),
        t_winding_c: Some(col()),
        t_coolant_c: Some(col()),
        aux: AUX_NAMES
            .iter()
            .map(|name| AuxChannel {
                name: name.to_string(),
                values: col(),
            })
            .collect(),
    }
}

/// Values per row of a simulated recording: 13 standard channels and the auxiliary ones.
pub const ROW_LEN: usize = 13 + AUX_COUNT;

/// Channel names of a simulated recording in file order ([`Recording::channels`]),
/// for writing a run row by row ([`sample_row`]) instead of holding it in memory.
pub fn channel_names() -> Vec<String> {
    empty_recording(Vec::new(), 0)
        .channels()
        .into_iter()
        .map(|(n, _)| n.to_string())
        .collect()
}

/// One sample as a row in the order of [`channel_names`]: the row [`simulate`] would
/// store for it.
pub fn sample_row(x: &SimSample) -> [f64; ROW_LEN] {
    let p = &x.sample;
    let mut row = [0.0; ROW_LEN];
    let standard = [
        x.t_s,
        p.id_a,
        p.iq_a,
        p.vd_ref_v,
        p.vq_ref_v,
        p.omega_e_rad_s,
        p.id_ref_a,
        p.iq_ref_a,
        p.theta_e_rad,
        p.vdc_v,
        p.t_magnet_c,
        p.t_winding_c,
        p.t_coolant_c,
    ];
    row[..standard.len()].copy_from_slice(&standard);
    row[standard.len()..].copy_from_slice(&x.aux);
    row
}

/// The metadata [`simulate`] gives a recording of `s`, for a run of `duration_s`
/// (shorter than the scenario when cut short).
pub fn recording_metadata(s: &Scenario, duration_s: f64) -> Vec<(String, String)> {
    let one_line = |t: &str| t.split_whitespace().collect::<Vec<_>>().join(" ");
    vec![
        (
            "generator".into(),
            format!("pmtemp-sim {}", env!("CARGO_PKG_VERSION")),
        ),
        ("scenario".into(), one_line(&s.name)),
        ("description".into(), one_line(&s.description)),
        ("seed".into(), s.seed.to_string()),
        ("pole_pairs".into(), s.motor.pole_pairs.to_string()),
        ("sample_rate_hz".into(), s.sample_rate_hz.to_string()),
        ("duration_s".into(), duration_s.to_string()),
        ("effects".into(), s.effects.summary()),
    ]
}
