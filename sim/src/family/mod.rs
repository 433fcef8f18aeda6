//! A family of machines nobody tuned the estimator for: motors drawn at random (seeded,
//! reproducible) from ranges that cover real drives, each with its inverter, sensors,
//! thermal network and the design values a nameplate would give.
//!
//! `scripts/family.sh` calibrates every machine with the commands a user runs
//! (`pmtemp simulate` of its calibration bench, `pmtemp calibrate`, `pmtemp estimate`)
//! and scores the estimator's error bar on it; `pmtemp family` is the glue that writes
//! a machine's files ([`bench`]) and scores the estimates ([`score`]).
//!
//! ## Ranges ([`FamilyMachine::draw`])
//!
//! | quantity | range | drawn |
//! |---|---|---|
//! | pole pairs | 2–8 | uniform |
//! | Φn | 0.03–0.2 Wb | log-uniform |
//! | Ld | 0.1–2 mH | log-uniform |
//! | Lq / Ld | 1–3 | uniform |
//! | Ra | 5–80 mΩ | log-uniform |
//! | β | NdFeB −0.11…−0.12 %/K, SmCo −0.033…−0.037 %/K | a third SmCo |
//! | rated speed | 1500–12000 min⁻¹ | uniform below the caps below |
//! | dead time | 1–4 µs | uniform |
//! | f_sw | 4–16 kHz | uniform below the cap below |
//! | sample rate | 2, 5, 10, 20 kHz | one of four |
//! | rated current | Ld·I/Φn 0.15–0.9, 20–450 A | log-uniform in what the caps leave |
//! | DC link | 48…800 V | the smallest standard level that holds the voltage limit |
//!
//! Sensor noise, current-loop time constant, saturation, losses and thermal time
//! constants are drawn too (see [`FamilyMachine::draw`]).
//!
//! Consistency caps, and so the parts of the ranges that are not honoured:
//! - electrical speed at rated speed ≤ [`MAX_OMEGA_E_RAD_S`] (the estimator's default
//!   plausibility limit is 4200 rad/s): 12000 min⁻¹ only with 2 or 3 pole pairs, 8 pole
//!   pairs up to 4500 min⁻¹;
//! - fundamental ≤ f_sw / [`MIN_PULSE_RATIO`] and ≤ sample rate / [`MIN_SAMPLES_PER_PERIOD`],
//!   so a 2 kHz logger sees at most a 500 Hz fundamental;
//! - dead time × f_sw ≤ [`MAX_DEAD_TIME_DUTY`]: 4 µs only up to 6.25 kHz;
//! - rated current with a copper loss of [`COPPER_LOSS_FRACTION`] of the rated power,
//!   which makes a machine with both the largest Ra and the smallest flux rare;
//! - the voltage limit |v| ≤ 0.95 Vdc/√3 at rated speed for every current the benches
//!   use (so also ωe·Φn < Vdc/√3); no machine needs more than 800 V.
//!
//! The simulator has no mechanical-load, skew or harmonic-flux model, so those are not
//! varied.

pub mod bench;
pub mod score;

use crate::scenario::{ControlConfig, InverterConfig, MotorConfig, SensorConfig, ThermalConfig};
use crate::signal::Signal;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::f64::consts::{PI, TAU};

/// Seed of the family: machine k is drawn from stream k of it, so a machine stays what
/// it is when the family grows or a run starts at another machine.
pub const FAMILY_SEED: u64 = 0x000f_a3a1_1e5e;

/// Pole pairs, inclusive.
pub const POLE_PAIRS: [u32; 2] = [2, 8];
/// Magnet flux linkage at T0, Wb.
pub const FLUX_WB: [f64; 2] = [0.03, 0.2];
/// d-axis inductance at small current, H.
pub const LD_H: [f64; 2] = [0.1e-3, 2.0e-3];
/// Saliency Lq / Ld.
pub const SALIENCY: [f64; 2] = [1.0, 3.0];
/// Phase resistance at T0, Ω.
pub const RA_OHM: [f64; 2] = [5.0e-3, 80.0e-3];
/// β of sintered NdFeB, 1/K.
pub const NDFEB_BETA_PER_K: [f64; 2] = [-1.2e-3, -1.1e-3];
/// β of Sm2Co17, 1/K.
pub const SMCO_BETA_PER_K: [f64; 2] = [-0.37e-3, -0.33e-3];
/// Share of SmCo machines.
pub const SMCO_SHARE: f64 = 1.0 / 3.0;
/// Rated (top) mechanical speed, min⁻¹.
pub const RATED_SPEED_RPM: [f64; 2] = [1500.0, 12000.0];
/// Inverter dead time, s.
pub const DEAD_TIME_S: [f64; 2] = [1.0e-6, 4.0e-6];
/// Switching frequency, Hz.
pub const F_SW_HZ: [f64; 2] = [4.0e3, 16.0e3];
/// Logger sample rates, Hz.
pub const SAMPLE_RATES_HZ: [f64; 4] = [2000.0, 5000.0, 10_000.0, 20_000.0];
/// Ld × rated current / Φn: how far the rated current can weaken the field.
pub const CHARACTERISTIC_RATIO: [f64; 2] = [0.15, 0.9];
/// Rated current, A.
pub const RATED_CURRENT_A: [f64; 2] = [20.0, 450.0];
/// Copper loss at rated current over rated power.
pub const COPPER_LOSS_FRACTION: [f64; 2] = [0.005, 0.08];
/// DC-link levels a machine may get, V: the smallest that holds the voltage limit.
pub const DC_LINK_LEVELS_V: [f64; 9] =
    [48.0, 96.0, 200.0, 300.0, 350.0, 400.0, 540.0, 650.0, 800.0];
/// Highest electrical speed at rated speed, rad/s: below the estimator's default
/// plausibility limit (4200 rad/s) with room for the speed sensor's noise.
pub const MAX_OMEGA_E_RAD_S: f64 = 3800.0;
/// Lowest switching periods per electrical period at rated speed.
pub const MIN_PULSE_RATIO: f64 = 10.0;
/// Lowest logger samples per electrical period at rated speed.
pub const MIN_SAMPLES_PER_PERIOD: f64 = 4.0;
/// Highest dead time × f_sw (the share of each period the dead time takes).
pub const MAX_DEAD_TIME_DUTY: f64 = 0.025;
/// Share of Vdc/√3 the largest bench voltage may take.
pub const VOLTAGE_MARGIN: f64 = 0.95;
/// Lowest electrical speed a bench runs at, rad/s: above the estimator's default
/// `min_speed_rad_s` (200), below which it does not estimate.
pub const MIN_BENCH_OMEGA_E_RAD_S: f64 = 260.0;
/// Magnet temperature jump across the gap of a joined run, K (the sign is drawn).
pub const JOIN_JUMP_K: f64 = 40.0;
/// Time gap of a joined run, s (log-uniform).
pub const JOIN_GAP_S: [f64; 2] = [0.1, 10.0];

/// |ΔV_dq| over a per-phase error of hard sign: 6√(2/3)/π (see
/// [`crate::plant::PhaseError::period_mean_dq_v`]).
const DQ_ERROR_PER_PHASE_ERROR: f64 = 1.559;

/// Draws before giving up on a machine; the ranges admit far more than one in a
/// thousand, so reaching it is a bug in the ranges.
const MAX_DRAWS: usize = 100_000;

/// Magnet material.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum MagnetKind {
    /// Sintered NdFeB: β about −0.11 %/K.
    Ndfeb,
    /// Sm2Co17: β about −0.035 %/K, three times less signal per kelvin.
    Smco,
}

impl MagnetKind {
    /// Short name for tables.
    pub fn name(self) -> &'static str {
        match self {
            MagnetKind::Ndfeb => "NdFeB",
            MagnetKind::Smco => "SmCo",
        }
    }
}

/// What a nameplate and a datasheet give: round numbers a little off the true plant.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Nameplate {
    /// Φn at T0, Wb.
    pub flux_wb: f64,
    /// β, 1/K.
    pub beta_per_k: f64,
    /// Ld, H.
    pub ld_h: f64,
    /// Lq, H.
    pub lq_h: f64,
    /// Ra at T0, Ω.
    pub ra_ohm: f64,
}

/// The temperatures and the join of the scored runs.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TestConditions {
    /// Magnet temperature of the held-out steady run, °C (it wanders ±2 K about it).
    pub steady_magnet_c: f64,
    /// Magnet temperature at the start of the drive cycle, °C.
    pub cycle_magnet_c: f64,
    /// Coolant temperature of the drive cycle, °C.
    pub cycle_coolant_c: f64,
    /// Magnet temperature at the start of the first joined recording, °C.
    pub join_first_magnet_c: f64,
    /// Magnet temperature of the second joined recording minus the first's, K.
    pub join_jump_k: f64,
    /// Time from the last sample of the first recording to the first of the second
    /// beyond one sample interval, s.
    pub join_gap_s: f64,
}

/// One machine of the family: the true plant and bench, its nameplate, and the
/// conditions of its scored runs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FamilyMachine {
    /// Index in the family.
    pub index: u32,
    /// Magnet material.
    pub magnet: MagnetKind,
    /// The true plant.
    pub motor: MotorConfig,
    /// DC link, switching, dead time and device drop.
    pub inverter: InverterConfig,
    /// The current loop.
    pub control: ControlConfig,
    /// Sensor noise and quantisation.
    pub sensors: SensorConfig,
    /// Thermal network (capacities, conductances, losses, `time_scale`); each run sets
    /// its own boundaries and initial temperatures.
    pub thermal: ThermalConfig,
    /// Logger sample rate of every run but the thermal identification, Hz.
    pub sample_rate_hz: f64,
    /// Rated speed, the fastest any run goes, min⁻¹.
    pub rated_speed_rpm: f64,
    /// Rated dq current magnitude, the largest any run commands, A.
    pub rated_current_a: f64,
    /// Magnet thermal time constant in recording time, s.
    pub magnet_time_constant_s: f64,
    /// Design values for `pmtemp calibrate --motor`.
    pub nameplate: Nameplate,
    /// Conditions of the scored runs.
    pub conditions: TestConditions,
}

fn uniform(rng: &mut ChaCha8Rng, [lo, hi]: [f64; 2]) -> f64 {
    if hi > lo {
        rng.random_range(lo..=hi)
    } else {
        lo
    }
}

fn log_uniform(rng: &mut ChaCha8Rng, [lo, hi]: [f64; 2]) -> f64 {
    uniform(rng, [lo.ln(), hi.ln()]).exp()
}

/// `v` rounded to `digits` significant digits, as a datasheet writes it.
pub(crate) fn round_significant(v: f64, digits: i32) -> f64 {
    if v == 0.0 || !v.is_finite() {
        return v;
    }
    let scale = 10f64.powi(digits - 1 - v.abs().log10().floor() as i32);
    (v * scale).round() / scale
}

/// The electrical parameters of one draw, before the bench is built around them.
struct Electrical {
    magnet: MagnetKind,
    pole_pairs: u32,
    flux_wb: f64,
    ld_h: f64,
    lq_h: f64,
    ra_ohm: f64,
    beta_per_k: f64,
    dead_time_s: f64,
    f_sw_hz: f64,
    sample_rate_hz: f64,
    rated_speed_rpm: f64,
    rated_current_a: f64,
}

impl Electrical {
    fn omega_e_rated_rad_s(&self) -> f64 {
        self.rated_speed_rpm * self.pole_pairs as f64 * TAU / 60.0
    }

    /// Rated power ωe Φn I (power-invariant dq, id = 0), W.
    fn rated_power_w(&self) -> f64 {
        self.omega_e_rated_rad_s() * self.flux_wb * self.rated_current_a
    }
}

/// Pole pairs, magnet, inductances, resistance, inverter timing and speed; `None`
/// when the draw breaks a consistency cap.
fn draw_electrical(rng: &mut ChaCha8Rng) -> Option<Electrical> {
    let magnet = if rng.random_bool(SMCO_SHARE) {
        MagnetKind::Smco
    } else {
        MagnetKind::Ndfeb
    };
    let pole_pairs = rng.random_range(POLE_PAIRS[0]..=POLE_PAIRS[1]);
    let flux_wb = log_uniform(rng, FLUX_WB);
    let ld_h = log_uniform(rng, LD_H);
    let lq_h = ld_h * uniform(rng, SALIENCY);
    let ra_ohm = log_uniform(rng, RA_OHM);
    let beta_per_k = match magnet {
        MagnetKind::Ndfeb => uniform(rng, NDFEB_BETA_PER_K),
        MagnetKind::Smco => uniform(rng, SMCO_BETA_PER_K),
    };
    let dead_time_s = uniform(rng, DEAD_TIME_S);
    let f_sw_max_hz = F_SW_HZ[1].min(MAX_DEAD_TIME_DUTY / dead_time_s);
    let f_sw_hz = uniform(rng, [F_SW_HZ[0], f_sw_max_hz]).round();
    let sample_rate_hz = SAMPLE_RATES_HZ[rng.random_range(0..SAMPLE_RATES_HZ.len())];
    let fe_max_hz = (MAX_OMEGA_E_RAD_S / TAU)
        .min(f_sw_hz / MIN_PULSE_RATIO)
        .min(sample_rate_hz / MIN_SAMPLES_PER_PERIOD);
    let speed_max_rpm = RATED_SPEED_RPM[1].min(60.0 * fe_max_hz / pole_pairs as f64);
    let rated_speed_rpm = (uniform(rng, [RATED_SPEED_RPM[0], speed_max_rpm]) / 10.0).round() * 10.0;
    let omega_e = rated_speed_rpm * pole_pairs as f64 * TAU / 60.0;
    // The rated current has to satisfy three rules at once: field weakening within
    // the characteristic ratio, a plausible copper loss, and the absolute range.
    let lo = (CHARACTERISTIC_RATIO[0] * flux_wb / ld_h)
        .max(COPPER_LOSS_FRACTION[0] * omega_e * flux_wb / ra_ohm)
        .max(RATED_CURRENT_A[0]);
    let hi = (CHARACTERISTIC_RATIO[1] * flux_wb / ld_h)
        .min(COPPER_LOSS_FRACTION[1] * omega_e * flux_wb / ra_ohm)
        .min(RATED_CURRENT_A[1]);
    if lo > hi {
        return None;
    }
    let rated_current_a = log_uniform(rng, [lo, hi]).round();
    Some(Electrical {
        magnet,
        pole_pairs,
        flux_wb,
        ld_h,
        lq_h,
        ra_ohm,
        beta_per_k,
        dead_time_s,
        f_sw_hz,
        sample_rate_hz,
        rated_speed_rpm,
        rated_current_a,
    })
}

/// The largest |v| (linear inductances, copper at 150 °C, the inverter's full error)
/// of any current the benches command, at rated speed, V.
fn largest_bench_voltage_v(e: &Electrical, inverter_error_v: f64) -> f64 {
    let omega = e.omega_e_rated_rad_s();
    let ra_hot_ohm = e.ra_ohm * (1.0 + 3.93e-3 * 130.0);
    bench::current_envelope()
        .iter()
        .map(|&(id_frac, iq_frac)| {
            let (id, iq) = (id_frac * e.rated_current_a, iq_frac * e.rated_current_a);
            let psi_d = e.flux_wb + e.ld_h * id;
            let psi_q = e.lq_h * iq;
            omega * psi_d.hypot(psi_q) + ra_hot_ohm * id.hypot(iq) + inverter_error_v
        })
        .fold(0.0, f64::max)
}

impl FamilyMachine {
    /// Machine `index` of the family.
    pub fn draw(index: u32) -> FamilyMachine {
        let mut rng = ChaCha8Rng::seed_from_u64(FAMILY_SEED);
        rng.set_stream(u64::from(index));
        for _ in 0..MAX_DRAWS {
            if let Some(m) = Self::try_draw(index, &mut rng) {
                return m;
            }
        }
        panic!("the family's ranges admit no machine in {MAX_DRAWS} draws: a bug in the ranges")
    }

    fn try_draw(index: u32, rng: &mut ChaCha8Rng) -> Option<FamilyMachine> {
        let e = draw_electrical(rng)?;
        let threshold_v = uniform(rng, [0.7, 1.8]);
        let dead_time_v = e.dead_time_s * e.f_sw_hz;
        // Dead-time error per volt of DC link plus the device threshold: the bench
        // voltage is checked with the largest level first, then the smallest that holds.
        let vdc_v = DC_LINK_LEVELS_V.iter().copied().find(|&vdc| {
            let error_v = DQ_ERROR_PER_PHASE_ERROR * (dead_time_v * vdc + threshold_v);
            largest_bench_voltage_v(&e, error_v) <= VOLTAGE_MARGIN * vdc / 3f64.sqrt()
        })?;
        let inverter = InverterConfig {
            vdc_v: Signal::constant(vdc_v),
            vdc_nominal_v: vdc_v,
            f_sw_hz: Signal::constant(e.f_sw_hz),
            f_sw_nominal_hz: e.f_sw_hz,
            dead_time_s: e.dead_time_s,
            threshold_v,
            slope_ohm: uniform(rng, [0.2, 0.8]) / e.rated_current_a,
            knee_current_a: (uniform(rng, [0.015, 0.04]) * e.rated_current_a).max(0.5),
            ..InverterConfig::default()
        };
        let motor = draw_motor(rng, &e);
        let control = ControlConfig {
            current_tau_s: uniform(rng, [0.6e-3_f64.max(2.0 / e.sample_rate_hz), 1.5e-3]),
        };
        let sensors = draw_sensors(rng, &e, vdc_v);
        let (thermal, magnet_time_constant_s) = draw_thermal(rng, &e, &inverter);
        let nameplate = draw_nameplate(rng, &motor);
        let conditions = draw_conditions(rng);
        Some(FamilyMachine {
            index,
            magnet: e.magnet,
            motor,
            inverter,
            control,
            sensors,
            thermal,
            sample_rate_hz: e.sample_rate_hz,
            rated_speed_rpm: e.rated_speed_rpm,
            rated_current_a: e.rated_current_a,
            magnet_time_constant_s,
            nameplate,
            conditions,
        })
    }

    /// Electrical speed at rated speed, rad/s.
    pub fn omega_e_rated_rad_s(&self) -> f64 {
        self.rated_speed_rpm * self.motor.pole_pairs as f64 * TAU / 60.0
    }

    /// DC-link voltage, V.
    pub fn vdc_v(&self) -> f64 {
        self.inverter.vdc_nominal_v
    }

    /// Switching frequency, Hz.
    pub fn f_sw_hz(&self) -> f64 {
        self.inverter.f_sw_nominal_hz
    }
}

fn draw_motor(rng: &mut ChaCha8Rng, e: &Electrical) -> MotorConfig {
    let beta2_per_k2 = match e.magnet {
        MagnetKind::Ndfeb => uniform(rng, [-1.6e-6, -0.8e-6]),
        MagnetKind::Smco => uniform(rng, [-0.4e-6, -0.1e-6]),
    };
    MotorConfig {
        pole_pairs: e.pole_pairs,
        t0_c: 20.0,
        flux_wb: e.flux_wb,
        beta_per_k: e.beta_per_k,
        beta2_per_k2,
        ld_h: e.ld_h,
        lq_h: e.lq_h,
        ra_ohm: e.ra_ohm,
        ra_alpha_per_k: 3.93e-3,
        saturation_current_a: uniform(rng, [0.5, 1.0]) * e.rated_current_a,
        ld_saturation: uniform(rng, [0.05, 0.2]),
        lq_saturation: uniform(rng, [0.2, 0.45]),
        cross_saturation: uniform(rng, [0.01, 0.04]),
    }
}

/// Sensors scaled to the machine: 12-bit current and DC-link channels over twice the
/// rated current and the DC link, noise a fraction of the range.
fn draw_sensors(rng: &mut ChaCha8Rng, e: &Electrical, vdc_v: f64) -> SensorConfig {
    SensorConfig {
        current_noise_a: uniform(rng, [0.0005, 0.002]) * e.rated_current_a,
        current_quantum_a: 4.0 * e.rated_current_a / 4096.0,
        voltage_noise_v: uniform(rng, [0.01, 0.08]),
        voltage_quantum_v: vdc_v / 65536.0,
        speed_noise_rpm: uniform(rng, [0.1, 1.0]),
        speed_quantum_rpm: 0.1,
        theta_quantum_rad: TAU / 4096.0,
        vdc_noise_v: uniform(rng, [0.0005, 0.003]) * vdc_v,
        vdc_quantum_v: vdc_v / 4096.0,
        temperature_noise_c: uniform(rng, [0.05, 0.3]),
        temperature_quantum_c: 0.1,
    }
}

/// A thermal network whose steady rises at rated load are 50–90 K (winding) and
/// 40–80 K (magnet), with real time constants of 2–8 min (winding) and 15–60 min
/// (magnet), compressed by `time_scale` to a magnet time constant of 60–240 s in
/// recording time, so that seconds-long runs see the magnet move. Returns the network
/// and the magnet time constant in recording time, s.
fn draw_thermal(
    rng: &mut ChaCha8Rng,
    e: &Electrical,
    inv: &InverterConfig,
) -> (ThermalConfig, f64) {
    let p_rated_w = e.rated_power_w();
    let i = e.rated_current_a;
    let p_copper_w = e.ra_ohm * i * i;
    let p_rotor_w = uniform(rng, [0.002, 0.008]) * p_rated_w;
    let p_iron_w = uniform(rng, [0.004, 0.012]) * p_rated_w;
    let rise_winding_k = uniform(rng, [50.0, 90.0]);
    let rise_magnet_k = uniform(rng, [40.0, 80.0]);
    let g_wm = uniform(rng, [0.2, 0.6]) * p_rotor_w / rise_magnet_k;
    let g_magnet_out = (p_rotor_w + g_wm * (rise_winding_k - rise_magnet_k)) / rise_magnet_k;
    let g_wc = ((p_copper_w + p_iron_w - g_wm * (rise_winding_k - rise_magnet_k)) / rise_winding_k)
        .max(0.1 * (p_copper_w + p_iron_w) / rise_winding_k);
    let switching_energy_j_per_va = 4.0e-7;
    let p_inverter_w = inv.threshold_v * (2.0 * 6f64.sqrt() / PI) * i
        + inv.slope_ohm * i * i
        + switching_energy_j_per_va * inv.f_sw_nominal_hz * inv.vdc_nominal_v * i;
    let g_hc = p_inverter_w / uniform(rng, [15.0, 35.0]);
    let tau_magnet_real_s = uniform(rng, [900.0, 3600.0]);
    let tau_winding_real_s = uniform(rng, [120.0, 480.0]);
    let tau_heatsink_real_s = uniform(rng, [60.0, 200.0]);
    let tau_magnet_recorded_s = uniform(rng, [60.0, 240.0]);
    let thermal = ThermalConfig {
        time_scale: tau_magnet_real_s / tau_magnet_recorded_s,
        winding_capacity_j_per_k: tau_winding_real_s * (g_wc + g_wm),
        magnet_capacity_j_per_k: tau_magnet_real_s * (g_magnet_out + g_wm),
        heatsink_capacity_j_per_k: tau_heatsink_real_s * g_hc,
        winding_coolant_w_per_k: g_wc,
        winding_magnet_w_per_k: g_wm,
        magnet_coolant_w_per_k: 0.8 * g_magnet_out,
        magnet_ambient_w_per_k: 0.2 * g_magnet_out,
        heatsink_coolant_w_per_k: g_hc,
        stator_iron_loss_w: p_iron_w,
        rotor_loss_w: p_rotor_w,
        rotor_loss_no_load_fraction: uniform(rng, [0.2, 0.4]),
        loss_ref_speed_rpm: e.rated_speed_rpm,
        loss_ref_current_a: i,
        switching_energy_j_per_va,
        ..ThermalConfig::default()
    };
    (thermal, tau_magnet_recorded_s)
}

/// Round design values off the truth: flux within ±3 %, β within ±8 %, inductances
/// within ±12 %, Ra within ±10 %.
fn draw_nameplate(rng: &mut ChaCha8Rng, m: &MotorConfig) -> Nameplate {
    let mut off = |v: f64, rel: f64, digits: i32| {
        round_significant(v * (1.0 + uniform(rng, [-rel, rel])), digits)
    };
    Nameplate {
        flux_wb: off(m.flux_wb, 0.03, 3),
        beta_per_k: off(m.beta_per_k, 0.08, 2),
        ld_h: off(m.ld_h, 0.12, 2),
        lq_h: off(m.lq_h, 0.12, 2),
        ra_ohm: off(m.ra_ohm, 0.10, 2),
    }
}

fn draw_conditions(rng: &mut ChaCha8Rng) -> TestConditions {
    let join_jump_k = if rng.random_bool(0.5) {
        JOIN_JUMP_K
    } else {
        -JOIN_JUMP_K
    };
    let join_first_magnet_c = if join_jump_k > 0.0 {
        uniform(rng, [30.0, 60.0])
    } else {
        uniform(rng, [70.0, 100.0])
    };
    TestConditions {
        steady_magnet_c: uniform(rng, [35.0, 85.0]),
        cycle_magnet_c: uniform(rng, [50.0, 80.0]),
        cycle_coolant_c: uniform(rng, [40.0, 60.0]),
        join_first_magnet_c,
        join_jump_k,
        join_gap_s: log_uniform(rng, JOIN_GAP_S),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn draws_are_reproducible_and_inside_the_ranges() {
        for k in 0..48 {
            let m = FamilyMachine::draw(k);
            assert_eq!(m, FamilyMachine::draw(k), "machine {k} is not reproducible");
            let mo = &m.motor;
            assert!((POLE_PAIRS[0]..=POLE_PAIRS[1]).contains(&mo.pole_pairs));
            assert!((FLUX_WB[0]..=FLUX_WB[1]).contains(&mo.flux_wb));
            assert!((LD_H[0]..=LD_H[1]).contains(&mo.ld_h));
            let saliency = mo.lq_h / mo.ld_h;
            assert!((SALIENCY[0] - 1e-9..=SALIENCY[1] + 1e-9).contains(&saliency));
            assert!((RA_OHM[0]..=RA_OHM[1]).contains(&mo.ra_ohm));
            assert!(m.omega_e_rated_rad_s() <= MAX_OMEGA_E_RAD_S + 1.0);
            assert!(m.inverter.dead_time_s * m.f_sw_hz() <= MAX_DEAD_TIME_DUTY + 1e-6);
            assert!(m.omega_e_rated_rad_s() * mo.flux_wb < m.vdc_v() / 3f64.sqrt());
            assert!((RATED_CURRENT_A[0]..=RATED_CURRENT_A[1]).contains(&m.rated_current_a));
            let c = m.conditions;
            assert_eq!(c.join_jump_k.abs(), JOIN_JUMP_K);
            assert!((JOIN_GAP_S[0]..=JOIN_GAP_S[1]).contains(&c.join_gap_s));
        }
    }

    #[test]
    fn the_family_holds_both_magnets_and_every_sample_rate() {
        let family: Vec<FamilyMachine> = (0..24).map(FamilyMachine::draw).collect();
        assert!(family.iter().any(|m| m.magnet == MagnetKind::Smco));
        assert!(family.iter().any(|m| m.magnet == MagnetKind::Ndfeb));
        for rate in SAMPLE_RATES_HZ {
            assert!(
                family.iter().any(|m| m.sample_rate_hz == rate),
                "no machine at {rate} Hz"
            );
        }
    }

    #[test]
    fn nameplates_are_off_the_truth_but_close() {
        for k in 0..24 {
            let m = FamilyMachine::draw(k);
            let n = m.nameplate;
            let rel = |design: f64, truth: f64| (design / truth - 1.0).abs();
            assert!(rel(n.flux_wb, m.motor.flux_wb) < 0.04);
            assert!(rel(n.ld_h, m.motor.ld_h) < 0.15);
            assert!(rel(n.ra_ohm, m.motor.ra_ohm) < 0.13);
            assert!(n.flux_wb != m.motor.flux_wb && n.ra_ohm != m.motor.ra_ohm);
        }
    }
}
