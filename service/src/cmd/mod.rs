//! One module per `pmtemp` subcommand, each with its clap `Args` and a `run` function
//! that parses, calls one library function and prints. No module here imports another.

pub mod calibrate;
pub mod convert;
pub mod demo;
pub mod diagnose;
pub mod estimate;
pub mod family;
pub mod loadtest;
pub mod produce;
pub mod serve;
pub mod simulate;
pub mod watch;
