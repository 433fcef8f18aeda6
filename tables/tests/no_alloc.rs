//! `Estimator::step` never touches the heap: a counting global allocator sees no
//! allocation, reallocation or deallocation during 10 000 steps that go through every
//! path (valid, settling, transient, low speed, out of range, bad input, out of order,
//! gap, both selection modes).

mod common;
mod counting_alloc;

use common::{analytic_sample, two_table_model};
use pmtemp_shared::{InverterSample, SelectionMode};
use pmtemp_tables::{Estimator, EstimatorConfig};

#[test]
fn ten_thousand_steps_allocate_nothing() {
    let model = two_table_model();
    // Every sample prepared before counting starts.
    let base = analytic_sample(&model, 0, 900.0, -40.0, 35.0, 50.0);
    let mut samples = Vec::with_capacity(10_000);
    let mut ts = 1_000_000_000u64;
    for k in 0..10_000u64 {
        ts += 100_000;
        let mut s = InverterSample {
            timestamp_ns: ts,
            sequence: k,
            ..base
        };
        match k % 1000 {
            100 => s.iq_ref_a += 80.0,            // transient
            200 => s.omega_e_rad_s = 50.0,        // low speed
            300 => s.omega_e_rad_s = 3500.0,      // far out of range
            400 => s.vq_ref_v = f64::NAN,         // bad input
            500 => s.timestamp_ns -= 5_000_000,   // out of order
            600 => s.timestamp_ns = ts - 100_000, // repeated
            700 => {
                ts += 2_000_000_000; // gap
                s.timestamp_ns = ts;
            }
            800 => s.iq_ref_a = f64::INFINITY,
            _ => {}
        }
        samples.push(s);
    }
    // Settles within the 0.1 s between disturbances.
    let config = EstimatorConfig {
        settle_time_s: 0.02,
        // This model's sigmas are large on purpose; validity is not what is tested.
        max_valid_uncertainty_c: 50.0,
        ..EstimatorConfig::default()
    };
    let mut estimators = [
        Estimator::new(model.clone(), config.clone()).unwrap(),
        Estimator::new(
            model,
            EstimatorConfig {
                selection: SelectionMode::Blend,
                ..config
            },
        )
        .unwrap(),
    ];
    let mut checksum = 0.0;
    let mut valid = 0usize;

    let heap_calls = counting_alloc::heap_calls_during(|| {
        for est in &mut estimators {
            for s in &samples {
                let e = est.step(s);
                valid += e.is_valid() as usize;
                if e.t_magnet_filtered_c.is_finite() {
                    checksum += e.t_magnet_filtered_c;
                }
            }
            est.reset();
        }
    });

    assert_eq!(heap_calls, 0, "heap calls during 20 000 steps");
    assert!(checksum.is_finite() && checksum > 0.0);
    assert!(valid > 0, "the stream includes valid estimates");
}
