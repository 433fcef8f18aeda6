//! The pmtemp programs: estimator daemon, producer and the command-line tool.
//!
//! Each subcommand of `pmtemp` is a thin module under [`cmd`] (arguments, one call,
//! printing) over the library: [`workflow`] (the offline flow of a recording), [`report`],
//! [`demo`], [`watch`], [`loadtest`], [`daemon`], [`producer`] and the IPC plumbing; tests
//! and fuzz targets reach the same code the binary runs without going through `cmd`.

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
