//! Steady operating points: one per steady segment, with the averages the stages need,
//! sorted by what they can teach (paper, section 4.3 flow, step 2).

use super::segments::{Segment, SegmentReport};
use crate::params::{CurrentRegion, OperatingCondition, ParameterSets};
use crate::recording::names;

/// What a steady point can be used for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Serialize)]
pub enum PointClass {
    /// Both currents within the zero tolerance: no-load back-EMF (stage 1).
    ZeroCurrent,
    /// id < 0, iq = 0 (stage 2).
    NegativeIdZeroIq,
    /// id = 0, iq > 0 (stage 3, motoring).
    ZeroIdPositiveIq,
    /// id = 0, iq < 0 (stage 3, generating).
    ZeroIdNegativeIq,
    /// Anything else (voltage-error tables only).
    General,
}

impl PointClass {
    pub const ALL: [PointClass; 5] = [
        PointClass::ZeroCurrent,
        PointClass::NegativeIdZeroIq,
        PointClass::ZeroIdPositiveIq,
        PointClass::ZeroIdNegativeIq,
        PointClass::General,
    ];

    pub fn name(self) -> &'static str {
        match self {
            PointClass::ZeroCurrent => "zero current",
            PointClass::NegativeIdZeroIq => "id<0,iq=0",
            PointClass::ZeroIdPositiveIq => "id=0,iq>0",
            PointClass::ZeroIdNegativeIq => "id=0,iq<0",
            PointClass::General => "general",
        }
    }

    /// The estimator's operating condition for this class (zero current is general).
    pub fn condition(self) -> OperatingCondition {
        match self {
            PointClass::NegativeIdZeroIq => OperatingCondition::NegativeIdZeroIq,
            PointClass::ZeroIdPositiveIq => OperatingCondition::ZeroIdPositiveIq,
            PointClass::ZeroIdNegativeIq => OperatingCondition::ZeroIdNegativeIq,
            PointClass::ZeroCurrent | PointClass::General => OperatingCondition::General,
        }
    }
}

/// Averages of one steady segment.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct SteadyPoint {
    /// Index of the recording among the calibration inputs.
    pub recording: usize,
    /// Index of the segment within its recording's [`SegmentReport`].
    pub segment: usize,
    pub t_start_s: f64,
    pub t_end_s: f64,
    pub rows: usize,
    pub omega_e_rad_s: f64,
    /// The currents eq. (3) is evaluated with: the references when the recording has
    /// them (as the paper and the estimator do), else the measured currents.
    pub id_a: f64,
    pub iq_a: f64,
    pub vd_ref_v: f64,
    pub vq_ref_v: f64,
    /// Thermocouple mean; NaN when the recording has none.
    pub t_magnet_c: f64,
    /// Thermocouple spread within the segment (max − min), kelvin.
    pub t_magnet_spread_k: f64,
    pub vdc_v: Option<f64>,
    pub t_winding_c: Option<f64>,
    pub class: PointClass,
    pub region: CurrentRegion,
    /// Index into the table temperatures whose tolerance band holds `t_magnet_c`.
    pub table: Option<usize>,
}

impl SteadyPoint {
    pub fn current_magnitude_a(&self) -> f64 {
        self.id_a.hypot(self.iq_a)
    }

    pub fn has_thermocouple(&self) -> bool {
        self.t_magnet_c.is_finite()
    }
}

/// Classification thresholds.
#[derive(Debug, Clone, PartialEq)]
pub struct Classifier {
    pub zero_current_tolerance_a: f64,
    pub region_boundary_a: f64,
    pub table_temperatures_c: Vec<f64>,
    pub table_temperature_tolerance_c: f64,
}

impl Classifier {
    pub fn class_of(&self, id_a: f64, iq_a: f64) -> (PointClass, CurrentRegion) {
        let tol = self.zero_current_tolerance_a;
        // The estimator's own rule (only its thresholds matter, not the parameters), so
        // a point is fitted with the set that will later be applied to it.
        let rule = ParameterSets::uniform(
            crate::params::MotorParameters::PAPER_75KW,
            tol,
            self.region_boundary_a,
        );
        let (condition, region) = rule.classify(id_a, iq_a);
        let class = if id_a.abs() <= tol && iq_a.abs() <= tol {
            PointClass::ZeroCurrent
        } else {
            match condition {
                OperatingCondition::NegativeIdZeroIq => PointClass::NegativeIdZeroIq,
                OperatingCondition::ZeroIdPositiveIq => PointClass::ZeroIdPositiveIq,
                OperatingCondition::ZeroIdNegativeIq => PointClass::ZeroIdNegativeIq,
                OperatingCondition::General => PointClass::General,
            }
        };
        (class, region)
    }

    pub fn table_of(&self, t_magnet_c: f64) -> Option<usize> {
        if !t_magnet_c.is_finite() {
            return None;
        }
        self.table_temperatures_c
            .iter()
            .enumerate()
            .filter(|(_, t)| (t_magnet_c - **t).abs() <= self.table_temperature_tolerance_c)
            .min_by(|a, b| {
                (t_magnet_c - a.1)
                    .abs()
                    .total_cmp(&(t_magnet_c - b.1).abs())
            })
            .map(|(i, _)| i)
    }
}

/// Column positions of the channels a [`SteadyPoint`] is built from.
struct Columns {
    omega: usize,
    id: usize,
    iq: usize,
    vd: usize,
    vq: usize,
    id_ref: Option<usize>,
    iq_ref: Option<usize>,
    t_magnet: Option<usize>,
    vdc: Option<usize>,
    t_winding: Option<usize>,
}

/// One steady point per segment of `report` (recording number `recording`).
///
/// Returns `None` when the report lacks a required channel; recordings are checked for
/// those before detection, so that only happens with a hand-made report.
pub fn steady_points(
    report: &SegmentReport,
    recording: usize,
    classifier: &Classifier,
) -> Option<Vec<SteadyPoint>> {
    let c = |n: &str| report.channel_index(n);
    let cols = Columns {
        omega: c(names::OMEGA_E_RAD_S)?,
        id: c(names::ID_A)?,
        iq: c(names::IQ_A)?,
        vd: c(names::VD_REF_V)?,
        vq: c(names::VQ_REF_V)?,
        id_ref: c(names::ID_REF_A),
        iq_ref: c(names::IQ_REF_A),
        t_magnet: c(names::T_MAGNET_C),
        vdc: c(names::VDC_V),
        t_winding: c(names::T_WINDING_C),
    };
    Some(
        report
            .segments
            .iter()
            .enumerate()
            .map(|(k, s)| point(s, k, recording, &cols, classifier))
            .collect(),
    )
}

fn point(
    s: &Segment,
    segment: usize,
    recording: usize,
    cols: &Columns,
    classifier: &Classifier,
) -> SteadyPoint {
    let m = &s.means;
    let (id_a, iq_a) = match (cols.id_ref, cols.iq_ref) {
        (Some(d), Some(q)) => (m[d], m[q]),
        _ => (m[cols.id], m[cols.iq]),
    };
    let t_magnet_c = cols.t_magnet.map_or(f64::NAN, |i| m[i]);
    let (class, region) = classifier.class_of(id_a, iq_a);
    SteadyPoint {
        recording,
        segment,
        t_start_s: s.t_start_s,
        t_end_s: s.t_end_s,
        rows: s.rows(),
        omega_e_rad_s: m[cols.omega],
        id_a,
        iq_a,
        vd_ref_v: m[cols.vd],
        vq_ref_v: m[cols.vq],
        t_magnet_c,
        t_magnet_spread_k: s.t_magnet_max_c - s.t_magnet_min_c,
        vdc_v: cols.vdc.map(|i| m[i]),
        t_winding_c: cols.t_winding.map(|i| m[i]),
        class,
        region,
        table: classifier.table_of(t_magnet_c),
    }
}
