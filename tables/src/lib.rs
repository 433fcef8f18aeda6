//! The magnet temperature model of pmtemp: motor parameters, q-axis voltage-error
//! tables, the per-sample estimator, the table file format and calibration.
//!
//! Pure maths and data: no IPC, and no I/O beyond reading and writing its own file format.
//!
//! * [`params`]: motor parameters and the per-condition parameter sets (paper, §4).
//! * [`voltage_error`]: the q-axis voltage-error tables and the inverter model (§5).
//! * [`mod@sensitivity`]: partial derivatives of eq. (3) (Table 1), for uncertainty.
//! * [`selection`]: combining several tables (§5.5, Fig. 6).
//! * [`estimator`]: the per-sample estimator.
//! * [`consistency`]: whether the fusion filter still fits its measurements.
//! * [`model`], [`mod@file`]: the calibrated model and its file.

pub mod calibration;
pub mod consistency;
pub mod diagnosis;
pub mod estimator;
pub mod extension;
pub mod file;
pub mod fusion;
pub mod model;
pub mod params;
pub mod recording;
pub mod selection;
pub mod sensitivity;
pub mod thermal;
pub mod voltage_error;

pub use estimator::{ConfigError, Estimator, EstimatorConfig, PhysicalLimit};
pub use file::TableFileError;
pub use model::{CalibratedModel, CreationInfo, ModelError, ParameterSigma};
pub use params::{CurrentRegion, MotorParameters, OperatingCondition, ParameterSets};
pub use sensitivity::{Sensitivity, sensitivity, sensitivity_at};
pub use voltage_error::{Axis, InverterModel, Lookup, VoltageErrorTable};
