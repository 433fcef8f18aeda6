//! A calibrated motor model: parameter sets, voltage-error tables and what is known
//! about their accuracy. This is what a table file holds.

use crate::extension::{ChannelReference, ExtensionError, ModelExtension};
use crate::params::{
    CurrentRegion, MotorParameters, OperatingCondition, ParameterSets, ParameterSetsError,
};
use crate::thermal::{MagnetHeatingRate, ThermalModel, ThermalModelError};
use crate::voltage_error::{TableError, VoltageErrorTable};
use pmtemp_shared::MAX_TABLES;
use serde::{Deserialize, Serialize};

/// Who made a model, when, and from what.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct CreationInfo {
    /// Version of the tool that wrote the model (e.g. `pmtemp 0.1.0`).
    pub tool_version: String,
    /// Seconds since the Unix epoch.
    pub created_unix_s: u64,
    /// Free text: which recordings, bench, operator.
    pub source: String,
}

impl CreationInfo {
    /// Stamped with this crate's version and the current wall-clock time.
    pub fn now(source: impl Into<String>) -> Self {
        let created_unix_s = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_secs())
            .unwrap_or(0);
        Self {
            tool_version: concat!("pmtemp-tables ", env!("CARGO_PKG_VERSION")).to_string(),
            created_unix_s,
            source: source.into(),
        }
    }
}

/// One-sigma uncertainty of a parameter set, in percent of each value.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct ParameterSigma {
    pub flux_pct: f64,
    pub beta_pct: f64,
    pub ld_pct: f64,
    pub ra_pct: f64,
}

impl ParameterSigma {
    /// Nothing known: the estimate's uncertainty then omits the parameters.
    pub const ZERO: ParameterSigma = ParameterSigma {
        flux_pct: 0.0,
        beta_pct: 0.0,
        ld_pct: 0.0,
        ra_pct: 0.0,
    };

    fn fields(&self) -> [(&'static str, f64); 4] {
        [
            ("flux_pct", self.flux_pct),
            ("beta_pct", self.beta_pct),
            ("ld_pct", self.ld_pct),
            ("ra_pct", self.ra_pct),
        ]
    }
}

/// Longest motor identifier, in bytes.
pub const MAX_MOTOR_ID_LEN: usize = 128;

/// A [`CalibratedModel`] that cannot be used.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ModelError {
    #[error("motor id {id:?}: {reason}")]
    MotorId { id: String, reason: &'static str },
    #[error(transparent)]
    Parameters(#[from] ParameterSetsError),
    #[error(
        "parameter_sigma_pct {condition}/{region} `{field}` = {value}: must be finite and not negative"
    )]
    Sigma {
        condition: &'static str,
        region: &'static str,
        field: &'static str,
        value: f64,
    },
    #[error(
        "the model has no voltage-error table; it needs at least one (a zero table for design parameters)"
    )]
    NoTables,
    #[error("the model has {found} voltage-error tables; at most {max} are supported")]
    TooManyTables { found: usize, max: usize },
    #[error("table {index}: {source}")]
    Table {
        index: usize,
        #[source]
        source: TableError,
    },
    #[error(
        "table {index} is calibrated at {found_c} °C, not above table {} ({previous_c} °C): tables must be sorted by strictly increasing calibration temperature",
        index - 1
    )]
    TableOrder {
        index: usize,
        previous_c: f64,
        found_c: f64,
    },
    #[error("model extension: {0}")]
    Extension(#[from] ExtensionError),
    #[error("channel reference `{channel}`: {reason}")]
    ChannelReference { channel: String, reason: String },
    #[error(transparent)]
    Thermal(#[from] ThermalModelError),
}

/// Everything the estimator needs about one motor.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CalibratedModel {
    /// Identifies the motor (type and serial); checked when a drive loads a table.
    pub motor_id: String,
    pub created: CreationInfo,
    pub parameters: ParameterSets,
    /// One-sigma parameter uncertainty per set, indexed like `parameters.sets`.
    pub parameter_sigma_pct: [[ParameterSigma; 2]; 4],
    /// One per calibration temperature, sorted by it, `1..=MAX_TABLES`.
    pub tables: Vec<VoltageErrorTable>,
    /// Extra q-axis voltage terms for effects the paper's model lacks, added by
    /// `pmtemp diagnose` (table file format 2; empty for format 1 files).
    #[serde(default)]
    pub extension: ModelExtension,
    /// Mean of each recorded channel over the calibration data of each table: the
    /// conditions under which the model is right (format 2; may be empty).
    #[serde(default)]
    pub channel_references: Vec<ChannelReference>,
    /// Lumped thermal model of magnet and winding, identified from recordings with
    /// thermocouples (format 3; absent in older files and when not identified).
    #[serde(default)]
    pub thermal: Option<ThermalModel>,
    /// The magnet's heating pace in the calibration recordings (format 4; absent in
    /// older files and when too few segments had a thermocouple).
    #[serde(default)]
    pub heating_rate: Option<MagnetHeatingRate>,
}

impl CalibratedModel {
    /// The paper's baseline: design parameters everywhere and ΔVq = 0 tables at the
    /// given calibration temperatures (sorted ascending by the caller).
    ///
    /// All sigmas are zero: a design model does not know its own error, so
    /// `uncertainty_c` reports 0 until calibration fills them in.
    pub fn from_design(
        motor_id: &str,
        params: MotorParameters,
        table_temps_c: &[f64],
    ) -> Result<Self, ModelError> {
        let model = Self {
            motor_id: motor_id.to_string(),
            created: CreationInfo::now("design parameters, zero voltage-error tables"),
            parameters: ParameterSets::uniform(
                params,
                DESIGN_ZERO_CURRENT_TOLERANCE_A,
                DESIGN_REGION_BOUNDARY_A,
            ),
            parameter_sigma_pct: [[ParameterSigma::ZERO; 2]; 4],
            tables: table_temps_c
                .iter()
                .map(|&t| VoltageErrorTable::zero(t))
                .collect(),
            extension: ModelExtension::default(),
            channel_references: Vec::new(),
            thermal: None,
            heating_rate: None,
        };
        model.validate()?;
        Ok(model)
    }

    /// Parameter set `index` (as returned by [`ParameterSets::select`]) and its sigma.
    #[inline]
    pub fn sigma_for_set(&self, index: usize) -> ParameterSigma {
        self.parameter_sigma_pct
            .get(index / 2)
            .and_then(|row| row.get(index % 2))
            .copied()
            .unwrap_or(ParameterSigma::ZERO)
    }

    pub fn validate(&self) -> Result<(), ModelError> {
        let id_error = |reason| {
            Err(ModelError::MotorId {
                id: self.motor_id.clone(),
                reason,
            })
        };
        if self.motor_id.trim().is_empty() {
            return id_error("must not be empty");
        }
        if self.motor_id.len() > MAX_MOTOR_ID_LEN {
            return id_error("longer than 128 bytes");
        }
        if self.motor_id.chars().any(char::is_control) {
            return id_error("must not contain control characters");
        }
        self.parameters.validate()?;
        for condition in OperatingCondition::ALL {
            for region in CurrentRegion::ALL {
                let sigma = &self.parameter_sigma_pct[condition as usize][region as usize];
                for (field, value) in sigma.fields() {
                    if !value.is_finite() || value < 0.0 {
                        return Err(ModelError::Sigma {
                            condition: condition.name(),
                            region: region.name(),
                            field,
                            value,
                        });
                    }
                }
            }
        }
        if self.tables.is_empty() {
            return Err(ModelError::NoTables);
        }
        if self.tables.len() > MAX_TABLES {
            return Err(ModelError::TooManyTables {
                found: self.tables.len(),
                max: MAX_TABLES,
            });
        }
        for (index, table) in self.tables.iter().enumerate() {
            table
                .validate()
                .map_err(|source| ModelError::Table { index, source })?;
            if index > 0 {
                let previous_c = self.tables[index - 1].calibration_temp_c;
                if table.calibration_temp_c <= previous_c {
                    return Err(ModelError::TableOrder {
                        index,
                        previous_c,
                        found_c: table.calibration_temp_c,
                    });
                }
            }
        }
        self.extension.validate_for(self.tables.len())?;
        if let Some(thermal) = &self.thermal {
            thermal.validate()?;
        }
        if let Some(rate) = &self.heating_rate {
            rate.validate()?;
        }
        for r in &self.channel_references {
            let fail = |reason: String| {
                Err(ModelError::ChannelReference {
                    channel: r.channel.clone(),
                    reason,
                })
            };
            if r.per_table.len() != self.tables.len() {
                return fail(format!(
                    "{} values for {} tables; give one per table",
                    r.per_table.len(),
                    self.tables.len()
                ));
            }
            if r.channel.is_empty() || r.channel.len() > crate::extension::MAX_NAME_LEN {
                return fail("the channel name must be 1 to 64 bytes".into());
            }
            if r.per_table.iter().any(|v| !v.is_finite()) {
                return fail("values must be finite".into());
            }
        }
        Ok(())
    }

    /// Calibration temperatures of the tables, in table order.
    pub fn calibration_temps_c(&self) -> impl Iterator<Item = f64> + '_ {
        self.tables.iter().map(|t| t.calibration_temp_c)
    }
}

/// Zero-current tolerance of [`CalibratedModel::from_design`] (irrelevant there: all
/// sets are equal).
pub const DESIGN_ZERO_CURRENT_TOLERANCE_A: f64 = 2.0;
/// Region boundary of [`CalibratedModel::from_design`].
pub const DESIGN_REGION_BOUNDARY_A: f64 = 50.0;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn design_model_is_valid_and_checks_order() {
        let m =
            CalibratedModel::from_design("m1", MotorParameters::PAPER_75KW, &[30.0, 70.0]).unwrap();
        assert_eq!(m.tables.len(), 2);
        assert_eq!(
            m.calibration_temps_c().collect::<Vec<_>>(),
            vec![30.0, 70.0]
        );
        let e = CalibratedModel::from_design("m1", MotorParameters::PAPER_75KW, &[70.0, 30.0])
            .unwrap_err();
        assert!(matches!(e, ModelError::TableOrder { index: 1, .. }), "{e}");
        assert_eq!(
            CalibratedModel::from_design("m1", MotorParameters::PAPER_75KW, &[]),
            Err(ModelError::NoTables)
        );
        let e = CalibratedModel::from_design(
            "m1",
            MotorParameters::PAPER_75KW,
            &[1.0, 2.0, 3.0, 4.0, 5.0],
        )
        .unwrap_err();
        assert!(matches!(e, ModelError::TooManyTables { found: 5, .. }));
        assert!(CalibratedModel::from_design(" ", MotorParameters::PAPER_75KW, &[1.0]).is_err());
    }

    #[test]
    fn sigma_errors_name_the_set() {
        let mut m =
            CalibratedModel::from_design("m1", MotorParameters::PAPER_75KW, &[30.0]).unwrap();
        m.parameter_sigma_pct[1][1].ra_pct = f64::NAN;
        let text = m.validate().unwrap_err().to_string();
        assert!(
            text.contains("id=0,iq>0/large") && text.contains("ra_pct"),
            "{text}"
        );
    }
}
