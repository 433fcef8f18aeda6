//! Least squares and the statistics that judge a candidate: ordinary least squares on
//! a subset of rows (a training split), coefficient standard errors, and the F test of
//! nested models (with the regularised incomplete beta function for its p-value).

use nalgebra::{DMatrix, DVector};

/// A least-squares fit `y ≈ Σ_j b_j x_j`.
#[derive(Debug, Clone, PartialEq)]
pub struct LsqFit {
    pub coefficients: Vec<f64>,
    /// One-sigma standard error of each coefficient (residual variance × (XᵀX)⁻¹).
    pub std_errors: Vec<f64>,
    /// Sum of squared residuals over the fitted rows.
    pub ss_residual: f64,
    /// Rows fitted.
    pub rows: usize,
}

impl LsqFit {
    /// Coefficient over its standard error (∞ for an exact fit).
    pub fn t_stat(&self, j: usize) -> f64 {
        let se = self.std_errors[j];
        if se > 0.0 {
            self.coefficients[j] / se
        } else if self.coefficients[j] == 0.0 {
            0.0
        } else {
            f64::INFINITY
        }
    }

    /// Prediction at `row` of `columns`.
    pub fn predict(&self, columns: &[Vec<f64>], row: usize) -> f64 {
        columns
            .iter()
            .zip(&self.coefficients)
            .map(|(c, b)| c[row] * b)
            .sum()
    }
}

/// Least squares of `y` on `columns` over `rows` (indices into both). `None` when
/// there are not more rows than columns, or the columns are (numerically) collinear
/// on those rows: such a candidate cannot be identified from the data.
pub fn lsq(columns: &[Vec<f64>], y: &[f64], rows: &[usize]) -> Option<LsqFit> {
    let p = columns.len();
    let n = rows.len();
    if p == 0 || n <= p {
        return None;
    }
    // Columns scaled to unit RMS, so that the rank test does not depend on units.
    let mut scale = vec![0.0; p];
    for (j, c) in columns.iter().enumerate() {
        let ss: f64 = rows.iter().map(|&i| c[i] * c[i]).sum();
        let rms = (ss / n as f64).sqrt();
        if !(rms > 0.0 && rms.is_finite()) {
            return None;
        }
        scale[j] = rms;
    }
    let x = DMatrix::from_fn(n, p, |r, j| columns[j][rows[r]] / scale[j]);
    let b = DVector::from_fn(n, |r, _| y[rows[r]]);
    let svd = x.clone().svd(true, true);
    let s = &svd.singular_values;
    let s_max = s.iter().cloned().fold(0.0, f64::max);
    let s_min = s.iter().cloned().fold(f64::INFINITY, f64::min);
    // Condition number limit: beyond it the coefficients say nothing.
    if !(s_min > s_max * 1e-8) {
        return None;
    }
    let solved = svd.solve(&b, 0.0).ok()?;
    let residual = &b - &x * &solved;
    let ss_residual = residual.norm_squared();
    let dof = (n - p) as f64;
    let sigma2 = ss_residual / dof;
    // (XᵀX)⁻¹ = V Σ⁻² Vᵀ.
    let v_t = svd.v_t.as_ref()?;
    let mut std_errors = vec![0.0; p];
    for (j, se) in std_errors.iter_mut().enumerate() {
        let var: f64 = (0..p).map(|k| (v_t[(k, j)] / s[k]).powi(2)).sum();
        *se = (sigma2 * var).sqrt() / scale[j];
    }
    let coefficients: Vec<f64> = (0..p).map(|j| solved[j] / scale[j]).collect();
    if coefficients.iter().any(|c| !c.is_finite()) {
        return None;
    }
    Some(LsqFit {
        coefficients,
        std_errors,
        ss_residual,
        rows: n,
    })
}

/// p-value of the F test that `extra` added parameters reduce the residual sum of
/// squares from `ss_reduced` to `ss_full` by more than chance, with `dof_full` residual
/// degrees of freedom of the full model. 1 when nothing was gained.
pub fn f_test_p(ss_reduced: f64, ss_full: f64, extra: usize, dof_full: usize) -> f64 {
    if extra == 0 || dof_full == 0 || !(ss_reduced > ss_full) {
        return 1.0;
    }
    if ss_full <= 0.0 {
        return 0.0;
    }
    let d1 = extra as f64;
    let d2 = dof_full as f64;
    let f = ((ss_reduced - ss_full) / d1) / (ss_full / d2);
    // P(F > f) = I_{d2/(d2 + d1 f)}(d2/2, d1/2).
    regularized_beta(d2 / (d2 + d1 * f), 0.5 * d2, 0.5 * d1)
}

/// ln Γ(x) for x > 0 (Lanczos, g = 7, 9 terms; |error| < 1e-13 here).
fn ln_gamma(x: f64) -> f64 {
    const G: f64 = 7.0;
    const C: [f64; 9] = [
        0.999_999_999_999_809_9,
        676.520_368_121_885_1,
        -1_259.139_216_722_402_8,
        771.323_428_777_653_1,
        -176.615_029_162_140_6,
        12.507_343_278_686_905,
        -0.138_571_095_265_720_12,
        9.984_369_578_019_572e-6,
        1.505_632_735_149_311_6e-7,
    ];
    if x < 0.5 {
        // Reflection keeps the series in its accurate range.
        let pi = std::f64::consts::PI;
        return (pi / (pi * x).sin()).ln() - ln_gamma(1.0 - x);
    }
    let x = x - 1.0;
    let mut a = C[0];
    let t = x + G + 0.5;
    for (k, c) in C.iter().enumerate().skip(1) {
        a += c / (x + k as f64);
    }
    0.5 * (2.0 * std::f64::consts::PI).ln() + (x + 0.5) * t.ln() - t + a.ln()
}

/// Regularised incomplete beta function I_x(a, b), by its continued fraction
/// (modified Lentz), using the symmetry I_x(a,b) = 1 − I_{1−x}(b,a) for convergence.
pub fn regularized_beta(x: f64, a: f64, b: f64) -> f64 {
    if !(x > 0.0) {
        return 0.0;
    }
    if x >= 1.0 {
        return 1.0;
    }
    let ln_front = ln_gamma(a + b) - ln_gamma(a) - ln_gamma(b) + a * x.ln() + b * (1.0 - x).ln();
    if x > (a + 1.0) / (a + b + 2.0) {
        return 1.0 - regularized_beta(1.0 - x, b, a);
    }
    const TINY: f64 = 1e-300;
    let mut c = 1.0;
    let mut d = 1.0 - (a + b) * x / (a + 1.0);
    if d.abs() < TINY {
        d = TINY;
    }
    d = 1.0 / d;
    let mut h = d;
    for m in 1..=300 {
        let m = m as f64;
        let m2 = 2.0 * m;
        let aa = m * (b - m) * x / ((a + m2 - 1.0) * (a + m2));
        d = 1.0 + aa * d;
        if d.abs() < TINY {
            d = TINY;
        }
        c = 1.0 + aa / c;
        if c.abs() < TINY {
            c = TINY;
        }
        d = 1.0 / d;
        h *= d * c;
        let aa = -(a + m) * (a + b + m) * x / ((a + m2) * (a + m2 + 1.0));
        d = 1.0 + aa * d;
        if d.abs() < TINY {
            d = TINY;
        }
        c = 1.0 + aa / c;
        if c.abs() < TINY {
            c = TINY;
        }
        d = 1.0 / d;
        let delta = d * c;
        h *= delta;
        if (delta - 1.0).abs() < 1e-15 {
            break;
        }
    }
    (ln_front.exp() * h / a).clamp(0.0, 1.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn recovers_coefficients_and_their_errors() {
        let n = 200;
        let x1: Vec<f64> = (0..n).map(|i| i as f64 * 0.1).collect();
        let x2: Vec<f64> = (0..n).map(|i| ((i * 7) % 13) as f64 - 6.0).collect();
        // Deterministic "noise" of RMS ≈ 0.29.
        let noise: Vec<f64> = (0..n)
            .map(|i| ((i * 37) % 11) as f64 / 10.0 - 0.5)
            .collect();
        let y: Vec<f64> = (0..n)
            .map(|i| 2.0 * x1[i] - 0.5 * x2[i] + noise[i])
            .collect();
        let rows: Vec<usize> = (0..n).collect();
        let fit = lsq(&[x1.clone(), x2.clone()], &y, &rows).unwrap();
        assert!(
            (fit.coefficients[0] - 2.0).abs() < 0.01,
            "{:?}",
            fit.coefficients
        );
        assert!((fit.coefficients[1] + 0.5).abs() < 0.02);
        assert!(fit.std_errors[0] > 0.0 && fit.std_errors[0] < 0.01);
        assert!(fit.t_stat(0) > 100.0);
        // Collinear columns are refused, as are too few rows.
        let twice: Vec<f64> = x1.iter().map(|v| 2.0 * v).collect();
        assert!(lsq(&[x1.clone(), twice], &y, &rows).is_none());
        assert!(lsq(&[x1.clone(), x2.clone()], &y, &[0, 1]).is_none());
    }

    #[test]
    fn incomplete_beta_and_f_test_match_known_values() {
        // I_x(1, 1) = x; I_x(a, 1) = x^a; I_0.5(a, a) = 0.5.
        assert!((regularized_beta(0.3, 1.0, 1.0) - 0.3).abs() < 1e-12);
        assert!((regularized_beta(0.4, 3.0, 1.0) - 0.064).abs() < 1e-12);
        assert!((regularized_beta(0.5, 7.5, 7.5) - 0.5).abs() < 1e-12);
        // F(1, 10) = 4.965 is the 5 % critical value; F(2, 100) = 4.824 the 1 % one.
        let p = f_test_p(10.0 + 4.965, 10.0, 1, 10);
        assert!((p - 0.05).abs() < 1e-3, "{p}");
        let p = f_test_p(100.0 + 2.0 * 4.824, 100.0, 2, 100);
        assert!((p - 0.01).abs() < 2e-4, "{p}");
        assert_eq!(f_test_p(5.0, 6.0, 1, 10), 1.0);
    }
}
