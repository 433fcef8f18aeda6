//! The offline workflows behind `calibrate`, `estimate` and `diagnose`, callable
//! without `cmd/`. A recording flows one way: [`input`] reads it, [`setup`] picks the
//! estimator, [`estimate_run`] runs it, [`scoring`] scores the run; [`calibrate`] and
//! [`diagnose`] build models from recordings; the reports of all of them are
//! [`crate::report`]'s, which depends on this module and never the other way round.

pub mod calibrate;
pub mod diagnose;
pub mod estimate_run;
pub mod input;
pub mod scoring;
pub mod setup;
