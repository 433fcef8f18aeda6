//! `pmtemp loadtest`: producer, daemon and a subscriber as separate processes, with
//! latency histograms, loss, producer deadline misses and CPU use per process; see
//! [`crate::loadtest`].
//!
//! ```text
//! pmtemp loadtest --rate 20000 --duration 60 --transport both --wait all --report out/
//! pmtemp loadtest --sweep --duration 10 --wait poll --json
//! ```
//!
//! Prints the Markdown tables (or, with `--json`, the JSON summary) on stdout and
//! progress on stderr. With `--report DIR` it also writes `loadtest.md`, `loadtest.json`,
//! `latency-cdf.svg` and, for a sweep, `sweep.svg`. Exit status 0 when every run could
//! be carried out (and, with `--require-zero-loss`, lost nothing).

use anyhow::{Result, bail};

pub use crate::loadtest::options::Args;
use crate::loadtest::options::Role;
use crate::loadtest::{cabinet_run, run as lt_run};

pub fn run(args: Args) -> Result<()> {
    crate::daemon::logging::init("warn");
    crate::ipc::init_iceoryx2_logging();
    match args.role {
        Role::Subscriber => lt_run::run_subscriber(&args),
        Role::CabinetSubscriber => lt_run::run_cabinet_subscriber(&args),
        Role::Orchestrator if args.drives.is_some() || args.capacity => {
            if args
                .event
                .iter()
                .any(|e| *e != crate::ipc::EventTrigger::Socket)
            {
                bail!(
                    "--event semaphore is measured on the one-drive latency path only; the \
                     --drives/--capacity runs use iceoryx2's default event"
                );
            }
            cabinet_run::orchestrate(&args)
        }
        Role::Orchestrator => lt_run::orchestrate(&args),
    }
}
