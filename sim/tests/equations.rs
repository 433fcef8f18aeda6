//! The simulator against the equations it implements, each written out here again from
//! the paper (eq. 1, 2, 7, 8) rather than taken from the crate.

use pmtemp_sim::{Scenario, SimSample, Simulator, simulate_with_truth};
use std::f64::consts::{PI, TAU};

/// A scenario without sensor noise or quantisation, sampled at 12 kHz.
fn quiet(body: &str) -> Scenario {
    const QUIET: &str = "sample_rate_hz = 12000
effects.sensor_noise = 0
sensors.current_quantum_a = 0
sensors.voltage_quantum_v = 0
sensors.speed_quantum_rpm = 0
sensors.theta_quantum_rad = 0
sensors.vdc_quantum_v = 0
sensors.temperature_quantum_c = 0
";
    Scenario::from_toml_str(body)
        .and_then(|s| s.with_overrides(QUIET))
        .unwrap_or_else(|e| panic!("{e}\n{body}"))
}

fn run(s: &Scenario) -> Vec<SimSample> {
    Simulator::new(s).unwrap().collect()
}

fn omega_e(speed_rpm: f64, pole_pairs: u32) -> f64 {
    speed_rpm * pole_pairs as f64 * TAU / 60.0
}

/// Eq. (7)(8) with the tanh phase characteristic at rotor angle θe, written
/// independently of the crate.
fn dq_error(
    theta: f64,
    amplitude_v: f64,
    slope_ohm: f64,
    knee_a: f64,
    id: f64,
    iq: f64,
) -> [f64; 2] {
    let k = (2.0f64 / 3.0).sqrt();
    let mut out = [0.0, 0.0];
    for a in [theta, theta - 2.0 * PI / 3.0, theta + 2.0 * PI / 3.0] {
        let i_phase = k * (a.cos() * id - a.sin() * iq);
        let dv = amplitude_v * (i_phase / knee_a).tanh() + slope_ohm * i_phase;
        out[0] += k * a.cos() * dv;
        out[1] += -k * a.sin() * dv;
    }
    out
}

/// [`dq_error`] averaged over one electrical period at constant (id, iq).
fn mean_dq_error(amplitude_v: f64, slope_ohm: f64, knee_a: f64, id: f64, iq: f64) -> [f64; 2] {
    let n = 7200;
    let mut sum = [0.0, 0.0];
    for j in 0..n {
        let th = TAU * (j as f64 + 0.5) / n as f64;
        let [d, q] = dq_error(th, amplitude_v, slope_ohm, knee_a, id, iq);
        sum[0] += d;
        sum[1] += q;
    }
    [sum[0] / n as f64, sum[1] / n as f64]
}

/// Saturation law of the crate docs: ψ(i) = L0 ((1 − s) i + s ik tanh(i / ik)).
fn psi(l0: f64, s: f64, ik: f64, i: f64) -> f64 {
    l0 * ((1.0 - s) * i + s * ik * (i / ik).tanh())
}

/// Mean of `f` over the samples of step `step` once settled, over a whole number of
/// electrical periods (the scenarios below have an integer number of samples per period).
fn settled_mean(xs: &[SimSample], step: usize, f: impl Fn(&SimSample) -> f64) -> (f64, usize) {
    let seg: Vec<&SimSample> = xs
        .iter()
        .filter(|x| x.truth.step_index == step && x.truth.settled)
        .collect();
    let speed = seg[0].truth.speed_rpm;
    let fe_hz = omega_e(speed, 4) / TAU;
    let per_period = (12000.0 / fe_hz).round() as usize;
    let n = seg.len() / per_period * per_period;
    assert!(n >= per_period * 10, "at least ten periods");
    (seg[..n].iter().map(|x| f(x)).sum::<f64>() / n as f64, n)
}

#[test]
fn steady_state_vq_is_the_voltage_equation_plus_the_period_mean_error() {
    // 1200, 1800 and 3600 min^-1 give 150, 100 and 50 samples per electrical period at
    // 12 kHz; currents in all four quadrants and both regions (small, large).
    let s = quiet(
        r#"
[thermal]
magnet_c = 55
winding_c = 80
heatsink_c = 40
[[steps]]
speed_rpm = [1200, 1800, 3600]
id_a = [0, -40, -150]
iq_a = [-120, 8, 60, 200]
hold_s = 0.2
"#,
    );
    let m = &s.motor;
    let inv = &s.inverter;
    let xs = run(&s);
    let steps = s.expand_steps();
    let dt_m = 55.0 - m.t0_c;
    let phi_t = m.flux_wb * (1.0 + m.beta_per_k * dt_m + m.beta2_per_k2 * dt_m * dt_m);
    let ra = m.ra_ohm * (1.0 + m.ra_alpha_per_k * (80.0 - m.t0_c));
    let amplitude_v = inv.dead_time_s * 10_000.0 * 350.0 + inv.threshold_v;
    let ik = m.saturation_current_a;
    let mut worst = 0.0f64;
    for (j, st) in steps.iter().enumerate() {
        let (id, iq) = (st.id_a, st.iq_a);
        let w = omega_e(st.speed_rpm, m.pole_pairs);
        let flux = phi_t * (1.0 - m.cross_saturation * (iq / ik).tanh().powi(2));
        let psi_d = psi(m.ld_h, m.ld_saturation, ik, id) + flux;
        let psi_q = psi(m.lq_h, m.lq_saturation, ik, iq);
        let [dvd, dvq] = mean_dq_error(amplitude_v, inv.slope_ohm, inv.knee_current_a, id, iq);
        // Eq. (1), di/dt = 0, with the secant inductances Ld = ψd,i/id, Lq = ψq/iq.
        let vq_expected = ra * iq + w * psi_d + dvq;
        let vd_expected = ra * id - w * psi_q + dvd;
        // Sample by sample: eq. (1) plus eq. (7)(8) at the sample's rotor angle.
        let at_rest = |x: &&SimSample| {
            x.truth.step_index == j
                && x.truth.settled
                && (x.truth.id_a - id).abs() < 1e-9
                && (x.truth.iq_a - iq).abs() < 1e-9
        };
        for x in xs.iter().filter(at_rest) {
            let [ed, eq] = dq_error(
                x.sample.theta_e_rad,
                amplitude_v,
                inv.slope_ohm,
                inv.knee_current_a,
                id,
                iq,
            );
            let vq_k = ra * iq + w * psi_d + eq;
            let vd_k = ra * id - w * psi_q + ed;
            assert!(
                (x.sample.vq_ref_v - vq_k).abs() < 1e-9 && (x.sample.vd_ref_v - vd_k).abs() < 1e-9,
                "step {j} t={}: vq* {} vs {vq_k}, vd* {} vs {vd_k}",
                x.t_s,
                x.sample.vq_ref_v,
                x.sample.vd_ref_v
            );
            // The truth's period mean is eq. (7)(8) averaged over θe.
            assert!(
                (x.truth.dvq_mean_v - dvq).abs() < 1e-4 && (x.truth.dvd_mean_v - dvd).abs() < 1e-4,
                "step {j}: mean error {} {} vs {dvd} {dvq}",
                x.truth.dvd_mean_v,
                x.truth.dvq_mean_v
            );
        }
        // Averaged over whole periods: the error's mean; what is left is the sampling of
        // its ripple (sharp at large current) at 50..150 samples per period.
        let (vq_mean, _) = settled_mean(&xs, j, |x| x.sample.vq_ref_v);
        let (vd_mean, _) = settled_mean(&xs, j, |x| x.sample.vd_ref_v);
        let err = (vq_mean - vq_expected)
            .abs()
            .max((vd_mean - vd_expected).abs());
        assert!(
            err < 5e-3,
            "step {j} ({st:?}): vq* {vq_mean:.5} vs {vq_expected:.5}, vd* {vd_mean:.5} vs {vd_expected:.5}"
        );
        worst = worst.max(err);
        // The mean error itself is what the paper's tables hold: not zero when iq != 0.
        if iq.abs() > 50.0 {
            assert!(dvq.abs() > 1.0, "ΔVq is large where iq is large ({dvq})");
        }
    }
    eprintln!("worst steady-state mismatch {worst:.2e} V");
}

#[test]
fn dq_error_ripples_at_six_times_the_electrical_frequency() {
    let s = quiet(
        r#"
[thermal]
magnet_c = 40
winding_c = 40
heatsink_c = 40
[[steps]]
speed_rpm = 1800
id_a = -40
iq_a = 60
hold_s = 0.1
"#,
    );
    let xs = run(&s);
    // 100 samples per period at 1800 min^-1 and 12 kHz.
    let period: Vec<f64> = xs
        .iter()
        .filter(|x| x.truth.settled)
        .take(100)
        .map(|x| x.truth.dvq_v)
        .collect();
    let harmonic = |h: usize| {
        let (mut re, mut im) = (0.0, 0.0);
        for (k, v) in period.iter().enumerate() {
            let a = TAU * (h * k) as f64 / 100.0;
            re += v * a.cos();
            im += v * a.sin();
        }
        2.0 * (re * re + im * im).sqrt() / 100.0
    };
    let sixth = harmonic(6);
    assert!(sixth > 0.2, "6th harmonic amplitude {sixth} V");
    for h in [1, 2, 3, 4, 5, 7] {
        assert!(harmonic(h) < 0.01 * sixth, "harmonic {h}: {}", harmonic(h));
    }
}

#[test]
fn zero_current_gives_no_inverter_error_and_vq_is_the_back_emf() {
    let s = quiet(
        r#"
[thermal]
magnet_c = { points = [[0, 20], [2, 90]] }
heatsink_c = 100
[inverter]
vdc_v = { value = 350, sine_amplitude = 40, sine_period_s = 0.3 }
[[steps]]
speed_rpm = [600, 2400, 6000]
id_a = 0
iq_a = 0
hold_s = 0.5
speed_ramp_s = 0.1
"#,
    );
    let m = &s.motor;
    for x in run(&s) {
        let t = &x.truth;
        assert_eq!((t.dvd_v, t.dvq_v), (0.0, 0.0));
        assert_eq!(x.sample.vd_ref_v, 0.0);
        if t.settled {
            let dt = t.t_magnet_c - m.t0_c;
            let flux = m.flux_wb * (1.0 + m.beta_per_k * dt + m.beta2_per_k2 * dt * dt);
            let back_emf = omega_e(t.speed_rpm, m.pole_pairs) * flux;
            assert!((x.sample.vq_ref_v - back_emf).abs() < 1e-9 * back_emf.abs().max(1.0));
            assert!((x.sample.vq_ref_v / x.sample.omega_e_rad_s - flux).abs() < 1e-12);
        }
    }
}

#[test]
fn dead_time_error_scales_with_vdc_only_when_the_effect_is_on() {
    // No device drop: the whole per-phase error is dead time × f_sw × Vdc.
    let body = |vdc: f64, effect: f64| {
        format!(
            r#"
[effects]
vdc_dead_time = {effect}
[inverter]
vdc_v = {vdc}
vdc_nominal_v = 350
threshold_v = 0
slope_ohm = 0
[thermal]
magnet_c = 50
winding_c = 50
heatsink_c = 40
[[steps]]
speed_rpm = 1800
id_a = -40
iq_a = 80
hold_s = 0.2
"#
        )
    };
    let mean_dvq = |vdc: f64, effect: f64| {
        let text = body(vdc, effect).replace("[effects]\n", "[effects]\nsensor_noise = 0\n");
        let s = Scenario::from_toml_str(&text).unwrap();
        let xs = run(&s);
        let set: Vec<f64> = xs
            .iter()
            .filter(|x| x.truth.settled)
            .map(|x| x.truth.dvq_v)
            .collect();
        set.iter().sum::<f64>() / set.len() as f64
    };
    let (lo, mid, hi) = (
        mean_dvq(280.0, 1.0),
        mean_dvq(350.0, 1.0),
        mean_dvq(420.0, 1.0),
    );
    assert!(mid > 1.0);
    assert!((hi / mid - 420.0 / 350.0).abs() < 1e-9, "{hi} / {mid}");
    assert!((lo / mid - 280.0 / 350.0).abs() < 1e-9, "{lo} / {mid}");
    // Switched off: the dead-time error stays at its nominal-Vdc value.
    assert!((mean_dvq(420.0, 0.0) - mid).abs() < 1e-12);
    // Scaled by one half: half the change.
    let half = mean_dvq(420.0, 0.5);
    assert!((half / mid - (350.0 + 0.5 * 70.0) / 350.0).abs() < 1e-9);
}

#[test]
fn a_varying_vdc_moves_the_error_sample_by_sample() {
    let s = quiet(
        r#"
[inverter]
vdc_v = { value = 350, random_amplitude = 60, random_period_s = 0.4 }
[thermal]
magnet_c = 50
winding_c = 50
heatsink_c = 55
[[steps]]
speed_rpm = 1800
id_a = -40
iq_a = 80
hold_s = 2
"#,
    );
    let inv = &s.inverter;
    let device = 1.0 + inv.device_temp_coeff_per_k * (55.0 - inv.heatsink_ref_c);
    let xs = run(&s);
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for x in &xs {
        let t = &x.truth;
        let expected = inv.dead_time_s * 10_000.0 * t.vdc_v + inv.threshold_v * device;
        assert!((t.phase_error_v - expected).abs() < 1e-12);
        assert_eq!(x.sample.vdc_v, t.vdc_v, "noise-free Vdc sensor");
        lo = lo.min(t.vdc_v);
        hi = hi.max(t.vdc_v);
    }
    assert!(hi - lo > 40.0, "Vdc actually varies: {lo}..{hi}");
}

#[test]
fn ra_follows_the_winding_temperature_not_the_magnet() {
    let body = |effect: f64| {
        quiet(&format!(
            r#"
[effects]
ra_winding = {effect}
[thermal]
magnet_c = 40
winding_c = {{ points = [[0, 20], [1, 150]] }}
heatsink_c = 40
[[steps]]
speed_rpm = 1200
id_a = 0
iq_a = 150
hold_s = 1
"#
        ))
    };
    let s = body(1.0);
    let m = s.motor.clone();
    let xs = run(&s);
    let off = run(&body(0.0));
    for (x, y) in xs.iter().zip(&off) {
        let t = &x.truth;
        let expected = m.ra_ohm * (1.0 + m.ra_alpha_per_k * (t.t_winding_c - m.t0_c));
        assert!((t.ra_ohm - expected).abs() < 1e-15);
        assert_eq!(t.t_magnet_c, 40.0);
        assert_eq!(y.truth.ra_ohm, m.ra_ohm);
        // Everything else equal, vq* differs by exactly ΔRa × iq.
        if t.settled {
            let dv = x.sample.vq_ref_v - y.sample.vq_ref_v;
            assert!((dv - (t.ra_ohm - m.ra_ohm) * t.iq_a).abs() < 1e-9);
        }
    }
    let last = xs.last().unwrap().truth;
    assert!(last.t_winding_c > 145.0 && last.ra_ohm > 1.45 * m.ra_ohm);
}

#[test]
fn switching_frequency_and_heatsink_change_the_phase_error() {
    let s = quiet(
        r#"
[inverter]
f_sw_hz = { points = [[0, 6000], [1, 12000]] }
[thermal]
magnet_c = 40
winding_c = 40
heatsink_c = { points = [[0, 20], [1, 100]] }
[[steps]]
speed_rpm = 1800
id_a = -40
iq_a = 80
hold_s = 1
"#,
    );
    let inv = &s.inverter;
    let xs = run(&s);
    for x in &xs {
        let t = &x.truth;
        let device = 1.0 + inv.device_temp_coeff_per_k * (t.t_heatsink_c - inv.heatsink_ref_c);
        let expected = inv.dead_time_s * t.f_sw_hz * 350.0 + inv.threshold_v * device;
        assert!((t.phase_error_v - expected).abs() < 1e-12);
        assert_eq!(x.aux[1], t.f_sw_hz);
        assert_eq!(x.aux[0], t.t_heatsink_c);
        assert_eq!(x.sample.aux[0], x.aux[0]);
    }
    let first = xs.first().unwrap().truth.phase_error_v;
    let last = xs.last().unwrap().truth.phase_error_v;
    assert!(last - first > 2.0, "{first} -> {last}");
}

#[test]
fn current_follows_its_reference_as_a_first_order_lag() {
    let s = quiet(
        r#"
[control]
current_tau_s = 0.002
[thermal]
magnet_c = 40
winding_c = 40
heatsink_c = 40
[[steps]]
speed_rpm = 1800
id_a = 0
iq_a = [0, 100]
hold_s = 0.05
"#,
    );
    let xs = run(&s);
    let t_step = 0.05;
    for x in xs.iter().filter(|x| x.t_s >= t_step) {
        let t = x.t_s - t_step;
        let expected = 100.0 * (1.0 - (-t / 0.002).exp());
        assert!((x.truth.iq_a - expected).abs() < 1e-6, "t={t}");
        assert!((x.truth.diq_dt_a_s - (100.0 - x.truth.iq_a) / 0.002).abs() < 1e-6);
        assert_eq!(x.sample.iq_ref_a, 100.0);
    }
    // During the lag eq. (1) has its Lq di/dt term: vq* departs from its final value.
    let just_after = xs.iter().find(|x| x.t_s >= t_step).unwrap();
    let settled = xs.last().unwrap();
    let jump = just_after.truth.vq_v - settled.truth.vq_v;
    assert!(jump > 5.0, "Lq di/dt = 0.3 mH × 50 kA/s = 15 V, got {jump}");
}

#[test]
fn sensors_add_the_configured_noise_and_quantise() {
    let s = Scenario::from_toml_str(
        r#"
sample_rate_hz = 10000
[sensors]
current_noise_a = 0.5
current_quantum_a = 0.1
temperature_quantum_c = 0.25
[thermal]
magnet_c = 40
winding_c = 40
heatsink_c = 40
[[steps]]
speed_rpm = 1800
id_a = -33.33
iq_a = 77.77
hold_s = 2
"#,
    )
    .unwrap();
    let xs = run(&s);
    let resid: Vec<f64> = xs.iter().map(|x| x.sample.iq_a - x.truth.iq_a).collect();
    let mean = resid.iter().sum::<f64>() / resid.len() as f64;
    let sd = (resid.iter().map(|r| (r - mean).powi(2)).sum::<f64>() / resid.len() as f64).sqrt();
    // Noise 0.5 A plus uniform quantisation 0.1/√12 A.
    let expected = (0.25f64 + 0.01 / 12.0).sqrt();
    assert!((sd - expected).abs() < 0.02, "sd {sd} vs {expected}");
    assert!(mean.abs() < 0.02, "unbiased: {mean}");
    for x in &xs {
        let q = x.sample.iq_a / 0.1;
        assert!((q - q.round()).abs() < 1e-6);
        let q = x.sample.t_magnet_c / 0.25;
        assert!((q - q.round()).abs() < 1e-9);
    }
}

#[test]
fn time_scale_speeds_up_the_thermal_clock() {
    let body = |scale: f64, hold: f64| {
        Scenario::from_toml_str(&format!(
            r#"
sample_rate_hz = 2000
[thermal]
time_scale = {scale}
coolant_c = 40
[[steps]]
speed_rpm = 3000
id_a = -60
iq_a = 150
hold_s = {hold}
"#
        ))
        .unwrap()
    };
    let slow: Vec<SimSample> = run(&body(1.0, 60.0));
    let fast: Vec<SimSample> = run(&body(20.0, 3.0));
    // 3 s at 20x is 60 s of heating.
    let a = slow.last().unwrap().truth;
    let b = fast.last().unwrap().truth;
    assert!(
        a.t_magnet_c > 42.0 && a.t_winding_c > 42.0,
        "it heats: {a:?}"
    );
    assert!(
        (a.t_magnet_c - b.t_magnet_c).abs() < 0.05,
        "{} vs {}",
        a.t_magnet_c,
        b.t_magnet_c
    );
    assert!((a.t_winding_c - b.t_winding_c).abs() < 0.05);
    assert!((a.t_heatsink_c - b.t_heatsink_c).abs() < 0.05);
}

#[test]
fn heat_up_reaches_the_analytic_steady_state_of_the_network() {
    // Long run at constant losses: the nodes settle where the heat balance is zero.
    let s = Scenario::from_toml_str(
        r#"
sample_rate_hz = 1000
[effects]
ra_winding = 0
[thermal]
time_scale = 100
coolant_c = 40
ambient_c = 25
[[steps]]
speed_rpm = 3000
id_a = 0
iq_a = 200
hold_s = 300
"#,
    )
    .unwrap();
    let th = s.thermal.clone();
    let (_, truth) = simulate_with_truth(&s).unwrap();
    let tw = *truth.t_winding_c.last().unwrap();
    let tm = *truth.t_magnet_c.last().unwrap();
    let p_cu = s.motor.ra_ohm * 200.0 * 200.0;
    let p_fe = th.stator_iron_loss_w;
    let p_rot = th.rotor_loss_w;
    let win = p_cu + p_fe
        - th.winding_coolant_w_per_k * (tw - 40.0)
        - th.winding_magnet_w_per_k * (tw - tm);
    let mag = p_rot + th.winding_magnet_w_per_k * (tw - tm)
        - th.magnet_coolant_w_per_k * (tm - 40.0)
        - th.magnet_ambient_w_per_k * (tm - 25.0);
    assert!(
        win.abs() < 1.0 && mag.abs() < 1.0,
        "balance {win} W, {mag} W at {tw}, {tm}"
    );
}
