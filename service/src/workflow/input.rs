//! What `pmtemp calibrate` and `pmtemp diagnose` share in taking their input: the
//! options for reading recordings and for the estimator runs that score them, the
//! `--report` directory, and progress bars for the long steps of the maths (which only
//! reports through [`Progress`]).

use std::path::{Path, PathBuf};

use anyhow::Context;
use indicatif::{ProgressBar, ProgressStyle};
use pmtemp_tables::calibration::Progress;

use super::setup::{EstimatorSetup, resolve_estimator};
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
    /// Skip rows that cannot be read at all (wrong number of cells, text in a number
    /// column, `t_s` missing or not increasing) and count them, instead of stopping at
    /// the first with its file, line and column.
    #[arg(long)]
    pub skip_bad_rows: bool,
}

/// Rows of the input that were not used as they are: counted, never dropped silently.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct InputCounts {
    /// Rows with NaN, an empty cell or an infinite value in a required channel:
    /// `estimate` flags them `BAD_INPUT`, `calibrate` and `diagnose` drop them from
    /// their segment.
    pub bad_value_rows: usize,
    /// Rows skipped because they could not be read (`--skip-bad-rows`).
    pub skipped_rows: u64,
    /// The first skipped row's error, for the user to look at.
    pub first_skipped: Option<String>,
}

impl InputCounts {
    pub fn add_report(&mut self, report: Option<&pmtemp_recording::ReadReport>) {
        if let Some(r) = report {
            self.skipped_rows += r.skipped_rows;
            if self.first_skipped.is_none() {
                self.first_skipped = r.first_skipped.as_ref().map(ToString::to_string);
            }
        }
    }

    /// One line for the text summary, or nothing when every row was used.
    pub fn text(&self, bad_values_went: &str) -> String {
        let mut s = String::new();
        if self.bad_value_rows > 0 {
            s.push_str(&format!(
                "{} rows with NaN, an empty cell or an infinite value in a required column: {bad_values_went}\n",
                self.bad_value_rows
            ));
        }
        if self.skipped_rows > 0 {
            s.push_str(&format!(
                "{} unreadable rows skipped (--skip-bad-rows); the first: {}\n",
                self.skipped_rows,
                self.first_skipped.as_deref().unwrap_or("?")
            ));
        }
        s
    }
}

/// Reads a whole recording for calibration or diagnosis: rows with bad values dropped
/// (from the segment they fall in) and counted, unreadable rows skipped and counted
/// with `--skip-bad-rows`.
pub fn read_for_fitting(
    path: &Path,
    opts: &ReadOptions,
    counts: &mut InputCounts,
) -> anyhow::Result<pmtemp_tables::recording::Recording> {
    let (mut rec, report) = pmtemp_recording::read_counting(path, opts)?;
    counts.add_report(Some(&report));
    counts.bad_value_rows += pmtemp_recording::drop_bad_value_rows(&mut rec);
    Ok(rec)
}

impl InputArgs {
    /// Read options for recordings of a motor with `pole_pairs` (for `speed_rpm`), with
    /// the `--columns` renames.
    pub fn read_options(&self, pole_pairs: u32) -> anyhow::Result<ReadOptions> {
        Ok(ReadOptions {
            column_map: ColumnMap::parse(&self.columns)?,
            pole_pairs: Some(pole_pairs),
            // A sample with a NaN is a sample: flagged by the estimator, dropped from
            // its segment by calibration, counted by both.
            allow_bad_values: true,
            skip_bad_rows: self.skip_bad_rows,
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
