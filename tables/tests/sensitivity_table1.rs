//! Reproduces the paper's Table 1 (sensitivity of eq. 3 at id = −40√3 A, iq = 60√3 A)
//! with `MotorParameters::PAPER_75KW`. What can and cannot be reproduced, and why, is
//! explained in the docs of `pmtemp_tables::sensitivity`.

use pmtemp_tables::{MotorParameters, sensitivity, sensitivity_at};

const SQRT3: f64 = 1.732_050_807_568_877_2;

/// (min⁻¹, ΔVq °C/V, Φn °C/%, β °C/%, Ld °C/%, Ra °C/%)
const TABLE1: [(f64, f64, f64, f64, f64, f64); 3] = [
    (1200.0, 28.45, 12.25, 2.58, -1.27, 0.235),
    (1800.0, 18.96, 11.04, 1.37, -1.26, 0.157),
    (2400.0, 14.20, 10.28, 0.61, -1.26, 0.118),
];

fn omega_e(rpm: f64, p: &MotorParameters) -> f64 {
    rpm * 2.0 * std::f64::consts::PI / 60.0 * p.pole_pairs as f64
}

fn rel(a: f64, b: f64) -> f64 {
    (a - b).abs() / b.abs()
}

#[test]
fn dvq_ld_and_ra_columns_are_reproduced() {
    let p = MotorParameters::PAPER_75KW;
    let (id, iq) = (-40.0 * SQRT3, 60.0 * SQRT3);
    for (rpm, dvq, _, _, ld, ra) in TABLE1 {
        let s = sensitivity(&p, omega_e(rpm, &p), id, iq);
        assert!(
            rel(s.c_per_v_dvq, dvq) < 0.005,
            "{rpm}: ΔVq {} vs {dvq}",
            s.c_per_v_dvq
        );
        assert!(
            rel(s.c_per_pct_ld, ld) < 0.015,
            "{rpm}: Ld {} vs {ld}",
            s.c_per_pct_ld
        );
        assert!(
            rel(s.c_per_pct_ra, ra) < 0.01,
            "{rpm}: Ra {} vs {ra}",
            s.c_per_pct_ra
        );
    }
}

#[test]
fn dvq_column_implies_one_flux_beta_product() {
    let p = MotorParameters::PAPER_75KW;
    let implied: Vec<f64> = TABLE1
        .iter()
        .map(|&(rpm, dvq, ..)| 1.0 / (dvq * omega_e(rpm, &p)))
        .collect();
    for k in &implied {
        assert!(rel(*k, 7.0e-5) < 0.002, "Φn|β| = {k}");
    }
    assert!(rel(p.flux_wb * -p.beta_per_k, 7.0e-5) < 0.001);
}

#[test]
fn flux_and_beta_columns_follow_from_one_implied_estimate_per_speed() {
    let p = MotorParameters::PAPER_75KW;
    let (id, iq) = (-40.0 * SQRT3, 60.0 * SQRT3);
    for (rpm, _, flux, beta, _, _) in TABLE1 {
        // At T̂ = T0 the β sensitivity vanishes and Φn's is −0.01/β for every speed;
        // Table 1 is not evaluated there.
        let at_t0 = sensitivity(&p, omega_e(rpm, &p), id, iq);
        assert_eq!(at_t0.c_per_pct_beta, 0.0);
        assert!(rel(at_t0.c_per_pct_flux, 9.67) < 0.002);
        // The β column fixes T̂ − T0 = −100 · (β column); the Φn column then follows
        // without further freedom.
        let t_hat = p.t0_c - 100.0 * beta;
        let s = sensitivity_at(&p, omega_e(rpm, &p), id, iq, t_hat);
        assert!((s.c_per_pct_beta - beta).abs() < 1e-9);
        assert!(
            (s.c_per_pct_flux - flux).abs() < 0.01,
            "{rpm}: Φn {} vs {flux}",
            s.c_per_pct_flux
        );
    }
}

#[test]
fn dvq_sensitivity_falls_as_one_over_speed() {
    let products: Vec<f64> = TABLE1.iter().map(|&(rpm, dvq, ..)| rpm * dvq).collect();
    let p = MotorParameters::PAPER_75KW;
    for (k, &(rpm, ..)) in TABLE1.iter().enumerate() {
        let ours = sensitivity(&p, omega_e(rpm, &p), -40.0 * SQRT3, 60.0 * SQRT3).c_per_v_dvq * rpm;
        assert!(rel(ours, products[k]) < 0.005);
    }
}
