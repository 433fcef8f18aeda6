//! One module per `pmtemp` subcommand, each with its clap `Args` and a `run` function;
//! `common_input` holds the input options `calibrate` and `diagnose` share.

pub mod calibrate;
pub mod common_input;
pub mod convert;
pub mod demo;
pub mod diagnose;
pub mod estimate;
pub mod loadtest;
pub mod loadtest_cabinet;
pub mod produce;
pub mod serve;
pub mod simulate;
pub mod watch;
