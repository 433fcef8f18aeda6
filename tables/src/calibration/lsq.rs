//! Small least-squares solvers for the calibration stages.
//!
//! Every problem here has two to six unknowns, so the bounded linear solver enumerates
//! active sets exhaustively instead of running an iterative active-set method: with `n`
//! unknowns there are `3^n` candidate faces of the box, each an unconstrained problem
//! on the free unknowns, and the feasible candidate of least cost is the exact optimum
//! of the convex problem. That is simple, has no cycling or tolerance tuning, and is
//! fast enough (at most 729 tiny solves).
//!
//! Columns are scaled to unit norm before solving: the unknowns span ten decades
//! (inductances in henry next to voltages), and an unscaled condition number would
//! say more about units than about identifiability.

use nalgebra::{DMatrix, DVector};

/// Largest number of unknowns [`bounded_linear_lsq`] accepts.
pub const MAX_BOUNDED_UNKNOWNS: usize = 6;

/// Scaled condition number above which a problem is called unidentifiable: the data
/// do not separate the unknowns (for example every point at one speed).
pub const MAX_CONDITION: f64 = 1e8;

/// Where a solution component sits relative to its bounds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum BoundState {
    Free,
    AtLower,
    AtUpper,
}

/// Solution of a bounded least-squares problem.
#[derive(Debug, Clone, PartialEq)]
pub struct BoundedSolution {
    pub x: Vec<f64>,
    pub state: Vec<BoundState>,
    /// Sum of squared residuals at `x`.
    pub cost: f64,
    /// Condition number of the column-scaled design matrix.
    pub condition: f64,
}

impl BoundedSolution {
    pub fn any_on_bound(&self) -> bool {
        self.state.iter().any(|s| *s != BoundState::Free)
    }
}

/// Why a least-squares problem has no meaningful solution.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum LsqError {
    #[error("{rows} data points for {unknowns} unknowns")]
    TooFewPoints { rows: usize, unknowns: usize },
    #[error("the data do not separate the unknowns (scaled condition number {condition:.3e})")]
    Unidentifiable { condition: f64 },
    #[error("non-finite value in the data")]
    NonFinite,
    #[error("bounds of unknown {index} are empty or not finite ({lower} > {upper})")]
    BadBounds {
        index: usize,
        lower: f64,
        upper: f64,
    },
    #[error("{unknowns} unknowns exceed the bounded solver's limit of {MAX_BOUNDED_UNKNOWNS}")]
    TooManyUnknowns { unknowns: usize },
}

/// Minimise `|A x - b|^2` subject to `lower <= x <= upper`.
pub fn bounded_linear_lsq(
    a: &DMatrix<f64>,
    b: &DVector<f64>,
    lower: &[f64],
    upper: &[f64],
) -> Result<BoundedSolution, LsqError> {
    let (rows, n) = a.shape();
    if n > MAX_BOUNDED_UNKNOWNS {
        return Err(LsqError::TooManyUnknowns { unknowns: n });
    }
    if rows < n {
        return Err(LsqError::TooFewPoints { rows, unknowns: n });
    }
    if a.iter().chain(b.iter()).any(|v| !v.is_finite()) {
        return Err(LsqError::NonFinite);
    }
    for i in 0..n {
        if !(lower[i] <= upper[i]) || !lower[i].is_finite() || !upper[i].is_finite() {
            return Err(LsqError::BadBounds {
                index: i,
                lower: lower[i],
                upper: upper[i],
            });
        }
    }
    let (scaled, scale) = scale_columns(a);
    let condition = condition_number(&scaled);
    if !(condition < MAX_CONDITION) {
        return Err(LsqError::Unidentifiable { condition });
    }
    // In scaled unknowns y = x * scale the bounds scale the same way.
    let lo: Vec<f64> = (0..n).map(|i| lower[i] * scale[i]).collect();
    let hi: Vec<f64> = (0..n).map(|i| upper[i] * scale[i]).collect();

    let mut best: Option<(f64, Vec<f64>, Vec<BoundState>)> = None;
    let combos = 3usize.pow(n as u32);
    for code in 0..combos {
        let mut state = Vec::with_capacity(n);
        let mut c = code;
        for _ in 0..n {
            state.push(match c % 3 {
                0 => BoundState::Free,
                1 => BoundState::AtLower,
                _ => BoundState::AtUpper,
            });
            c /= 3;
        }
        let Some(y) = solve_face(&scaled, b, &lo, &hi, &state) else {
            continue;
        };
        let r = &scaled * DVector::from_column_slice(&y) - b;
        let cost = r.norm_squared();
        if best.as_ref().is_none_or(|(c, _, _)| cost < *c) {
            best = Some((cost, y, state));
        }
    }
    // The all-at-bounds face is always feasible, so `best` exists.
    let (cost, y, state) = best.ok_or(LsqError::NonFinite)?;
    let x = (0..n)
        .map(|i| (y[i] / scale[i]).clamp(lower[i], upper[i]))
        .collect();
    Ok(BoundedSolution {
        x,
        state,
        cost,
        condition,
    })
}

/// Unconstrained least squares on the free unknowns of one face of the box; `None`
/// when a free unknown leaves its bounds (the optimum is then on another face).
fn solve_face(
    a: &DMatrix<f64>,
    b: &DVector<f64>,
    lo: &[f64],
    hi: &[f64],
    state: &[BoundState],
) -> Option<Vec<f64>> {
    let n = state.len();
    let mut y = vec![0.0; n];
    let mut rhs = b.clone();
    let mut free = Vec::new();
    for i in 0..n {
        match state[i] {
            BoundState::Free => free.push(i),
            BoundState::AtLower => y[i] = lo[i],
            BoundState::AtUpper => y[i] = hi[i],
        }
        if state[i] != BoundState::Free {
            if state[i] == BoundState::AtUpper && lo[i] == hi[i] {
                // A fixed unknown: one face, not two identical ones.
                return None;
            }
            rhs -= a.column(i) * y[i];
        }
    }
    if !free.is_empty() {
        let sub = a.select_columns(&free);
        let sol = sub.svd(true, true).solve(&rhs, 1e-12).ok()?;
        // Strictly inside, with a relative slack for rounding; a component exactly on
        // a bound is represented by the face that fixes it there.
        for (k, &i) in free.iter().enumerate() {
            let slack = 1e-12 * (1.0 + lo[i].abs().max(hi[i].abs()));
            if sol[k] < lo[i] - slack || sol[k] > hi[i] + slack {
                return None;
            }
            y[i] = sol[k];
        }
    }
    Some(y)
}

fn scale_columns(a: &DMatrix<f64>) -> (DMatrix<f64>, Vec<f64>) {
    let mut scaled = a.clone();
    let mut scale = Vec::with_capacity(a.ncols());
    for j in 0..a.ncols() {
        let norm = a.column(j).norm();
        let s = if norm > 0.0 { norm } else { 1.0 };
        scaled.column_mut(j).unscale_mut(s);
        scale.push(s);
    }
    (scaled, scale)
}

/// Ratio of the largest to the smallest singular value (infinite when rank deficient).
pub fn condition_number(a: &DMatrix<f64>) -> f64 {
    let sv = a.singular_values();
    let max = sv.iter().cloned().fold(0.0, f64::max);
    let min = sv.iter().cloned().fold(f64::INFINITY, f64::min);
    if min > 0.0 { max / min } else { f64::INFINITY }
}

/// Options of [`bounded_levenberg_marquardt`].
#[derive(Debug, Clone, Copy)]
pub struct LmOptions {
    pub max_iterations: usize,
    /// Stop when the relative cost decrease of an accepted step falls below this.
    pub tolerance: f64,
}

impl Default for LmOptions {
    fn default() -> Self {
        Self {
            max_iterations: 200,
            tolerance: 1e-12,
        }
    }
}

/// Result of [`bounded_levenberg_marquardt`].
#[derive(Debug, Clone, PartialEq)]
pub struct LmSolution {
    pub x: Vec<f64>,
    pub state: Vec<BoundState>,
    pub cost: f64,
    pub iterations: usize,
}

/// Minimise `sum r_i(x)^2` subject to `lower <= x <= upper` by Levenberg-Marquardt with
/// steps projected onto the box. `residuals(x, r)` fills `r` (length `m`). The Jacobian
/// is taken by forward differences scaled to each unknown's bound width, so the caller
/// only needs sensible bounds.
pub fn bounded_levenberg_marquardt(
    mut residuals: impl FnMut(&[f64], &mut [f64]),
    m: usize,
    x0: &[f64],
    lower: &[f64],
    upper: &[f64],
    options: LmOptions,
) -> Result<LmSolution, LsqError> {
    let n = x0.len();
    if m < n {
        return Err(LsqError::TooFewPoints {
            rows: m,
            unknowns: n,
        });
    }
    for i in 0..n {
        if !(lower[i] <= upper[i]) || !lower[i].is_finite() || !upper[i].is_finite() {
            return Err(LsqError::BadBounds {
                index: i,
                lower: lower[i],
                upper: upper[i],
            });
        }
    }
    let width: Vec<f64> = (0..n).map(|i| (upper[i] - lower[i]).max(1e-300)).collect();
    let mut x: Vec<f64> = (0..n).map(|i| x0[i].clamp(lower[i], upper[i])).collect();
    let mut r = vec![0.0; m];
    residuals(&x, &mut r);
    if r.iter().any(|v| !v.is_finite()) {
        return Err(LsqError::NonFinite);
    }
    let mut cost: f64 = r.iter().map(|v| v * v).sum();
    let mut lambda = 1e-3;
    let mut jac = DMatrix::<f64>::zeros(m, n);
    let mut r_trial = vec![0.0; m];
    let mut x_trial = x.clone();
    let mut iterations = 0;
    while iterations < options.max_iterations {
        iterations += 1;
        // Jacobian in normalised unknowns u = x / width.
        for j in 0..n {
            let h = 1e-7 * width[j];
            // Step inward at an upper bound so the probe stays feasible.
            let h = if x[j] + h > upper[j] { -h } else { h };
            x_trial.copy_from_slice(&x);
            x_trial[j] += h;
            residuals(&x_trial, &mut r_trial);
            for i in 0..m {
                jac[(i, j)] = (r_trial[i] - r[i]) / h * width[j];
            }
        }
        let jt = jac.transpose();
        let jtj = &jt * &jac;
        let g = &jt * DVector::from_column_slice(&r);
        let mut accepted = false;
        for _ in 0..30 {
            let mut aug = jtj.clone();
            for k in 0..n {
                aug[(k, k)] += lambda * (jtj[(k, k)].max(1e-12));
            }
            let Some(step) = aug.clone().cholesky().map(|c| c.solve(&(-&g))) else {
                lambda *= 10.0;
                continue;
            };
            for j in 0..n {
                x_trial[j] = (x[j] + step[j] * width[j]).clamp(lower[j], upper[j]);
            }
            residuals(&x_trial, &mut r_trial);
            let trial_cost: f64 = r_trial.iter().map(|v| v * v).sum();
            if trial_cost.is_finite() && trial_cost < cost {
                let decrease = (cost - trial_cost) / cost.max(1e-300);
                x.copy_from_slice(&x_trial);
                r.copy_from_slice(&r_trial);
                cost = trial_cost;
                lambda = (lambda / 3.0).max(1e-12);
                accepted = true;
                if decrease < options.tolerance {
                    return Ok(finish(x, lower, upper, cost, iterations));
                }
                break;
            }
            lambda *= 4.0;
        }
        if !accepted {
            break;
        }
    }
    Ok(finish(x, lower, upper, cost, iterations))
}

fn finish(x: Vec<f64>, lower: &[f64], upper: &[f64], cost: f64, iterations: usize) -> LmSolution {
    let state = x
        .iter()
        .enumerate()
        .map(|(i, &v)| {
            let tol = 1e-9 * (upper[i] - lower[i]).abs().max(1e-300);
            if v <= lower[i] + tol {
                BoundState::AtLower
            } else if v >= upper[i] - tol {
                BoundState::AtUpper
            } else {
                BoundState::Free
            }
        })
        .collect();
    LmSolution {
        x,
        state,
        cost,
        iterations,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn unconstrained_optimum_inside_the_box_is_returned() {
        let a = DMatrix::from_row_slice(4, 2, &[1.0, 0.0, 1.0, 1.0, 1.0, 2.0, 1.0, 3.0]);
        let b = DVector::from_vec(vec![1.0, 3.0, 5.0, 7.0]);
        let s = bounded_linear_lsq(&a, &b, &[-10.0, -10.0], &[10.0, 10.0]).unwrap();
        assert!((s.x[0] - 1.0).abs() < 1e-12 && (s.x[1] - 2.0).abs() < 1e-12);
        assert!(!s.any_on_bound());
    }

    #[test]
    fn optimum_outside_the_box_lands_on_the_bound_and_says_so() {
        let a = DMatrix::from_row_slice(4, 2, &[1.0, 0.0, 1.0, 1.0, 1.0, 2.0, 1.0, 3.0]);
        let b = DVector::from_vec(vec![1.0, 3.0, 5.0, 7.0]);
        let s = bounded_linear_lsq(&a, &b, &[-10.0, -10.0], &[10.0, 1.5]).unwrap();
        assert_eq!(s.state[1], BoundState::AtUpper);
        assert_eq!(s.x[1], 1.5);
        // With slope fixed at 1.5 the best intercept is mean(b - 1.5 t) = 4 - 2.25.
        assert!((s.x[0] - 1.75).abs() < 1e-12);
    }

    #[test]
    fn collinear_columns_are_refused() {
        let a = DMatrix::from_row_slice(3, 2, &[1.0, 2.0, 2.0, 4.0, 3.0, 6.0]);
        let b = DVector::from_vec(vec![1.0, 2.0, 3.0]);
        assert!(matches!(
            bounded_linear_lsq(&a, &b, &[-1.0, -1.0], &[1.0, 1.0]),
            Err(LsqError::Unidentifiable { .. })
        ));
    }

    #[test]
    fn levenberg_marquardt_fits_an_exponential_within_bounds() {
        let t: Vec<f64> = (0..20).map(|k| k as f64 * 0.1).collect();
        let y: Vec<f64> = t.iter().map(|t| 2.0 * (-1.5 * t).exp()).collect();
        let f = |x: &[f64], r: &mut [f64]| {
            for i in 0..t.len() {
                r[i] = x[0] * (-x[1] * t[i]).exp() - y[i];
            }
        };
        let s = bounded_levenberg_marquardt(
            f,
            t.len(),
            &[1.0, 0.5],
            &[0.0, 0.0],
            &[5.0, 5.0],
            LmOptions::default(),
        )
        .unwrap();
        assert!((s.x[0] - 2.0).abs() < 1e-6, "{:?}", s.x);
        assert!((s.x[1] - 1.5).abs() < 1e-6, "{:?}", s.x);
        let s = bounded_levenberg_marquardt(
            f,
            t.len(),
            &[1.0, 0.5],
            &[0.0, 0.0],
            &[5.0, 1.0],
            LmOptions::default(),
        )
        .unwrap();
        assert_eq!(s.state[1], BoundState::AtUpper);
    }
}
