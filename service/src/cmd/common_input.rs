//! What `pmtemp calibrate` and `pmtemp diagnose` share in taking their input: the
//! options for reading recordings and for the estimator runs that score them, the
//! `--report` directory, and progress bars for the long steps of the maths (which only
//! reports through [`Progress`]).

use std::path::{Path, PathBuf};

use anyhow::Context;
use indicatif::{ProgressBar, ProgressStyle};
use pmtemp_tables::calibration::Progress;

use super::estimate::{EstimatorSetup, resolve_estimator};
use pmtemp_recording::{ColumnMap, ReadOptions};

/// How to read the recordings and which estimator settings score them.
#[derive(Debug, Clone, Default, clap::Args)]
pub struct InputArgs {
    /// Read columns named differently: TARGET=SOURCE[*FACTOR] (repeatable, or a comma list).
    #[arg(long, value_name = "TARGET=SOURCE")]
    pub columns: Vec<String>,
    /// Daemon configuration (`pmtemp serve --config`): the estimator settings and
    /// auxiliary channel names of `--drive`, exactly as the daemon would use them.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Drive of `--config` whose settings to use.
    #[arg(long, default_value_t = 0)]
    pub drive: u32,
    /// Override an estimator setting, e.g. `--set filter_time_constant_s=0.3` (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
}

impl InputArgs {
    /// Read options for recordings of a motor with `pole_pairs` (for `speed_rpm`), with
    /// the `--columns` renames.
    pub fn read_options(&self, pole_pairs: u32) -> anyhow::Result<ReadOptions> {
        Ok(ReadOptions {
            column_map: ColumnMap::parse(&self.columns)?,
            pole_pairs: Some(pole_pairs),
            ..ReadOptions::default()
        })
    }

    /// The estimator settings of `--config`/`--drive` (or the defaults) with `--set`.
    pub fn estimator(&self) -> anyhow::Result<EstimatorSetup> {
        resolve_estimator(self.config.as_deref(), self.drive, &self.set)
    }
}

/// Creates the `--report` directory before any work, so that a path that cannot be
/// written fails in seconds rather than after the whole run.
pub fn create_report_dir(dir: Option<&Path>) -> anyhow::Result<()> {
    if let Some(dir) = dir {
        std::fs::create_dir_all(dir)
            .with_context(|| format!("cannot create report directory {}", dir.display()))?;
    }
    Ok(())
}

/// One bar per step of the maths on stderr; nothing when quiet.
pub struct StepBars {
    quiet: bool,
    bar: Option<ProgressBar>,
}

impl StepBars {
    pub fn new(quiet: bool) -> Self {
        Self { quiet, bar: None }
    }
}

impl Progress for StepBars {
    fn begin(&mut self, step: &str, total: u64) {
        if self.quiet {
            return;
        }
        let pb = ProgressBar::new(total);
        pb.set_style(
            ProgressStyle::with_template("{msg} [{bar:30}] {pos}/{len} ({elapsed})")
                .unwrap_or_else(|_| ProgressStyle::default_bar()),
        );
        pb.set_message(step.to_string());
        self.bar = Some(pb);
    }

    fn advance(&mut self, done: u64) {
        if let Some(b) = &self.bar {
            b.inc(done);
        }
    }

    fn end(&mut self) {
        if let Some(b) = self.bar.take() {
            b.finish_and_clear();
        }
    }
}
