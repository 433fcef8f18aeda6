//! The q-axis inverter voltage error ΔVq over (electrical speed, id, iq).
//!
//! Section 5 of the paper tabulates ΔVq per speed over (id, iq) and interpolates
//! linearly. We split it in two parts:
//!
//! * [`InverterModel`]: the physics of eq. (7)(8), averaged over an electrical period.
//!   It carries the sharp non-linearity at small current (the dead-time error saturates
//!   within a few ampere) and the dependence on current phase, which a coarse grid would
//!   smear.
//! * a residual on a rectilinear grid, trilinearly interpolated: whatever the bench
//!   measured beyond the parametric part.
//!
//! [`VoltageErrorTable::lookup`] returns their sum. With [`InverterModel::zero`] the
//! table is exactly the paper's.

use serde::{Deserialize, Serialize};

/// Grid nodes along one table dimension: finite and strictly increasing.
///
/// One node means "this table does not depend on that variable": lookups use the
/// single value everywhere and never report out-of-range on that axis.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(transparent)]
pub struct Axis {
    nodes: Vec<f64>,
}

/// Why a list of nodes is not an [`Axis`].
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum AxisError {
    #[error("axis has no nodes; give at least one")]
    Empty,
    #[error("node {index} is {value}; nodes must be finite")]
    NonFinite { index: usize, value: f64 },
    #[error("node {index} ({value}) is not above node {} ({previous}); nodes must be strictly increasing", index - 1)]
    NotIncreasing {
        index: usize,
        previous: f64,
        value: f64,
    },
}

/// Where a coordinate falls on an [`Axis`].
#[derive(Debug, Clone, Copy, PartialEq, Default)]
struct Cell {
    lower: usize,
    upper: usize,
    /// Position between `lower` (0) and `upper` (1).
    frac: f64,
    /// Distance outside the node range (0 inside, +inf for NaN).
    excess: f64,
}

impl Axis {
    pub fn new(nodes: Vec<f64>) -> Result<Self, AxisError> {
        check_nodes(&nodes)?;
        Ok(Self { nodes })
    }

    /// An axis with one node: no dependence on this variable.
    pub fn single(node: f64) -> Result<Self, AxisError> {
        Self::new(vec![node])
    }

    /// `count` evenly spaced nodes from `first` to `last` inclusive.
    pub fn uniform(first: f64, last: f64, count: usize) -> Result<Self, AxisError> {
        let nodes = match count {
            0 => Vec::new(),
            1 => vec![first],
            _ => {
                let step = (last - first) / (count - 1) as f64;
                (0..count)
                    .map(|i| {
                        if i + 1 == count {
                            last
                        } else {
                            first + step * i as f64
                        }
                    })
                    .collect()
            }
        };
        Self::new(nodes)
    }

    pub fn nodes(&self) -> &[f64] {
        &self.nodes
    }

    pub fn len(&self) -> usize {
        self.nodes.len()
    }

    pub fn is_empty(&self) -> bool {
        self.nodes.is_empty()
    }

    pub fn first(&self) -> f64 {
        self.nodes.first().copied().unwrap_or(f64::NAN)
    }

    pub fn last(&self) -> f64 {
        self.nodes.last().copied().unwrap_or(f64::NAN)
    }

    /// Re-checks the invariants (an axis decoded by serde has not been checked).
    pub fn validate(&self) -> Result<(), AxisError> {
        check_nodes(&self.nodes)
    }

    /// Never panics, whatever the nodes (an unchecked axis from serde included).
    // Always inlined: called three times per table lookup on the per-sample path.
    #[inline(always)]
    fn locate(&self, x: f64) -> Cell {
        let nodes = self.nodes.as_slice();
        let n = nodes.len();
        const NONE: Cell = Cell {
            lower: 0,
            upper: 0,
            frac: 0.0,
            excess: 0.0,
        };
        let (Some(&first), Some(&last)) = (nodes.first(), nodes.last()) else {
            return NONE;
        };
        if n == 1 {
            return NONE;
        }
        if x > first && x < last {
            // The cell whose lower node is the last one <= x. Table axes are short, so
            // a branch-free count beats a binary search; long axes bisect.
            let lower = if n <= LINEAR_SEARCH_MAX_NODES {
                nodes[1..n - 1]
                    .iter()
                    .map(|&v| (v <= x) as usize)
                    .sum::<usize>()
            } else {
                nodes.partition_point(|&v| v <= x).saturating_sub(1)
            }
            .min(n - 2);
            let (a, b) = (nodes[lower], nodes[lower + 1]);
            let frac = ((x - a) / (b - a)).clamp(0.0, 1.0);
            return Cell {
                lower,
                upper: lower + 1,
                frac,
                excess: 0.0,
            };
        }
        if x <= first {
            Cell {
                excess: first - x,
                ..NONE
            }
        } else if x >= last {
            Cell {
                lower: n - 1,
                upper: n - 1,
                frac: 0.0,
                excess: x - last,
            }
        } else {
            Cell {
                excess: f64::INFINITY,
                ..NONE
            } // NaN
        }
    }
}

impl Axis {
    /// [`Axis::locate`] that first tries the cell `hint` (the previous sample's: the
    /// operating point moves slowly), and leaves the cell found in `hint`.
    #[inline(always)]
    fn locate_hinted(&self, x: f64, hint: &mut usize) -> Cell {
        let nodes = self.nodes.as_slice();
        if let (Some(&a), Some(&b)) = (nodes.get(*hint), nodes.get(*hint + 1)) {
            // Strictly inside the span, so never a clamped or NaN case.
            if a <= x && x < b && x > nodes[0] {
                let frac = ((x - a) / (b - a)).clamp(0.0, 1.0);
                return Cell {
                    lower: *hint,
                    upper: *hint + 1,
                    frac,
                    excess: 0.0,
                };
            }
        }
        let cell = self.locate(x);
        *hint = cell.lower;
        cell
    }
}

/// Axes up to this length are searched linearly (see `Axis::locate`).
const LINEAR_SEARCH_MAX_NODES: usize = 32;

fn check_nodes(nodes: &[f64]) -> Result<(), AxisError> {
    if nodes.is_empty() {
        return Err(AxisError::Empty);
    }
    for (index, &value) in nodes.iter().enumerate() {
        if !value.is_finite() {
            return Err(AxisError::NonFinite { index, value });
        }
        if index > 0 && value <= nodes[index - 1] {
            return Err(AxisError::NotIncreasing {
                index,
                previous: nodes[index - 1],
                value,
            });
        }
    }
    Ok(())
}

/// Fundamental of the six-step sign pattern of eq. (8) in power-invariant dq:
/// `k = (4/π)·√(3/2) = 2√6/π ≈ 1.5594`.
///
/// The per-phase error `ΔV·sgn(i_k)` is a ±ΔV square wave in each phase, aligned with
/// its phase current. A square wave's fundamental has amplitude `(4/π)ΔV`; a balanced
/// three-phase set of amplitude `A` maps to a dq vector of length `√(3/2)·A` under the
/// power-invariant transform `√(2/3)[cos θ_k; −sin θ_k]` of eq. (8). Averaged over an
/// electrical period the 6th-harmonic ripple (from the 5th and 7th) cancels, leaving
/// only that fundamental, which lies along the current vector.
pub const SIX_STEP_FUNDAMENTAL: f64 = 1.559_393_602_467_352;

/// Parametric, angle-averaged inverter voltage error (eq. 7 and 8).
///
/// Per phase `k`, the error is `ΔV_k = ΔV(|I|)·sgn(i_k) + r_device_ohm·i_k` with
///
/// `ΔV(|I|) = v_sat_v · |I| / √(|I|² + i_knee_a²)`.
///
/// * `v_sat_v`: dead-time error at large current (≈ Vdc·t_dead·f_sw) plus the device
///   threshold voltage. The saturation makes it grow smoothly from zero (slope
///   `v_sat_v / i_knee_a`, `v_sat_v/√2` at the knee): at small current the switching
///   ripple crosses zero within the dead time and the error is only partial. We take
///   that saturation as a function of the current-vector magnitude |I| (constant over a
///   period for steady sinusoidal currents), which keeps the average exact. This
///   algebraic sigmoid rather than an arctangent: same shape class, and one square root
///   instead of a transcendental call on the per-sample path.
/// * `r_device_ohm`: slope of the device on-state drop, `r·|i_k|·sgn(i_k) = r·i_k`:
///   a resistance in series with each phase.
///
/// Averaging eq. (8) over one electrical period with sinusoidal phase currents then
/// gives, with `k` = [`SIX_STEP_FUNDAMENTAL`]:
///
/// `ΔVdq = (k·v_sat_v/√(|I|² + i_knee_a²) + r_device_ohm) · (id, iq)`,
///
/// which is zero at zero current and smooth everywhere.
///
/// The sign follows eq. (1): the reference must exceed the ideal voltage by ΔV, so the
/// error points along the current.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct InverterModel {
    pub v_sat_v: f64,
    pub i_knee_a: f64,
    pub r_device_ohm: f64,
}

impl InverterModel {
    /// No parametric part: the table's residual is the whole ΔVq (the paper's table).
    pub const fn zero() -> Self {
        Self {
            v_sat_v: 0.0,
            i_knee_a: 1.0,
            r_device_ohm: 0.0,
        }
    }

    pub fn is_zero(&self) -> bool {
        self.v_sat_v == 0.0 && self.r_device_ohm == 0.0
    }

    /// `ΔV(|I|)`: amplitude of the per-phase sign-pattern error at current magnitude |I|.
    pub fn phase_error_v(&self, current_magnitude_a: f64) -> f64 {
        let m = current_magnitude_a.abs();
        if m == 0.0 {
            return 0.0;
        }
        self.v_sat_v * m / (m * m + self.i_knee_a * self.i_knee_a).sqrt()
    }

    /// Period-averaged ΔVq per volt of `v_sat_v` (no device resistance) at (id, iq)
    /// for knee `i_knee_a`: the regression column of `v_sat_v` when fitting the model.
    #[inline]
    pub fn unit_dvq(id_a: f64, iq_a: f64, i_knee_a: f64) -> f64 {
        SIX_STEP_FUNDAMENTAL * iq_a / (id_a * id_a + iq_a * iq_a + i_knee_a * i_knee_a).sqrt()
    }

    /// Period-averaged (ΔVd, ΔVq) at dq current (id, iq).
    pub fn dvdq_v(&self, id_a: f64, iq_a: f64) -> (f64, f64) {
        let gain = self.gain_ohm(id_a, iq_a);
        (gain * id_a, gain * iq_a)
    }

    /// Period-averaged ΔVq at dq current (id, iq).
    #[inline]
    pub fn dvq_v(&self, id_a: f64, iq_a: f64) -> f64 {
        self.gain_ohm(id_a, iq_a) * iq_a
    }

    /// ΔVdq / Idq: the error is parallel to the current, so one scalar describes it.
    #[inline]
    fn gain_ohm(&self, id_a: f64, iq_a: f64) -> f64 {
        let knee_sq = self.i_knee_a * self.i_knee_a;
        SIX_STEP_FUNDAMENTAL * self.v_sat_v / (id_a * id_a + iq_a * iq_a + knee_sq).sqrt()
            + self.r_device_ohm
    }

    pub fn validate(&self) -> Result<(), TableError> {
        let fields = [
            ("inverter.v_sat_v", self.v_sat_v),
            ("inverter.i_knee_a", self.i_knee_a),
            ("inverter.r_device_ohm", self.r_device_ohm),
        ];
        for (field, value) in fields {
            if !value.is_finite() {
                return Err(TableError::Value {
                    field,
                    value,
                    reason: "must be finite",
                });
            }
        }
        if self.i_knee_a <= 0.0 {
            return Err(TableError::Value {
                field: "inverter.i_knee_a",
                value: self.i_knee_a,
                reason: "must be positive (the current magnitude below which the dead-time error is partial)",
            });
        }
        Ok(())
    }
}

/// Result of [`VoltageErrorTable::lookup`].
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Lookup {
    /// ΔVq: inverter model plus interpolated residual.
    pub dvq_v: f64,
    /// The point lay outside the grid on some axis and the residual was clamped.
    pub out_of_range: bool,
    /// How far |speed| lay outside the speed axis (0 inside).
    pub speed_excess_rad_s: f64,
    /// How far the current lay outside the id or iq axis, the larger of both (0 inside).
    pub current_excess_a: f64,
}

/// A table that fails its invariants.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TableError {
    #[error("{axis}: {source}")]
    Axis {
        axis: &'static str,
        #[source]
        source: AxisError,
    },
    #[error("`{field}` has {found} entries, expected {expected} (speed × id × iq nodes)")]
    Length {
        field: &'static str,
        expected: usize,
        found: usize,
    },
    #[error("`{field}[{index}]` is {value}; must be finite")]
    NonFinite {
        field: &'static str,
        index: usize,
        value: f64,
    },
    #[error("`{field}` = {value}: {reason}")]
    Value {
        field: &'static str,
        value: f64,
        reason: &'static str,
    },
}

/// ΔVq at one calibration temperature over (electrical speed, id, iq).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct VoltageErrorTable {
    /// Magnet temperature while the table's data was recorded (paper: 30 and 70 °C).
    pub calibration_temp_c: f64,
    /// Electrical speed ωe (signed: a table calibrated at positive speed reports
    /// negative speeds as out of range).
    pub speed_axis_rad_s: Axis,
    pub id_axis_a: Axis,
    pub iq_axis_a: Axis,
    /// Parametric part; [`InverterModel::zero`] for a pure table.
    pub inverter: InverterModel,
    /// ΔVq minus the inverter part at the nodes, row-major `[speed][id][iq]`.
    pub residual_v: Vec<f64>,
    /// Per node: filled by extrapolation or smoothing, not by a measured point nearby.
    pub extrapolated: Vec<bool>,
    /// Per node: number of measured points that contributed to it (0 with
    /// `extrapolated == false` means synthetic: design values or analytic data).
    pub support: Vec<u32>,
    /// RMS deviation of the calibration points from the table, in volt.
    pub sigma_v: f64,
}

impl VoltageErrorTable {
    /// A table from its residual values; node quality left as "synthetic" (see
    /// [`VoltageErrorTable::with_quality`]).
    pub fn new(
        calibration_temp_c: f64,
        speed_axis_rad_s: Axis,
        id_axis_a: Axis,
        iq_axis_a: Axis,
        inverter: InverterModel,
        residual_v: Vec<f64>,
    ) -> Result<Self, TableError> {
        let n = speed_axis_rad_s.len() * id_axis_a.len() * iq_axis_a.len();
        let table = Self {
            calibration_temp_c,
            speed_axis_rad_s,
            id_axis_a,
            iq_axis_a,
            inverter,
            residual_v,
            extrapolated: vec![false; n],
            support: vec![0; n],
            sigma_v: 0.0,
        };
        table.validate()?;
        Ok(table)
    }

    /// A table whose residual at each node is `residual(omega_e_rad_s, id_a, iq_a)`.
    pub fn from_fn(
        calibration_temp_c: f64,
        speed_axis_rad_s: Axis,
        id_axis_a: Axis,
        iq_axis_a: Axis,
        inverter: InverterModel,
        mut residual: impl FnMut(f64, f64, f64) -> f64,
    ) -> Result<Self, TableError> {
        let mut values =
            Vec::with_capacity(speed_axis_rad_s.len() * id_axis_a.len() * iq_axis_a.len());
        for &w in speed_axis_rad_s.nodes() {
            for &d in id_axis_a.nodes() {
                for &q in iq_axis_a.nodes() {
                    values.push(residual(w, d, q));
                }
            }
        }
        Self::new(
            calibration_temp_c,
            speed_axis_rad_s,
            id_axis_a,
            iq_axis_a,
            inverter,
            values,
        )
    }

    /// ΔVq = 0 everywhere: the paper's "design parameters" baseline. One node per axis,
    /// so it never reports out of range.
    pub fn zero(calibration_temp_c: f64) -> Self {
        Self {
            calibration_temp_c,
            speed_axis_rad_s: Axis { nodes: vec![0.0] },
            id_axis_a: Axis { nodes: vec![0.0] },
            iq_axis_a: Axis { nodes: vec![0.0] },
            inverter: InverterModel::zero(),
            residual_v: vec![0.0],
            extrapolated: vec![false],
            support: vec![0],
            sigma_v: 0.0,
        }
    }

    /// Sets the per-node quality and the table's sigma, then re-validates.
    pub fn with_quality(
        mut self,
        extrapolated: Vec<bool>,
        support: Vec<u32>,
        sigma_v: f64,
    ) -> Result<Self, TableError> {
        self.extrapolated = extrapolated;
        self.support = support;
        self.sigma_v = sigma_v;
        self.validate()?;
        Ok(self)
    }

    /// Number of grid nodes (speed × id × iq).
    pub fn node_count(&self) -> usize {
        self.speed_axis_rad_s.len() * self.id_axis_a.len() * self.iq_axis_a.len()
    }

    /// Position of node (speed, id, iq) in the row-major value vectors.
    pub fn index(&self, i_speed: usize, i_id: usize, i_iq: usize) -> usize {
        (i_speed * self.id_axis_a.len() + i_id) * self.iq_axis_a.len() + i_iq
    }

    pub fn validate(&self) -> Result<(), TableError> {
        if !self.calibration_temp_c.is_finite() {
            return Err(TableError::Value {
                field: "calibration_temp_c",
                value: self.calibration_temp_c,
                reason: "must be finite",
            });
        }
        for (axis, a) in [
            ("speed_axis_rad_s", &self.speed_axis_rad_s),
            ("id_axis_a", &self.id_axis_a),
            ("iq_axis_a", &self.iq_axis_a),
        ] {
            a.validate()
                .map_err(|source| TableError::Axis { axis, source })?;
        }
        let expected = self.node_count();
        for (field, found) in [
            ("residual_v", self.residual_v.len()),
            ("extrapolated", self.extrapolated.len()),
            ("support", self.support.len()),
        ] {
            if found != expected {
                return Err(TableError::Length {
                    field,
                    expected,
                    found,
                });
            }
        }
        if let Some((index, &value)) = self
            .residual_v
            .iter()
            .enumerate()
            .find(|(_, v)| !v.is_finite())
        {
            return Err(TableError::NonFinite {
                field: "residual_v",
                index,
                value,
            });
        }
        if !self.sigma_v.is_finite() || self.sigma_v < 0.0 {
            return Err(TableError::Value {
                field: "sigma_v",
                value: self.sigma_v,
                reason: "must be finite and not negative",
            });
        }
        self.inverter.validate()
    }

    /// ΔVq at (ωe, id, iq): inverter model at the point itself plus the residual,
    /// trilinearly interpolated and clamped to the grid edges.
    ///
    /// Exact at the nodes; never panics or allocates, even on a table that fails
    /// [`VoltageErrorTable::validate`] (missing values then read as 0).
    #[inline]
    pub fn lookup(&self, omega_e_rad_s: f64, id_a: f64, iq_a: f64) -> Lookup {
        self.interpolate(&self.locate(omega_e_rad_s, id_a, iq_a), id_a, iq_a)
    }

    /// The point's interpolation stencil on this table's grid; valid for every table
    /// with [`VoltageErrorTable::same_grid`].
    #[inline]
    pub(crate) fn locate(&self, omega_e_rad_s: f64, id_a: f64, iq_a: f64) -> Stencil {
        self.stencil(
            self.speed_axis_rad_s.locate(omega_e_rad_s),
            self.id_axis_a.locate(id_a),
            self.iq_axis_a.locate(iq_a),
        )
    }

    /// [`VoltageErrorTable::locate`] starting from the cells in `hints` (speed, id,
    /// iq lower node indices), which it updates. Same result for any hints.
    #[inline]
    pub(crate) fn locate_hinted(
        &self,
        omega_e_rad_s: f64,
        id_a: f64,
        iq_a: f64,
        hints: &mut [usize; 3],
    ) -> Stencil {
        self.stencil(
            self.speed_axis_rad_s
                .locate_hinted(omega_e_rad_s, &mut hints[0]),
            self.id_axis_a.locate_hinted(id_a, &mut hints[1]),
            self.iq_axis_a.locate_hinted(iq_a, &mut hints[2]),
        )
    }

    /// The eight corners of the cell and their trilinear weights. Weights are
    /// products of `frac` and `1 − frac`: exactly 1 and 0 at a node, non-negative,
    /// summing to 1.
    #[inline(always)]
    fn stencil(&self, s: Cell, d: Cell, q: Cell) -> Stencil {
        let nd = self.id_axis_a.len();
        let nq = self.iq_axis_a.len();
        let base = (s.lower * nd + d.lower) * nq + q.lower;
        let step_q = q.upper - q.lower;
        let step_d = (d.upper - d.lower) * nq;
        let step_s = (s.upper - s.lower) * nd * nq;
        let (gs, gd, gq) = (1.0 - s.frac, 1.0 - d.frac, 1.0 - q.frac);
        let dq = [gd * gq, gd * q.frac, d.frac * gq, d.frac * q.frac];
        let current_excess_a = d.excess.max(q.excess);
        Stencil {
            base,
            step_q,
            step_d,
            step_s,
            weights: [
                gs * dq[0],
                gs * dq[1],
                gs * dq[2],
                gs * dq[3],
                s.frac * dq[0],
                s.frac * dq[1],
                s.frac * dq[2],
                s.frac * dq[3],
            ],
            out_of_range: s.excess > 0.0 || current_excess_a > 0.0,
            speed_excess_rad_s: s.excess,
            current_excess_a,
        }
    }

    /// Trilinear residual at a stencil plus the inverter model at (id, iq).
    #[inline]
    pub(crate) fn interpolate(&self, st: &Stencil, id_a: f64, iq_a: f64) -> Lookup {
        Lookup {
            dvq_v: self.inverter.dvq_v(id_a, iq_a) + st.weighted(&self.residual_v),
            out_of_range: st.out_of_range,
            speed_excess_rad_s: st.speed_excess_rad_s,
            current_excess_a: st.current_excess_a,
        }
    }

    /// Per node 1 where calibration filled it without a measured point nearby
    /// (`extrapolated`), else 0 (also for a table without node quality); weighted like
    /// the residual at a point, the share of its value that rests on no data.
    pub fn filled_mask(&self) -> Vec<f64> {
        (0..self.node_count())
            .map(|i| f64::from(u8::from(self.extrapolated.get(i).copied().unwrap_or(false))))
            .collect()
    }

    /// Both tables have identical axes (so a point falls in the same cells of both).
    pub fn same_grid(&self, other: &VoltageErrorTable) -> bool {
        self.speed_axis_rad_s == other.speed_axis_rad_s
            && self.id_axis_a == other.id_axis_a
            && self.iq_axis_a == other.iq_axis_a
    }
}

/// A point's cell on a table grid: corner positions (relative to `base`) in the
/// row-major values, their weights, and how far outside the grid the point lay.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub(crate) struct Stencil {
    base: usize,
    step_q: usize,
    step_d: usize,
    step_s: usize,
    /// Corners in the order (speed, id, iq) = 000, 001, 010, 011, 100, ... (iq fastest).
    weights: [f64; 8],
    out_of_range: bool,
    speed_excess_rad_s: f64,
    current_excess_a: f64,
}

impl Stencil {
    /// Trilinear interpolation of per-node `values` (row-major like the table's); a
    /// missing value reads as 0.
    #[inline(always)]
    pub(crate) fn weighted(&self, values: &[f64]) -> f64 {
        let at = |offset: usize| values.get(self.base + offset).copied().unwrap_or(0.0);
        let (q, d, s, w) = (self.step_q, self.step_d, self.step_s, &self.weights);
        w[0] * at(0)
            + w[1] * at(q)
            + w[2] * at(d)
            + w[3] * at(d + q)
            + w[4] * at(s)
            + w[5] * at(s + q)
            + w[6] * at(s + d)
            + w[7] * at(s + d + q)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::PI;

    #[test]
    fn axis_rejects_bad_nodes() {
        assert_eq!(Axis::new(vec![]), Err(AxisError::Empty));
        assert!(matches!(
            Axis::new(vec![0.0, f64::NAN]),
            Err(AxisError::NonFinite { index: 1, .. })
        ));
        let e = Axis::new(vec![0.0, 2.0, 2.0]).unwrap_err();
        assert!(matches!(e, AxisError::NotIncreasing { index: 2, .. }));
        assert!(e.to_string().contains("node 1"), "{e}");
        let u = Axis::uniform(-1.0, 1.0, 5).unwrap();
        assert_eq!(u.nodes(), &[-1.0, -0.5, 0.0, 0.5, 1.0]);
    }

    #[test]
    fn hinted_locate_equals_locate_for_any_hint() {
        let axes = [
            Axis::new(vec![0.0, 1.0, 3.0, 3.5, 10.0]).unwrap(),
            Axis::single(2.0).unwrap(),
            Axis::new(vec![-1.0, 1.0]).unwrap(),
        ];
        let xs = [
            -5.0,
            -1.0,
            0.0,
            0.5,
            1.0,
            2.9999,
            3.0,
            3.2,
            9.99,
            10.0,
            11.0,
            f64::NAN,
            f64::INFINITY,
        ];
        for axis in &axes {
            for &x in &xs {
                for start in 0..axis.len() + 3 {
                    let mut hint = start;
                    let (a, b) = (axis.locate(x), axis.locate_hinted(x, &mut hint));
                    assert_eq!(format!("{a:?}"), format!("{b:?}"), "x={x} hint={start}");
                }
            }
        }
    }

    #[test]
    fn locate_clamps_and_reports_excess() {
        let a = Axis::new(vec![0.0, 1.0, 3.0]).unwrap();
        let c = a.locate(2.0);
        assert_eq!((c.lower, c.upper, c.frac, c.excess), (1, 2, 0.5, 0.0));
        let c = a.locate(-2.0);
        assert_eq!((c.lower, c.upper, c.excess), (0, 0, 2.0));
        let c = a.locate(4.0);
        assert_eq!((c.lower, c.upper, c.excess), (2, 2, 1.0));
        assert_eq!(a.locate(f64::NAN).excess, f64::INFINITY);
        assert_eq!(Axis::single(5.0).unwrap().locate(-1e9).excess, 0.0);
    }

    /// Eq. (7)(8) averaged by brute force over one electrical period, with sinusoidal
    /// phase currents from the inverse power-invariant transform.
    fn brute_force_average(m: &InverterModel, id_a: f64, iq_a: f64) -> (f64, f64) {
        let steps = 200_000;
        let c = (2.0f64 / 3.0).sqrt();
        let magnitude_a = id_a.hypot(iq_a);
        let (mut sd, mut sq) = (0.0, 0.0);
        for n in 0..steps {
            // Half-step offset so no sample sits exactly on a zero crossing.
            let theta = 2.0 * PI * (n as f64 + 0.5) / steps as f64;
            let mut dvd = 0.0;
            let mut dvq = 0.0;
            for k in 0..3 {
                let th = theta - 2.0 * PI * k as f64 / 3.0;
                let i_phase = c * (id_a * th.cos() - iq_a * th.sin());
                let sgn = if i_phase > 0.0 {
                    1.0
                } else if i_phase < 0.0 {
                    -1.0
                } else {
                    0.0
                };
                let dv_phase = m.phase_error_v(magnitude_a) * sgn + m.r_device_ohm * i_phase;
                dvd += c * th.cos() * dv_phase;
                dvq -= c * th.sin() * dv_phase;
            }
            sd += dvd;
            sq += dvq;
        }
        (sd / steps as f64, sq / steps as f64)
    }

    #[test]
    fn six_step_constant_is_2_sqrt6_over_pi() {
        assert!((SIX_STEP_FUNDAMENTAL - 2.0 * 6f64.sqrt() / PI).abs() < 1e-15);
    }

    #[test]
    fn averaged_model_matches_brute_force_eq8() {
        let m = InverterModel {
            v_sat_v: 4.0,
            i_knee_a: 6.0,
            r_device_ohm: 2.0e-3,
        };
        for (id, iq) in [
            (-69.3, 103.9),
            (0.0, 50.0),
            (-120.0, 0.0),
            (3.0, -2.0),
            (-250.0, -180.0),
        ] {
            let (bd, bq) = brute_force_average(&m, id, iq);
            let (ad, aq) = m.dvdq_v(id, iq);
            assert!(
                (ad - bd).abs() < 1e-4 && (aq - bq).abs() < 1e-4,
                "({id},{iq}): model ({ad},{aq}) brute ({bd},{bq})"
            );
            assert_eq!(m.dvq_v(id, iq), aq);
        }
    }

    #[test]
    fn inverter_error_saturates_and_vanishes_at_zero() {
        let m = InverterModel {
            v_sat_v: 4.0,
            i_knee_a: 6.0,
            r_device_ohm: 0.0,
        };
        assert_eq!(m.dvdq_v(0.0, 0.0), (0.0, 0.0));
        let small = m.dvq_v(0.0, 1e-9);
        // Linear at small current, slope k·v_sat/i_knee.
        assert!(
            (small - SIX_STEP_FUNDAMENTAL * 4.0 / 6.0 * 1e-9).abs() < 1e-20,
            "{small}"
        );
        let big = m.dvq_v(0.0, 1e4);
        assert!((big - SIX_STEP_FUNDAMENTAL * 4.0).abs() < 0.01, "{big}");
        // Along the current: pure d-axis current gives no q-axis error.
        assert_eq!(m.dvq_v(-100.0, 0.0), 0.0);
        assert_eq!(InverterModel::zero().dvq_v(-40.0, 60.0), 0.0);
    }

    fn table() -> VoltageErrorTable {
        VoltageErrorTable::from_fn(
            30.0,
            Axis::new(vec![100.0, 500.0, 1000.0]).unwrap(),
            Axis::new(vec![-200.0, -100.0, 0.0]).unwrap(),
            Axis::new(vec![-100.0, 0.0, 50.0, 100.0]).unwrap(),
            InverterModel::zero(),
            |w, d, q| 1e-3 * w + 0.01 * d - 0.02 * q + 1e-5 * w * q,
        )
        .unwrap()
    }

    #[test]
    fn trilinear_is_exact_for_multilinear_functions() {
        let t = table();
        let f = |w: f64, d: f64, q: f64| 1e-3 * w + 0.01 * d - 0.02 * q + 1e-5 * w * q;
        for (w, d, q) in [
            (300.0, -150.0, 25.0),
            (750.0, -10.0, -60.0),
            (100.0, 0.0, 100.0),
        ] {
            let l = t.lookup(w, d, q);
            assert!((l.dvq_v - f(w, d, q)).abs() < 1e-12, "{l:?}");
            assert!(!l.out_of_range);
        }
        let l = t.lookup(2000.0, -300.0, 25.0);
        assert!(l.out_of_range);
        assert_eq!(l.speed_excess_rad_s, 1000.0);
        assert_eq!(l.current_excess_a, 100.0);
        assert!((l.dvq_v - f(1000.0, -200.0, 25.0)).abs() < 1e-12);
    }

    /// The share of weight on filled-in nodes: 0 at a measured node, 1 at a filled
    /// one, the trilinear weight between them; a table without node quality (missing
    /// flags) reads as measured.
    #[test]
    fn filled_share_is_the_weight_on_filled_in_nodes() {
        let mut t = table();
        let filled = t.index(1, 1, 2);
        t.extrapolated[filled] = true;
        let share = |t: &VoltageErrorTable, w, d, q| t.locate(w, d, q).weighted(&t.filled_mask());
        let (w, d) = (500.0, -100.0);
        assert_eq!(share(&t, w, d, 50.0), 1.0);
        assert_eq!(share(&t, w, d, 0.0), 0.0);
        assert!((share(&t, w, d, 25.0) - 0.5).abs() < 1e-12);
        assert!((share(&t, 750.0, d, 25.0) - 0.25).abs() < 1e-12);
        t.extrapolated.clear();
        assert_eq!(share(&t, w, d, 50.0), 0.0);
    }

    #[test]
    fn validate_reports_lengths_and_values() {
        let mut t = table();
        t.support.pop();
        assert_eq!(
            t.validate(),
            Err(TableError::Length {
                field: "support",
                expected: 36,
                found: 35
            })
        );
        let mut t = table();
        t.residual_v[7] = f64::INFINITY;
        assert!(matches!(
            t.validate(),
            Err(TableError::NonFinite { index: 7, .. })
        ));
        let mut t = table();
        t.sigma_v = -1.0;
        assert!(t.validate().is_err());
        // A broken table still looks up without panicking.
        let mut t = table();
        t.residual_v.clear();
        assert_eq!(t.lookup(300.0, -50.0, 10.0).dvq_v, 0.0);
    }
}
