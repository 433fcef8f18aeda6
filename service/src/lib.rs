//! The pmtemp programs: estimator daemon, producer and the command-line tool.
//!
//! Each subcommand of `pmtemp` lives in its own module under [`cmd`]; the library form
//! exists so that integration tests and fuzz targets reach the same code the binary runs.

pub mod cmd;
pub mod daemon;
pub mod demo;
pub mod ipc;
pub mod loadtest;
pub mod producer;
pub mod report;
pub mod rt;
pub mod transport;
pub mod watch;
pub mod workflow;
