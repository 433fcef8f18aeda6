//! Flags at current steps: a transient's implausible raw estimate is `TRANSIENT`, not
//! `BAD_INPUT`; a sample that is bad by itself stays `BAD_INPUT`, transient or not.

mod common;

use common::{analytic_sample, one_table_model};
use pmtemp_shared::{InverterSample, TemperatureEstimate, flags};
use pmtemp_tables::{Estimator, EstimatorConfig};

const DT_NS: u64 = 50_000; // 20 kHz, the demo's rate

/// The voltage-model path: its filter must not see a transient.
fn config() -> EstimatorConfig {
    EstimatorConfig {
        settle_time_s: 0.0,
        fusion: false,
        ..EstimatorConfig::default()
    }
}

/// Feeds `count` copies of `s` at 20 kHz from `start_ns`; returns the last estimate.
fn run(est: &mut Estimator, s: &InverterSample, start_ns: u64, count: u64) -> TemperatureEstimate {
    let mut last = TemperatureEstimate::default();
    for k in 0..count {
        last = est.step(&InverterSample {
            timestamp_ns: start_ns + k * DT_NS,
            ..*s
        });
    }
    last
}

/// A current step whose first samples carry the voltage kick of L·di/dt (`kick_v` on vq*
/// for `kick_samples`), as the simulated drive's current controller produces it. Returns
/// every estimate from the step on, and the time after the last one.
fn step_with_kick(
    est: &mut Estimator,
    to: &InverterSample,
    start_ns: u64,
    kick_v: f64,
    kick_samples: u64,
    count: u64,
) -> (Vec<TemperatureEstimate>, u64) {
    let mut out = Vec::new();
    let mut t = start_ns;
    for k in 0..count {
        let s = InverterSample {
            timestamp_ns: t,
            vq_ref_v: to.vq_ref_v + if k < kick_samples { kick_v } else { 0.0 },
            ..*to
        };
        out.push(est.step(&s));
        t += DT_NS;
    }
    (out, t)
}

#[test]
fn implausible_raw_estimate_during_a_current_step_is_transient_not_bad_input() {
    let m = one_table_model();
    let cfg = config();
    let mut est = Estimator::new(m.clone(), cfg.clone()).unwrap();
    let a = analytic_sample(&m, 0, 900.0, -40.0, 35.0, 55.0);
    let before = run(&mut est, &a, 0, 4000);
    assert!(before.is_valid(), "flags {:#x}", before.flags);

    // Up and down: the kick drives the raw estimate below the lower and above the upper
    // plausibility limit.
    let b = analytic_sample(&m, 0, 900.0, -80.0, 120.0, 55.0);
    let mut t = 4000 * DT_NS;
    for (to, kick_v) in [(b, 40.0), (a, -40.0)] {
        let (estimates, t_end) = step_with_kick(&mut est, &to, t, kick_v, 40, 20_000);
        t = t_end;
        let mut implausible = 0;
        let mut transient = 0;
        for (k, e) in estimates.iter().enumerate() {
            let raw = e.t_magnet_raw_c;
            assert!(raw.is_finite(), "sample {k}: raw kept for diagnosis");
            assert_eq!(
                e.flags & flags::BAD_INPUT,
                0,
                "sample {k} of the step (kick {kick_v} V, raw {raw:.1} °C, flags {:#x}): \
                 a transient is not bad input",
                e.flags
            );
            if !(cfg.min_plausible_temp_c..=cfg.max_plausible_temp_c).contains(&raw) {
                implausible += 1;
                assert!(
                    e.flags & flags::TRANSIENT != 0,
                    "sample {k}: {:#x}",
                    e.flags
                );
            }
            if e.flags & flags::TRANSIENT != 0 {
                transient += 1;
                assert!(!e.is_valid());
                assert!(
                    (e.t_magnet_filtered_c - 55.0).abs() < 1e-6,
                    "sample {k}: transient reached the filter: {}",
                    e.t_magnet_filtered_c
                );
            }
        }
        // The case this test is about really happened, on the expected side.
        assert!(implausible >= 10, "only {implausible} implausible samples");
        let first_raw = estimates[0].t_magnet_raw_c;
        assert!(
            !(cfg.min_plausible_temp_c..=cfg.max_plausible_temp_c).contains(&first_raw),
            "raw {first_raw}"
        );
        assert!(transient > implausible);
        let last = estimates.last().unwrap();
        assert!(last.is_valid(), "valid again after the hold-off");
        assert!((last.t_magnet_filtered_c - 55.0).abs() < 1e-6);
    }
}

#[test]
fn bad_samples_stay_bad_input_with_or_without_a_transient() {
    let m = one_table_model();
    let mut est = Estimator::new(m.clone(), config()).unwrap();
    let a = analytic_sample(&m, 0, 900.0, -40.0, 35.0, 55.0);
    let b = analytic_sample(&m, 0, 900.0, -80.0, 120.0, 55.0);
    assert!(run(&mut est, &a, 0, 4000).is_valid());

    // Inside a transient: a sample that fails the input checks is still BAD_INPUT.
    let t = 4000 * DT_NS;
    let (step, mut t) = step_with_kick(&mut est, &b, t, 0.0, 0, 10);
    assert!(step.iter().all(|e| e.flags & flags::TRANSIENT != 0));
    let nan = est.step(&InverterSample {
        timestamp_ns: t,
        vq_ref_v: f64::NAN,
        ..b
    });
    assert!(nan.flags & flags::BAD_INPUT != 0, "flags {:#x}", nan.flags);
    t += DT_NS;

    // Steady again (past the hold-off): an implausible raw estimate with steady currents
    // is a bad sample, no transient explains it. One raw sample cannot tell a bad sample
    // from the dead-time ripple, so the check judges the pre-filtered value: a kick held
    // for a few pre-filter time constants is refused, and stays refused while it lasts.
    let settled = run(&mut est, &b, t, 20_000);
    assert!(settled.is_valid());
    t += 20_000 * DT_NS;
    let tau_ns = (config().plausibility_filter_time_constant_s * 1e9) as u64;
    for kick_v in [40.0, -40.0] {
        let mut refused_after_ns = None;
        for k in 0..(10 * tau_ns / DT_NS) {
            let e = est.step(&InverterSample {
                timestamp_ns: t,
                vq_ref_v: b.vq_ref_v + kick_v,
                ..b
            });
            t += DT_NS;
            assert_eq!(e.flags & flags::TRANSIENT, 0);
            if e.flags & flags::BAD_INPUT != 0 {
                assert!(!e.is_valid());
                refused_after_ns.get_or_insert(k * DT_NS);
            } else {
                assert!(refused_after_ns.is_none(), "kick {kick_v} V accepted again");
            }
        }
        let after = refused_after_ns.expect("a held implausible kick is refused");
        assert!(
            after <= 2 * tau_ns,
            "kick {kick_v} V refused after {after} ns"
        );
        // Back to normal: accepted again once the pre-filter has left the kick behind.
        let back = run(&mut est, &b, t, 20_000);
        assert!(back.is_valid());
        t += 20_000 * DT_NS;
    }
}
