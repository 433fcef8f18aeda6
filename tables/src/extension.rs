//! Model extension: extra q-axis voltage terms for effects the paper's model lacks,
//! found by [`crate::diagnosis`] and stored with the model (table file format 2).
//!
//! Each [`ExtensionTerm`] adds to the voltage error of eq. (3)
//!
//! `ΔVq_term = coefficient · (x − reference) · m`
//!
//! where `x` is a channel of the sample (`channel`: DC-link voltage, winding or coolant
//! temperature, the d-axis voltage reference, or an auxiliary channel mapped by name;
//! `None` means the factor is 1) and `m` a [`Multiplier`] of the operating point (iq,
//! ωe, the table's own ΔVq, ...). The reference is where the calibrated model was
//! right, so a term is zero under calibration conditions. It is kept per voltage-error
//! table: each table absorbed the conditions of its own calibration data (the 70 °C
//! table was recorded with a hotter winding than the 30 °C one, say), so each table
//! is right at its own reference. One value stands for every table.
//!
//! Eq. (3) with an extension, for table k:
//!
//! `T̂_k = T0 + (vq* − Ra iq − (Ld id + Φn) ωe − ΔVq_k − Σ ΔVq_term,k) / (Φn β ωe)`.
//!
//! Terms with [`Multiplier::TableDvq`] or [`Multiplier::DeadTimeDvq`] depend on the
//! table (they scale that table's ΔVq or its dead-time part); the temperature terms
//! ([`Multiplier::OmegaTemperatureDeviation`], `...Sq`) depend on the table's own
//! estimate: they are evaluated at the table's estimate with every other term (one
//! explicit step, no iteration), and their ΔVq then corrects it. The other terms are
//! the same for every table. [`ResolvedExtension::evaluate`] returns per-table gains,
//! combined by [`ExtensionDvq::for_table`] and [`ExtensionDvq::temperature_v`]: no
//! allocation per sample.
//!
//! ## Channels at run time
//! [`ResolvedExtension::resolve`] maps each channel name onto the [`InverterSample`]:
//! `vdc_v` (validity bit `channel::VDC`), `t_winding_c` (`WINDING`), `t_coolant_c`
//! (`COOLANT`), `vd_ref_v` (always present), anything else onto the auxiliary slot of
//! that name in the drive's `aux_channels` list (bit `channel::aux(k)`). A name that
//! maps nowhere is an error when the estimator is built. When a sample does not carry
//! a needed channel (its validity bit is clear) or carries a non-finite value, eq. (3)
//! cannot be evaluated with the extended model and the estimator flags the sample
//! `BAD_INPUT` (never a silent fallback to the model without the term).

use crate::recording::names;
use crate::voltage_error::{InverterModel, VoltageErrorTable};
use pmtemp_shared::{AUX_CHANNELS, InverterSample, MAX_TABLES, channel};
use serde::{Deserialize, Serialize};

/// Most terms an extension may hold (a fixed bound keeps the estimator's state inline).
pub const MAX_EXTENSION_TERMS: usize = 8;

/// Longest effect or channel name, bytes.
pub const MAX_NAME_LEN: usize = 64;

/// The operating-point factor of an [`ExtensionTerm`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Multiplier {
    /// 1.
    #[default]
    One,
    /// iq, A (a resistance-like term: coefficient in Ω per channel unit).
    Iq,
    /// ωe, rad/s electrical (a flux-like term: coefficient in Wb per channel unit).
    OmegaE,
    /// ωe·id, A·rad/s (an Ld-like term).
    IdOmegaE,
    /// ωe·iq, A·rad/s (a cross-coupling term).
    IqOmegaE,
    /// |I| = √(id² + iq²), A.
    CurrentMagnitude,
    /// iq / |I| (sine of the current angle from the d axis; 0 at zero current).
    SinCurrentAngle,
    /// id / |I| (cosine of the current angle; 0 at zero current).
    CosCurrentAngle,
    /// The table's ΔVq at this operating point, V (inverter model plus residual).
    TableDvq,
    /// The dead-time-shaped part of the table's ΔVq, V: the saturating `v_sat_v` part
    /// of its inverter model, or the whole ΔVq when the table has no inverter model.
    DeadTimeDvq,
    /// ωe·δT with δT = T̂_k − T_cal,k, the table's estimate (before temperature terms)
    /// minus its calibration temperature: a flux temperature coefficient error.
    OmegaTemperatureDeviation,
    /// ωe·δT²: curvature of the flux against temperature (a second-order β).
    OmegaTemperatureDeviationSq,
    /// ωe·((T̂_k − T0)² − (T_cal,k − T0)²): the second-order term of eq. (2) about the
    /// parameter set's T0, minus what table k absorbed at its calibration temperature.
    /// Unlike `...Sq` about each T_cal,k it needs one coefficient (Φn·β2) for every
    /// table; `pmtemp calibrate` stores it when stage 1's data are curved.
    OmegaFluxCurvature,
}

/// Operating point at which a [`Multiplier`] is evaluated.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct MultiplierInputs {
    pub omega_e_rad_s: f64,
    pub id_a: f64,
    pub iq_a: f64,
    /// The table's ΔVq here, V.
    pub table_dvq_v: f64,
    /// The table's dead-time part here (see [`dead_time_dvq_v`]), V.
    pub dead_time_dvq_v: f64,
    /// The table's estimate before temperature terms minus its calibration
    /// temperature, K.
    pub temperature_deviation_k: f64,
    /// The table's calibration temperature minus the parameter set's T0, K.
    pub calibration_offset_k: f64,
}

impl Multiplier {
    pub const ALL: [Multiplier; 13] = [
        Multiplier::One,
        Multiplier::Iq,
        Multiplier::OmegaE,
        Multiplier::IdOmegaE,
        Multiplier::IqOmegaE,
        Multiplier::CurrentMagnitude,
        Multiplier::SinCurrentAngle,
        Multiplier::CosCurrentAngle,
        Multiplier::TableDvq,
        Multiplier::DeadTimeDvq,
        Multiplier::OmegaTemperatureDeviation,
        Multiplier::OmegaTemperatureDeviationSq,
        Multiplier::OmegaFluxCurvature,
    ];

    /// Short label for names and reports (`iq`, `omega_e`, `dvq`, ...).
    pub fn label(self) -> &'static str {
        match self {
            Multiplier::One => "1",
            Multiplier::Iq => "iq",
            Multiplier::OmegaE => "omega_e",
            Multiplier::IdOmegaE => "omega_e*id",
            Multiplier::IqOmegaE => "omega_e*iq",
            Multiplier::CurrentMagnitude => "|i|",
            Multiplier::SinCurrentAngle => "sin(angle)",
            Multiplier::CosCurrentAngle => "cos(angle)",
            Multiplier::TableDvq => "dvq",
            Multiplier::DeadTimeDvq => "dvq_dead_time",
            Multiplier::OmegaTemperatureDeviation => "omega_e*dT",
            Multiplier::OmegaTemperatureDeviationSq => "omega_e*dT^2",
            Multiplier::OmegaFluxCurvature => "omega_e*((T-T0)^2-(T_cal-T0)^2)",
        }
    }

    /// Unit of the multiplier, for reports.
    pub fn unit(self) -> &'static str {
        match self {
            Multiplier::One => "",
            Multiplier::Iq | Multiplier::CurrentMagnitude => "A",
            Multiplier::OmegaE => "rad/s",
            Multiplier::IdOmegaE | Multiplier::IqOmegaE => "A·rad/s",
            Multiplier::SinCurrentAngle | Multiplier::CosCurrentAngle => "",
            Multiplier::TableDvq | Multiplier::DeadTimeDvq => "V",
            Multiplier::OmegaTemperatureDeviation => "K·rad/s",
            Multiplier::OmegaTemperatureDeviationSq | Multiplier::OmegaFluxCurvature => "K²·rad/s",
        }
    }

    /// True for the multipliers that depend on the table (evaluated per table).
    pub fn per_table(self) -> bool {
        matches!(
            self,
            Multiplier::TableDvq
                | Multiplier::DeadTimeDvq
                | Multiplier::OmegaTemperatureDeviation
                | Multiplier::OmegaTemperatureDeviationSq
                | Multiplier::OmegaFluxCurvature
        )
    }

    /// True for the multipliers that depend on the estimate itself.
    pub fn on_temperature(self) -> bool {
        matches!(
            self,
            Multiplier::OmegaTemperatureDeviation
                | Multiplier::OmegaTemperatureDeviationSq
                | Multiplier::OmegaFluxCurvature
        )
    }

    /// Value at an operating point.
    #[inline]
    pub fn value(self, x: &MultiplierInputs) -> f64 {
        match self {
            Multiplier::One => 1.0,
            Multiplier::Iq => x.iq_a,
            Multiplier::OmegaE => x.omega_e_rad_s,
            Multiplier::IdOmegaE => x.omega_e_rad_s * x.id_a,
            Multiplier::IqOmegaE => x.omega_e_rad_s * x.iq_a,
            Multiplier::CurrentMagnitude => x.id_a.hypot(x.iq_a),
            Multiplier::SinCurrentAngle => ratio(x.iq_a, x.id_a.hypot(x.iq_a)),
            Multiplier::CosCurrentAngle => ratio(x.id_a, x.id_a.hypot(x.iq_a)),
            Multiplier::TableDvq => x.table_dvq_v,
            Multiplier::DeadTimeDvq => x.dead_time_dvq_v,
            Multiplier::OmegaTemperatureDeviation => x.omega_e_rad_s * x.temperature_deviation_k,
            Multiplier::OmegaTemperatureDeviationSq => {
                x.omega_e_rad_s * x.temperature_deviation_k * x.temperature_deviation_k
            }
            Multiplier::OmegaFluxCurvature => {
                flux_curvature_factor_k2(x.temperature_deviation_k, x.calibration_offset_k)
                    * x.omega_e_rad_s
            }
        }
    }
}

/// (T − T0)² − (T_cal − T0)² written in δT = T − T_cal and T_cal − T0 (no cancellation
/// of two large squares).
#[inline]
fn flux_curvature_factor_k2(deviation_k: f64, calibration_offset_k: f64) -> f64 {
    deviation_k * (deviation_k + 2.0 * calibration_offset_k)
}

fn ratio(a: f64, b: f64) -> f64 {
    if b > 0.0 { a / b } else { 0.0 }
}

/// The dead-time-shaped part of a table's ΔVq at (id, iq): the saturating part
/// `v_sat_v · k · iq / √(|I|² + i_knee²)` of its inverter model, or `table_dvq_v`
/// (the whole lookup) for a table without an inverter model.
#[inline]
pub fn dead_time_dvq_v(table: &VoltageErrorTable, id_a: f64, iq_a: f64, table_dvq_v: f64) -> f64 {
    let inv = &table.inverter;
    if inv.v_sat_v == 0.0 {
        table_dvq_v
    } else {
        inv.v_sat_v * InverterModel::unit_dvq(id_a, iq_a, inv.i_knee_a)
    }
}

/// One extra voltage term (see the module docs).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ExtensionTerm {
    /// The effect the term belongs to (`ra_winding`, `dead_time_vdc`, ...); an effect
    /// may have several terms.
    pub effect: String,
    /// Channel whose deviation from `reference` scales the term; `None`: factor 1.
    pub channel: Option<String>,
    /// Channel value at which the term vanishes, per voltage-error table of the model
    /// (one value: the same for every table). Empty without a channel.
    pub reference: Vec<f64>,
    pub multiplier: Multiplier,
    /// Volt per (channel unit × multiplier unit).
    pub coefficient: f64,
}

impl ExtensionTerm {
    /// Reference of table `k` (the single value when there is one).
    #[inline]
    pub fn reference_for(&self, k: usize) -> f64 {
        match self.reference.as_slice() {
            [] => 0.0,
            [r] => *r,
            many => many.get(k).copied().unwrap_or(f64::NAN),
        }
    }

    /// `effect: coefficient·(channel − reference)·multiplier` in words.
    pub fn describe(&self) -> String {
        let factor = match &self.channel {
            Some(c) => format!("({c} − {})", fmt_references(&self.reference)),
            None => String::new(),
        };
        let m = match (self.multiplier, factor.is_empty()) {
            (Multiplier::One, true) => "1".to_string(),
            (Multiplier::One, false) => String::new(),
            (m, true) => m.label().to_string(),
            (m, false) => format!("·{}", m.label()),
        };
        format!("{}: {}·{factor}{m}", self.effect, fmt_g(self.coefficient))
    }

    /// Label of the term within its effect (`t_winding_c*iq`), for JSON keys.
    pub fn label(&self) -> String {
        match (&self.channel, self.multiplier) {
            (Some(c), Multiplier::One) => c.clone(),
            (Some(c), m) => format!("{c}*{}", m.label()),
            (None, m) => m.label().to_string(),
        }
    }
}

/// `31.20` or `[31.20, 70.85]` (one per table).
pub(crate) fn fmt_references(r: &[f64]) -> String {
    match r {
        [one] => fmt_g(*one),
        many => format!(
            "[{}]",
            many.iter()
                .map(|v| fmt_g(*v))
                .collect::<Vec<_>>()
                .join(", ")
        ),
    }
}

/// Compact number for messages: 4 significant digits.
pub(crate) fn fmt_g(v: f64) -> String {
    if v == 0.0 || !v.is_finite() {
        return format!("{v}");
    }
    let a = v.abs();
    if (1e-3..1e5).contains(&a) {
        let decimals = (3 - a.log10().floor() as i32).max(0) as usize;
        format!("{v:.decimals$}")
    } else {
        format!("{v:.3e}")
    }
}

/// Mean of one channel over the calibration data of each table of a model (where the
/// model is right with respect to that channel).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ChannelReference {
    pub channel: String,
    pub per_table: Vec<f64>,
}

/// The extension of a model: its extra voltage terms, in the order they were added.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelExtension {
    pub terms: Vec<ExtensionTerm>,
}

/// An extension that cannot be used.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ExtensionError {
    #[error("the extension has {found} terms; at most {max} are supported")]
    TooManyTerms { found: usize, max: usize },
    #[error("extension term {index} ({effect}): {reason}")]
    Term {
        index: usize,
        effect: String,
        reason: String,
    },
    #[error(
        "extension term {index} ({effect}) needs channel `{channel}`, which this drive does not carry: name it in the drive's aux_channels (pmtemp serve config `[[drives]] aux_channels = [...]`), or run `pmtemp estimate` on a recording that has it; configured auxiliary channels: [{configured}]"
    )]
    UnmappedChannel {
        index: usize,
        effect: String,
        channel: String,
        configured: String,
    },
}

impl ModelExtension {
    pub fn is_empty(&self) -> bool {
        self.terms.is_empty()
    }

    /// Names of the channels the terms read, each once, in term order.
    pub fn channels(&self) -> Vec<&str> {
        let mut out: Vec<&str> = Vec::new();
        for t in &self.terms {
            if let Some(c) = &t.channel
                && !out.contains(&c.as_str())
            {
                out.push(c);
            }
        }
        out
    }

    /// Channels that an [`InverterSample`] carries only in an auxiliary slot.
    pub fn aux_channels(&self) -> Vec<&str> {
        self.channels()
            .into_iter()
            .filter(|c| standard_source(c).is_none())
            .collect()
    }

    /// Names of the effects, each once, in term order.
    pub fn effects(&self) -> Vec<&str> {
        let mut out: Vec<&str> = Vec::new();
        for t in &self.terms {
            if !out.contains(&t.effect.as_str()) {
                out.push(&t.effect);
            }
        }
        out
    }

    /// Checks the terms; `tables` is the number of voltage-error tables of the model
    /// (per-table references must match it).
    pub fn validate_for(&self, tables: usize) -> Result<(), ExtensionError> {
        self.validate()?;
        for (index, t) in self.terms.iter().enumerate() {
            if t.reference.len() > 1 && t.reference.len() != tables {
                return Err(ExtensionError::Term {
                    index,
                    effect: t.effect.clone(),
                    reason: format!(
                        "has {} references but the model has {tables} tables; give one, or one per table",
                        t.reference.len()
                    ),
                });
            }
        }
        Ok(())
    }

    /// Checks the terms on their own (see also [`ModelExtension::validate_for`]).
    pub fn validate(&self) -> Result<(), ExtensionError> {
        if self.terms.len() > MAX_EXTENSION_TERMS {
            return Err(ExtensionError::TooManyTerms {
                found: self.terms.len(),
                max: MAX_EXTENSION_TERMS,
            });
        }
        for (index, t) in self.terms.iter().enumerate() {
            let fail = |reason: String| {
                Err(ExtensionError::Term {
                    index,
                    effect: t.effect.clone(),
                    reason,
                })
            };
            if t.effect.trim().is_empty() || t.effect.len() > MAX_NAME_LEN {
                return fail(format!(
                    "effect name must be 1 to {MAX_NAME_LEN} bytes, not blank"
                ));
            }
            if t.effect.chars().any(char::is_control) {
                return fail("effect name must not contain control characters".into());
            }
            if let Some(c) = &t.channel {
                if c.trim().is_empty() || c.len() > MAX_NAME_LEN {
                    return fail(format!(
                        "channel name must be 1 to {MAX_NAME_LEN} bytes, not blank"
                    ));
                }
                if c.chars().any(char::is_control) {
                    return fail("channel name must not contain control characters".into());
                }
                if c == names::T_MAGNET_C {
                    return fail(
                        "a term must not read the magnet thermocouple `t_magnet_c`: the estimator exists because the field has none"
                            .into(),
                    );
                }
                if t.reference.is_empty() || t.reference.len() > MAX_TABLES {
                    return fail(format!(
                        "has {} references; give one, or one per table (at most {MAX_TABLES})",
                        t.reference.len()
                    ));
                }
                if let Some(r) = t.reference.iter().find(|r| !r.is_finite()) {
                    return fail(format!("reference {r}: must be finite"));
                }
            } else if !t.reference.is_empty() {
                return fail("a term without a channel has no reference".into());
            }
            if !t.coefficient.is_finite() {
                return fail(format!("coefficient = {}: must be finite", t.coefficient));
            }
        }
        Ok(())
    }
}

/// Where a channel comes from in an [`InverterSample`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
enum Source {
    /// No channel: the factor is 1.
    #[default]
    Unity,
    Vdc,
    Winding,
    Coolant,
    VdRef,
    Aux(usize),
}

fn standard_source(name: &str) -> Option<Source> {
    match name {
        names::VDC_V => Some(Source::Vdc),
        names::T_WINDING_C => Some(Source::Winding),
        names::T_COOLANT_C => Some(Source::Coolant),
        names::VD_REF_V => Some(Source::VdRef),
        _ => None,
    }
}

#[derive(Debug, Clone, Copy, Default)]
struct ResolvedTerm {
    source: Source,
    /// Per table (a single reference repeated).
    reference: [f64; MAX_TABLES],
    multiplier: Multiplier,
    coefficient: f64,
}

/// An extension with its channels mapped onto sample fields, ready for the per-sample
/// path (fixed size, `Copy`).
#[derive(Debug, Clone, Copy, Default)]
pub struct ResolvedExtension {
    terms: [ResolvedTerm; MAX_EXTENSION_TERMS],
    count: usize,
    tables: usize,
    /// Validity bits every sample must carry.
    required_mask: u32,
    needs_dead_time: bool,
    has_temperature_terms: bool,
}

/// The extension's ΔVq at one sample, per table, in parts (see the module docs).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ExtensionDvq {
    /// Sum of the terms that do not depend on the table's values, V.
    pub common_v: [f64; MAX_TABLES],
    /// Gain on the table's ΔVq (sum of `coefficient·(x − reference)` of its terms).
    pub table_dvq_gain: [f64; MAX_TABLES],
    /// Gain on the table's dead-time part.
    pub dead_time_gain: [f64; MAX_TABLES],
    /// Gain on ωe·δT.
    pub temperature_gain: [f64; MAX_TABLES],
    /// Gain on ωe·δT².
    pub temperature_sq_gain: [f64; MAX_TABLES],
    /// Gain on ωe·((T̂ − T0)² − (T_cal − T0)²).
    pub flux_curvature_gain: [f64; MAX_TABLES],
}

impl ExtensionDvq {
    /// Extension ΔVq of the non-temperature terms for table `k` whose lookup gave
    /// `table_dvq_v` and whose dead-time part is `dead_time_dvq_v`.
    #[inline]
    pub fn for_table(&self, k: usize, table_dvq_v: f64, dead_time_dvq_v: f64) -> f64 {
        let k = k % MAX_TABLES;
        self.common_v[k]
            + self.table_dvq_gain[k] * table_dvq_v
            + self.dead_time_gain[k] * dead_time_dvq_v
    }

    /// ΔVq of the temperature terms for table `k` at speed ωe, where the table's
    /// estimate with the other terms lies `deviation_k` from its calibration
    /// temperature, which lies `calibration_offset_k` above the parameter set's T0.
    #[inline]
    pub fn temperature_v(
        &self,
        k: usize,
        omega_e_rad_s: f64,
        deviation_k: f64,
        calibration_offset_k: f64,
    ) -> f64 {
        let k = k % MAX_TABLES;
        omega_e_rad_s
            * (deviation_k * (self.temperature_gain[k] + self.temperature_sq_gain[k] * deviation_k)
                + self.flux_curvature_gain[k]
                    * flux_curvature_factor_k2(deviation_k, calibration_offset_k))
    }

    /// [`Self::temperature_v`] on its tangent at `about_k`, a smoothed deviation.
    ///
    /// One raw sample carries the 6·fe dead-time ripple, tens of kelvin at low speed;
    /// a square of it has a mean of the ripple's variance, which no later filter
    /// removes (a kelvin at 1200 min⁻¹ with the flux bend of calibration). Linear in the
    /// sample's own deviation, the terms average like the estimate does; the tangent's
    /// error, `gain_sq·(δT − about)²`, is that of the smoothed value's lag only.
    #[inline]
    pub fn temperature_v_about(
        &self,
        k: usize,
        omega_e_rad_s: f64,
        deviation_k: f64,
        about_k: f64,
        calibration_offset_k: f64,
    ) -> f64 {
        let k = k % MAX_TABLES;
        let at = self.temperature_v(k, omega_e_rad_s, about_k, calibration_offset_k);
        let slope_v_per_k = omega_e_rad_s
            * (self.temperature_gain[k]
                + 2.0 * self.temperature_sq_gain[k] * about_k
                + 2.0 * self.flux_curvature_gain[k] * (about_k + calibration_offset_k));
        at + slope_v_per_k * (deviation_k - about_k)
    }
}

impl ResolvedExtension {
    /// Maps the extension's channels onto sample fields; `aux_channels[k]` names
    /// auxiliary slot `k` (the daemon's `[[drives]] aux_channels`); `tables` is the
    /// number of voltage-error tables of the model.
    pub fn resolve(
        extension: &ModelExtension,
        aux_channels: &[String],
        tables: usize,
    ) -> Result<Self, ExtensionError> {
        extension.validate_for(tables)?;
        let mut out = ResolvedExtension {
            tables: tables.min(MAX_TABLES),
            ..ResolvedExtension::default()
        };
        for (index, t) in extension.terms.iter().enumerate() {
            let source = match &t.channel {
                None => Source::Unity,
                Some(name) => match standard_source(name) {
                    Some(s) => s,
                    None => {
                        let slot = aux_channels
                            .iter()
                            .take(AUX_CHANNELS)
                            .position(|a| a == name)
                            .ok_or_else(|| ExtensionError::UnmappedChannel {
                                index,
                                effect: t.effect.clone(),
                                channel: name.clone(),
                                configured: aux_channels.join(", "),
                            })?;
                        Source::Aux(slot)
                    }
                },
            };
            out.required_mask |= match source {
                Source::Unity | Source::VdRef => 0,
                Source::Vdc => channel::VDC,
                Source::Winding => channel::WINDING,
                Source::Coolant => channel::COOLANT,
                Source::Aux(k) => channel::aux(k),
            };
            let mut reference = [0.0; MAX_TABLES];
            if t.channel.is_some() {
                for (k, r) in reference.iter_mut().enumerate() {
                    *r = t.reference_for(k.min(tables.saturating_sub(1)));
                }
            }
            out.needs_dead_time |= t.multiplier == Multiplier::DeadTimeDvq;
            out.has_temperature_terms |= t.multiplier.on_temperature();
            out.terms[index] = ResolvedTerm {
                source,
                reference,
                multiplier: t.multiplier,
                coefficient: t.coefficient,
            };
        }
        out.count = extension.terms.len();
        Ok(out)
    }

    pub fn is_empty(&self) -> bool {
        self.count == 0
    }

    /// Validity bits a sample must carry for the extension to be evaluated.
    pub fn required_mask(&self) -> u32 {
        self.required_mask
    }

    /// True when a term scales the tables' dead-time part.
    pub fn needs_dead_time(&self) -> bool {
        self.needs_dead_time
    }

    /// True when a term depends on the tables' estimates.
    pub fn has_temperature_terms(&self) -> bool {
        self.has_temperature_terms
    }

    /// The extension at one sample with operating point (ωe, id, iq); `None` when a
    /// needed channel is missing from the sample or not finite.
    #[inline]
    pub fn evaluate(
        &self,
        sample: &InverterSample,
        omega_e_rad_s: f64,
        id_a: f64,
        iq_a: f64,
    ) -> Option<ExtensionDvq> {
        if !sample.has(self.required_mask) {
            return None;
        }
        let mut out = ExtensionDvq::default();
        for t in self.terms.iter().take(self.count) {
            let x = match t.source {
                Source::Unity => 1.0,
                Source::Vdc => sample.vdc_v,
                Source::Winding => sample.t_winding_c,
                Source::Coolant => sample.t_coolant_c,
                Source::VdRef => sample.vd_ref_v,
                Source::Aux(k) => sample.aux.get(k).copied().unwrap_or(f64::NAN),
            };
            if !x.is_finite() {
                return None;
            }
            let unity = t.source == Source::Unity;
            let m = if t.multiplier.per_table() {
                1.0
            } else {
                t.multiplier.value(&MultiplierInputs {
                    omega_e_rad_s,
                    id_a,
                    iq_a,
                    ..MultiplierInputs::default()
                })
            };
            for k in 0..self.tables {
                let gain = t.coefficient * if unity { 1.0 } else { x - t.reference[k] };
                match t.multiplier {
                    Multiplier::TableDvq => out.table_dvq_gain[k] += gain,
                    Multiplier::DeadTimeDvq => out.dead_time_gain[k] += gain,
                    Multiplier::OmegaTemperatureDeviation => out.temperature_gain[k] += gain,
                    Multiplier::OmegaTemperatureDeviationSq => out.temperature_sq_gain[k] += gain,
                    Multiplier::OmegaFluxCurvature => out.flux_curvature_gain[k] += gain,
                    _ => out.common_v[k] += gain * m,
                }
            }
        }
        Some(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::voltage_error::SIX_STEP_FUNDAMENTAL;

    fn term(
        channel: Option<&str>,
        reference: &[f64],
        multiplier: Multiplier,
        c: f64,
    ) -> ExtensionTerm {
        ExtensionTerm {
            effect: "test".into(),
            channel: channel.map(String::from),
            reference: reference.to_vec(),
            multiplier,
            coefficient: c,
        }
    }

    #[test]
    fn evaluates_every_source_and_splits_table_terms() {
        let ext = ModelExtension {
            terms: vec![
                term(Some("t_winding_c"), &[30.0, 70.0], Multiplier::Iq, 3e-5),
                term(Some("vdc_v"), &[350.0], Multiplier::DeadTimeDvq, 2e-3),
                term(Some("f_sw_hz"), &[1e4], Multiplier::TableDvq, 1e-4),
                term(None, &[], Multiplier::OmegaE, 1e-4),
            ],
        };
        let r = ResolvedExtension::resolve(&ext, &["t_heatsink_c".into(), "f_sw_hz".into()], 2)
            .unwrap();
        assert_eq!(
            r.required_mask(),
            channel::WINDING | channel::VDC | channel::aux(1)
        );
        assert!(r.needs_dead_time());
        let mut s = InverterSample {
            t_winding_c: 130.0,
            vdc_v: 400.0,
            valid_mask: channel::WINDING | channel::VDC | channel::aux(1),
            ..InverterSample::default()
        };
        s.aux[1] = 8000.0;
        let e = r.evaluate(&s, 1000.0, -20.0, 100.0).unwrap();
        for (k, t_ref) in [(0, 30.0), (1, 70.0)] {
            let common = 3e-5 * (130.0 - t_ref) * 100.0 + 1e-4 * 1000.0;
            assert!((e.common_v[k] - common).abs() < 1e-12, "{e:?}");
            assert!((e.dead_time_gain[k] - 2e-3 * 50.0).abs() < 1e-12);
            assert!((e.table_dvq_gain[k] - 1e-4 * -2000.0).abs() < 1e-12);
            let total = e.for_table(k, 5.0, 4.0);
            assert!((total - (common - 0.2 * 5.0 + 0.1 * 4.0)).abs() < 1e-12);
        }
        assert_eq!(e.temperature_v(0, 1000.0, 5.0, 10.0), 0.0);
        let t = ModelExtension {
            terms: vec![
                term(None, &[], Multiplier::OmegaTemperatureDeviation, 1e-5),
                term(None, &[], Multiplier::OmegaTemperatureDeviationSq, -1e-7),
            ],
        };
        let rt = ResolvedExtension::resolve(&t, &[], 2).unwrap();
        assert!(rt.has_temperature_terms() && !rt.needs_dead_time());
        let et = rt.evaluate(&s, 1000.0, -20.0, 100.0).unwrap();
        assert_eq!(et.for_table(1, 5.0, 4.0), 0.0);
        let expected = 1000.0 * (1e-5 * 30.0 - 1e-7 * 900.0);
        assert!((et.temperature_v(1, 1000.0, 30.0, 50.0) - expected).abs() < 1e-12);
        // The eq. (2) curvature about T0 = 20 °C for a table at 70 °C read at 100 °C.
        let c = ModelExtension {
            terms: vec![term(None, &[], Multiplier::OmegaFluxCurvature, -7e-8)],
        };
        let ec = ResolvedExtension::resolve(&c, &[], 2)
            .unwrap()
            .evaluate(&s, 1000.0, -20.0, 100.0)
            .unwrap();
        let expected = 1000.0 * -7e-8 * (80.0f64.powi(2) - 50.0f64.powi(2));
        assert!((ec.temperature_v(1, 1000.0, 30.0, 50.0) - expected).abs() < 1e-9);
        // The tangent is exact at its point and linear about it.
        let at = ec.temperature_v_about(1, 1000.0, 30.0, 30.0, 50.0);
        assert!((at - expected).abs() < 1e-9);
        let mean = 0.5
            * (ec.temperature_v_about(1, 1000.0, 10.0, 30.0, 50.0)
                + ec.temperature_v_about(1, 1000.0, 50.0, 30.0, 50.0));
        assert!((mean - expected).abs() < 1e-9);
        // A missing channel: no value.
        s.valid_mask &= !channel::aux(1);
        assert!(r.evaluate(&s, 1000.0, -20.0, 100.0).is_none());
        s.valid_mask |= channel::aux(1);
        s.vdc_v = f64::NAN;
        assert!(r.evaluate(&s, 1000.0, -20.0, 100.0).is_none());
    }

    #[test]
    fn unmapped_and_forbidden_channels_are_refused() {
        let ext = ModelExtension {
            terms: vec![term(Some("f_sw_hz"), &[1e4], Multiplier::DeadTimeDvq, 1e-5)],
        };
        let e = ResolvedExtension::resolve(&ext, &["t_ambient_c".into()], 1).unwrap_err();
        let text = e.to_string();
        assert!(
            text.contains("f_sw_hz") && text.contains("aux_channels"),
            "{text}"
        );
        let bad = ModelExtension {
            terms: vec![term(Some("t_magnet_c"), &[0.0], Multiplier::One, 1.0)],
        };
        assert!(
            bad.validate()
                .unwrap_err()
                .to_string()
                .contains("thermocouple")
        );
        let nan = ModelExtension {
            terms: vec![term(None, &[], Multiplier::Iq, f64::NAN)],
        };
        assert!(nan.validate().is_err());
        let no_ref = ModelExtension {
            terms: vec![term(Some("vdc_v"), &[], Multiplier::Iq, 1.0)],
        };
        assert!(no_ref.validate().is_err());
        let per_table = ModelExtension {
            terms: vec![term(Some("vdc_v"), &[1.0, 2.0], Multiplier::Iq, 1.0)],
        };
        assert!(per_table.validate_for(2).is_ok());
        assert!(
            per_table
                .validate_for(3)
                .unwrap_err()
                .to_string()
                .contains("3 tables")
        );
        let many = ModelExtension {
            terms: vec![term(None, &[], Multiplier::Iq, 1.0); MAX_EXTENSION_TERMS + 1],
        };
        assert!(matches!(
            many.validate(),
            Err(ExtensionError::TooManyTerms { .. })
        ));
    }

    #[test]
    fn dead_time_part_is_the_saturating_inverter_part() {
        let mut t = VoltageErrorTable::zero(30.0);
        assert_eq!(dead_time_dvq_v(&t, -10.0, 50.0, 1.25), 1.25);
        t.inverter = InverterModel {
            v_sat_v: 4.5,
            i_knee_a: 5.0,
            r_device_ohm: 2e-3,
        };
        let expected = 4.5 * SIX_STEP_FUNDAMENTAL * 50.0 / (100.0f64 + 2500.0 + 25.0).sqrt();
        assert!((dead_time_dvq_v(&t, -10.0, 50.0, 9.0) - expected).abs() < 1e-12);
    }

    #[test]
    fn describe_and_label() {
        let t = term(Some("t_winding_c"), &[31.5, 70.25], Multiplier::Iq, 3.26e-5);
        assert_eq!(t.label(), "t_winding_c*iq");
        assert!(
            t.describe().contains("(t_winding_c − [31.50, 70.25])·iq"),
            "{}",
            t.describe()
        );
        assert_eq!(t.reference_for(1), 70.25);
        assert_eq!(term(None, &[], Multiplier::OmegaE, 1.0).label(), "omega_e");
        let e = ModelExtension {
            terms: vec![t.clone(), t],
        };
        assert_eq!(e.channels(), vec!["t_winding_c"]);
        assert!(e.aux_channels().is_empty());
    }
}
