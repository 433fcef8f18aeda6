//! The estimator never panics, and never marks an estimate valid that came from
//! non-finite or implausible input, whatever the bit patterns of the sample.

mod common;

use common::{analytic_sample, two_table_model};
use pmtemp_shared::{InverterSample, SelectionMode, channel, flags};
use pmtemp_tables::{Estimator, EstimatorConfig};
use proptest::prelude::*;

fn any_sample() -> impl Strategy<Value = InverterSample> {
    (
        any::<u32>(),
        any::<u64>(),
        any::<u64>(),
        prop::array::uniform8(any::<u64>().prop_map(f64::from_bits)),
        prop::array::uniform8(any::<u64>().prop_map(f64::from_bits)),
    )
        .prop_map(|(mask, sequence, ts, a, b)| InverterSample {
            drive_id: 1,
            valid_mask: mask,
            sequence,
            timestamp_ns: ts,
            id_a: a[0],
            iq_a: a[1],
            id_ref_a: a[2],
            iq_ref_a: a[3],
            vd_ref_v: a[4],
            vq_ref_v: a[5],
            omega_e_rad_s: a[6],
            theta_e_rad: a[7],
            vdc_v: b[0],
            t_magnet_c: b[1],
            t_winding_c: b[2],
            t_coolant_c: b[3],
            aux: [b[4], b[5], b[6], b[7]],
        })
}

/// A plausible steady sample, then one field replaced by a special value.
/// (good, poisoned, field index, special value).
fn poisoned_sample() -> impl Strategy<Value = (InverterSample, InverterSample, usize, f64)> {
    let special = prop_oneof![
        Just(f64::NAN),
        Just(f64::INFINITY),
        Just(f64::NEG_INFINITY),
        Just(f64::MAX),
        Just(-f64::MAX),
        Just(1e300),
        // Any non-finite bit pattern: all exponent bits set, any sign and mantissa.
        any::<u64>().prop_map(|x| f64::from_bits(x | 0x7ff0_0000_0000_0000)),
    ];
    (
        200.0f64..2800.0,
        -250.0f64..10.0,
        -250.0f64..250.0,
        0.0f64..120.0,
        0usize..7,
        special,
    )
        .prop_map(|(omega, id, iq, t, field, value)| {
            let model = two_table_model();
            let good = analytic_sample(&model, 0, omega, id, iq, t);
            let mut s = good;
            match field {
                0 => s.id_a = value,
                1 => s.iq_a = value,
                2 => s.id_ref_a = value,
                3 => s.iq_ref_a = value,
                4 => s.vd_ref_v = value,
                5 => s.vq_ref_v = value,
                _ => s.omega_e_rad_s = value,
            }
            (good, s, field, value)
        })
}

fn estimators() -> Vec<Estimator> {
    let model = two_table_model();
    // Valid from the first sample: the voltage model alone, no filter.
    let quick = EstimatorConfig {
        settle_time_s: 0.0,
        filter_time_constant_s: 0.0,
        fusion: false,
        ..EstimatorConfig::default()
    };
    vec![
        Estimator::new(model.clone(), EstimatorConfig::default()).unwrap(),
        Estimator::new(model.clone(), quick.clone()).unwrap(),
        Estimator::new(
            model,
            EstimatorConfig {
                selection: SelectionMode::Blend,
                ..quick
            },
        )
        .unwrap(),
    ]
}

fn used_inputs_finite(s: &InverterSample) -> bool {
    let refs = !s.has(channel::CURRENT_REF) || (s.id_ref_a.is_finite() && s.iq_ref_a.is_finite());
    refs && [s.id_a, s.iq_a, s.vd_ref_v, s.vq_ref_v, s.omega_e_rad_s]
        .iter()
        .all(|x| x.is_finite())
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(300))]

    /// Arbitrary bit patterns in every field, in arbitrary order.
    #[test]
    fn never_panics_and_never_validates_non_finite_input(samples in prop::collection::vec(any_sample(), 1..40)) {
        for mut est in estimators() {
            for s in &samples {
                let e = est.step(s);
                if !used_inputs_finite(s) {
                    prop_assert!(!e.is_valid(), "valid from {s:?}");
                }
                if e.is_valid() {
                    prop_assert!(e.t_magnet_filtered_c.is_finite() && e.t_magnet_raw_c.is_finite());
                    prop_assert!(e.uncertainty_c.is_finite());
                }
                prop_assert!(!e.t_magnet_filtered_c.is_infinite());
                prop_assert_eq!(e.flags & flags::STALE_INPUT, 0);
            }
        }
    }

    /// A good stream with one poisoned sample: refused as BAD_INPUT, the filtered value
    /// held, and the stream valid again right after.
    #[test]
    fn poisoned_sample_is_refused_and_held((good, bad, field, value) in poisoned_sample()) {
        for mut est in estimators() {
            let mut s = good;
            for k in 0..5u64 {
                s.timestamp_ns = 1_000_000_000 + k * 100_000;
                est.step(&s);
            }
            let before = est.step(&InverterSample { timestamp_ns: s.timestamp_ns + 100_000, ..s });
            let e = est.step(&InverterSample { timestamp_ns: s.timestamp_ns + 200_000, ..bad });
            prop_assert!(!e.is_valid(), "field {field} = {value}");
            prop_assert!(e.flags & flags::BAD_INPUT != 0);
            prop_assert!(e.t_magnet_raw_c.is_nan());
            prop_assert_eq!(e.t_magnet_filtered_c.to_bits(), before.t_magnet_filtered_c.to_bits());
            let after = est.step(&InverterSample { timestamp_ns: s.timestamp_ns + 300_000, ..s });
            prop_assert_eq!(after.flags & flags::BAD_INPUT, 0);
            prop_assert_eq!(after.is_valid(), before.is_valid());
        }
    }

    /// Zero, repeated or backwards timestamps never produce a valid estimate.
    #[test]
    fn non_increasing_timestamps_are_out_of_order(back_ns in 0u64..10_000_000_000) {
        let model = two_table_model();
        let mut est = estimators().remove(1);
        let s = analytic_sample(&model, 0, 900.0, -40.0, 35.0, 50.0);
        let first = est.step(&InverterSample { timestamp_ns: 20_000_000_000, ..s });
        prop_assert!(first.is_valid());
        let e = est.step(&InverterSample { timestamp_ns: 20_000_000_000 - back_ns, ..s });
        prop_assert!(e.flags & flags::OUT_OF_ORDER != 0);
        prop_assert!(!e.is_valid());
        prop_assert_eq!(e.t_magnet_filtered_c, first.t_magnet_filtered_c);
    }
}
