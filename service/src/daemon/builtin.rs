//! The built-in tables for the default (simulated) motor, embedded in the binary so that
//! `pmtemp demo` and `tables = "builtin"` work without any file on disk.

use pmtemp_tables::CalibratedModel;

/// The table file `service/assets/default-tables.bin`, as compiled in.
pub const BUILTIN_TABLES: &[u8] = include_bytes!("../../assets/default-tables.bin");

/// Decodes the built-in tables.
pub fn model() -> Result<CalibratedModel, String> {
    CalibratedModel::from_bytes(BUILTIN_TABLES).map_err(|e| e.to_string())
}

/// Motor id of the built-in tables.
pub const BUILTIN_MOTOR_ID: &str = "pmtemp-sim-75kw";

#[cfg(test)]
mod tests {
    /// The embedded file is what `scripts/make-default-tables.sh` writes: calibrated
    /// tables of the default motor, at 30 and 70 °C.
    #[test]
    fn builtin_tables_are_calibrated_tables_of_the_default_motor() {
        let model = super::model().unwrap();
        model.check_motor(super::BUILTIN_MOTOR_ID).unwrap();
        let temps: Vec<f64> = model.calibration_temps_c().collect();
        assert_eq!(temps, vec![30.0, 70.0]);
        assert!(
            model.tables.iter().all(|t| t.sigma_v > 0.0),
            "a calibrated table knows its own scatter; a design stand-in does not"
        );
    }
}
