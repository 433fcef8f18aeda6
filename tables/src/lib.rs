//! The magnet temperature model of pmtemp: motor parameters, q-axis voltage-error
//! tables, the per-sample estimator, the table file format and calibration.
//!
//! Pure maths and data: no IPC, and no I/O beyond reading and writing its own file format.

pub mod recording;
