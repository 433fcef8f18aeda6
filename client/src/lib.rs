//! Client library (see crate docs once written).
