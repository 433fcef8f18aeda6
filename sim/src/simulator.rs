//! The simulator loop: one sample per call, no allocation after [`Simulator::new`].
//!
//! Per sample at t = k / fs: read the scripted inputs, compute the plant at the present
//! state (voltage references from eq. (1) with the saturated flux linkages, the
//! resistance at the winding temperature and the inverter error at the actual rotor
//! angle), measure it through the sensors, then advance the state to t + 1/fs: currents
//! by the exact first-order lag toward their references, the rotor angle by the speed,
//! the thermal network by one explicit Euler step of `time_scale / fs` seconds.

use crate::plant::{self, PhaseError};
use crate::scenario::{
    Effects, InverterConfig, MotorConfig, Scenario, ScenarioError, SensorConfig, ThermalConfig,
};
use crate::signal::SignalRt;
use pmtemp_shared::{InverterSample, channel};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use std::f64::consts::{PI, TAU};

/// Number of auxiliary channels the simulator produces.
pub const AUX_COUNT: usize = 3;

/// Names of the auxiliary channels, in [`SimSample::aux`] order; also the recording
/// column names and, in [`SimSample::sample`], the `aux[k]` slots.
pub const AUX_NAMES: [&str; AUX_COUNT] = ["t_heatsink_c", "f_sw_hz", "t_ambient_c"];

/// Current-loop time constants after a transition until [`Truth::settled`].
const SETTLE_TAUS: f64 = 10.0;

// Random streams of one seed: noise here, random wander of each signal, step shuffling.
const STREAM_NOISE: u64 = 0;
const STREAM_SIGNALS: u64 = 16;

/// One simulated sample.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SimSample {
    /// Time since the start of the scenario, s.
    pub t_s: f64,
    /// What the drive reports, through its sensors. `sequence`, `timestamp_ns` and
    /// `drive_id` are left 0 for the caller. Valid: CURRENT_REF, THETA, VDC, WINDING,
    /// COOLANT, MAGNET (the thermocouple) and AUX0..AUX2 (see [`AUX_NAMES`]).
    pub sample: InverterSample,
    /// Auxiliary channels as measured, named by [`AUX_NAMES`].
    pub aux: [f64; AUX_COUNT],
    /// The plant's true state.
    pub truth: Truth,
}

/// The true state behind a sample (no sensor noise).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Truth {
    /// Magnet temperature, °C.
    pub t_magnet_c: f64,
    /// Winding temperature, °C.
    pub t_winding_c: f64,
    /// Inverter heatsink temperature, °C.
    pub t_heatsink_c: f64,
    /// Coolant temperature, °C.
    pub t_coolant_c: f64,
    /// Ambient air temperature, °C.
    pub t_ambient_c: f64,
    /// Magnet flux linkage in ψd at this temperature and iq (incl. cross-saturation), Wb.
    pub flux_wb: f64,
    /// Magnet flux linkage at this temperature and zero current, Wb.
    pub flux_no_load_wb: f64,
    /// Actual d-axis current, A.
    pub id_a: f64,
    /// Actual q-axis current, A.
    pub iq_a: f64,
    /// d-axis current rate of change, A/s.
    pub did_dt_a_s: f64,
    /// q-axis current rate of change, A/s.
    pub diq_dt_a_s: f64,
    /// d-axis current reference, A.
    pub id_ref_a: f64,
    /// q-axis current reference, A.
    pub iq_ref_a: f64,
    /// Mechanical speed, min⁻¹.
    pub speed_rpm: f64,
    /// Electrical angular speed, rad/s.
    pub omega_e_rad_s: f64,
    /// Electrical rotor angle, rad, in [0, 2π).
    pub theta_e_rad: f64,
    /// d-axis voltage at the motor terminals, V.
    pub vd_v: f64,
    /// q-axis voltage at the motor terminals, V.
    pub vq_v: f64,
    /// Noise-free d-axis voltage reference = terminal voltage + inverter error, V.
    pub vd_ref_v: f64,
    /// Noise-free q-axis voltage reference, V.
    pub vq_ref_v: f64,
    /// Instantaneous d-axis inverter error (with its 6 × fe ripple), V.
    pub dvd_v: f64,
    /// Instantaneous q-axis inverter error (with its 6 × fe ripple), V.
    pub dvq_v: f64,
    /// d-axis inverter error averaged over an electrical period at the present current,
    /// Vdc, f_sw and heatsink temperature, V.
    pub dvd_mean_v: f64,
    /// q-axis inverter error averaged over an electrical period, V: what a ΔVq table
    /// should hold.
    pub dvq_mean_v: f64,
    /// Per-phase error amplitude A (dead time + threshold) now, V.
    pub phase_error_v: f64,
    /// Phase resistance at the winding temperature, Ω.
    pub ra_ohm: f64,
    /// Apparent d-axis inductance ψ/i now, H.
    pub ld_h: f64,
    /// Apparent q-axis inductance ψ/i now, H.
    pub lq_h: f64,
    /// DC-link voltage, V.
    pub vdc_v: f64,
    /// Switching frequency, Hz.
    pub f_sw_hz: f64,
    /// Copper loss Ra (id² + iq²), W.
    pub p_copper_w: f64,
    /// Rotor loss heating the magnet, W.
    pub p_rotor_w: f64,
    /// Inverter loss heating the heatsink, W.
    pub p_inverter_w: f64,
    /// Index of the expanded step (see [`Scenario::expand_steps`]).
    pub step_index: usize,
    /// True once the step's transition is over and the currents have settled to
    /// within e⁻¹⁰ of their references (10 current-loop time constants).
    pub settled: bool,
}

#[derive(Debug, Clone, Copy)]
struct Segment {
    t_start_s: f64,
    t_hold_s: f64,
    t_end_s: f64,
    from: [f64; 3],
    to: [f64; 3],
}

#[derive(Debug, Clone, Copy)]
struct Noise {
    current_a: f64,
    voltage_v: f64,
    speed_rpm: f64,
    vdc_v: f64,
    temperature_c: f64,
}

/// The simulated bench. Also an [`Iterator`] of [`SimSample`].
#[derive(Debug, Clone)]
pub struct Simulator {
    aux_names: Vec<String>,
    motor: MotorConfig,
    inverter: InverterConfig,
    effects: Effects,
    sensors: SensorConfig,
    thermal: ThermalConfig,
    noise: Noise,
    sample_rate_hz: f64,
    n_samples: u64,
    k: u64,
    /// Sample indices the logger loses, `[first, end)`, sorted and apart.
    gaps_k: Vec<[u64; 2]>,
    segments: Vec<Segment>,
    seg: usize,
    current_tau_s: f64,
    current_decay: f64,
    thermal_dt_s: f64,
    vdc: SignalRt,
    f_sw: SignalRt,
    coolant: SignalRt,
    ambient: SignalRt,
    magnet: Option<SignalRt>,
    winding: Option<SignalRt>,
    heatsink: Option<SignalRt>,
    speed_profile: Option<SignalRt>,
    /// Speed of the profile at the previous sample and when it last changed, s.
    profile_last_rpm: f64,
    profile_changed_t_s: f64,
    id_a: f64,
    iq_a: f64,
    theta_e_rad: f64,
    t_magnet_c: f64,
    t_winding_c: f64,
    t_heatsink_c: f64,
    rng: ChaCha8Rng,
}

/// Always draws, so one channel's noise does not shift when another's sigma changes.
#[inline]
fn gauss(rng: &mut ChaCha8Rng, sigma: f64) -> f64 {
    let n: f64 = rng.sample(StandardNormal);
    sigma * n
}

/// `a` in [0, 2π); the common case (less than a turn out) without a division.
#[inline]
fn wrap_angle(a: f64) -> f64 {
    if (0.0..TAU).contains(&a) {
        a
    } else if (TAU..2.0 * TAU).contains(&a) {
        a - TAU
    } else if (-TAU..0.0).contains(&a) {
        let w = a + TAU;
        // -1e-17 + 2π rounds to 2π itself.
        if w < TAU { w } else { 0.0 }
    } else {
        a.rem_euclid(TAU)
    }
}

#[inline]
fn quantise(x: f64, quantum: f64) -> f64 {
    if quantum > 0.0 {
        (x / quantum).round() * quantum
    } else {
        x
    }
}

impl Simulator {
    /// A simulator at the start of scenario `s` (checked first).
    pub fn new(s: &Scenario) -> Result<Self, ScenarioError> {
        s.validate()?;
        let steps = s.expand_steps();
        let mut segments = Vec::with_capacity(steps.len());
        let mut t = 0.0;
        let mut prev: Option<[f64; 3]> = None;
        for st in &steps {
            let to = [st.speed_rpm, st.id_a, st.iq_a];
            let from = prev.unwrap_or(to);
            let t_hold_s = t + st.transition_s;
            let t_end_s = t_hold_s + st.hold_s;
            segments.push(Segment {
                t_start_s: t,
                t_hold_s,
                t_end_s,
                from,
                to,
            });
            t = t_end_s;
            prev = Some(to);
        }
        let duration_s = t;
        let n_samples = s.sample_count();
        let sig = |signal, k: u64| SignalRt::new(signal, s.seed, STREAM_SIGNALS + k, duration_s);
        let th = &s.thermal;
        let mut coolant = sig(&th.coolant_c, 2);
        let t_coolant0 = coolant.at(0.0);
        let mut magnet = th.magnet_c.as_ref().map(|x| sig(x, 4));
        let mut winding = th.winding_c.as_ref().map(|x| sig(x, 5));
        let mut heatsink = th.heatsink_c.as_ref().map(|x| sig(x, 6));
        let mut speed_profile = s.speed_profile_rpm.as_ref().map(|x| sig(x, 7));
        let profile_last_rpm = speed_profile.as_mut().map_or(0.0, |x| x.at(0.0));
        let initial = |scripted: &mut Option<SignalRt>, given: Option<f64>| {
            scripted
                .as_mut()
                .map(|x| x.at(0.0))
                .or(given)
                .unwrap_or(t_coolant0)
        };
        let t_magnet_c = initial(&mut magnet, th.initial_magnet_c);
        let t_winding_c = initial(&mut winding, th.initial_winding_c);
        let t_heatsink_c = initial(&mut heatsink, th.initial_heatsink_c);
        let first = segments[0].to;
        let se = &s.sensors;
        let scale = s.effects.sensor_noise;
        let mut rng = ChaCha8Rng::seed_from_u64(s.seed);
        rng.set_stream(STREAM_NOISE);
        let dt_s = 1.0 / s.sample_rate_hz;
        Ok(Self {
            aux_names: AUX_NAMES.iter().map(|n| n.to_string()).collect(),
            motor: s.motor.clone(),
            inverter: s.inverter.clone(),
            effects: s.effects.clone(),
            sensors: s.sensors.clone(),
            thermal: s.thermal.clone(),
            noise: Noise {
                current_a: scale * se.current_noise_a,
                voltage_v: scale * se.voltage_noise_v,
                speed_rpm: scale * se.speed_noise_rpm,
                vdc_v: scale * se.vdc_noise_v,
                temperature_c: scale * se.temperature_noise_c,
            },
            sample_rate_hz: s.sample_rate_hz,
            n_samples,
            k: 0,
            gaps_k: s
                .recording_gaps_s
                .iter()
                .map(|&[start_s, length_s]| {
                    let index = |t_s: f64| {
                        ((t_s * s.sample_rate_hz - 1e-6).ceil().max(0.0) as u64).min(n_samples)
                    };
                    [index(start_s), index(start_s + length_s)]
                })
                .collect(),
            segments,
            seg: 0,
            current_tau_s: s.control.current_tau_s,
            current_decay: (-dt_s / s.control.current_tau_s).exp(),
            thermal_dt_s: dt_s * th.time_scale,
            vdc: sig(&s.inverter.vdc_v, 0),
            f_sw: sig(&s.inverter.f_sw_hz, 1),
            coolant,
            ambient: sig(&th.ambient_c, 3),
            magnet,
            winding,
            heatsink,
            speed_profile,
            profile_last_rpm,
            profile_changed_t_s: f64::NEG_INFINITY,
            id_a: first[1],
            iq_a: first[2],
            theta_e_rad: 0.0,
            t_magnet_c,
            t_winding_c,
            t_heatsink_c,
            rng,
        })
    }

    /// Names of [`SimSample::aux`], equal to [`AUX_NAMES`].
    pub fn aux_names(&self) -> &[String] {
        &self.aux_names
    }

    /// Samples the whole scenario produces (recording gaps left out).
    pub fn len(&self) -> u64 {
        self.n_samples - self.lost_between(0, self.n_samples)
    }

    /// True when the scenario produces no samples (never, for a valid scenario).
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Samples still to come.
    pub fn remaining(&self) -> u64 {
        self.n_samples - self.k - self.lost_between(self.k, self.n_samples)
    }

    /// Samples of `[from_k, to_k)` that fall into a recording gap.
    fn lost_between(&self, from_k: u64, to_k: u64) -> u64 {
        self.gaps_k
            .iter()
            .map(|&[a, b]| b.min(to_k).saturating_sub(a.max(from_k)))
            .sum()
    }

    fn in_gap(&self, k: u64) -> bool {
        self.gaps_k.iter().any(|&[a, b]| (a..b).contains(&k))
    }

    /// Samples per second, Hz.
    pub fn sample_rate_hz(&self) -> f64 {
        self.sample_rate_hz
    }

    /// The next sample, or `None` at the end of the scenario. The plant runs on through
    /// recording gaps; their samples are not returned.
    pub fn next_sample(&mut self) -> Option<SimSample> {
        loop {
            let lost = self.in_gap(self.k);
            let sample = self.advance()?;
            if !lost {
                return Some(sample);
            }
        }
    }

    /// One sample period of the plant, and the sample at its start.
    fn advance(&mut self) -> Option<SimSample> {
        if self.k >= self.n_samples {
            return None;
        }
        let t_s = self.k as f64 / self.sample_rate_hz;
        let dt_s = 1.0 / self.sample_rate_hz;

        // Operating point targets from the step schedule.
        while self.seg + 1 < self.segments.len() && t_s >= self.segments[self.seg].t_end_s {
            self.seg += 1;
        }
        let sg = self.segments[self.seg];
        let (targets, in_transition) = if t_s < sg.t_hold_s {
            let f = (t_s - sg.t_start_s) / (sg.t_hold_s - sg.t_start_s);
            let lerp = |j: usize| sg.from[j] + f * (sg.to[j] - sg.from[j]);
            ([lerp(0), lerp(1), lerp(2)], true)
        } else {
            (sg.to, false)
        };
        let [step_speed_rpm, id_ref_a, iq_ref_a] = targets;
        let mut settled = !in_transition && t_s >= sg.t_hold_s + SETTLE_TAUS * self.current_tau_s;
        let speed_rpm = match self.speed_profile.as_mut() {
            None => step_speed_rpm,
            Some(profile) => {
                let v = profile.at(t_s);
                if v != self.profile_last_rpm {
                    self.profile_changed_t_s = t_s;
                    self.profile_last_rpm = v;
                }
                // The same settling rule as after a step: a speed that has just stopped
                // changing leaves the currents' ΔVq and dψ/dt transients behind it.
                settled &= t_s >= self.profile_changed_t_s + SETTLE_TAUS * self.current_tau_s;
                v
            }
        };

        // Inputs and temperatures.
        let vdc_v = self.vdc.at(t_s);
        let f_sw_hz = self.f_sw.at(t_s);
        let t_coolant_c = self.coolant.at(t_s);
        let t_ambient_c = self.ambient.at(t_s);
        if let Some(x) = self.magnet.as_mut() {
            self.t_magnet_c = x.at(t_s);
        }
        if let Some(x) = self.winding.as_mut() {
            self.t_winding_c = x.at(t_s);
        }
        if let Some(x) = self.heatsink.as_mut() {
            self.t_heatsink_c = x.at(t_s);
        }

        // Plant: eq. (1) with saturation, Ra(T), and the inverter error at the actual θe.
        let m = &self.motor;
        let omega_e_rad_s = speed_rpm * m.pole_pairs as f64 * TAU / 60.0;
        let (id_a, iq_a, theta) = (self.id_a, self.iq_a, self.theta_e_rad);
        let did_dt_a_s = (id_ref_a - id_a) / self.current_tau_s;
        let diq_dt_a_s = (iq_ref_a - iq_a) / self.current_tau_s;
        let fl = plant::flux_linkage(m, &self.effects, id_a, iq_a, self.t_magnet_c);
        let ra_ohm = plant::resistance_ohm(m, &self.effects, self.t_winding_c);
        let [vd_v, vq_v] = plant::terminal_voltage(
            &fl,
            ra_ohm,
            omega_e_rad_s,
            id_a,
            iq_a,
            did_dt_a_s,
            diq_dt_a_s,
        );
        let pe = PhaseError::new(
            &self.inverter,
            &self.effects,
            vdc_v,
            f_sw_hz,
            self.t_heatsink_c,
        );
        let [dvd_v, dvq_v] = pe.dq_v(theta, id_a, iq_a);
        let [dvd_mean_v, dvq_mean_v] = pe.period_mean_dq_v(id_a, iq_a);
        let vd_ref_v = vd_v + dvd_v;
        let vq_ref_v = vq_v + dvq_v;

        // Losses for the thermal network.
        let i2 = id_a * id_a + iq_a * iq_a;
        let i_abs = i2.sqrt();
        let th = &self.thermal;
        let n_ratio = speed_rpm.abs() / th.loss_ref_speed_rpm;
        let p_copper_w = ra_ohm * i2;
        let p_iron_w = th.stator_iron_loss_w * n_ratio * n_ratio.sqrt();
        let i_ratio = i_abs / th.loss_ref_current_a;
        let f0 = th.rotor_loss_no_load_fraction;
        let p_rotor_w = th.rotor_loss_w * n_ratio * n_ratio * (f0 + (1.0 - f0) * i_ratio * i_ratio);
        let p_inverter_w = self.inverter.threshold_v * (2.0 * 6f64.sqrt() / PI) * i_abs
            + self.inverter.slope_ohm * i2
            + th.switching_energy_j_per_va * f_sw_hz.abs() * vdc_v.abs() * i_abs;

        let truth = Truth {
            t_magnet_c: self.t_magnet_c,
            t_winding_c: self.t_winding_c,
            t_heatsink_c: self.t_heatsink_c,
            t_coolant_c,
            t_ambient_c,
            flux_wb: fl.flux_wb,
            flux_no_load_wb: plant::magnet_flux_wb(m, &self.effects, self.t_magnet_c),
            id_a,
            iq_a,
            did_dt_a_s,
            diq_dt_a_s,
            id_ref_a,
            iq_ref_a,
            speed_rpm,
            omega_e_rad_s,
            theta_e_rad: theta,
            vd_v,
            vq_v,
            vd_ref_v,
            vq_ref_v,
            dvd_v,
            dvq_v,
            dvd_mean_v,
            dvq_mean_v,
            phase_error_v: pe.amplitude_v,
            ra_ohm,
            ld_h: fl.ld_h,
            lq_h: fl.lq_h,
            vdc_v,
            f_sw_hz,
            p_copper_w,
            p_rotor_w,
            p_inverter_w,
            step_index: self.seg,
            settled,
        };

        // Sensors.
        let nz = self.noise;
        let se = &self.sensors;
        let (cq, vq_, sq, dq, tq, thq) = (
            se.current_quantum_a,
            se.voltage_quantum_v,
            se.speed_quantum_rpm,
            se.vdc_quantum_v,
            se.temperature_quantum_c,
            se.theta_quantum_rad,
        );
        let pole_pairs = m.pole_pairs as f64;
        let id_meas = quantise(id_a + gauss(&mut self.rng, nz.current_a), cq);
        let iq_meas = quantise(iq_a + gauss(&mut self.rng, nz.current_a), cq);
        let vd_meas = quantise(vd_ref_v + gauss(&mut self.rng, nz.voltage_v), vq_);
        let vq_meas = quantise(vq_ref_v + gauss(&mut self.rng, nz.voltage_v), vq_);
        let speed_meas = quantise(speed_rpm + gauss(&mut self.rng, nz.speed_rpm), sq);
        let vdc_meas = quantise(vdc_v + gauss(&mut self.rng, nz.vdc_v), dq);
        let t_mag_meas = quantise(self.t_magnet_c + gauss(&mut self.rng, nz.temperature_c), tq);
        let t_win_meas = quantise(
            self.t_winding_c + gauss(&mut self.rng, nz.temperature_c),
            tq,
        );
        let t_cool_meas = quantise(t_coolant_c + gauss(&mut self.rng, nz.temperature_c), tq);
        let t_hs_meas = quantise(
            self.t_heatsink_c + gauss(&mut self.rng, nz.temperature_c),
            tq,
        );
        let t_amb_meas = quantise(t_ambient_c + gauss(&mut self.rng, nz.temperature_c), tq);
        let theta_meas = wrap_angle(quantise(theta, thq));
        let aux = [t_hs_meas, f_sw_hz, t_amb_meas];
        let sample = InverterSample {
            valid_mask: channel::MAGNET
                | channel::WINDING
                | channel::COOLANT
                | channel::CURRENT_REF
                | channel::THETA
                | channel::VDC
                | channel::aux(0)
                | channel::aux(1)
                | channel::aux(2),
            id_a: id_meas,
            iq_a: iq_meas,
            id_ref_a,
            iq_ref_a,
            vd_ref_v: vd_meas,
            vq_ref_v: vq_meas,
            omega_e_rad_s: speed_meas * pole_pairs * TAU / 60.0,
            theta_e_rad: theta_meas,
            vdc_v: vdc_meas,
            t_magnet_c: t_mag_meas,
            t_winding_c: t_win_meas,
            t_coolant_c: t_cool_meas,
            aux: [aux[0], aux[1], aux[2], 0.0],
            ..InverterSample::default()
        };

        // Advance to t + dt.
        self.id_a = id_ref_a + (id_a - id_ref_a) * self.current_decay;
        self.iq_a = iq_ref_a + (iq_a - iq_ref_a) * self.current_decay;
        self.theta_e_rad = wrap_angle(theta + omega_e_rad_s * dt_s);
        let h = self.thermal_dt_s;
        let (tw, tm, ths) = (self.t_winding_c, self.t_magnet_c, self.t_heatsink_c);
        if self.winding.is_none() {
            let q = p_copper_w + p_iron_w
                - th.winding_coolant_w_per_k * (tw - t_coolant_c)
                - th.winding_magnet_w_per_k * (tw - tm);
            self.t_winding_c = tw + h * q / th.winding_capacity_j_per_k;
        }
        if self.magnet.is_none() {
            let q = p_rotor_w + th.winding_magnet_w_per_k * (tw - tm)
                - th.magnet_coolant_w_per_k * (tm - t_coolant_c)
                - th.magnet_ambient_w_per_k * (tm - t_ambient_c);
            self.t_magnet_c = tm + h * q / th.magnet_capacity_j_per_k;
        }
        if self.heatsink.is_none() {
            let q = p_inverter_w - th.heatsink_coolant_w_per_k * (ths - t_coolant_c);
            self.t_heatsink_c = ths + h * q / th.heatsink_capacity_j_per_k;
        }
        self.k += 1;

        Some(SimSample {
            t_s,
            sample,
            aux,
            truth,
        })
    }
}

impl Iterator for Simulator {
    type Item = SimSample;

    fn next(&mut self) -> Option<SimSample> {
        self.next_sample()
    }

    fn size_hint(&self) -> (usize, Option<usize>) {
        let n = usize::try_from(self.remaining()).unwrap_or(usize::MAX);
        (n, Some(n))
    }
}
