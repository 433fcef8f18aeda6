//! Table selection: the nearest rule picks the argmin of Fig. 6; the blend stays within
//! the per-table estimates, is continuous (also where the nearest table changes) and
//! equals the nearest rule when one table is clearly nearest.

use pmtemp_shared::MAX_TABLES;
use pmtemp_tables::selection::{blend, select_nearest};
use proptest::prelude::*;

/// 1..=MAX_TABLES sorted calibration temperatures and an estimate per table.
fn tables() -> impl Strategy<Value = (Vec<f64>, Vec<f64>)> {
    (1..=MAX_TABLES).prop_flat_map(|n| {
        (
            prop::collection::vec(5.0f64..60.0, n).prop_map(|steps| {
                let mut t = -20.0;
                steps
                    .iter()
                    .map(|s| {
                        t += s;
                        t
                    })
                    .collect::<Vec<_>>()
            }),
            prop::collection::vec(-40.0f64..200.0, n),
        )
    })
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(2000))]

    #[test]
    fn nearest_is_the_argmin((temps, est) in tables()) {
        let (k, value) = select_nearest(&est, &temps);
        prop_assert_eq!(value, est[k]);
        let e = |i: usize| (est[i] - temps[i]).abs();
        for i in 0..est.len() {
            prop_assert!(e(k) <= e(i));
            if i < k {
                prop_assert!(e(i) > e(k), "ties go to the lower index");
            }
        }
    }

    #[test]
    fn blend_lies_within_the_estimates((temps, est) in tables(), width in 0.1f64..50.0) {
        let b = blend(&est, &temps, width);
        let lo = est.iter().cloned().fold(f64::INFINITY, f64::min);
        let hi = est.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
        prop_assert!(b.value_c >= lo - 1e-9 && b.value_c <= hi + 1e-9, "{} not in [{lo}, {hi}]", b.value_c);
        let sum: f64 = b.weights.iter().sum();
        prop_assert!((sum - 1.0).abs() < 1e-12);
        prop_assert!(b.weights.iter().all(|&w| (0.0..=1.0).contains(&w)));
        prop_assert!(b.weights[est.len()..].iter().all(|&w| w == 0.0));
        prop_assert_eq!(b.heaviest, select_nearest(&est, &temps).0);
    }

    #[test]
    fn blend_is_continuous(
        (temps, est) in tables(),
        width in 0.5f64..50.0,
        delta in prop::collection::vec(-1e-4f64..1e-4, MAX_TABLES),
    ) {
        let moved: Vec<f64> = est.iter().zip(&delta).map(|(t, d)| t + d).collect();
        let a = blend(&est, &temps, width).value_c;
        let b = blend(&moved, &temps, width).value_c;
        // |∂out/∂T_j| <= 1 + N · range · 3/width (the weights' slope is at most
        // 1.5/width per own distance, two distances each, and their sum is >= 1).
        let n = est.len() as f64;
        let range = est.iter().chain(&moved).cloned().fold(f64::NEG_INFINITY, f64::max)
            - est.iter().chain(&moved).cloned().fold(f64::INFINITY, f64::min);
        let step = delta.iter().take(est.len()).map(|d| d.abs()).fold(0.0, f64::max);
        let bound = step * n * (1.0 + n * range * 3.0 / width);
        prop_assert!((a - b).abs() <= bound + 1e-9, "|{a} - {b}| = {} > {bound}", (a - b).abs());
    }

    #[test]
    fn blend_is_nearest_when_one_table_is_clearly_nearest((temps, est) in tables(), width in 0.1f64..20.0) {
        let e: Vec<f64> = est.iter().zip(&temps).map(|(t, c)| (t - c).abs()).collect();
        let (k, value) = select_nearest(&est, &temps);
        let clear = e.iter().enumerate().all(|(i, &ei)| i == k || ei >= e[k] + width);
        if clear {
            prop_assert_eq!(blend(&est, &temps, width).value_c, value);
        }
    }
}

/// Sweeping a temperature across the point where the nearest table changes: the
/// nearest rule jumps, the blend moves in small steps.
#[test]
fn blend_does_not_jump_where_nearest_switches() {
    let temps = [30.0, 70.0];
    // Table 0 reads 6 °C high, table 1 reads 4 °C low, as the true temperature rises.
    let per_table = |t: f64| [t + 6.0, t - 4.0];
    let mut max_step_nearest = 0.0f64;
    let mut max_step_blend = 0.0f64;
    let (mut last_n, mut last_b) = (f64::NAN, f64::NAN);
    let step_c = 0.01;
    let mut t = 30.0;
    while t <= 70.0 {
        let est = per_table(t);
        let n = select_nearest(&est, &temps).1;
        let b = blend(&est, &temps, 10.0).value_c;
        if !last_n.is_nan() {
            max_step_nearest = max_step_nearest.max((n - last_n).abs());
            max_step_blend = max_step_blend.max((b - last_b).abs());
        }
        (last_n, last_b) = (n, b);
        t += step_c;
    }
    assert!(
        max_step_nearest > 9.0,
        "the paper's rule jumps by the tables' disagreement ({max_step_nearest})"
    );
    assert!(
        max_step_blend < 0.05,
        "blend step {max_step_blend} for a {step_c} °C input step"
    );
}
