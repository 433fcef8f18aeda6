//! Diagnosis: find the residual of a calibrated model on recordings with a magnet
//! thermocouple, trace it to an effect the model lacks, and add that effect as a
//! [`ModelExtension`] term (closing the loop).
//!
//! ## Residual
//! On every steady segment (averages of every channel, [`SegmentReport`]) the model's
//! own estimator evaluates eq. (3) once on the segment means, exactly as it would on
//! a sample there (same parameter set, tables, table selection and present extension).
//! With T̂ that estimate and T_pm the thermocouple, the residual is `e = T̂ − T_pm` in
//! °C and, by eq. (9)(10) applied to the full model, `ΔVq_resid = e·Φn·β·ωe` in volts on
//! the q axis: the voltage the model would have to add to be right. Segments where
//! the estimator would not estimate (low speed, bad input, far outside the tables) are
//! left out.
//!
//! ## Candidates and how one is chosen
//! Each candidate ([`candidates`]) predicts `ΔVq_resid` as a sum of terms `(x − r)·m`.
//! It is fitted by least squares in °C (each volt column divided by `Φn β ωe`, so the
//! fit minimises the temperature error the estimator will show). The reference `r` of
//! a channel is its calibration mean when the model knows it
//! ([`CalibratedModel::channel_references`]); otherwise the fit includes the
//! multiplier alone as a companion column and `r = x̄ − d/c` is where the term
//! vanishes.
//!
//! Selection uses held-out data only: each recording is cut into `folds` equal time
//! blocks; fold k holds out block k of every recording (contiguous time, never random
//! rows, so the slow thermal drift cannot leak from training into test). A candidate
//! is **significant** when, on held-out blocks, it reduces the RMS residual by at least
//! `min_rms_reduction` (relative) and `min_improvement_c` (absolute), its channel
//! terms do so beyond their companions alone, the F test of its channel terms on all
//! segments gives p ≤ `max_p_value`, and every channel term has |t| ≥ `min_abs_t`.
//! The significant candidate with the smallest held-out residual wins, except that a
//! physically motivated template within `physical_preference` (share of the residual)
//! of it is preferred. Segments of one recording are not independent (the thermal
//! state drifts slowly), so the p-value is optimistic; the held-out criteria are the
//! ones that protect against inventing an effect.
//!
//! With no significant candidate, the model is returned unchanged and the diagnosis
//! says so.
//!
//! ## Confirmation, before and after
//! A significant candidate is then confirmed with the real [`Estimator`]: it is
//! fitted again per fold, the fold's model is built, and the estimator runs over every
//! recording, sample by sample; only rows of steady segments in the held-out block
//! count. "Before" is the input model over the same rows. The candidate is added only
//! if the estimator's held-out RMS error drops by `min_sample_reduction`, its max
//! |error| does not grow by more than 10 %, and the exact (not linearised) held-out
//! segment residual still drops by `min_rms_reduction`: an effect that fits the
//! residual but does not make the estimator better is not kept. Up to three
//! significant candidates are tried in order. Per segment, the residual after is the
//! fold model's (the report's plots).

pub mod candidates;
pub mod fit;

use crate::calibration::evaluate::{error_stats_after, run_estimator, scoring_holdoff_s};
use crate::calibration::references::OPERATING_POINT_CHANNELS as NOT_CANDIDATES;
pub use crate::calibration::references::calibration_references;
use crate::calibration::segments::{Segment, SegmentReport};
use crate::calibration::{NoProgress, Progress};
use crate::estimator::{ConfigError, Estimator, EstimatorConfig};
use crate::extension::{
    ExtensionError, ExtensionTerm, MAX_EXTENSION_TERMS, ModelExtension, Multiplier,
    MultiplierInputs, dead_time_dvq_v,
};
use crate::model::CalibratedModel;
use crate::recording::{Recording, names};
use candidates::{CandidateKind, CandidateSpec, ChannelRole, Context, Plausibility};
use pmtemp_shared::{AUX_CHANNELS, InverterSample, MAX_TABLES, channel, flags};
use serde::{Deserialize, Serialize};

/// Thresholds of the search (see the module docs).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DiagnosisOptions {
    /// Time blocks per recording, each held out once (default 5).
    pub folds: usize,
    /// Fewest usable steady segments (default 20).
    pub min_segments: usize,
    /// Largest p-value of the F test of a candidate's channel terms (default 1e-4).
    pub max_p_value: f64,
    /// Smallest |t| of every channel term (default 3).
    pub min_abs_t: f64,
    /// Smallest relative reduction of the held-out RMS residual (default 0.2 = 20 %).
    pub min_rms_reduction: f64,
    /// Smallest absolute reduction of the held-out RMS residual, °C (default 0.2).
    pub min_improvement_c: f64,
    /// Smallest relative reduction of the estimator's own held-out RMS error, sample
    /// by sample after its filter (default 0.1 = 10 %).
    pub min_sample_reduction: f64,
    /// A physical template this close to the best candidate (share of the held-out
    /// residual energy) is preferred to it (default 0.05).
    pub physical_preference: f64,
}

impl Default for DiagnosisOptions {
    fn default() -> Self {
        Self {
            folds: 5,
            min_segments: 20,
            max_p_value: 1e-4,
            min_abs_t: 3.0,
            min_rms_reduction: 0.2,
            min_improvement_c: 0.2,
            min_sample_reduction: 0.1,
            physical_preference: 0.05,
        }
    }
}

/// One recording to diagnose: its rows and its steady segments.
#[derive(Debug, Clone, Copy)]
pub struct DiagnosisInput<'a> {
    /// How the recording is called in messages.
    pub name: &'a str,
    pub recording: &'a Recording,
    /// Steady segments of `recording` (the estimate command's scoring detection).
    pub segments: &'a SegmentReport,
}

/// Why diagnosis could not run.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DiagnosisError {
    #[error("no recordings given; pass recordings with the magnet thermocouple")]
    NoInputs,
    #[error(
        "{recording}: no `t_magnet_c` column; diagnosis compares the model with the magnet thermocouple: record it as `t_magnet_c` (°C) or map your logger's column with --columns t_magnet_c=NAME"
    )]
    NoThermocouple { recording: String },
    #[error(
        "{recording}: no channel `{channel}`, which the model's extension reads; diagnose with recordings that carry it"
    )]
    MissingChannel { recording: String, channel: String },
    #[error(
        "the model's extension reads {found} auxiliary channels; a sample carries at most {max}"
    )]
    TooManyAuxChannels { found: usize, max: usize },
    #[error(
        "only {found} usable steady segments ({why}); diagnosis needs at least {needed}: record more steady holds (currents and speed constant for about a second each) over the range of the channels to test"
    )]
    TooFewSegments {
        found: usize,
        needed: usize,
        why: String,
    },
    #[error("diagnosis.folds = {0}: must be at least 2")]
    Folds(usize),
    #[error("the model cannot be run: {0}")]
    Estimator(#[from] ConfigError),
    #[error("the extended model is not usable: {0}")]
    Extension(#[from] ExtensionError),
}

/// A steady segment as diagnosis sees it.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SegmentPoint {
    pub recording: usize,
    pub segment: usize,
    pub t_mid_s: f64,
    /// Time block (fold) that holds this segment out.
    pub fold: usize,
    pub omega_e_rad_s: f64,
    /// Currents eq. (3) used (references when present).
    pub id_a: f64,
    pub iq_a: f64,
    pub t_magnet_c: f64,
    /// Eq. (3) of the model on the segment means.
    pub t_est_c: f64,
    /// `t_est_c − t_magnet_c`.
    pub residual_c: f64,
    /// `residual_c · Φn β ωe`: the q-axis voltage the model misses.
    pub residual_v: f64,
    /// `Φn β ωe` of the parameter set in use, V/K.
    pub volts_per_kelvin: f64,
    /// Table that decided the estimate, and its ΔVq and dead-time part here.
    pub table: usize,
    pub table_dvq_v: f64,
    pub dead_time_dvq_v: f64,
    /// That table's estimate before temperature terms minus its calibration
    /// temperature, K.
    pub temperature_deviation_k: f64,
    /// That table's calibration temperature minus the parameter set's T0, K.
    pub calibration_offset_k: f64,
    /// Values of [`Diagnosis::channels`], in that order.
    pub channels: Vec<f64>,
    /// Residual with the winner fitted without this segment's block (NaN without a
    /// winner or when the extended estimator did not estimate here).
    pub residual_after_c: f64,
}

impl SegmentPoint {
    /// Where the multipliers are evaluated for this segment.
    pub fn inputs(&self) -> MultiplierInputs {
        MultiplierInputs {
            omega_e_rad_s: self.omega_e_rad_s,
            id_a: self.id_a,
            iq_a: self.iq_a,
            table_dvq_v: self.table_dvq_v,
            dead_time_dvq_v: self.dead_time_dvq_v,
            temperature_deviation_k: self.temperature_deviation_k,
            calibration_offset_k: self.calibration_offset_k,
        }
    }
}

/// A channel of the data and whether it could be tested.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ChannelSummary {
    pub name: String,
    pub role: ChannelRole,
    pub mean: f64,
    pub min: f64,
    pub max: f64,
    /// Calibration reference per table from the model, if it has one.
    pub calibration_reference: Option<Vec<f64>>,
    pub tested: bool,
    pub note: String,
}

/// One candidate's result.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CandidateResult {
    pub name: String,
    pub kind: CandidateKind,
    pub channel: Option<String>,
    pub multipliers: Vec<Multiplier>,
    pub identifiable: bool,
    /// Fitted parameters (channel terms plus companions).
    pub parameters: usize,
    /// Held-out RMS residual with the candidate (linearised), °C.
    pub rms_held_out_c: f64,
    /// Share of the held-out residual energy it explains: `1 − SS_after / SS_before`.
    pub share: f64,
    /// Share of what remains after the better of nothing and its companion columns
    /// alone that the channel terms explain (= `share` without companions).
    pub channel_share: f64,
    /// F test of the channel terms on all segments.
    pub p_value: f64,
    /// Smallest |t| of the channel terms.
    pub min_abs_t: f64,
    /// Terms fitted on all segments.
    pub terms: Vec<ExtensionTerm>,
    pub significant: bool,
    /// Why it is or is not significant.
    pub verdict: String,
}

/// The effect that was added.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FoundEffect {
    pub name: String,
    pub kind: CandidateKind,
    pub channels: Vec<String>,
    /// Terms appended to the model's extension (fitted on all segments).
    pub terms: Vec<ExtensionTerm>,
    pub plausibility: Plausibility,
    /// Index into [`Diagnosis::candidates`].
    pub candidate: usize,
}

/// Error statistics over held-out steady rows (sample by sample, the filtered
/// estimate against the thermocouple), °C.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct ErrorSummary {
    pub rms_c: f64,
    pub max_abs_c: f64,
    pub mean_c: f64,
    pub steady_samples: usize,
    pub valid_samples: usize,
    pub coverage: f64,
}

/// Per-segment residual statistics, °C and V.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct SegmentStats {
    pub segments: usize,
    pub rms_c: f64,
    pub max_abs_c: f64,
    pub rms_v: f64,
}

/// Everything diagnosis found.
#[derive(Debug, Clone, Serialize)]
pub struct Diagnosis {
    pub options: DiagnosisOptions,
    pub recordings: Vec<String>,
    /// Steady segments found, and why some were not used.
    pub segments_found: usize,
    pub segments_skipped: Vec<(String, usize)>,
    pub channels: Vec<ChannelSummary>,
    pub points: Vec<SegmentPoint>,
    /// Residual of the input model per segment.
    pub segments_before: SegmentStats,
    /// Held-out residual per segment with the winner (equal to before without one).
    pub segments_after: SegmentStats,
    /// Sorted by held-out residual, best first.
    pub candidates: Vec<CandidateResult>,
    pub effect: Option<FoundEffect>,
    /// The input model on held-out rows.
    pub before: ErrorSummary,
    /// The fold models on the same rows (equal to before without an effect).
    pub after: ErrorSummary,
    /// Per table: its `sigma_v` from calibration and the held-out ΔVq error on these
    /// recordings; the written model carries the larger of both.
    pub sigma_updates: Vec<SigmaUpdate>,
    /// The input model with the effect appended (the input model without one), each
    /// table's `sigma_v` raised to its held-out error.
    #[serde(skip)]
    pub model: CalibratedModel,
}

/// A table's ΔVq sigma before and after the diagnosis.
///
/// Calibration's `sigma_v` is cross-validated between the calibration's own points, so
/// it cannot see what differs on other recordings (an undeclared effect the extension
/// does not fully describe, conditions the bench never had). The residual left on the
/// diagnosis recordings — held out by time block when an effect was fitted, never
/// used by calibration at all otherwise — is that error, and the estimator's
/// `uncertainty_c` maps it to °C per operating point through the eq. (3) sensitivity
/// (paper, Table 1).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct SigmaUpdate {
    pub calibration_temp_c: f64,
    /// `sigma_v` of the input model.
    pub calibrated_v: f64,
    /// RMS of the held-out residual in volts of ΔVq (NaN: too few segments).
    pub held_out_v: f64,
    /// Segments behind `held_out_v`.
    pub segments: usize,
    /// `sigma_v` of the written model.
    pub written_v: f64,
}

/// Fewest segments of one table that give it a held-out sigma.
const MIN_SIGMA_SEGMENTS: usize = 10;

/// Raises each table's `sigma_v` to the RMS of `residual_c` (in volts) over the points
/// that table decided.
fn held_out_sigmas(
    model: &mut CalibratedModel,
    points: &[SegmentPoint],
    residual_c: impl Fn(&SegmentPoint) -> f64,
) -> Vec<SigmaUpdate> {
    model
        .tables
        .iter_mut()
        .enumerate()
        .map(|(t, table)| {
            let (mut ss, mut n) = (0.0, 0usize);
            for p in points.iter().filter(|p| p.table == t) {
                let e_v = residual_c(p) * p.volts_per_kelvin;
                if e_v.is_finite() {
                    ss += e_v * e_v;
                    n += 1;
                }
            }
            let held_out_v = if n >= MIN_SIGMA_SEGMENTS {
                (ss / n as f64).sqrt()
            } else {
                f64::NAN
            };
            let calibrated_v = table.sigma_v;
            if held_out_v > table.sigma_v {
                table.sigma_v = held_out_v;
            }
            SigmaUpdate {
                calibration_temp_c: table.calibration_temp_c,
                calibrated_v,
                held_out_v,
                segments: n,
                written_v: table.sigma_v,
            }
        })
        .collect()
}

/// A sample with the segment's mean of every channel; `aux_names[k]` fills slot k.
/// `None` when the segment lacks one of the channels eq. (3) needs.
pub fn sample_from_means(
    report: &SegmentReport,
    segment: &Segment,
    aux_names: &[String],
) -> Option<InverterSample> {
    let mean = |name: &str| report.channel_index(name).map(|i| segment.means[i]);
    let mut s = InverterSample {
        id_a: mean(names::ID_A)?,
        iq_a: mean(names::IQ_A)?,
        vd_ref_v: mean(names::VD_REF_V)?,
        vq_ref_v: mean(names::VQ_REF_V)?,
        omega_e_rad_s: mean(names::OMEGA_E_RAD_S)?,
        timestamp_ns: (0.5 * (segment.t_start_s + segment.t_end_s) * 1e9).max(0.0) as u64,
        ..InverterSample::default()
    };
    if let (Some(d), Some(q)) = (mean(names::ID_REF_A), mean(names::IQ_REF_A)) {
        s.id_ref_a = d;
        s.iq_ref_a = q;
        s.valid_mask |= channel::CURRENT_REF;
    }
    for (bit, name, slot) in [
        (channel::VDC, names::VDC_V, &mut s.vdc_v),
        (channel::WINDING, names::T_WINDING_C, &mut s.t_winding_c),
        (channel::COOLANT, names::T_COOLANT_C, &mut s.t_coolant_c),
        (channel::MAGNET, names::T_MAGNET_C, &mut s.t_magnet_c),
    ] {
        if let Some(v) = mean(name) {
            *slot = v;
            s.valid_mask |= bit;
        }
    }
    for (k, name) in aux_names.iter().enumerate().take(AUX_CHANNELS) {
        if let Some(v) = mean(name) {
            s.aux[k] = v;
            s.valid_mask |= channel::aux(k);
        }
    }
    Some(s)
}

/// Eq. (3) of `estimator`'s model on one segment's means.
struct Evaluation {
    t_est_c: f64,
    omega_e_rad_s: f64,
    id_a: f64,
    iq_a: f64,
    volts_per_kelvin: f64,
    table: usize,
    table_dvq_v: f64,
    dead_time_dvq_v: f64,
    temperature_deviation_k: f64,
    calibration_offset_k: f64,
}

/// Why a segment was not used.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Skip {
    MissingChannels,
    NoTemperature,
    LowSpeed,
    BadInput,
    OutOfRange,
}

impl Skip {
    fn describe(self) -> &'static str {
        match self {
            Skip::MissingChannels => "lacking a channel eq. (3) needs",
            Skip::NoTemperature => "without a finite thermocouple mean",
            Skip::LowSpeed => "below the estimator's min_speed_rad_s",
            Skip::BadInput => "with inputs or estimate the estimator refuses",
            Skip::OutOfRange => "too far outside the tables",
        }
    }
}

/// The estimators diagnosis evaluates a model with: the model itself, and the model
/// without its temperature terms (what those terms are evaluated at), when it has any.
struct Evaluator {
    full: Estimator,
    without_temperature_terms: Option<Estimator>,
    aux: Vec<String>,
}

impl Evaluator {
    fn new(model: &CalibratedModel, config: &EstimatorConfig) -> Result<Self, DiagnosisError> {
        let (full, aux) = estimator_for(model, config)?;
        let without_temperature_terms = if model
            .extension
            .terms
            .iter()
            .any(|t| t.multiplier.on_temperature())
        {
            let mut m = model.clone();
            m.extension = ModelExtension {
                terms: model
                    .extension
                    .terms
                    .iter()
                    .filter(|t| !t.multiplier.on_temperature())
                    .cloned()
                    .collect(),
            };
            Some(Estimator::with_aux_channels(
                m,
                segment_config(config),
                &aux,
            )?)
        } else {
            None
        };
        Ok(Self {
            full,
            without_temperature_terms,
            aux,
        })
    }
}

fn evaluate_segment(
    ev: &mut Evaluator,
    report: &SegmentReport,
    segment: &Segment,
) -> Result<Evaluation, Skip> {
    let sample = sample_from_means(report, segment, &ev.aux).ok_or(Skip::MissingChannels)?;
    let estimator = &mut ev.full;
    estimator.reset();
    let e = estimator.step(&sample);
    if e.flags & flags::LOW_SPEED != 0 {
        return Err(Skip::LowSpeed);
    }
    if e.flags & (flags::BAD_INPUT | flags::OUT_OF_ORDER) != 0 || !e.t_magnet_raw_c.is_finite() {
        return Err(Skip::BadInput);
    }
    let (id_a, iq_a) = if sample.has(channel::CURRENT_REF) {
        (sample.id_ref_a, sample.iq_ref_a)
    } else {
        (sample.id_a, sample.iq_a)
    };
    let omega = sample.omega_e_rad_s;
    let model = estimator.model();
    let config = estimator.config();
    for t in &model.tables {
        let look = t.lookup(omega, id_a, iq_a);
        if look.speed_excess_rad_s > config.speed_range_margin_rad_s
            || look.current_excess_a > config.current_range_margin_a
        {
            return Err(Skip::OutOfRange);
        }
    }
    let (_, p) = model.parameters.select(id_a, iq_a);
    let table = (e.table_in_use as usize).min(model.tables.len().saturating_sub(1));
    let t = &model.tables[table];
    let table_dvq_v = t.lookup(omega, id_a, iq_a).dvq_v;
    let before_temperature_terms_c = match ev.without_temperature_terms.as_mut() {
        Some(w) => {
            w.reset();
            w.step(&sample).t_magnet_per_table_c[table % MAX_TABLES]
        }
        None => e.t_magnet_per_table_c[table % MAX_TABLES],
    };
    Ok(Evaluation {
        t_est_c: e.t_magnet_raw_c,
        omega_e_rad_s: omega,
        id_a,
        iq_a,
        volts_per_kelvin: p.flux_wb * p.beta_per_k * omega,
        table,
        table_dvq_v,
        dead_time_dvq_v: dead_time_dvq_v(t, id_a, iq_a, table_dvq_v),
        temperature_deviation_k: before_temperature_terms_c - t.calibration_temp_c,
        calibration_offset_k: t.calibration_temp_c - p.t0_c,
    })
}

/// An estimator for `model` whose auxiliary slots carry the extension's channels.
fn estimator_for(
    model: &CalibratedModel,
    config: &EstimatorConfig,
) -> Result<(Estimator, Vec<String>), DiagnosisError> {
    let aux: Vec<String> = model
        .extension
        .aux_channels()
        .into_iter()
        .map(String::from)
        .collect();
    if aux.len() > AUX_CHANNELS {
        return Err(DiagnosisError::TooManyAuxChannels {
            found: aux.len(),
            max: AUX_CHANNELS,
        });
    }
    let est = Estimator::with_aux_channels(model.clone(), segment_config(config), &aux)?;
    Ok((est, aux))
}

/// The estimator settings for one sample of segment means: a segment is steady by
/// construction, so there is no derivative to take and nothing to fuse; the single
/// sample is eq. (3) itself.
fn segment_config(config: &EstimatorConfig) -> EstimatorConfig {
    EstimatorConfig {
        dynamic_q_axis: false,
        fusion: false,
        ..config.clone()
    }
}

/// Role of a design-matrix column.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Column {
    /// `(x − centre)·m_j / (Φn β ωe)`.
    Channel(usize),
    /// `m_j / (Φn β ωe)` on the segments of table k, standing for the unknown
    /// reference of term j for that table.
    Companion(usize, usize),
    /// `m_j / (Φn β ωe)` of a candidate without a channel.
    Plain(usize),
}

struct Design {
    columns: Vec<Vec<f64>>,
    roles: Vec<Column>,
    /// Channel value the channel columns are centred on: per table, the calibration
    /// reference when known, else the data mean for every table.
    centre: Vec<f64>,
    /// The centre is the calibration reference (no companions).
    known_reference: bool,
}

fn multiplier_value(m: Multiplier, p: &SegmentPoint) -> f64 {
    m.value(&p.inputs())
}

fn design(
    spec: &CandidateSpec,
    points: &[SegmentPoint],
    channels: &[ChannelSummary],
    tables: usize,
) -> Design {
    let mut columns = Vec::new();
    let mut roles = Vec::new();
    let (centre, known_reference) = match spec.channel {
        Some(c) => match &channels[c].calibration_reference {
            Some(r) => (r.clone(), true),
            None => (vec![channels[c].mean; tables], false),
        },
        None => (vec![0.0; tables], true),
    };
    let used_tables: Vec<usize> = (0..tables)
        .filter(|&k| points.iter().any(|p| p.table == k))
        .collect();
    for (j, &m) in spec.multipliers.iter().enumerate() {
        match spec.channel {
            Some(c) => {
                columns.push(
                    points
                        .iter()
                        .map(|p| {
                            (p.channels[c] - centre[p.table.min(tables - 1)])
                                * multiplier_value(m, p)
                                / p.volts_per_kelvin
                        })
                        .collect(),
                );
                roles.push(Column::Channel(j));
                if !known_reference {
                    for &k in &used_tables {
                        columns.push(
                            points
                                .iter()
                                .map(|p| {
                                    if p.table == k {
                                        multiplier_value(m, p) / p.volts_per_kelvin
                                    } else {
                                        0.0
                                    }
                                })
                                .collect(),
                        );
                        roles.push(Column::Companion(j, k));
                    }
                }
            }
            None => {
                columns.push(
                    points
                        .iter()
                        .map(|p| multiplier_value(m, p) / p.volts_per_kelvin)
                        .collect(),
                );
                roles.push(Column::Plain(j));
            }
        }
    }
    Design {
        columns,
        roles,
        centre,
        known_reference,
    }
}

/// Held-out sum of squares over all folds; `None` when a fold cannot be fitted.
fn cross_validate(
    columns: &[Vec<f64>],
    y: &[f64],
    folds: &[usize],
    k: usize,
) -> Option<(f64, Vec<Option<fit::LsqFit>>)> {
    if columns.is_empty() {
        return Some((y.iter().map(|v| v * v).sum(), vec![None; k]));
    }
    let mut ss = 0.0;
    let mut fits = Vec::with_capacity(k);
    for f in 0..k {
        let test: Vec<usize> = (0..y.len()).filter(|&i| folds[i] == f).collect();
        if test.is_empty() {
            fits.push(None);
            continue;
        }
        let train: Vec<usize> = (0..y.len()).filter(|&i| folds[i] != f).collect();
        let fit = fit::lsq(columns, y, &train)?;
        for &i in &test {
            let e = y[i] - fit.predict(columns, i);
            ss += e * e;
        }
        fits.push(Some(fit));
    }
    Some((ss, fits))
}

/// Extension terms of a fit of `spec`'s design (`tables`: the model's table count).
fn terms_from(
    spec: &CandidateSpec,
    design: &Design,
    coefficients: &[f64],
    channels: &[ChannelSummary],
    tables: usize,
) -> Vec<ExtensionTerm> {
    let mut out = Vec::new();
    let coefficient_of = |role: Column| {
        design
            .roles
            .iter()
            .position(|r| *r == role)
            .map(|i| coefficients[i])
    };
    for (j, &m) in spec.multipliers.iter().enumerate() {
        match spec.channel {
            None => {
                if let Some(b) = coefficient_of(Column::Plain(j)) {
                    out.push(ExtensionTerm {
                        effect: spec.name.clone(),
                        channel: None,
                        reference: Vec::new(),
                        multiplier: m,
                        coefficient: b,
                    });
                }
            }
            Some(ch) => {
                let c = coefficient_of(Column::Channel(j)).unwrap_or(0.0);
                // c·(x − x̄)·m + d_k·m = c·(x − (x̄ − d_k/c))·m on the segments of table k.
                let mut reference: Vec<Option<f64>> = (0..tables)
                    .map(|k| {
                        let d = coefficient_of(Column::Companion(j, k))?;
                        let r = design.centre[k] - d / c;
                        (c != 0.0 && r.is_finite()).then_some(r)
                    })
                    .collect();
                if design.known_reference {
                    reference = design.centre.iter().map(|&r| Some(r)).collect();
                }
                // A table no segment used: its calibration reference if the model has
                // one, else the mean of the others (nothing better is known).
                let known: Vec<f64> = reference.iter().flatten().copied().collect();
                let fallback = if known.is_empty() {
                    channels[ch].mean
                } else {
                    known.iter().sum::<f64>() / known.len() as f64
                };
                let mut reference: Vec<f64> = reference
                    .iter()
                    .enumerate()
                    .map(|(k, r)| {
                        r.or_else(|| {
                            channels[ch]
                                .calibration_reference
                                .as_ref()
                                .and_then(|v| v.get(k).copied())
                        })
                        .unwrap_or(fallback)
                    })
                    .collect();
                if reference.windows(2).all(|w| w[0] == w[1]) {
                    reference.truncate(1);
                }
                out.push(ExtensionTerm {
                    effect: spec.name.clone(),
                    channel: Some(channels[ch].name.clone()),
                    reference,
                    multiplier: m,
                    coefficient: c,
                });
            }
        }
    }
    out
}

/// `model` with `terms` appended; a term on the same channel and multiplier as one
/// already there is merged into it (so repeated diagnosis does not grow the list).
pub fn extend_model(
    model: &CalibratedModel,
    terms: &[ExtensionTerm],
) -> Result<CalibratedModel, ExtensionError> {
    let mut m = model.clone();
    for t in terms {
        let same = m
            .extension
            .terms
            .iter_mut()
            .find(|e| e.channel == t.channel && e.multiplier == t.multiplier);
        match same {
            Some(e) => {
                // c1 (x − r1) + c2 (x − r2) = (c1 + c2)(x − r), r = (c1 r1 + c2 r2)/(c1 + c2),
                // per table.
                let c = e.coefficient + t.coefficient;
                if e.channel.is_some() && c != 0.0 {
                    let n = e.reference.len().max(t.reference.len());
                    e.reference = (0..n)
                        .map(|k| {
                            (e.coefficient * e.reference_for(k)
                                + t.coefficient * t.reference_for(k))
                                / c
                        })
                        .collect();
                }
                e.coefficient = c;
                if e.effect != t.effect && !e.effect.split('+').any(|s| s == t.effect) {
                    e.effect = format!("{}+{}", e.effect, t.effect);
                }
            }
            None => m.extension.terms.push(t.clone()),
        }
    }
    if m.extension.terms.len() > MAX_EXTENSION_TERMS {
        return Err(ExtensionError::TooManyTerms {
            found: m.extension.terms.len(),
            max: MAX_EXTENSION_TERMS,
        });
    }
    m.extension.validate_for(m.tables.len())?;
    Ok(m)
}

fn segment_stats(points: &[SegmentPoint], residual: impl Fn(&SegmentPoint) -> f64) -> SegmentStats {
    let mut n = 0usize;
    let (mut ss, mut ss_v, mut max) = (0.0, 0.0, 0.0f64);
    for p in points {
        let e = residual(p);
        if !e.is_finite() {
            continue;
        }
        n += 1;
        ss += e * e;
        ss_v += (e * p.volts_per_kelvin).powi(2);
        max = max.max(e.abs());
    }
    let d = n.max(1) as f64;
    SegmentStats {
        segments: n,
        rms_c: (ss / d).sqrt(),
        max_abs_c: max,
        rms_v: (ss_v / d).sqrt(),
    }
}

#[derive(Default)]
struct ErrorAcc {
    steady: usize,
    valid: usize,
    sum: f64,
    sum_sq: f64,
    max_abs: f64,
}

impl ErrorAcc {
    fn add(&mut self, g: &crate::calibration::evaluate::GroupStats) {
        self.steady += g.steady_samples;
        if g.valid_steady_samples > 0 {
            let n = g.valid_steady_samples as f64;
            self.valid += g.valid_steady_samples;
            self.sum += g.mean_c * n;
            self.sum_sq += g.rms_c * g.rms_c * n;
            self.max_abs = self.max_abs.max(g.max_abs_c);
        }
    }

    fn summary(&self) -> ErrorSummary {
        let n = self.valid.max(1) as f64;
        let nan_if_empty = |v: f64| if self.valid > 0 { v } else { f64::NAN };
        ErrorSummary {
            rms_c: nan_if_empty((self.sum_sq / n).sqrt()),
            max_abs_c: nan_if_empty(self.max_abs),
            mean_c: nan_if_empty(self.sum / n),
            steady_samples: self.steady,
            valid_samples: self.valid,
            coverage: if self.steady > 0 {
                self.valid as f64 / self.steady as f64
            } else {
                0.0
            },
        }
    }
}

/// Time block of a segment: `folds` equal blocks between the first segment's start
/// and the last segment's end of its recording.
fn block_of(t_mid_s: f64, span: (f64, f64), folds: usize) -> usize {
    let (t0, t1) = span;
    if !(t1 > t0) {
        return 0;
    }
    (((t_mid_s - t0) / (t1 - t0) * folds as f64).floor().max(0.0) as usize).min(folds - 1)
}

fn span_of(report: &SegmentReport) -> (f64, f64) {
    let t0 = report.segments.first().map_or(0.0, |s| s.t_start_s);
    let t1 = report.segments.last().map_or(0.0, |s| s.t_end_s);
    (t0, t1)
}

/// Recording aux index of each of the estimator's slot names.
fn aux_map(rec: &Recording, aux: &[String]) -> [Option<usize>; AUX_CHANNELS] {
    let mut map = [None; AUX_CHANNELS];
    for (k, name) in aux.iter().enumerate().take(AUX_CHANNELS) {
        map[k] = rec.aux_index(name);
    }
    map
}

/// Run diagnosis (see the module docs). `config` is the estimator configuration the
/// model will run with (gating, selection mode, filter).
pub fn diagnose(
    model: &CalibratedModel,
    config: &EstimatorConfig,
    inputs: &[DiagnosisInput],
    options: &DiagnosisOptions,
    progress: &mut dyn Progress,
) -> Result<Diagnosis, DiagnosisError> {
    if inputs.is_empty() {
        return Err(DiagnosisError::NoInputs);
    }
    if options.folds < 2 {
        return Err(DiagnosisError::Folds(options.folds));
    }
    let k_folds = options.folds;
    let n_tables = model.tables.len();
    let mut base = Evaluator::new(model, config)?;
    for input in inputs {
        if input.recording.t_magnet_c.is_none()
            || input.segments.channel_index(names::T_MAGNET_C).is_none()
        {
            return Err(DiagnosisError::NoThermocouple {
                recording: input.name.to_string(),
            });
        }
        for c in model.extension.channels() {
            if input.recording.channel(c).is_none() {
                return Err(DiagnosisError::MissingChannel {
                    recording: input.name.to_string(),
                    channel: c.to_string(),
                });
            }
        }
    }

    // Channels present in every recording.
    let first = &inputs[0].segments.channel_names;
    let mut channel_names: Vec<String> = Vec::new();
    let mut not_everywhere: Vec<String> = Vec::new();
    for name in first {
        if NOT_CANDIDATES.contains(&name.as_str()) {
            continue;
        }
        if inputs
            .iter()
            .all(|i| i.segments.channel_index(name).is_some())
        {
            channel_names.push(name.clone());
        } else {
            not_everywhere.push(name.clone());
        }
    }

    // Residual per segment.
    let mut points = Vec::new();
    let mut skipped: Vec<(Skip, usize)> = Vec::new();
    let mut found = 0usize;
    for (r, input) in inputs.iter().enumerate() {
        let report = input.segments;
        let i_mag = report.channel_index(names::T_MAGNET_C);
        let span = span_of(report);
        for (s, seg) in report.segments.iter().enumerate() {
            found += 1;
            let t_magnet_c = i_mag.map_or(f64::NAN, |i| seg.means[i]);
            let result = if t_magnet_c.is_finite() {
                evaluate_segment(&mut base, report, seg)
            } else {
                Err(Skip::NoTemperature)
            };
            match result {
                Ok(ev) => {
                    let t_mid_s = 0.5 * (seg.t_start_s + seg.t_end_s);
                    let residual_c = ev.t_est_c - t_magnet_c;
                    points.push(SegmentPoint {
                        recording: r,
                        segment: s,
                        t_mid_s,
                        fold: block_of(t_mid_s, span, k_folds),
                        omega_e_rad_s: ev.omega_e_rad_s,
                        id_a: ev.id_a,
                        iq_a: ev.iq_a,
                        t_magnet_c,
                        t_est_c: ev.t_est_c,
                        residual_c,
                        residual_v: residual_c * ev.volts_per_kelvin,
                        volts_per_kelvin: ev.volts_per_kelvin,
                        table: ev.table,
                        table_dvq_v: ev.table_dvq_v,
                        dead_time_dvq_v: ev.dead_time_dvq_v,
                        temperature_deviation_k: ev.temperature_deviation_k,
                        calibration_offset_k: ev.calibration_offset_k,
                        channels: channel_names
                            .iter()
                            .map(|n| report.channel_index(n).map_or(f64::NAN, |i| seg.means[i]))
                            .collect(),
                        residual_after_c: f64::NAN,
                    });
                }
                Err(why) => match skipped.iter_mut().find(|(w, _)| *w == why) {
                    Some((_, n)) => *n += 1,
                    None => skipped.push((why, 1)),
                },
            }
        }
    }
    let segments_skipped: Vec<(String, usize)> = skipped
        .iter()
        .map(|(w, n)| (w.describe().to_string(), *n))
        .collect();
    if points.len() < options.min_segments.max(2 * k_folds) {
        let mut why: Vec<String> = vec![format!("{found} steady segments found")];
        why.extend(segments_skipped.iter().map(|(w, n)| format!("{n} {w}")));
        return Err(DiagnosisError::TooFewSegments {
            found: points.len(),
            needed: options.min_segments.max(2 * k_folds),
            why: why.join(", "),
        });
    }

    // Channel statistics: what can be tested.
    let mut channels = Vec::new();
    for (c, name) in channel_names.iter().enumerate() {
        let values: Vec<f64> = points.iter().map(|p| p.channels[c]).collect();
        let finite = values.iter().all(|v| v.is_finite());
        let n = values.len() as f64;
        let mean = values.iter().sum::<f64>() / n;
        let min = values.iter().cloned().fold(f64::INFINITY, f64::min);
        let max = values.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
        let std = (values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n).sqrt();
        let calibration_reference = model
            .channel_references
            .iter()
            .find(|r| &r.channel == name && r.per_table.len() == model.tables.len())
            .map(|r| r.per_table.clone());
        let (tested, note) = if !finite {
            (false, "non-finite segment means".to_string())
        } else if !(max - min > 1e-3 * min.abs().max(max.abs()).max(1.0)) || !(std > 0.0) {
            // Sensor noise on a constant is not variation an effect could be seen in.
            (
                false,
                format!(
                    "constant in the data (range {:.4}, below 0.1 % of its size): an effect of it cannot be seen here",
                    max - min
                ),
            )
        } else {
            (true, String::new())
        };
        channels.push(ChannelSummary {
            name: name.clone(),
            role: ChannelRole::of(name),
            mean,
            min,
            max,
            calibration_reference,
            tested,
            note,
        });
    }
    for name in not_everywhere {
        channels.push(ChannelSummary {
            name,
            role: ChannelRole::Other,
            mean: f64::NAN,
            min: f64::NAN,
            max: f64::NAN,
            calibration_reference: None,
            tested: false,
            note: "not in every recording".into(),
        });
    }

    // Candidates.
    let y: Vec<f64> = points.iter().map(|p| p.residual_c).collect();
    let folds: Vec<usize> = points.iter().map(|p| p.fold).collect();
    let n = y.len();
    let ss_before: f64 = y.iter().map(|v| v * v).sum();
    let rms_before = (ss_before / n as f64).sqrt();
    let tested_names: Vec<String> = channel_names.clone();
    let specs: Vec<CandidateSpec> = candidates::candidates(&tested_names)
        .into_iter()
        .filter(|s| s.channel.is_none_or(|c| channels[c].tested))
        .collect();
    progress.begin("candidate effects", specs.len() as u64);
    let mut results: Vec<(CandidateResult, CandidateSpec)> = Vec::new();
    for spec in specs {
        let d = design(&spec, &points, &channels, n_tables);
        let companion_cols: Vec<Vec<f64>> = d
            .columns
            .iter()
            .zip(&d.roles)
            .filter(|(_, r)| matches!(r, Column::Companion(..)))
            .map(|(c, _)| c.clone())
            .collect();
        let p_total = d.columns.len();
        let extra = p_total - companion_cols.len();
        let channel_label = spec.channel.map(|c| channels[c].name.clone());
        let mut result = CandidateResult {
            name: spec.name.clone(),
            kind: spec.kind,
            channel: channel_label,
            multipliers: spec.multipliers.clone(),
            identifiable: false,
            parameters: p_total,
            rms_held_out_c: f64::NAN,
            share: f64::NAN,
            channel_share: f64::NAN,
            p_value: 1.0,
            min_abs_t: 0.0,
            terms: Vec::new(),
            significant: false,
            verdict: String::new(),
        };
        let all: Vec<usize> = (0..n).collect();
        let cv = cross_validate(&d.columns, &y, &folds, k_folds);
        let full = fit::lsq(&d.columns, &y, &all);
        let companion_cv = cross_validate(&companion_cols, &y, &folds, k_folds);
        let companion_full_ss = if companion_cols.is_empty() {
            Some(ss_before)
        } else {
            fit::lsq(&companion_cols, &y, &all).map(|f| f.ss_residual)
        };
        match (cv, full, companion_cv, companion_full_ss) {
            (Some((ss_cv, _)), Some(full), Some((ss_comp_cv, _)), Some(ss_comp)) => {
                result.identifiable = true;
                result.rms_held_out_c = (ss_cv / n as f64).sqrt();
                result.share = 1.0 - ss_cv / ss_before;
                // Against the better of "nothing" and "companions alone".
                let ss_reference = ss_comp_cv.min(ss_before);
                result.channel_share = 1.0 - ss_cv / ss_reference;
                result.p_value = fit::f_test_p(ss_comp, full.ss_residual, extra, n - p_total);
                result.min_abs_t = d
                    .roles
                    .iter()
                    .enumerate()
                    .filter(|(_, r)| !matches!(r, Column::Companion(..)))
                    .map(|(i, _)| full.t_stat(i).abs())
                    .fold(f64::INFINITY, f64::min);
                result.terms = terms_from(&spec, &d, &full.coefficients, &channels, n_tables);
                let rms_comp_cv = (ss_reference / n as f64).sqrt();
                let reduction = 1.0 - result.rms_held_out_c / rms_before;
                let channel_reduction = 1.0 - result.rms_held_out_c / rms_comp_cv;
                let o = options;
                result.verdict = if reduction < o.min_rms_reduction {
                    format!(
                        "held-out RMS {:.3} → {:.3} °C, {:.1} % less: below the {:.0} % required",
                        rms_before,
                        result.rms_held_out_c,
                        100.0 * reduction,
                        100.0 * o.min_rms_reduction
                    )
                } else if rms_before - result.rms_held_out_c < o.min_improvement_c {
                    format!(
                        "held-out RMS improves by {:.3} °C only (at least {} °C required)",
                        rms_before - result.rms_held_out_c,
                        o.min_improvement_c
                    )
                } else if !d.known_reference
                    && (channel_reduction < o.min_rms_reduction
                        || rms_comp_cv - result.rms_held_out_c < o.min_improvement_c)
                {
                    format!(
                        "the channel adds little beyond its reference terms alone (held-out RMS {:.3} → {:.3} °C)",
                        rms_comp_cv, result.rms_held_out_c
                    )
                } else if result.p_value > o.max_p_value {
                    format!("F test p = {:.2e} > {:.0e}", result.p_value, o.max_p_value)
                } else if result.min_abs_t < o.min_abs_t {
                    format!(
                        "a coefficient has |t| = {:.1} < {}",
                        result.min_abs_t, o.min_abs_t
                    )
                } else {
                    result.significant = true;
                    format!(
                        "significant: held-out RMS {:.3} → {:.3} °C ({:.1} % less), p = {:.1e}, |t| ≥ {:.1}",
                        rms_before,
                        result.rms_held_out_c,
                        100.0 * reduction,
                        result.p_value,
                        result.min_abs_t
                    )
                };
            }
            _ => {
                result.verdict =
                    "cannot be identified from these segments (too few, or collinear columns)"
                        .into();
            }
        }
        results.push((result, spec));
        progress.advance(1);
    }
    progress.end();
    results.sort_by(|a, b| {
        let key = |r: &CandidateResult| {
            if r.identifiable {
                r.rms_held_out_c
            } else {
                f64::INFINITY
            }
        };
        key(&a.0).total_cmp(&key(&b.0))
    });

    // Order of confirmation: a physical template close to the best first (see the
    // module docs), then the other significant candidates by held-out residual.
    let mut order: Vec<usize> = Vec::new();
    if let Some(b) = results.iter().position(|(r, _)| r.significant) {
        let best_share = results[b].0.share;
        if let Some(p) = results.iter().position(|(r, _)| {
            r.significant
                && r.kind == CandidateKind::Physical
                && r.share >= best_share - options.physical_preference
        }) {
            order.push(p);
        }
    }
    for (i, (r, _)) in results.iter().enumerate() {
        if r.significant && !order.contains(&i) {
            order.push(i);
        }
    }
    order.truncate(MAX_CONFIRMATIONS);

    let segments_before = segment_stats(&points, |p| p.residual_c);
    let recordings: Vec<String> = inputs.iter().map(|i| i.name.to_string()).collect();
    let mut diagnosis = Diagnosis {
        options: options.clone(),
        recordings,
        segments_found: found,
        segments_skipped,
        channels,
        points,
        segments_before,
        segments_after: segments_before,
        candidates: Vec::new(),
        effect: None,
        before: ErrorSummary::default(),
        after: ErrorSummary::default(),
        sigma_updates: Vec::new(),
        model: model.clone(),
    };

    // Before: the input model on every steady row (each row is in one held-out block).
    progress.begin(
        "estimator runs (before, and per held-out block after)",
        ((1 + order.len() * k_folds) * inputs.len()) as u64,
    );
    let pole_pairs = model.parameters.sets[3][0].pole_pairs;
    let boundary = model.parameters.region_boundary_a;
    let holdoff_s = scoring_holdoff_s(config);
    let mut before = ErrorAcc::default();
    for input in inputs {
        let mut est = base.full.clone();
        est.reset();
        let estimates = run_estimator(
            &mut est,
            input.recording,
            &aux_map(input.recording, &base.aux),
        );
        if let Some(s) = error_stats_after(
            input.recording,
            &estimates,
            input.segments,
            pole_pairs,
            boundary,
            holdoff_s,
        ) {
            before.add(&s.all);
        }
        progress.advance(1);
    }
    diagnosis.before = before.summary();
    diagnosis.after = diagnosis.before;

    // Confirmation with the real estimator, fold by fold.
    for &w in &order {
        let (result, spec) = &results[w];
        let d = design(spec, &diagnosis.points, &diagnosis.channels, n_tables);
        let Some((_, fold_fits)) = cross_validate(&d.columns, &y, &folds, k_folds) else {
            continue;
        };
        let mut after = ErrorAcc::default();
        let mut residual_after = vec![f64::NAN; diagnosis.points.len()];
        for (f, fold_fit) in fold_fits.iter().enumerate() {
            let Some(fold_fit) = fold_fit else {
                continue;
            };
            let terms = terms_from(
                spec,
                &d,
                &fold_fit.coefficients,
                &diagnosis.channels,
                n_tables,
            );
            let fold_model = extend_model(model, &terms)?;
            let mut fold_eval = Evaluator::new(&fold_model, config)?;
            for (i, p) in diagnosis.points.iter().enumerate() {
                if p.fold != f {
                    continue;
                }
                let input = &inputs[p.recording];
                let seg = &input.segments.segments[p.segment];
                if let Ok(ev) = evaluate_segment(&mut fold_eval, input.segments, seg) {
                    residual_after[i] = ev.t_est_c - p.t_magnet_c;
                }
            }
            let aux = fold_eval.aux.clone();
            let est = &mut fold_eval.full;
            for input in inputs {
                est.reset();
                let estimates =
                    run_estimator(est, input.recording, &aux_map(input.recording, &aux));
                let span = span_of(input.segments);
                let held_out = SegmentReport {
                    segments: input
                        .segments
                        .segments
                        .iter()
                        .filter(|s| block_of(0.5 * (s.t_start_s + s.t_end_s), span, k_folds) == f)
                        .cloned()
                        .collect(),
                    ..input.segments.clone()
                };
                if let Some(s) = error_stats_after(
                    input.recording,
                    &estimates,
                    &held_out,
                    pole_pairs,
                    boundary,
                    holdoff_s,
                ) {
                    after.add(&s.all);
                }
                progress.advance(1);
            }
        }
        let after = after.summary();
        let b = diagnosis.before;
        let segment_rms_after = {
            let (mut ss, mut n) = (0.0, 0usize);
            for e in residual_after.iter().filter(|e| e.is_finite()) {
                ss += e * e;
                n += 1;
            }
            (ss / n.max(1) as f64).sqrt()
        };
        let rejection = if !(after.rms_c <= b.rms_c * (1.0 - options.min_sample_reduction)) {
            Some(format!(
                "fits the segments, but the estimator's held-out output does not improve enough: RMS {:.3} → {:.3} °C (at least {:.0} % less required)",
                b.rms_c,
                after.rms_c,
                100.0 * options.min_sample_reduction
            ))
        } else if after.max_abs_c > b.max_abs_c * 1.1 {
            Some(format!(
                "the estimator's held-out max |e| gets worse: {:.2} → {:.2} °C",
                b.max_abs_c, after.max_abs_c
            ))
        } else if !(segment_rms_after
            <= diagnosis.segments_before.rms_c * (1.0 - options.min_rms_reduction))
        {
            Some(format!(
                "evaluated exactly (not linearised), the held-out segment RMS goes {:.3} → {:.3} °C only",
                diagnosis.segments_before.rms_c, segment_rms_after
            ))
        } else {
            None
        };
        if let Some(why) = rejection {
            let r = &mut results[w].0;
            r.significant = false;
            r.verdict = why;
            continue;
        }
        diagnosis.after = after;
        for (p, e) in diagnosis.points.iter_mut().zip(&residual_after) {
            p.residual_after_c = *e;
        }
        diagnosis.segments_after = segment_stats(&diagnosis.points, |p| p.residual_after_c);
        let extended = extend_model(model, &result.terms)?;
        let means: Vec<(String, f64)> = diagnosis
            .channels
            .iter()
            .map(|c| (c.name.clone(), c.mean))
            .collect();
        let plausibility = candidates::plausibility(
            spec,
            &result.terms,
            &Context {
                model,
                channel_means: &means,
            },
        );
        diagnosis.effect = Some(FoundEffect {
            name: result.name.clone(),
            kind: result.kind,
            channels: result.channel.iter().cloned().collect(),
            terms: result.terms.clone(),
            plausibility,
            candidate: w,
        });
        diagnosis.model = extended;
        break;
    }
    progress.end();
    diagnosis.candidates = results.into_iter().map(|(r, _)| r).collect();
    let found = diagnosis.effect.is_some();
    diagnosis.sigma_updates = held_out_sigmas(&mut diagnosis.model, &diagnosis.points, |p| {
        if found {
            p.residual_after_c
        } else {
            p.residual_c
        }
    });
    Ok(diagnosis)
}

/// Most significant candidates confirmed with the estimator before giving up.
const MAX_CONFIRMATIONS: usize = 3;

/// [`diagnose`] without progress reporting.
pub fn diagnose_quiet(
    model: &CalibratedModel,
    config: &EstimatorConfig,
    inputs: &[DiagnosisInput],
    options: &DiagnosisOptions,
) -> Result<Diagnosis, DiagnosisError> {
    diagnose(model, config, inputs, options, &mut NoProgress)
}
