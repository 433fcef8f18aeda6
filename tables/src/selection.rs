//! Combining the estimates of several voltage-error tables (paper, section 5.5).
//!
//! Each table k, calibrated at magnet temperature `Tcal_k`, gives its own eq. (3)
//! estimate `T_k`. A table is most accurate near its calibration temperature (Fig. 5),
//! so the paper (Fig. 6) takes the estimate with the smallest "own distance"
//! `e_k = |T_k − Tcal_k|`. That rule jumps when the argmin changes.
//!
//! [`blend`] is the continuous version of the same rule. With `e_min = min_k e_k`,
//!
//! `w_k = 1 − smoothstep((e_k − e_min) / width)`, `smoothstep(t) = 3t² − 2t³` on [0, 1],
//!
//! and the output is `Σ w_k T_k / Σ w_k`. The nearest table always has weight 1, so the
//! sum never vanishes; a table whose own distance exceeds the best by `width` or more
//! gets weight 0, so when one table is clearly nearest the blend *is* the paper's rule.
//! Every step is continuous in the `T_k` (min, abs, clamp and smoothstep are), the
//! weights are non-negative, and the output is a convex combination: it lies within
//! [min T_k, max T_k] and moves continuously when the nearest table changes.

use pmtemp_shared::MAX_TABLES;

/// Paper, Fig. 6: index and value of the estimate closest to its own calibration
/// temperature; ties go to the lower index. Uses the first `min(len)` entries;
/// returns `(0, NaN)` for none.
#[inline]
pub fn select_nearest(estimates_c: &[f64], calibration_temps_c: &[f64]) -> (usize, f64) {
    let n = estimates_c.len().min(calibration_temps_c.len());
    let (estimates_c, calibration_temps_c) = (&estimates_c[..n], &calibration_temps_c[..n]);
    let mut best = 0;
    let mut best_distance = f64::INFINITY;
    for k in 0..n {
        let distance = (estimates_c[k] - calibration_temps_c[k]).abs();
        if distance < best_distance {
            best_distance = distance;
            best = k;
        }
    }
    // If every distance was NaN, this is the first estimate, honestly NaN.
    (best, estimates_c.get(best).copied().unwrap_or(f64::NAN))
}

/// Result of [`blend`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Blend {
    /// The blended estimate.
    pub value_c: f64,
    /// Table with the largest weight (the nearest one).
    pub heaviest: usize,
    /// Normalised weights (sum 1) of the first `count` tables, 0 beyond.
    pub weights: [f64; MAX_TABLES],
}

fn smoothstep(t: f64) -> f64 {
    let t = t.clamp(0.0, 1.0);
    t * t * (3.0 - 2.0 * t)
}

/// Continuous blend of up to [`MAX_TABLES`] estimates (see the module docs).
/// `width_c` must be positive. With any NaN estimate the result is NaN.
#[inline]
pub fn blend(estimates_c: &[f64], calibration_temps_c: &[f64], width_c: f64) -> Blend {
    let count = estimates_c
        .len()
        .min(calibration_temps_c.len())
        .min(MAX_TABLES);
    let (estimates_c, calibration_temps_c) = (&estimates_c[..count], &calibration_temps_c[..count]);
    let mut distance = [0.0; MAX_TABLES];
    for k in 0..count {
        distance[k] = (estimates_c[k] - calibration_temps_c[k]).abs();
    }
    let (heaviest, _) = select_nearest(estimates_c, calibration_temps_c);
    let best = distance[heaviest];
    let inv_width = 1.0 / width_c;
    let mut weights = [0.0; MAX_TABLES];
    let mut sum_w = 0.0;
    let mut sum_wt = 0.0;
    for k in 0..count {
        let w = 1.0 - smoothstep((distance[k] - best) * inv_width);
        weights[k] = w;
        sum_w += w;
        sum_wt += w * estimates_c[k];
    }
    let inv_sum = 1.0 / sum_w;
    for w in weights.iter_mut().take(count) {
        *w *= inv_sum;
    }
    let value_c = if count == 0 {
        f64::NAN
    } else {
        sum_wt * inv_sum
    };
    Blend {
        value_c,
        heaviest,
        weights,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nearest_follows_fig6() {
        // True temperature 45 °C: the 30 °C table reads 44, the 70 °C table 52.
        assert_eq!(select_nearest(&[44.0, 52.0], &[30.0, 70.0]), (0, 44.0));
        // At 62 °C the 70 °C table is closer to its own temperature.
        assert_eq!(select_nearest(&[60.0, 63.0], &[30.0, 70.0]), (1, 63.0));
        assert_eq!(select_nearest(&[], &[]).0, 0);
    }

    #[test]
    fn blend_equals_nearest_when_clear_and_averages_at_a_tie() {
        // Own distances 6 and 18 °C: more than the 10 °C width apart.
        let b = blend(&[36.0, 52.0], &[30.0, 70.0], 10.0);
        assert_eq!(b.value_c, 36.0);
        assert_eq!(b.weights[..2], [1.0, 0.0]);
        let tie = blend(&[50.0, 50.0 + 1e-12], &[30.0, 70.0], 10.0);
        assert!((tie.weights[0] - 0.5).abs() < 1e-9);
        let single = blend(&[41.0], &[30.0], 10.0);
        assert_eq!(single.value_c, 41.0);
    }
}
