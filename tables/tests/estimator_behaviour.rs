//! Gating, filtering and bookkeeping of the estimator's voltage-model path on
//! constructed sample streams: fusion off, so the output is the low-pass itself
//! (`estimator_fusion.rs` tests the fused output).

mod common;

use common::{analytic_sample, one_table_model, two_table_model};
use pmtemp_shared::{InverterSample, MAX_TABLES, SelectionMode, channel, flags};
use pmtemp_tables::{CalibratedModel, ConfigError, Estimator, EstimatorConfig, sensitivity_at};

const DT_NS: u64 = 100_000; // 10 kHz

/// Feeds `count` copies of `s` at 10 kHz from `start_ns`; returns the last estimate.
fn run(
    est: &mut Estimator,
    s: &InverterSample,
    start_ns: u64,
    count: u64,
) -> pmtemp_shared::TemperatureEstimate {
    let mut last = Default::default();
    for k in 0..count {
        last = est.step(&InverterSample {
            timestamp_ns: start_ns + k * DT_NS,
            sequence: k,
            ..*s
        });
    }
    last
}

/// One table: these tests are about gating and filtering, not table selection.
fn model() -> CalibratedModel {
    one_table_model()
}

#[test]
fn settles_after_settle_time_of_valid_input() {
    let m = model();
    let config = EstimatorConfig {
        settle_time_s: 3.0,
        ..voltage_only()
    };
    let mut est = Estimator::new(m.clone(), config).unwrap();
    let s = analytic_sample(&m, 0, 900.0, -40.0, 35.0, 42.0);
    let first = est.step(&s);
    assert_eq!(first.flags, flags::SETTLING);
    assert_eq!(
        first.t_magnet_filtered_c, first.t_magnet_raw_c,
        "the first usable value initialises the filter"
    );
    // 2.9 s of input: still settling; 3.0 s: valid.
    let e = run(&mut est, &s, s.timestamp_ns + DT_NS, 29_000);
    assert_eq!(e.flags, flags::SETTLING);
    let e = run(&mut est, &s, s.timestamp_ns + 29_001 * DT_NS, 1_001);
    assert_eq!(e.flags, flags::VALID);
    assert!((e.t_magnet_filtered_c - 42.0).abs() < 1e-9);
    assert_eq!(e.drive_id, 3);
    assert_eq!(
        (e.sequence, e.publish_timestamp_ns),
        (0, 0),
        "left for the daemon"
    );
    assert_eq!(e.table_count, 1);
    assert!(
        e.t_magnet_per_table_c[1..MAX_TABLES]
            .iter()
            .all(|t| t.is_nan())
    );
}

/// No settling, and a 1 s filter so the numbers below are round.
fn quick() -> EstimatorConfig {
    EstimatorConfig {
        settle_time_s: 0.0,
        filter_time_constant_s: 1.0,
        ..voltage_only()
    }
}

/// The defaults without fusion.
fn voltage_only() -> EstimatorConfig {
    EstimatorConfig {
        fusion: false,
        ..EstimatorConfig::default()
    }
}

#[test]
fn filter_follows_a_temperature_step_with_its_time_constant() {
    let m = model();
    let mut est = Estimator::new(m.clone(), quick()).unwrap();
    // Past the growing-window start (τ/dt = 10 000 samples), the low-pass runs.
    run(
        &mut est,
        &analytic_sample(&m, 0, 900.0, -40.0, 35.0, 40.0),
        0,
        20_000,
    );
    // One time constant (1 s) after a step 40 -> 50 °C: 1 - 1/e of the way.
    let e = run(
        &mut est,
        &analytic_sample(&m, 0, 900.0, -40.0, 35.0, 50.0),
        20_000 * DT_NS,
        10_000,
    );
    let expected = 50.0 - 10.0 * (-1.0f64).exp();
    assert!(
        (e.t_magnet_filtered_c - expected).abs() < 0.01,
        "{} vs {expected}",
        e.t_magnet_filtered_c
    );
    assert!((e.t_magnet_raw_c - 50.0).abs() < 1e-9);
}

#[test]
fn dead_time_ripple_at_six_fe_is_averaged_out() {
    let m = model();
    let mut est = Estimator::new(m.clone(), quick()).unwrap();
    let omega = 300.0; // fe = 47.7 Hz, ripple at 286 Hz
    let s = analytic_sample(&m, 0, omega, -40.0, 35.0, 60.0);
    let mut min = f64::INFINITY;
    let mut max = f64::NEG_INFINITY;
    for k in 0..60_000u64 {
        let t_s = k as f64 * 1e-4;
        let ripple_v = 1.0 * (6.0 * omega * t_s).sin();
        let e = est.step(&InverterSample {
            timestamp_ns: k * DT_NS,
            vq_ref_v: s.vq_ref_v + ripple_v,
            ..s
        });
        if t_s > 5.0 {
            min = min.min(e.t_magnet_filtered_c);
            max = max.max(e.t_magnet_filtered_c);
            assert!(e.is_valid());
        }
    }
    // Raw ripple: ±1 V × 1/(Φn|β|ωe) ≈ ±45 °C; the 1 s filter leaves well under 0.1 °C.
    assert!(max - min < 0.1, "filtered ripple {min}..{max}");
    assert!(((max + min) / 2.0 - 60.0).abs() < 0.05);
}

#[test]
fn low_speed_is_gated_and_the_value_held() {
    let m = model();
    let mut est = Estimator::new(m.clone(), quick()).unwrap();
    let good = run(
        &mut est,
        &analytic_sample(&m, 0, 900.0, -40.0, 35.0, 55.0),
        0,
        100,
    );
    assert!(good.is_valid());
    let slow = analytic_sample(&m, 0, 150.0, -40.0, 35.0, 55.0);
    let e = est.step(&InverterSample {
        timestamp_ns: 100 * DT_NS,
        ..slow
    });
    // 900 -> 150 rad/s in one sample is also a speed transient.
    assert!(e.flags & flags::LOW_SPEED != 0 && !e.is_valid());
    assert!(e.t_magnet_raw_c.is_nan() && e.t_magnet_per_table_c[0].is_nan());
    assert_eq!(e.t_magnet_filtered_c, good.t_magnet_filtered_c);
    assert_eq!(e.parameter_set, good.parameter_set);
    let e = run(&mut est, &slow, 101 * DT_NS, 10_000);
    assert_eq!(e.flags, flags::LOW_SPEED);
    let zero = est.step(&InverterSample {
        timestamp_ns: 20_000 * DT_NS,
        omega_e_rad_s: 0.0,
        ..slow
    });
    assert_eq!(zero.flags & flags::LOW_SPEED, flags::LOW_SPEED);
    assert_eq!(zero.t_magnet_filtered_c, good.t_magnet_filtered_c);
}

#[test]
fn current_step_is_a_transient_for_the_hold_off() {
    let m = model();
    let mut est = Estimator::new(m.clone(), quick()).unwrap();
    let a = analytic_sample(&m, 0, 900.0, -40.0, 35.0, 55.0);
    let before = run(&mut est, &a, 0, 1000);
    assert!(before.is_valid());
    // Step to another current; during the transient vq* is far off (as it would be
    // while L di/dt acts), which must not reach the filter.
    let b = analytic_sample(&m, 0, 900.0, -80.0, 120.0, 55.0);
    let mut t = 1000 * DT_NS;
    let mut transient_s = 0.0;
    for k in 0..5000 {
        let wrong = InverterSample {
            timestamp_ns: t,
            vq_ref_v: b.vq_ref_v + if k < 50 { 20.0 } else { 0.0 },
            ..b
        };
        let e = est.step(&wrong);
        if e.flags & flags::TRANSIENT != 0 {
            transient_s += 1e-4;
            assert!(!e.is_valid());
            assert!(
                (e.t_magnet_filtered_c - 55.0).abs() < 1e-6,
                "transient leaked: {}",
                e.t_magnet_filtered_c
            );
        } else {
            assert!(e.is_valid());
        }
        t += DT_NS;
    }
    // The step's slew decays within a few slew-filter time constants, then the 20 ms
    // hold-off runs.
    assert!(
        (0.02..0.03).contains(&transient_s),
        "transient for {transient_s} s"
    );
}

#[test]
fn slow_ramps_are_steady_state() {
    let m = model();
    let mut est = Estimator::new(m.clone(), quick()).unwrap();
    // 100 A/s ramp of iq, far below the slew limit.
    for k in 0..20_000u64 {
        let iq = 20.0 + 100.0 * k as f64 * 1e-4;
        let s = analytic_sample(&m, 0, 900.0, -40.0, iq, 50.0);
        let e = est.step(&InverterSample {
            timestamp_ns: k * DT_NS,
            ..s
        });
        assert_eq!(e.flags & flags::TRANSIENT, 0, "at iq = {iq}");
    }
}

#[test]
fn timestamps_backwards_repeated_and_gaps() {
    let m = model();
    let mut est = Estimator::new(m.clone(), quick()).unwrap();
    let s = analytic_sample(&m, 0, 900.0, -40.0, 35.0, 55.0);
    let good = run(&mut est, &s, 1_000_000_000, 10);
    let last_ts = 1_000_000_000 + 9 * DT_NS;
    let repeated = est.step(&InverterSample {
        timestamp_ns: last_ts,
        ..s
    });
    assert_eq!(repeated.flags & flags::OUT_OF_ORDER, flags::OUT_OF_ORDER);
    assert!(!repeated.is_valid() && repeated.t_magnet_raw_c.is_nan());
    assert_eq!(repeated.t_magnet_filtered_c, good.t_magnet_filtered_c);
    // A repeat changes nothing: the next sample is valid.
    assert!(
        est.step(&InverterSample {
            timestamp_ns: last_ts + DT_NS,
            ..s
        })
        .is_valid()
    );
    // Backwards: out of order, then a hold-off from the new time base.
    let back = est.step(&InverterSample {
        timestamp_ns: 500_000_000,
        ..s
    });
    assert_eq!(back.flags & flags::OUT_OF_ORDER, flags::OUT_OF_ORDER);
    let next = est.step(&InverterSample {
        timestamp_ns: 500_000_000 + DT_NS,
        ..s
    });
    assert_eq!(
        next.flags & (flags::OUT_OF_ORDER | flags::TRANSIENT),
        flags::TRANSIENT
    );
    let later = run(&mut est, &s, 500_000_000 + 2 * DT_NS, 2500);
    assert!(later.is_valid());
    // A gap beyond max_sample_gap_s restarts the filter: settling again (default config).
    let mut est = Estimator::new(m.clone(), voltage_only()).unwrap();
    let settled = run(&mut est, &s, 0, 40_000);
    assert!(settled.is_valid());
    let after_gap = est.step(&InverterSample {
        timestamp_ns: 40_000 * DT_NS + 2_000_000_000,
        ..s
    });
    assert_eq!(after_gap.flags, flags::SETTLING);
}

#[test]
fn bad_input_does_not_restart_settling() {
    let m = model();
    let mut est = Estimator::new(m.clone(), voltage_only()).unwrap();
    let s = analytic_sample(&m, 0, 900.0, -40.0, 35.0, 55.0);
    assert!(run(&mut est, &s, 0, 40_000).is_valid());
    let bad = est.step(&InverterSample {
        timestamp_ns: 40_000 * DT_NS,
        vq_ref_v: f64::NAN,
        ..s
    });
    assert_eq!(bad.flags, flags::BAD_INPUT);
    assert!(
        est.step(&InverterSample {
            timestamp_ns: 40_001 * DT_NS,
            ..s
        })
        .is_valid()
    );
    // An implausible result (here: an absurd voltage reference within the voltage
    // limit). One such sample is ripple as far as the check can tell; held for
    // longer than the plausibility pre-filter's time constant it is refused.
    let mut absurd = Default::default();
    for k in 0..200 {
        absurd = est.step(&InverterSample {
            timestamp_ns: (40_002 + k) * DT_NS,
            vq_ref_v: s.vq_ref_v - 30.0,
            ..s
        });
    }
    assert!(absurd.flags & flags::BAD_INPUT != 0 && !absurd.is_valid());
    assert!(
        absurd.t_magnet_raw_c > 300.0,
        "raw kept for diagnosis: {}",
        absurd.t_magnet_raw_c
    );
}

#[test]
fn references_are_used_when_valid_and_the_thermocouple_never() {
    let m = model();
    let s = analytic_sample(&m, 0, 900.0, -40.0, 35.0, 55.0);
    // Measured currents off by a few ampere (ripple, offset): with CURRENT_REF the
    // estimate is exact, without it the measured currents are used and it is not.
    let noisy = InverterSample {
        id_a: s.id_a + 3.0,
        iq_a: s.iq_a - 2.0,
        ..s
    };
    let mut est = Estimator::new(m.clone(), quick()).unwrap();
    assert!((est.step(&noisy).t_magnet_raw_c - 55.0).abs() < 1e-9);
    est.reset();
    let without = est.step(&InverterSample {
        valid_mask: 0,
        ..noisy
    });
    assert!((without.t_magnet_raw_c - 55.0).abs() > 0.5);
    // The thermocouple channel has no influence at all.
    let mut a = Estimator::new(m.clone(), quick()).unwrap();
    let mut b = Estimator::new(m, quick()).unwrap();
    for k in 0..100u64 {
        let x = InverterSample {
            timestamp_ns: k * DT_NS,
            ..s
        };
        let y = InverterSample {
            t_magnet_c: 1000.0 + k as f64,
            valid_mask: x.valid_mask | channel::MAGNET,
            ..x
        };
        // Debug text: exact for f64, and NaN equals NaN there.
        assert_eq!(format!("{:?}", a.step(&x)), format!("{:?}", b.step(&y)));
    }
}

#[test]
fn out_of_range_is_flagged_and_valid_only_within_the_margin() {
    let m = two_table_model();
    let mut est = Estimator::new(m.clone(), quick()).unwrap();
    // Speed axis ends at 2800 rad/s; margin 100 rad/s.
    let near = analytic_sample(&m, 0, 2850.0, -40.0, 35.0, 55.0);
    let e = run(&mut est, &near, 0, 10);
    assert_eq!(e.flags, flags::VALID | flags::OUT_OF_RANGE);
    est.reset();
    let far = analytic_sample(&m, 0, 3000.0, -40.0, 35.0, 55.0);
    let e = run(&mut est, &far, 0, 10);
    assert_eq!(
        e.flags & (flags::VALID | flags::OUT_OF_RANGE),
        flags::OUT_OF_RANGE
    );
    assert!(e.t_magnet_raw_c.is_finite(), "still computed for diagnosis");
    // Currents: iq axis ends at 300 A, margin 30 A.
    est.reset();
    let e = run(
        &mut est,
        &analytic_sample(&m, 0, 900.0, -40.0, 320.0, 55.0),
        0,
        10,
    );
    assert_eq!(e.flags, flags::VALID | flags::OUT_OF_RANGE);
    est.reset();
    let e = run(
        &mut est,
        &analytic_sample(&m, 0, 900.0, -40.0, 340.0, 55.0),
        0,
        10,
    );
    assert!(!e.is_valid());
}

#[test]
fn blend_mode_moves_smoothly_through_the_table_switch() {
    let m = two_table_model();
    let config = EstimatorConfig {
        selection: SelectionMode::Blend,
        filter_time_constant_s: 0.0,
        settle_time_s: 0.0,
        ..voltage_only()
    };
    let mut blend = Estimator::new(m.clone(), config.clone()).unwrap();
    let mut nearest = Estimator::new(
        m.clone(),
        EstimatorConfig {
            selection: SelectionMode::Nearest,
            ..config
        },
    )
    .unwrap();
    let (mut last_b, mut last_n) = (f64::NAN, f64::NAN);
    let (mut step_b, mut step_n) = (0.0f64, 0.0f64);
    let mut switched = false;
    for k in 0..4000u64 {
        // The data follow table 0 while the temperature sweeps 30 -> 70 °C.
        let t = 30.0 + 40.0 * k as f64 / 4000.0;
        let s = InverterSample {
            timestamp_ns: k * DT_NS,
            ..analytic_sample(&m, 0, 753.98, -40.0, 35.0, t)
        };
        let (b, n) = (blend.step(&s), nearest.step(&s));
        assert_eq!(b.selection_mode, SelectionMode::Blend as u8);
        switched |= n.table_in_use == 1;
        if k > 0 {
            step_b = step_b.max((b.t_magnet_raw_c - last_b).abs());
            step_n = step_n.max((n.t_magnet_raw_c - last_n).abs());
        }
        (last_b, last_n) = (b.t_magnet_raw_c, n.t_magnet_raw_c);
        let (lo, hi) = (
            b.t_magnet_per_table_c[0].min(b.t_magnet_per_table_c[1]),
            b.t_magnet_per_table_c[0].max(b.t_magnet_per_table_c[1]),
        );
        assert!(b.t_magnet_raw_c >= lo - 1e-9 && b.t_magnet_raw_c <= hi + 1e-9);
    }
    assert!(
        switched,
        "the sweep must cross the nearest rule's switch point"
    );
    assert!(step_n > 1.0, "nearest jumps ({step_n} °C)");
    assert!(
        step_b < 0.2,
        "blend steps at most {step_b} °C per 0.01 °C of input"
    );
}

#[test]
fn uncertainty_is_the_sensitivity_times_the_model_sigmas() {
    let m = model();
    let mut est = Estimator::new(m.clone(), quick()).unwrap();
    let (omega, id, iq) = (753.98, -69.28, 103.92);
    let s = analytic_sample(&m, 0, omega, id, iq, 45.0);
    let e = run(&mut est, &s, 0, 10);
    let (set, p) = m.parameters.select(id, iq);
    let expected = sensitivity_at(p, omega, id, iq, 45.0)
        .combine(m.tables[0].sigma_v, &m.sigma_for_set(set as usize));
    assert!(
        (e.uncertainty_c - expected).abs() < 1e-9,
        "{} vs {expected}",
        e.uncertainty_c
    );
    // Paper, Table 1 at 1800 min⁻¹: Ld (5 % × ≈1.5 °C/%) and Φn (0.5 % × ≈10 °C/%)
    // dominate; ΔVq adds 19 °C/V × 0.05 V ≈ 1 °C.
    assert!(
        (8.0..13.0).contains(&e.uncertainty_c),
        "{}",
        e.uncertainty_c
    );
}

#[test]
fn config_is_validated_and_read_with_defaults() {
    let m = model();
    let bad = EstimatorConfig {
        min_speed_rad_s: 0.0,
        ..Default::default()
    };
    let err = Estimator::new(m.clone(), bad).unwrap_err();
    assert!(
        matches!(
            err,
            ConfigError::Setting {
                field: "min_speed_rad_s",
                ..
            }
        ),
        "{err}"
    );
    let bad = EstimatorConfig {
        filter_time_constant_s: f64::NAN,
        ..Default::default()
    };
    assert!(
        Estimator::new(m.clone(), bad)
            .unwrap_err()
            .to_string()
            .contains("filter_time_constant_s")
    );
    let mut broken = m.clone();
    broken.tables.clear();
    assert!(matches!(
        Estimator::new(broken, EstimatorConfig::default()),
        Err(ConfigError::Model(_))
    ));

    let partial: EstimatorConfig =
        serde_json::from_str(r#"{"min_speed_rad_s": 150.0, "selection": "Blend"}"#).unwrap();
    assert_eq!(partial.min_speed_rad_s, 150.0);
    assert_eq!(partial.selection, SelectionMode::Blend);
    assert_eq!(
        partial.filter_time_constant_s,
        EstimatorConfig::default().filter_time_constant_s
    );
    let unknown =
        serde_json::from_str::<EstimatorConfig>(r#"{"min_sped_rad_s": 150.0}"#).unwrap_err();
    assert!(unknown.to_string().contains("min_sped_rad_s"), "{unknown}");
    EstimatorConfig::default().validate().unwrap();
}
