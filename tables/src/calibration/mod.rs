//! Calibration: from bench recordings with a magnet thermocouple to a
//! [`CalibratedModel`] (paper, sections 4 and 5).
//!
//! The flow follows the paper's, with the choices it leaves open made explicit:
//!
//! 1. **Steady segments** ([`segments`]): currents and speed constant within tolerance
//!    for long enough, the transient after each step dropped, every channel averaged.
//! 2. **Classification** ([`points`]): zero current (stage 1), the three sign
//!    conditions (stages 2 and 3), general; small or large current; which table
//!    temperature the magnet was near.
//! 3. **Stages** ([`stages`]): Φn and β from the no-load flux; Ld and ΔVq from
//!    id < 0, iq = 0 (eq. 5); Ra and ΔVq from id = 0, iq ≷ 0 (eq. 6); each by bounded
//!    least squares ([`lsq`]), per current region, reporting solutions on a bound.
//! 4. **Voltage-error tables** ([`voltage_tables`]): eq. (9)(10) per table temperature
//!    over (speed, id, iq), scattered points to a grid ([`grid`]), with the inverter
//!    model of eq. (7)(8) fitted to them ([`inverter_fit`]) when cross-validation says
//!    that interpolates better.
//! 5. **Channel references** ([`references`]): the mean of every other recorded
//!    channel over each table's segments, stored in the model for later extensions.
//! 6. **Scoring** ([`evaluate`]): the estimator run offline over a recording and its
//!    error against the thermocouple on steady segments (`pmtemp estimate`, the report).
//!
//! ## One parameter set under the tables
//! The estimator picks its parameter set by sign condition and current region, and
//! interpolates the tables across those borders. If the sets differed, the ΔVq at a
//! node computed with one set would be interpolated into a cell evaluated with another:
//! a jump of `ωe ΔLd id` — volts at high speed and large id — smeared over a cell, tens
//! of kelvin. The table model therefore uses one *reference* set everywhere (Φn, β from
//! stage 1; Ld and Ra from the large-current fits of stages 2 and 3, which the inverter
//! non-linearity disturbs least), and the tables absorb what the set does not describe,
//! exactly as eq. (10) intends. The per-condition sets of the paper's section 4 are
//! kept, reported, and used by the "fitted parameters" variant ([`Variant::Fitted`]).
//!
//! Everything here is pure: recordings in, model and findings out. Reading files and
//! drawing the report belong to the command line tool.

pub mod evaluate;
pub mod grid;
pub mod inverter_fit;
pub mod lsq;
pub mod options;
pub mod points;
pub mod references;
pub mod segments;
pub mod stages;
pub mod voltage_tables;

use crate::extension::ModelExtension;
use crate::model::{CalibratedModel, CreationInfo, ModelError, ParameterSigma};
use crate::params::{CurrentRegion, MotorParameters, OperatingCondition, ParameterSets};
use crate::recording::{Recording, names};
use crate::thermal::MagnetHeatingRate;
use crate::voltage_error::{Axis, InverterModel, VoltageErrorTable};
use inverter_fit::DvqPoint;
use options::{MotorFile, OptionError};
use points::{Classifier, PointClass, SteadyPoint};
use segments::SegmentReport;
use stages::{FluxFit, LinearFit, Stage, StageError};
use voltage_tables::{TableBuild, TableBuildError};

/// Long steps report their progress here (the command line draws bars).
pub trait Progress {
    fn begin(&mut self, step: &str, total: u64);
    fn advance(&mut self, done: u64);
    fn end(&mut self);
}

/// No progress reporting.
pub struct NoProgress;

impl Progress for NoProgress {
    fn begin(&mut self, _step: &str, _total: u64) {}
    fn advance(&mut self, _done: u64) {}
    fn end(&mut self) {}
}

/// Steady segments of one recording, as detection found them.
#[derive(Debug, Clone)]
pub struct RecordingSegments {
    /// How the recording is called in messages (its file name).
    pub name: String,
    pub report: SegmentReport,
}

/// Why calibration stopped.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CalibrationError {
    #[error("motor file: {0}")]
    Options(#[from] OptionError),
    #[error(
        "{recording}: no `t_magnet_c` column; calibration needs the magnet thermocouple: record it as column `t_magnet_c` (°C), or map your logger's column with `--columns t_magnet_c=NAME`"
    )]
    NoThermocouple { recording: String },
    #[error("no recordings given; pass bench recordings with --data")]
    NoRecordings,
    #[error(
        "no usable steady segment in any recording ({rows} rows; {why}); hold currents and speed constant for at least settle_s + min_steady_s = {needed_s} s per step, or relax calibration.steady"
    )]
    NoSteadySegments {
        rows: usize,
        why: String,
        needed_s: f64,
    },
    #[error(transparent)]
    Stage(#[from] StageError),
    #[error(transparent)]
    Table(#[from] TableBuildError),
    #[error("the calibrated model is not usable: {0}")]
    Model(#[from] ModelError),
}

/// What a steady point was used for, or why not.
#[derive(Debug, Clone, PartialEq, Default, serde::Serialize)]
pub struct PointUse {
    pub stage: Option<Stage>,
    pub table: Option<usize>,
    /// Set when the point was not used at all.
    pub dropped: Option<DropReason>,
}

/// Why a steady point was not used.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Serialize)]
pub enum DropReason {
    /// |speed| below `calibration.min_speed_rpm`.
    LowSpeed,
    /// The thermocouple reading was not finite in the segment.
    NoTemperature,
    /// Not a sign condition or zero current, and not near any table temperature.
    NoTableTemperature,
}

impl DropReason {
    pub fn describe(self) -> &'static str {
        match self {
            DropReason::LowSpeed => "slower than calibration.min_speed_rpm",
            DropReason::NoTemperature => "no finite thermocouple reading",
            DropReason::NoTableTemperature => {
                "general (id, iq) point not within calibration.table_temperature_tolerance_c of any table temperature"
            }
        }
    }
}

/// The estimator model variants of the paper's figures.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub enum Variant {
    /// Design parameters, ΔVq = 0 (paper, Fig. 2, "design").
    Design,
    /// The staged fit per sign condition and region with its constant ΔVq (Fig. 2).
    Fitted,
    /// Reference parameters and the first table only (Fig. 4).
    OneTable,
    /// Reference parameters and every table with selection (Fig. 7).
    TwoTables,
}

impl Variant {
    pub const ALL: [Variant; 4] = [
        Variant::Design,
        Variant::Fitted,
        Variant::OneTable,
        Variant::TwoTables,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Variant::Design => "design parameters",
            Variant::Fitted => "fitted parameters",
            Variant::OneTable => "one table",
            Variant::TwoTables => "two tables",
        }
    }
}

/// Summary of one recording's preprocessing.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct RecordingSummary {
    pub name: String,
    pub rows: usize,
    pub steady_runs: usize,
    pub segments: usize,
    pub discarded: Vec<(segments::DiscardReason, usize)>,
}

/// Everything calibration found.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Calibration {
    pub motor_id: String,
    pub design: MotorParameters,
    pub recordings: Vec<RecordingSummary>,
    pub points: Vec<SteadyPoint>,
    pub point_use: Vec<PointUse>,
    pub flux: FluxFit,
    /// Stage 2 and 3 fits: (condition, region) for each of the three sign conditions.
    pub linear: Vec<LinearFit>,
    /// One set per sign condition and region (paper, section 4).
    pub fitted_sets: ParameterSets,
    /// The set under the tables (see the module documentation).
    pub reference: MotorParameters,
    pub tables: Vec<TableBuild>,
    #[serde(skip)]
    pub model: CalibratedModel,
    #[serde(skip)]
    zero_current_tolerance_a: f64,
    #[serde(skip)]
    region_boundary_a: f64,
    #[serde(skip)]
    table_temperatures_c: Vec<f64>,
}

/// Check that a recording can be calibrated from (before the expensive detection).
pub fn check_recording(name: &str, recording: &Recording) -> Result<(), CalibrationError> {
    if recording.t_magnet_c.is_none() {
        return Err(CalibrationError::NoThermocouple {
            recording: name.to_string(),
        });
    }
    Ok(())
}

/// Calibrate from the steady segments of the recordings.
pub fn calibrate(
    motor: &MotorFile,
    recordings: &[RecordingSegments],
    progress: &mut dyn Progress,
) -> Result<Calibration, CalibrationError> {
    motor.validate()?;
    if recordings.is_empty() {
        return Err(CalibrationError::NoRecordings);
    }
    let opt = &motor.calibration;
    let design = motor.design_parameters();
    let classifier = Classifier {
        zero_current_tolerance_a: opt.zero_current_tolerance_a,
        region_boundary_a: opt.region_boundary_a,
        table_temperatures_c: opt.table_temperatures_c.clone(),
        table_temperature_tolerance_c: opt.table_temperature_tolerance_c,
    };
    let rad_s_per_rpm = motor.pole_pairs as f64 * std::f64::consts::TAU / 60.0;

    // Points.
    let mut points = Vec::new();
    let mut summaries = Vec::new();
    for (k, r) in recordings.iter().enumerate() {
        if r.report.channel_index(names::T_MAGNET_C).is_none() {
            return Err(CalibrationError::NoThermocouple {
                recording: r.name.clone(),
            });
        }
        let p = points::steady_points(&r.report, k, &classifier).ok_or_else(|| {
            CalibrationError::NoThermocouple {
                recording: r.name.clone(),
            }
        })?;
        summaries.push(RecordingSummary {
            name: r.name.clone(),
            rows: r.report.rows,
            steady_runs: r.report.runs_used,
            segments: r.report.segments.len(),
            discarded: r.report.discard_counts(),
        });
        points.extend(p);
    }
    if points.is_empty() {
        let rows = recordings.iter().map(|r| r.report.rows).sum();
        let mut why: Vec<String> = Vec::new();
        let mut counts: Vec<(segments::DiscardReason, usize)> = Vec::new();
        for r in recordings {
            for (reason, n) in r.report.discard_counts() {
                match counts.iter_mut().find(|(x, _)| *x == reason) {
                    Some((_, c)) => *c += n,
                    None => counts.push((reason, n)),
                }
            }
        }
        for (reason, n) in counts {
            why.push(format!("{n} runs {}", reason.describe()));
        }
        if why.is_empty() {
            why.push("no runs at all".into());
        }
        return Err(CalibrationError::NoSteadySegments {
            rows,
            why: why.join(", "),
            needed_s: opt.steady.settle_s + opt.steady.min_steady_s,
        });
    }
    let min_speed = opt.min_speed_rpm * rad_s_per_rpm;
    let mut point_use: Vec<PointUse> = points
        .iter()
        .map(|p| PointUse {
            dropped: if !p.has_thermocouple() {
                Some(DropReason::NoTemperature)
            } else if p.omega_e_rad_s.abs() < min_speed || p.omega_e_rad_s.abs() == 0.0 {
                Some(DropReason::LowSpeed)
            } else {
                None
            },
            ..PointUse::default()
        })
        .collect();
    let usable =
        |class: PointClass, region: Option<CurrentRegion>, point_use: &[PointUse]| -> Vec<usize> {
            points
                .iter()
                .enumerate()
                .filter(|(i, p)| {
                    point_use[*i].dropped.is_none()
                        && p.class == class
                        && region.is_none_or(|r| p.region == r)
                })
                .map(|(i, _)| i)
                .collect()
        };

    // Stage 1.
    progress.begin("stage 1: flux and temperature coefficient", 1);
    let zero = usable(PointClass::ZeroCurrent, None, &point_use);
    let zero_refs: Vec<&SteadyPoint> = zero.iter().map(|&i| &points[i]).collect();
    let mut flux = stages::fit_flux(
        &zero_refs,
        motor.t0_c,
        motor.design.flux_wb,
        motor.design.beta_per_k,
    )?;
    if !opt.flux_curvature {
        flux.curvature = None;
    }
    for &i in &zero {
        point_use[i].stage = Some(Stage::Flux);
    }
    progress.end();

    // Stages 2 and 3.
    progress.begin("stages 2-3: Ld, Ra and constant ΔVq per condition", 6);
    let mut linear = Vec::new();
    let mut ld_by_region = [design.ld_h; 2];
    for region in CurrentRegion::ALL {
        let idx = usable(PointClass::NegativeIdZeroIq, Some(region), &point_use);
        let refs: Vec<&SteadyPoint> = idx.iter().map(|&i| &points[i]).collect();
        let fit = stages::fit_linear(
            Stage::Inductance,
            PointClass::NegativeIdZeroIq,
            region,
            &refs,
            stages::Fixed {
                t0_c: motor.t0_c,
                flux_wb: flux.flux_wb,
                beta_per_k: flux.beta_per_k,
                ld_h: design.ld_h,
                ra_ohm: design.ra_ohm,
            },
            motor.design.ld_h,
            motor.design.dvq_v,
        )?;
        ld_by_region[region as usize] = fit.coefficient;
        for &i in &idx {
            point_use[i].stage = Some(Stage::Inductance);
        }
        linear.push(fit);
        progress.advance(1);
    }
    let mut ra_by = [[design.ra_ohm; 2]; 2]; // [positive, negative][region]
    for (sign, class) in [PointClass::ZeroIdPositiveIq, PointClass::ZeroIdNegativeIq]
        .into_iter()
        .enumerate()
    {
        for region in CurrentRegion::ALL {
            let idx = usable(class, Some(region), &point_use);
            let refs: Vec<&SteadyPoint> = idx.iter().map(|&i| &points[i]).collect();
            let fit = stages::fit_linear(
                Stage::Resistance,
                class,
                region,
                &refs,
                stages::Fixed {
                    t0_c: motor.t0_c,
                    flux_wb: flux.flux_wb,
                    beta_per_k: flux.beta_per_k,
                    ld_h: ld_by_region[region as usize],
                    ra_ohm: design.ra_ohm,
                },
                motor.design.ra_ohm,
                motor.design.dvq_v,
            )?;
            ra_by[sign][region as usize] = fit.coefficient;
            for &i in &idx {
                point_use[i].stage = Some(Stage::Resistance);
            }
            linear.push(fit);
            progress.advance(1);
        }
    }
    progress.end();

    let base = MotorParameters {
        flux_wb: flux.flux_wb,
        beta_per_k: flux.beta_per_k,
        ..design
    };
    let mut sets = [[base; 2]; 4];
    for region in CurrentRegion::ALL {
        let r = region as usize;
        let ld = ld_by_region[r];
        let ra_mean = 0.5 * (ra_by[0][r] + ra_by[1][r]);
        sets[OperatingCondition::NegativeIdZeroIq as usize][r] = MotorParameters {
            ld_h: ld,
            ra_ohm: ra_mean,
            ..base
        };
        sets[OperatingCondition::ZeroIdPositiveIq as usize][r] = MotorParameters {
            ld_h: ld,
            ra_ohm: ra_by[0][r],
            ..base
        };
        sets[OperatingCondition::ZeroIdNegativeIq as usize][r] = MotorParameters {
            ld_h: ld,
            ra_ohm: ra_by[1][r],
            ..base
        };
        sets[OperatingCondition::General as usize][r] = MotorParameters {
            ld_h: ld,
            ra_ohm: ra_mean,
            ..base
        };
    }
    let fitted_sets = ParameterSets {
        zero_current_tolerance_a: opt.zero_current_tolerance_a,
        region_boundary_a: opt.region_boundary_a,
        sets,
    };
    let large = CurrentRegion::Large as usize;
    let reference = MotorParameters {
        ld_h: ld_by_region[large],
        ra_ohm: 0.5 * (ra_by[0][large] + ra_by[1][large]),
        ..base
    };

    // Tables.
    let n_tables = opt.table_temperatures_c.len();
    progress.begin(
        "voltage-error tables (fit, cross-validation)",
        n_tables as u64,
    );
    let mut tables = Vec::new();
    for (k, &temperature_c) in opt.table_temperatures_c.iter().enumerate() {
        let mut dvq = Vec::new();
        for (i, p) in points.iter().enumerate() {
            if point_use[i].dropped.is_some() || p.table != Some(k) {
                continue;
            }
            dvq.push(DvqPoint {
                omega_e_rad_s: p.omega_e_rad_s,
                id_a: p.id_a,
                iq_a: p.iq_a,
                // With a bend in Φ(T) the table holds ΔVq at its own temperature; the
                // extension adds the bend's change from there.
                dvq_v: reference.dvq_for_temperature_v(
                    p.vq_ref_v,
                    p.omega_e_rad_s,
                    p.id_a,
                    p.iq_a,
                    p.t_magnet_c,
                ) - flux.curvature.map_or(0.0, |c| {
                    c.flux_change_wb(p.t_magnet_c, temperature_c, reference.t0_c) * p.omega_e_rad_s
                }),
                volts_per_kelvin: reference.flux_wb * reference.beta_per_k * p.omega_e_rad_s,
            });
            point_use[i].table = Some(k);
        }
        let build = voltage_tables::build_table(
            temperature_c,
            &dvq,
            &opt.grid,
            &opt.inverter,
            rad_s_per_rpm,
            opt.table_temperature_tolerance_c,
            opt.zero_current_tolerance_a,
        )?;
        tables.push(build);
        progress.advance(1);
    }
    progress.end();
    // Every usable sign-condition or zero-current point went to a stage and every usable
    // point near a table temperature to its table; what is left is general and far from
    // every table temperature.
    for u in point_use.iter_mut() {
        if u.dropped.is_none() && u.stage.is_none() && u.table.is_none() {
            u.dropped = Some(DropReason::NoTableTemperature);
        }
    }

    // Every segment a table was built from, whatever else it served: the conditions
    // of the auxiliary channels under which that table is right.
    let table_segments: Vec<(usize, &SegmentReport, &segments::Segment)> = points
        .iter()
        .zip(&point_use)
        .filter(|(_, u)| u.dropped.is_none())
        .filter_map(|(p, u)| {
            let report = &recordings.get(p.recording)?.report;
            Some((u.table?, report, report.segments.get(p.segment)?))
        })
        .collect();
    let channel_references = references::calibration_references(&table_segments, n_tables);
    let heating_rate = magnet_heating_rate(recordings);

    let model = CalibratedModel {
        motor_id: motor.motor_id.clone(),
        created: CreationInfo::now(format!(
            "pmtemp calibrate from {}",
            recordings
                .iter()
                .map(|r| r.name.as_str())
                .collect::<Vec<_>>()
                .join(", ")
        )),
        parameters: ParameterSets::uniform(
            reference,
            opt.zero_current_tolerance_a,
            opt.region_boundary_a,
        ),
        parameter_sigma_pct: [[ParameterSigma::ZERO; 2]; 4],
        tables: tables.iter().map(|t| t.table.clone()).collect(),
        extension: ModelExtension {
            terms: flux
                .curvature
                .map(|c| c.extension_terms())
                .unwrap_or_default(),
        },
        channel_references,
        thermal: None,
        heating_rate,
    };
    model.validate()?;
    Ok(Calibration {
        motor_id: motor.motor_id.clone(),
        design,
        recordings: summaries,
        points,
        point_use,
        flux,
        linear,
        fitted_sets,
        reference,
        tables,
        model,
        zero_current_tolerance_a: opt.zero_current_tolerance_a,
        region_boundary_a: opt.region_boundary_a,
        table_temperatures_c: opt.table_temperatures_c.clone(),
    })
}

impl Calibration {
    /// The model of one variant, for comparisons (the calibrated model is
    /// [`Variant::TwoTables`]).
    pub fn variant(&self, variant: Variant) -> Result<CalibratedModel, ModelError> {
        let mut m = self.model.clone();
        match variant {
            Variant::TwoTables => {}
            Variant::OneTable => m.tables.truncate(1),
            Variant::Design => {
                // Design parameters know nothing the calibration measured.
                m.extension = ModelExtension::default();
                m.parameters = ParameterSets::uniform(
                    self.design,
                    self.zero_current_tolerance_a,
                    self.region_boundary_a,
                );
                m.tables = vec![VoltageErrorTable::zero(self.table_temperatures_c[0])];
            }
            Variant::Fitted => {
                // The paper's section 4 model as it is, for comparison.
                m.extension = ModelExtension::default();
                m.parameters = self.fitted_sets.clone();
                m.tables = vec![self.stage_constant_table()?];
            }
        }
        // One reference per remaining table; the single table of the design and fitted
        // variants stands at the first table temperature, so it keeps the first.
        for r in &mut m.channel_references {
            r.per_table.truncate(m.tables.len());
        }
        m.validate()?;
        Ok(m)
    }

    /// The fitted constant ΔVq of stages 2 and 3 as a table over (id, iq): on the axes
    /// it is the constant of the sign condition and region that point belongs to;
    /// elsewhere (general points, which section 4 cannot describe) the constant of the
    /// sign of iq (ΔVq follows iq's sign) or of id < 0 when iq = 0, by region.
    fn stage_constant_table(&self) -> Result<VoltageErrorTable, ModelError> {
        let tol = self.zero_current_tolerance_a;
        let b = self.region_boundary_a;
        let limit = 2.0 * b.max(1.0)
            + self
                .points
                .iter()
                .map(|p| p.id_a.abs().max(p.iq_a.abs()))
                .fold(0.0, f64::max);
        let eps = (0.01 * b).max(1e-3);
        let mut nodes = vec![0.0, tol + eps, b - eps, b + eps, limit];
        nodes.retain(|x| *x >= 0.0);
        nodes.sort_by(f64::total_cmp);
        nodes.dedup_by(|a, b| (*a - *b).abs() < 1e-9);
        let mut sym: Vec<f64> = nodes.iter().skip(1).rev().map(|x| -x).collect();
        sym.extend(nodes.iter().copied());
        let dvq = |class: PointClass, region: CurrentRegion| -> f64 {
            self.linear
                .iter()
                .find(|f| f.class == class && f.region == region)
                .map_or(0.0, |f| f.dvq_v)
        };
        let axis = |v: Vec<f64>| {
            Axis::new(v).map_err(|source| crate::voltage_error::TableError::Axis {
                axis: "stage constants",
                source,
            })
        };
        let id_axis = axis(nodes.iter().rev().map(|x| -x).collect())
            .map_err(|source| ModelError::Table { index: 0, source })?;
        let iq_axis = axis(sym).map_err(|source| ModelError::Table { index: 0, source })?;
        let speed_axis = Axis::single(0.0).map_err(|source| ModelError::Table {
            index: 0,
            source: crate::voltage_error::TableError::Axis {
                axis: "speed",
                source,
            },
        })?;
        VoltageErrorTable::from_fn(
            self.table_temperatures_c[0],
            speed_axis,
            id_axis,
            iq_axis,
            InverterModel::zero(),
            |_w, id, iq| {
                let region = if id.hypot(iq) <= b {
                    CurrentRegion::Small
                } else {
                    CurrentRegion::Large
                };
                if id.abs() <= tol && iq.abs() <= tol {
                    0.0
                } else if iq > tol {
                    dvq(PointClass::ZeroIdPositiveIq, region)
                } else if iq < -tol {
                    dvq(PointClass::ZeroIdNegativeIq, region)
                } else {
                    dvq(PointClass::NegativeIdZeroIq, region)
                }
            },
        )
        .map_err(|source| ModelError::Table { index: 0, source })
    }

    /// Number of points per drop reason.
    pub fn drop_counts(&self) -> Vec<(DropReason, usize)> {
        let mut out: Vec<(DropReason, usize)> = Vec::new();
        for u in &self.point_use {
            if let Some(r) = u.dropped {
                match out.iter_mut().find(|(x, _)| *x == r) {
                    Some((_, n)) => *n += 1,
                    None => out.push((r, 1)),
                }
            }
        }
        out.sort();
        out
    }
}

/// Detect segments in in-memory recordings and calibrate (convenience for tests and
/// small data; the command line streams detection instead).
/// The magnet's heating pace over the steady segments of every recording with a
/// thermocouple (see [`MagnetHeatingRate`]).
fn magnet_heating_rate(recordings: &[RecordingSegments]) -> Option<MagnetHeatingRate> {
    let per_recording: Vec<Vec<(f64, f64)>> = recordings
        .iter()
        .filter_map(|r| {
            let i = r.report.channel_index(names::T_MAGNET_C)?;
            Some(
                r.report
                    .segments
                    .iter()
                    .map(|s| (0.5 * (s.t_start_s + s.t_end_s), s.means[i]))
                    .filter(|(_, t)| t.is_finite())
                    .collect(),
            )
        })
        .collect();
    MagnetHeatingRate::from_segments(per_recording.iter().map(Vec::as_slice))
}

pub fn calibrate_recordings(
    motor: &MotorFile,
    recordings: &[(&str, &Recording)],
    progress: &mut dyn Progress,
) -> Result<Calibration, CalibrationError> {
    motor.validate()?;
    let mut segs = Vec::new();
    for (name, r) in recordings {
        check_recording(name, r)?;
        segs.push(RecordingSegments {
            name: name.to_string(),
            report: segments::detect_segments(r, motor.calibration.steady, motor.pole_pairs),
        });
    }
    calibrate(motor, &segs, progress)
}
