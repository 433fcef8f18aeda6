//! Scattered ΔVq points to a rectilinear (speed, id, iq) grid.
//!
//! Staircases and (id, iq) grids recorded on a bench do not share nodes, and a grid
//! node rarely coincides with a measured point, so node values are not simply copied:
//! they are the solution of a regularised least-squares problem
//!
//! `min_g  Σ_p (L_p g − v_p)²  +  λ Σ_lines Σ_i (h̄_i Δ²g_i)²  +  10⁻⁶λ Σ (Δg)²`
//!
//! where `L_p g` is exactly the trilinear interpolation the estimator performs at
//! point `p` ([`crate::voltage_error::VoltageErrorTable::lookup`]), `Δ²` is the second
//! divided difference along each axis (scaled by the mean neighbouring spacing `h̄_i` so
//! that λ is in volt² per volt²), and the tiny first-difference term makes the problem
//! well posed where no data constrain a line. With λ small, nodes surrounded by data
//! reproduce them; nodes without data in any adjacent cell are filled by the smoothness
//! term, which continues the surface linearly (the null space of `Δ²`), and are marked
//! `extrapolated`. `support[n]` counts the points whose interpolation touches node `n`.
//!
//! The normal equations are sparse (each point couples the 8 corners of its cell, each
//! penalty three nodes on a line) and solved matrix-free by preconditioned conjugate
//! gradients, so grids of thousands of nodes cost milliseconds.

use crate::voltage_error::Axis;

/// One ΔVq observation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GridPoint {
    pub omega_e_rad_s: f64,
    pub id_a: f64,
    pub iq_a: f64,
    pub value_v: f64,
}

/// Node values and their provenance.
#[derive(Debug, Clone, PartialEq)]
pub struct GridFit {
    /// Row-major `[speed][id][iq]`, the layout of `VoltageErrorTable::residual_v`.
    pub values: Vec<f64>,
    pub support: Vec<u32>,
    pub extrapolated: Vec<bool>,
    /// RMS of `L_p g − v_p` over the points, volt.
    pub rms_v: f64,
}

/// Cell and fraction along one axis, clamped at the ends exactly as the table lookup.
fn locate(nodes: &[f64], x: f64) -> (usize, usize, f64) {
    let n = nodes.len();
    if n <= 1 || !(x > nodes[0]) {
        return (0, 0, 0.0);
    }
    if x >= nodes[n - 1] {
        return (n - 1, n - 1, 0.0);
    }
    let lower = nodes
        .partition_point(|&v| v <= x)
        .saturating_sub(1)
        .min(n - 2);
    let (a, b) = (nodes[lower], nodes[lower + 1]);
    (lower, lower + 1, ((x - a) / (b - a)).clamp(0.0, 1.0))
}

/// The (node, weight) pairs of the trilinear interpolation at a point.
pub fn stencil(speed: &Axis, id: &Axis, iq: &Axis, w: f64, d: f64, q: f64) -> [(usize, f64); 8] {
    let (s0, s1, fs) = locate(speed.nodes(), w);
    let (d0, d1, fd) = locate(id.nodes(), d);
    let (q0, q1, fq) = locate(iq.nodes(), q);
    let nd = id.len();
    let nq = iq.len();
    let idx = |s: usize, d: usize, q: usize| (s * nd + d) * nq + q;
    let mut out = [(0usize, 0.0f64); 8];
    let mut k = 0;
    for (s, ws) in [(s0, 1.0 - fs), (s1, fs)] {
        for (dd, wd) in [(d0, 1.0 - fd), (d1, fd)] {
            for (qq, wq) in [(q0, 1.0 - fq), (q1, fq)] {
                out[k] = (idx(s, dd, qq), ws * wd * wq);
                k += 1;
            }
        }
    }
    out
}

/// Evaluate grid values at a point with the estimator's interpolation.
pub fn interpolate(
    values: &[f64],
    speed: &Axis,
    id: &Axis,
    iq: &Axis,
    w: f64,
    d: f64,
    q: f64,
) -> f64 {
    stencil(speed, id, iq, w, d, q)
        .iter()
        .map(|(n, wt)| values.get(*n).copied().unwrap_or(0.0) * wt)
        .sum()
}

/// Penalty rows: (three nodes, three coefficients, weight).
struct Penalty {
    nodes: [usize; 3],
    coef: [f64; 3],
    weight: f64,
}

fn penalties(speed: &Axis, id: &Axis, iq: &Axis, smoothing: f64) -> Vec<Penalty> {
    let dims = [speed.len(), id.len(), iq.len()];
    let axes = [speed.nodes(), id.nodes(), iq.nodes()];
    let strides = [id.len() * iq.len(), iq.len(), 1];
    let first_weight = smoothing * 1e-6 + 1e-12;
    let mut out = Vec::new();
    for axis in 0..3 {
        let n = dims[axis];
        let x = axes[axis];
        // Every line along `axis`: iterate the other two indices.
        let (a, b) = match axis {
            0 => (1, 2),
            1 => (0, 2),
            _ => (0, 1),
        };
        for ia in 0..dims[a] {
            for ib in 0..dims[b] {
                let base = ia * strides[a] + ib * strides[b];
                let node = |i: usize| base + i * strides[axis];
                for i in 1..n {
                    let h = x[i] - x[i - 1];
                    // First differences in units of the mean spacing of the axis.
                    let hm = (x[n - 1] - x[0]) / (n - 1) as f64;
                    let c = hm / h;
                    out.push(Penalty {
                        nodes: [node(i - 1), node(i), node(i)],
                        coef: [-c, c, 0.0],
                        weight: first_weight,
                    });
                }
                for i in 1..n.saturating_sub(1) {
                    let h0 = x[i] - x[i - 1];
                    let h1 = x[i + 1] - x[i];
                    let hbar = 0.5 * (h0 + h1);
                    out.push(Penalty {
                        nodes: [node(i - 1), node(i), node(i + 1)],
                        coef: [hbar / h0, -hbar / h0 - hbar / h1, hbar / h1],
                        weight: smoothing,
                    });
                }
            }
        }
    }
    out
}

/// Fit grid values to scattered points (see the module documentation).
pub fn fit_grid(
    points: &[GridPoint],
    speed: &Axis,
    id: &Axis,
    iq: &Axis,
    smoothing: f64,
) -> GridFit {
    let n = speed.len() * id.len() * iq.len();
    let stencils: Vec<[(usize, f64); 8]> = points
        .iter()
        .map(|p| stencil(speed, id, iq, p.omega_e_rad_s, p.id_a, p.iq_a))
        .collect();
    let pens = penalties(speed, id, iq, smoothing);
    const RIDGE: f64 = 1e-12;

    let apply = |g: &[f64], out: &mut [f64]| {
        out.iter_mut().zip(g).for_each(|(o, v)| *o = RIDGE * v);
        for st in &stencils {
            let s: f64 = st.iter().map(|(k, w)| w * g[*k]).sum();
            for (k, w) in st {
                out[*k] += w * s;
            }
        }
        for p in &pens {
            let d: f64 = (0..3).map(|j| p.coef[j] * g[p.nodes[j]]).sum();
            for j in 0..3 {
                out[p.nodes[j]] += p.weight * p.coef[j] * d;
            }
        }
    };
    let mut rhs = vec![0.0; n];
    let mut diag = vec![RIDGE; n];
    let mut support = vec![0u32; n];
    for (st, p) in stencils.iter().zip(points) {
        for (k, w) in st {
            rhs[*k] += w * p.value_v;
            diag[*k] += w * w;
            if *w > 1e-9 {
                support[*k] += 1;
            }
        }
    }
    for p in &pens {
        for j in 0..3 {
            diag[p.nodes[j]] += p.weight * p.coef[j] * p.coef[j];
        }
    }
    // Duplicate corners (clamped axes) repeat a node in one stencil: count it once.
    for st in &stencils {
        let mut seen: Vec<usize> = Vec::with_capacity(8);
        for (k, w) in st {
            if *w > 1e-9 {
                if seen.contains(k) {
                    support[*k] -= 1;
                } else {
                    seen.push(*k);
                }
            }
        }
    }
    let values = conjugate_gradient(apply, &rhs, &diag, n);
    let rms_v = if points.is_empty() {
        0.0
    } else {
        let ss: f64 = stencils
            .iter()
            .zip(points)
            .map(|(st, p)| {
                let f: f64 = st.iter().map(|(k, w)| w * values[*k]).sum();
                (f - p.value_v).powi(2)
            })
            .sum();
        (ss / points.len() as f64).sqrt()
    };
    let extrapolated = support.iter().map(|s| *s == 0).collect();
    GridFit {
        values,
        support,
        extrapolated,
        rms_v,
    }
}

/// Jacobi-preconditioned conjugate gradients for the symmetric positive definite
/// operator `apply`.
fn conjugate_gradient(
    apply: impl Fn(&[f64], &mut [f64]),
    b: &[f64],
    diag: &[f64],
    n: usize,
) -> Vec<f64> {
    let mut x = vec![0.0; n];
    let b_norm = b.iter().map(|v| v * v).sum::<f64>().sqrt();
    if b_norm == 0.0 {
        return x;
    }
    let mut r = b.to_vec();
    let mut z: Vec<f64> = r.iter().zip(diag).map(|(r, d)| r / d).collect();
    let mut p = z.clone();
    let mut ap = vec![0.0; n];
    let mut rz: f64 = r.iter().zip(&z).map(|(a, b)| a * b).sum();
    let max_iter = 50 * n + 100;
    for _ in 0..max_iter {
        apply(&p, &mut ap);
        let pap: f64 = p.iter().zip(&ap).map(|(a, b)| a * b).sum();
        if !(pap > 0.0) {
            break;
        }
        let alpha = rz / pap;
        for i in 0..n {
            x[i] += alpha * p[i];
            r[i] -= alpha * ap[i];
        }
        let r_norm = r.iter().map(|v| v * v).sum::<f64>().sqrt();
        if r_norm <= 1e-13 * b_norm {
            break;
        }
        for i in 0..n {
            z[i] = r[i] / diag[i];
        }
        let rz_new: f64 = r.iter().zip(&z).map(|(a, b)| a * b).sum();
        let beta = rz_new / rz;
        rz = rz_new;
        for i in 0..n {
            p[i] = z[i] + beta * p[i];
        }
    }
    x
}

/// Axis nodes from measured levels: clusters of `values` (levels closer than half a
/// step are one level) become nodes, `extra` nodes (such as 0) are added, nodes closer
/// than half a step are merged, and gaps wider than 1.5 steps are filled with evenly
/// spaced nodes. Nodes at the measured levels make the table exact where data exist.
pub fn axis_from_levels(values: &[f64], step: f64, extra: &[f64]) -> Vec<f64> {
    let mut v: Vec<f64> = values.iter().copied().filter(|x| x.is_finite()).collect();
    v.sort_by(f64::total_cmp);
    // Clusters are at most half a step wide, measured from their smallest member, so a
    // continuum of values yields evenly spaced levels rather than one huge cluster.
    let mut levels: Vec<(f64, f64, usize)> = Vec::new();
    for x in v {
        match levels.last_mut() {
            Some((first, sum, count)) if x - *first <= step * 0.5 => {
                *sum += x;
                *count += 1;
            }
            _ => levels.push((x, x, 1)),
        }
    }
    let mut nodes: Vec<f64> = levels.iter().map(|(_, sum, n)| sum / *n as f64).collect();
    for &e in extra {
        // An extra node replaces a level within half a step of it (0 stays exactly 0).
        nodes.retain(|n| (n - e).abs() > step * 0.5);
        nodes.push(e);
    }
    nodes.sort_by(f64::total_cmp);
    // Merge close neighbours, keeping extras fixed.
    let mut merged: Vec<f64> = Vec::new();
    for x in nodes {
        match merged.last_mut() {
            Some(last) if x - *last < step * 0.5 => {
                if !extra.contains(last) {
                    *last = if extra.contains(&x) {
                        x
                    } else {
                        0.5 * (*last + x)
                    };
                }
            }
            _ => merged.push(x),
        }
    }
    let mut out = Vec::new();
    for (i, &x) in merged.iter().enumerate() {
        if i > 0 {
            let prev = merged[i - 1];
            let gap = x - prev;
            if gap > 1.5 * step {
                let k = (gap / step).round() as usize;
                for j in 1..k {
                    out.push(prev + gap * j as f64 / k as f64);
                }
            }
        }
        out.push(x);
    }
    out.dedup();
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn axes() -> (Axis, Axis, Axis) {
        (
            Axis::new(vec![400.0, 800.0, 1200.0]).unwrap(),
            Axis::new(vec![-200.0, -100.0, 0.0]).unwrap(),
            Axis::new(vec![-100.0, 0.0, 50.0, 100.0]).unwrap(),
        )
    }

    #[test]
    fn multilinear_data_is_reproduced_everywhere() {
        let (s, d, q) = axes();
        let f = |w: f64, i: f64, j: f64| 0.5 + 1e-3 * w + 0.01 * i - 0.02 * j;
        let mut pts = Vec::new();
        for &w in &[400.0, 600.0, 1000.0, 1200.0] {
            for k in 0..15 {
                let i = -200.0 + 14.0 * k as f64;
                for m in 0..12 {
                    let j = -100.0 + 17.0 * m as f64;
                    pts.push(GridPoint {
                        omega_e_rad_s: w,
                        id_a: i,
                        iq_a: j,
                        value_v: f(w, i, j),
                    });
                }
            }
        }
        let fit = fit_grid(&pts, &s, &d, &q, 1e-3);
        assert!(fit.rms_v < 1e-8, "{}", fit.rms_v);
        for (w, i, j) in [(500.0, -150.0, 25.0), (1100.0, -20.0, 80.0)] {
            let v = interpolate(&fit.values, &s, &d, &q, w, i, j);
            assert!((v - f(w, i, j)).abs() < 1e-8);
        }
        assert!(fit.extrapolated.iter().all(|e| !e));
    }

    #[test]
    fn empty_cells_are_extrapolated_linearly_and_marked() {
        let (s, d, q) = axes();
        // Data only at iq <= 50: the iq = 100 column is extrapolated from the slope.
        let f = |_w: f64, _i: f64, j: f64| 0.02 * j;
        let mut pts = Vec::new();
        for &w in &[400.0, 800.0, 1200.0] {
            for &i in &[-200.0, -100.0, 0.0] {
                for &j in &[-100.0, 0.0, 50.0] {
                    pts.push(GridPoint {
                        omega_e_rad_s: w,
                        id_a: i,
                        iq_a: j,
                        value_v: f(w, i, j),
                    });
                }
            }
        }
        let fit = fit_grid(&pts, &s, &d, &q, 1e-2);
        let node = |si: usize, di: usize, qi: usize| (si * 3 + di) * 4 + qi;
        assert!(fit.extrapolated[node(1, 1, 3)]);
        assert_eq!(fit.support[node(1, 1, 3)], 0);
        assert!(!fit.extrapolated[node(1, 1, 2)]);
        assert!(
            (fit.values[node(1, 1, 3)] - 2.0).abs() < 0.05,
            "{}",
            fit.values[node(1, 1, 3)]
        );
    }

    #[test]
    fn levels_become_nodes() {
        let vals = [-101.0, -99.0, -100.5, -50.2, -49.8, -0.3, 0.2, 0.1];
        let a = axis_from_levels(&vals, 20.0, &[0.0]);
        assert_eq!(a.len(), 7, "{a:?}");
        assert!((a[0] + 100.17).abs() < 0.1);
        assert!((a[3] + 50.0).abs() < 1e-9);
        assert_eq!(*a.last().unwrap(), 0.0);
        // The 50 A gap between -50 and 0 is filled.
        assert!(a.windows(2).all(|w| w[1] - w[0] <= 30.0 + 1e-9));
    }
}
