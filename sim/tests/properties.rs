//! Properties of the inverter error and the transforms over random operating points.

use pmtemp_sim::plant::{PhaseError, abc_to_dq, dq_to_abc};
use proptest::prelude::*;

/// Knee currents from `min_knee_a`; 0 is a hard sign.
fn model_with_knee(min_knee_a: f64) -> impl Strategy<Value = PhaseError> {
    (0.0..10.0f64, 0.0..0.01f64, min_knee_a..20.0f64).prop_map(|(amplitude_v, slope_ohm, knee)| {
        PhaseError {
            amplitude_v,
            slope_ohm,
            knee_current_a: knee,
        }
    })
}

proptest! {
    #[test]
    fn dq_error_is_odd_in_current_and_bounded_by_the_phase_errors(
        pe in model_with_knee(0.0),
        theta in -10.0..10.0f64,
        id in -400.0..400.0f64,
        iq in -400.0..400.0f64,
    ) {
        let [d, q] = pe.dq_v(theta, id, iq);
        let [dn, qn] = pe.dq_v(theta, -id, -iq);
        prop_assert!((d + dn).abs() < 1e-9 && (q + qn).abs() < 1e-9);
        // Park rows are orthonormal: the dq error is no longer than the phase error vector.
        let phases = dq_to_abc(theta, [id, iq]).map(|i| pe.phase_v(i));
        let norm = phases.iter().map(|v| v * v).sum::<f64>().sqrt();
        prop_assert!((d * d + q * q).sqrt() <= norm + 1e-9);
        // And it is that vector's projection.
        let [pd, pq] = abc_to_dq(theta, phases);
        prop_assert!((pd - d).abs() < 1e-9 && (pq - q).abs() < 1e-9);
    }

    #[test]
    fn period_mean_error_points_along_the_current(
        // A sharp knee makes the brute-force average itself coarse; 1 A is sharp enough.
        pe in model_with_knee(1.0),
        id in -300.0..300.0f64,
        iq in -300.0..300.0f64,
    ) {
        // Averaged over a period the ripple vanishes and what is left is aligned with the
        // current vector (the error opposes the current, whatever its phase).
        prop_assume!(id.hypot(iq) > 1.0);
        let [d, q] = pe.mean_dq_v(id, iq, 1200);
        let cross = d * iq - q * id;
        prop_assert!(cross.abs() <= 1e-3 * (d.hypot(q) * id.hypot(iq)).max(1e-9));
        prop_assert!(d * id + q * iq >= 0.0);
    }
}
