//! The motor file (`motor.toml`): design parameters with their bounds and every
//! calibration option. Pure serde types; parsing the TOML text is the caller's job.
//!
//! Unknown keys are refused (`deny_unknown_fields`) so that a misspelt option is an
//! error instead of a silently ignored default. [`MotorFile::validate`] checks values
//! and names the offending key in its dotted path.

use super::segments::SteadyOptions;
use crate::params::MotorParameters;
use serde::{Deserialize, Serialize};

/// A design value and the interval a fit may move it in.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BoundedValue {
    pub value: f64,
    pub min: f64,
    pub max: f64,
}

/// An interval.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Bounds {
    pub min: f64,
    pub max: f64,
}

/// `[design]`: design values of eq. (1)-(3) with physical bounds (paper, eq. 4).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DesignParameters {
    /// Φn at T0, weber (power-invariant dq).
    pub flux_wb: BoundedValue,
    /// β, per kelvin (not per cent).
    pub beta_per_k: BoundedValue,
    pub ld_h: BoundedValue,
    /// Not identified (eq. 3 has no Lq); stored for the simulator and diagnosis.
    pub lq_h: f64,
    pub ra_ohm: BoundedValue,
    /// Bounds of the constant q-axis voltage error fitted with Ld (stage 2) and Ra
    /// (stage 3), volt.
    pub dvq_v: Bounds,
}

/// How ΔVq is represented between measured points.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Representation {
    /// Both are built and compared on held-out points; the better one is kept.
    Auto,
    /// The paper's table: ΔVq points interpolated on the grid alone.
    Table,
    /// The inverter model of eq. (7)(8) fitted to the points, plus a residual table.
    ModelResidual,
}

/// `[calibration.grid]`: the rectilinear grid of the voltage-error tables.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GridOptions {
    /// Speed nodes, min^-1. Empty: the calibrated speeds (clustered within
    /// `speed_cluster_rpm`).
    pub speed_rpm: Vec<f64>,
    /// Speeds closer than this are one calibrated speed, min^-1.
    pub speed_cluster_rpm: f64,
    /// d-current nodes, ampere. Empty: from the smallest to the largest measured id in
    /// steps of about `id_step_a`, always including 0.
    pub id_a: Vec<f64>,
    /// q-current nodes, ampere. Empty: as for id with `iq_step_a`.
    pub iq_a: Vec<f64>,
    pub id_step_a: f64,
    pub iq_step_a: f64,
    /// Candidate weights of the smoothness penalty (second differences) against the
    /// data, volt² per volt²; cross-validation picks one per table and representation.
    /// Larger is smoother; any positive weight also fills empty cells.
    pub smoothing: Vec<f64>,
}

impl Default for GridOptions {
    fn default() -> Self {
        Self {
            speed_rpm: Vec::new(),
            speed_cluster_rpm: 50.0,
            id_a: Vec::new(),
            iq_a: Vec::new(),
            id_step_a: 25.0,
            iq_step_a: 25.0,
            smoothing: vec![1e-6, 1e-5, 1e-4, 1e-3, 1e-2],
        }
    }
}

/// `[calibration.inverter]`: the parametric inverter model and the choice of
/// representation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct InverterOptions {
    pub representation: Representation,
    /// Bounds of the saturated per-phase error (dead time × f_sw × Vdc + device drop).
    pub v_sat_v: Bounds,
    /// Bounds of the current at which the error reaches half its saturation.
    pub i_knee_a: Bounds,
    /// Bounds of the device on-state slope resistance.
    pub r_device_ohm: Bounds,
    /// Folds of the cross-validation that compares the representations.
    pub holdout_folds: usize,
}

impl Default for InverterOptions {
    fn default() -> Self {
        Self {
            representation: Representation::Auto,
            v_sat_v: Bounds {
                min: 0.0,
                max: 20.0,
            },
            i_knee_a: Bounds {
                min: 0.05,
                max: 50.0,
            },
            r_device_ohm: Bounds {
                min: -0.05,
                max: 0.05,
            },
            holdout_folds: 5,
        }
    }
}

/// `[calibration]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CalibrationOptions {
    /// Magnet temperatures of the voltage-error tables, °C (paper: 30 and 70).
    pub table_temperatures_c: Vec<f64>,
    /// A point belongs to a table when its magnet temperature is within this of the
    /// table's temperature, kelvin.
    pub table_temperature_tolerance_c: f64,
    /// |id| or |iq| at or below this counts as zero, ampere.
    pub zero_current_tolerance_a: f64,
    /// Current magnitude separating the small and large regions, ampere.
    pub region_boundary_a: f64,
    /// Points slower than this are not used: eq. (3) divides by ωe, min^-1.
    pub min_speed_rpm: f64,
    /// Keep a second-order term of Φ(T) when stage 1's data show one beyond their
    /// scatter (the `flux_curvature` extension); false keeps eq. (2)'s straight line.
    pub flux_curvature: bool,
    pub steady: SteadyOptions,
    pub grid: GridOptions,
    pub inverter: InverterOptions,
}

impl Default for CalibrationOptions {
    fn default() -> Self {
        Self {
            table_temperatures_c: vec![30.0, 70.0],
            table_temperature_tolerance_c: 5.0,
            zero_current_tolerance_a: 2.0,
            region_boundary_a: 50.0,
            min_speed_rpm: 300.0,
            flux_curvature: true,
            steady: SteadyOptions::default(),
            grid: GridOptions::default(),
            inverter: InverterOptions::default(),
        }
    }
}

/// The whole motor file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MotorFile {
    /// Identifier written into the table file; the estimator refuses tables of another
    /// motor.
    pub motor_id: String,
    pub pole_pairs: u32,
    /// Reference temperature T0 of eq. (2), °C.
    pub t0_c: f64,
    pub design: DesignParameters,
    #[serde(default)]
    pub calibration: CalibrationOptions,
}

/// A motor-file value that cannot be used; `key` is its dotted path.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("`{key}` = {value}: {expected}")]
pub struct OptionError {
    pub key: String,
    pub value: String,
    pub expected: String,
}

fn err(key: &str, value: impl std::fmt::Display, expected: &str) -> OptionError {
    OptionError {
        key: key.to_string(),
        value: value.to_string(),
        expected: expected.to_string(),
    }
}

impl MotorFile {
    /// The design parameters as one set.
    pub fn design_parameters(&self) -> MotorParameters {
        let d = &self.design;
        MotorParameters {
            pole_pairs: self.pole_pairs,
            t0_c: self.t0_c,
            flux_wb: d.flux_wb.value,
            beta_per_k: d.beta_per_k.value,
            ld_h: d.ld_h.value,
            lq_h: d.lq_h,
            ra_ohm: d.ra_ohm.value,
        }
    }

    pub fn validate(&self) -> Result<(), OptionError> {
        if self.motor_id.trim().is_empty() {
            return Err(err("motor_id", "\"\"", "must name the motor"));
        }
        if self.pole_pairs == 0 {
            return Err(err("pole_pairs", 0, "must be at least 1"));
        }
        if !self.t0_c.is_finite() {
            return Err(err("t0_c", self.t0_c, "must be a finite temperature in °C"));
        }
        let d = &self.design;
        for (key, b) in [
            ("design.flux_wb", d.flux_wb),
            ("design.beta_per_k", d.beta_per_k),
            ("design.ld_h", d.ld_h),
            ("design.ra_ohm", d.ra_ohm),
        ] {
            check_bounded(key, b)?;
        }
        if !(d.flux_wb.min > 0.0) {
            return Err(err("design.flux_wb.min", d.flux_wb.min, "must be positive"));
        }
        if !(d.beta_per_k.max < 0.0) || d.beta_per_k.min < -0.1 {
            return Err(err(
                "design.beta_per_k",
                format!("[{}, {}]", d.beta_per_k.min, d.beta_per_k.max),
                "must lie in (-0.1, 0) per kelvin (NdFeB about -0.001; not in %)",
            ));
        }
        if !(d.ld_h.min > 0.0) {
            return Err(err(
                "design.ld_h.min",
                d.ld_h.min,
                "must be positive (henry)",
            ));
        }
        if !(d.lq_h > 0.0 && d.lq_h.is_finite()) {
            return Err(err("design.lq_h", d.lq_h, "must be positive (henry)"));
        }
        if d.ra_ohm.min < 0.0 {
            return Err(err(
                "design.ra_ohm.min",
                d.ra_ohm.min,
                "must not be negative",
            ));
        }
        check_bounds("design.dvq_v", d.dvq_v)?;
        self.design_parameters()
            .validate()
            .map_err(|e| err(&format!("design.{}.value", e.field), e.value, e.reason))?;
        self.calibration.validate()
    }
}

fn check_bounded(key: &str, b: BoundedValue) -> Result<(), OptionError> {
    for (part, v) in [("value", b.value), ("min", b.min), ("max", b.max)] {
        if !v.is_finite() {
            return Err(err(&format!("{key}.{part}"), v, "must be a finite number"));
        }
    }
    if !(b.min <= b.value && b.value <= b.max) {
        return Err(err(
            key,
            format!("value {} min {} max {}", b.value, b.min, b.max),
            "needs min <= value <= max",
        ));
    }
    Ok(())
}

fn check_bounds(key: &str, b: Bounds) -> Result<(), OptionError> {
    if !(b.min.is_finite() && b.max.is_finite() && b.min <= b.max) {
        return Err(err(
            key,
            format!("min {} max {}", b.min, b.max),
            "needs finite min <= max",
        ));
    }
    Ok(())
}

fn check_axis(key: &str, nodes: &[f64]) -> Result<(), OptionError> {
    for (i, w) in nodes.windows(2).enumerate() {
        if !(w[1] > w[0]) {
            return Err(err(
                &format!("{key}[{}]", i + 1),
                w[1],
                "nodes must be finite and strictly increasing",
            ));
        }
    }
    if let Some(v) = nodes.iter().find(|v| !v.is_finite()) {
        return Err(err(key, v, "nodes must be finite"));
    }
    Ok(())
}

impl CalibrationOptions {
    pub fn validate(&self) -> Result<(), OptionError> {
        let k = "calibration";
        if self.table_temperatures_c.is_empty() {
            return Err(err(
                &format!("{k}.table_temperatures_c"),
                "[]",
                "give at least one table temperature (the paper uses [30, 70])",
            ));
        }
        if self.table_temperatures_c.len() > pmtemp_shared::MAX_TABLES {
            return Err(err(
                &format!("{k}.table_temperatures_c"),
                self.table_temperatures_c.len(),
                "too many tables: at most MAX_TABLES (4)",
            ));
        }
        check_axis(
            &format!("{k}.table_temperatures_c"),
            &self.table_temperatures_c,
        )?;
        for (key, v, positive) in [
            (
                "table_temperature_tolerance_c",
                self.table_temperature_tolerance_c,
                true,
            ),
            (
                "zero_current_tolerance_a",
                self.zero_current_tolerance_a,
                false,
            ),
            ("region_boundary_a", self.region_boundary_a, false),
            ("min_speed_rpm", self.min_speed_rpm, false),
        ] {
            if !v.is_finite() || v < 0.0 || (positive && v == 0.0) {
                return Err(err(
                    &format!("{k}.{key}"),
                    v,
                    if positive {
                        "must be positive"
                    } else {
                        "must be zero or positive"
                    },
                ));
            }
        }
        if self.region_boundary_a <= self.zero_current_tolerance_a {
            return Err(err(
                &format!("{k}.region_boundary_a"),
                self.region_boundary_a,
                "must exceed zero_current_tolerance_a",
            ));
        }
        self.steady
            .validate()
            .map_err(|e| err(&format!("{k}.steady.{}", e.key), e.value, e.expected))?;
        let g = &self.grid;
        check_axis(&format!("{k}.grid.speed_rpm"), &g.speed_rpm)?;
        check_axis(&format!("{k}.grid.id_a"), &g.id_a)?;
        check_axis(&format!("{k}.grid.iq_a"), &g.iq_a)?;
        for (key, v) in [
            ("speed_cluster_rpm", g.speed_cluster_rpm),
            ("id_step_a", g.id_step_a),
            ("iq_step_a", g.iq_step_a),
        ] {
            if !(v > 0.0 && v.is_finite()) {
                return Err(err(&format!("{k}.grid.{key}"), v, "must be positive"));
            }
        }
        if g.smoothing.is_empty() {
            return Err(err(
                &format!("{k}.grid.smoothing"),
                "[]",
                "give at least one candidate weight, e.g. [1e-4]",
            ));
        }
        if let Some(v) = g.smoothing.iter().find(|v| !(**v > 0.0 && v.is_finite())) {
            return Err(err(
                &format!("{k}.grid.smoothing"),
                v,
                "candidates must be positive numbers",
            ));
        }
        let inv = &self.inverter;
        check_bounds(&format!("{k}.inverter.v_sat_v"), inv.v_sat_v)?;
        check_bounds(&format!("{k}.inverter.i_knee_a"), inv.i_knee_a)?;
        check_bounds(&format!("{k}.inverter.r_device_ohm"), inv.r_device_ohm)?;
        if !(inv.i_knee_a.min > 0.0) {
            return Err(err(
                &format!("{k}.inverter.i_knee_a.min"),
                inv.i_knee_a.min,
                "must be positive",
            ));
        }
        if inv.holdout_folds < 2 {
            return Err(err(
                &format!("{k}.inverter.holdout_folds"),
                inv.holdout_folds,
                "must be at least 2",
            ));
        }
        Ok(())
    }
}
