//! Steady-segment detection: where currents and speed hold still long enough for the
//! steady-state voltage equation (paper, eq. 3) to apply, and the average of every
//! channel there.
//!
//! The recording is cut into short time blocks (default 20 ms, long enough to average
//! out the dead-time ripple at six times the electrical frequency and sensor noise).
//! Consecutive blocks form a *run* while each block's mean current and speed stay within
//! tolerance of the run's mean so far; a step, a drift beyond tolerance, a gap in `t_s`
//! or a non-finite value ends the run. The first `settle_s` of every run is the
//! transient after the step and is dropped, and so is the last block of a run that a
//! change ends (the change began inside it); what remains must last `min_steady_s`.
//! Long steady runs are cut into pieces of at most `max_segment_s` so that a magnet
//! temperature drifting under constant current is resolved instead of averaged away.
//!
//! The detector is streaming: feed it a recording in chunks of rows, so an hour of
//! 10 kHz capture never needs to be resident at once. Work is linear in rows, one pass
//! per channel over each block.

use crate::recording::{Recording, names};

/// Tolerances and durations of steady-segment detection (`[calibration.steady]` in
/// motor.toml).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SteadyOptions {
    /// Averaging block length in seconds: the time resolution of detection.
    pub block_s: f64,
    /// Transient dropped at the start of every steady run, seconds.
    pub settle_s: f64,
    /// Shortest steady part (after the trim) that is kept, seconds.
    pub min_steady_s: f64,
    /// Longest segment; longer steady runs are cut into equal pieces, seconds.
    pub max_segment_s: f64,
    /// A step in `t_s` longer than this is a gap and separates segments, seconds.
    pub gap_s: f64,
    /// Allowed deviation of a block's mean d or q current from the run's mean, ampere...
    pub current_tolerance_a: f64,
    /// ...plus this fraction of the current magnitude.
    pub current_tolerance_rel: f64,
    /// Allowed deviation of a block's mean mechanical speed, min^-1...
    pub speed_tolerance_rpm: f64,
    /// ...plus this fraction of the speed.
    pub speed_tolerance_rel: f64,
}

impl Default for SteadyOptions {
    fn default() -> Self {
        Self {
            block_s: 0.02,
            settle_s: 0.1,
            min_steady_s: 0.1,
            max_segment_s: 2.0,
            gap_s: 0.1,
            current_tolerance_a: 1.5,
            current_tolerance_rel: 0.01,
            speed_tolerance_rpm: 5.0,
            speed_tolerance_rel: 0.005,
        }
    }
}

/// A problem with [`SteadyOptions`] values.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("calibration.steady.{key} = {value}: {expected}")]
pub struct SteadyOptionError {
    pub key: &'static str,
    pub value: f64,
    pub expected: &'static str,
}

impl SteadyOptions {
    /// The one detection rule of `calibrate`, `diagnose` and `estimate`: these options
    /// for a recording sampled every `sample_interval_s`. Blocks, gaps and the shortest
    /// and longest segment are stretched to a few samples when the log is slow (a 2 Hz
    /// logger has no 20 ms blocks); for bench rates (kHz) nothing changes.
    ///
    /// The trims stay physical (`settle_s`: current loop and ΔVq after a step). The
    /// estimator's own hold-off after a step is not a property of the data: scoring
    /// skips it inside the segments ([`super::evaluate::error_stats_after`]) instead of
    /// demanding longer holds, which is why a 0.4 s hold that calibrates also diagnoses.
    pub fn for_sample_interval(self, sample_interval_s: f64) -> SteadyOptions {
        let dt = if sample_interval_s.is_finite() {
            sample_interval_s.max(0.0)
        } else {
            0.0
        };
        SteadyOptions {
            block_s: self.block_s.max(dt),
            gap_s: self.gap_s.max(3.0 * dt),
            min_steady_s: self.min_steady_s.max(2.0 * dt),
            max_segment_s: self.max_segment_s.max(4.0 * dt),
            ..self
        }
    }

    pub fn validate(&self) -> Result<(), SteadyOptionError> {
        let positive = [
            ("block_s", self.block_s),
            ("min_steady_s", self.min_steady_s),
            ("max_segment_s", self.max_segment_s),
            ("gap_s", self.gap_s),
            ("current_tolerance_a", self.current_tolerance_a),
            ("speed_tolerance_rpm", self.speed_tolerance_rpm),
        ];
        for (key, value) in positive {
            if !(value > 0.0 && value.is_finite()) {
                return Err(SteadyOptionError {
                    key,
                    value,
                    expected: "must be a positive number",
                });
            }
        }
        let non_negative = [
            ("settle_s", self.settle_s),
            ("current_tolerance_rel", self.current_tolerance_rel),
            ("speed_tolerance_rel", self.speed_tolerance_rel),
        ];
        for (key, value) in non_negative {
            if !(value >= 0.0 && value.is_finite()) {
                return Err(SteadyOptionError {
                    key,
                    value,
                    expected: "must be zero or positive",
                });
            }
        }
        if self.max_segment_s < self.min_steady_s {
            return Err(SteadyOptionError {
                key: "max_segment_s",
                value: self.max_segment_s,
                expected: "must be at least min_steady_s",
            });
        }
        Ok(())
    }
}

/// Why a run of blocks did not become a steady segment.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Serialize)]
pub enum DiscardReason {
    /// Shorter than `settle_s + min_steady_s`: a transient, a ramp or a short hold.
    TooShort,
    /// Contains NaN or infinite values.
    NonFinite,
    /// `t_s` stood still or went backwards.
    TimeNotIncreasing,
}

impl DiscardReason {
    pub fn describe(self) -> &'static str {
        match self {
            DiscardReason::TooShort => {
                "shorter than settle_s + min_steady_s (transients, ramps, short holds)"
            }
            DiscardReason::NonFinite => "contain NaN or infinite values",
            DiscardReason::TimeNotIncreasing => "t_s stands still or goes backwards",
        }
    }
}

/// A run that was not used, kept for the report.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct DiscardedRun {
    pub t_start_s: f64,
    pub t_end_s: f64,
    pub rows: usize,
    pub reason: DiscardReason,
}

/// A steady segment: rows `first_row..end_row` (global row indices of the recording)
/// and the mean of every channel over them.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Segment {
    pub first_row: usize,
    pub end_row: usize,
    pub t_start_s: f64,
    pub t_end_s: f64,
    /// Start of the steady run the segment was cut from, before the `settle_s` trim, s:
    /// where the step before it ended. Pieces of one long run share it, so scoring can
    /// tell a segment right after a step from the continuation of a long hold.
    pub t_run_start_s: f64,
    /// Mean of each channel, in the order of [`SegmentReport::channel_names`].
    pub means: Vec<f64>,
    /// Range of the magnet thermocouple within the segment (NaN when absent).
    pub t_magnet_min_c: f64,
    pub t_magnet_max_c: f64,
}

impl Segment {
    pub fn rows(&self) -> usize {
        self.end_row - self.first_row
    }
}

/// Everything detection found in one recording.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct SegmentReport {
    pub channel_names: Vec<String>,
    pub segments: Vec<Segment>,
    pub discarded: Vec<DiscardedRun>,
    /// Steady runs found (each becomes one or more segments when long).
    pub runs_used: usize,
    pub rows: usize,
}

impl SegmentReport {
    /// Index of channel `name` in [`Segment::means`].
    pub fn channel_index(&self, name: &str) -> Option<usize> {
        self.channel_names.iter().position(|n| n == name)
    }

    /// Per-row mask: true on the rows of used segments.
    pub fn steady_mask(&self) -> Vec<bool> {
        let mut mask = vec![false; self.rows];
        for s in &self.segments {
            mask[s.first_row..s.end_row].fill(true);
        }
        mask
    }

    /// Number of discarded runs per reason.
    pub fn discard_counts(&self) -> Vec<(DiscardReason, usize)> {
        let mut counts: Vec<(DiscardReason, usize)> = Vec::new();
        for d in &self.discarded {
            match counts.iter_mut().find(|(r, _)| *r == d.reason) {
                Some((_, n)) => *n += 1,
                None => counts.push((d.reason, 1)),
            }
        }
        counts.sort();
        counts
    }
}

#[derive(Debug, Clone)]
struct Block {
    first_row: usize,
    last_row: usize,
    t_first_s: f64,
    t_last_s: f64,
    count: usize,
    sums: Vec<f64>,
    finite: bool,
    t_magnet_min_c: f64,
    t_magnet_max_c: f64,
}

impl Block {
    fn new(channels: usize) -> Self {
        Block {
            first_row: 0,
            last_row: 0,
            t_first_s: 0.0,
            t_last_s: 0.0,
            count: 0,
            sums: vec![0.0; channels],
            finite: true,
            t_magnet_min_c: f64::INFINITY,
            t_magnet_max_c: f64::NEG_INFINITY,
        }
    }

    fn mean(&self, channel: usize) -> f64 {
        self.sums[channel] / self.count as f64
    }
}

/// Indices of the channels that decide steadiness.
#[derive(Debug, Clone)]
struct Watched {
    /// (channel, is_speed)
    channels: Vec<(usize, bool)>,
}

/// Streaming steady-segment detector for one recording.
pub struct SegmentDetector {
    options: SteadyOptions,
    rad_s_per_rpm: f64,
    channel_names: Vec<String>,
    watched: Watched,
    t_magnet: Option<usize>,
    block: Block,
    last_t_s: Option<f64>,
    run: Vec<Block>,
    run_sums: Vec<f64>,
    run_count: usize,
    rows: usize,
    segments: Vec<Segment>,
    discarded: Vec<DiscardedRun>,
    runs_used: usize,
}

impl SegmentDetector {
    /// A detector for recordings whose channels are those of `layout` (its rows are
    /// not read). `pole_pairs` converts the speed tolerance to electrical rad/s.
    pub fn new(layout: &Recording, options: SteadyOptions, pole_pairs: u32) -> Self {
        let channel_names: Vec<String> = layout
            .channels()
            .iter()
            .map(|(n, _)| n.to_string())
            .collect();
        let find = |name: &str| channel_names.iter().position(|n| n == name);
        let mut watched = Vec::new();
        for (name, speed) in [
            (names::ID_A, false),
            (names::IQ_A, false),
            (names::ID_REF_A, false),
            (names::IQ_REF_A, false),
            (names::OMEGA_E_RAD_S, true),
        ] {
            if let Some(i) = find(name) {
                watched.push((i, speed));
            }
        }
        let n = channel_names.len();
        let t_magnet = find(names::T_MAGNET_C);
        SegmentDetector {
            options,
            rad_s_per_rpm: pole_pairs.max(1) as f64 * std::f64::consts::TAU / 60.0,
            channel_names,
            watched: Watched { channels: watched },
            t_magnet,
            block: Block::new(n),
            last_t_s: None,
            run: Vec::new(),
            run_sums: vec![0.0; n],
            run_count: 0,
            rows: 0,
            segments: Vec::new(),
            discarded: Vec::new(),
            runs_used: 0,
        }
    }

    /// Feed the next rows of the recording. `chunk` must have the layout given to
    /// [`SegmentDetector::new`] and consistent channel lengths.
    pub fn push(&mut self, chunk: &Recording) {
        let columns = chunk.channels();
        debug_assert_eq!(columns.len(), self.channel_names.len());
        let t = &chunk.t_s;
        let mut start = 0;
        while start < t.len() {
            // Extend the open block as far as this chunk allows.
            let mut end = start;
            let mut split: Option<DiscardReason> = None;
            let mut gap = false;
            if self.block.count == 0 {
                self.block.first_row = self.rows + start;
                self.block.t_first_s = t[start];
            }
            let mut prev = self.last_t_s;
            while end < t.len() {
                let ti = t[end];
                if let Some(p) = prev {
                    if !(ti > p) {
                        split = Some(DiscardReason::TimeNotIncreasing);
                        break;
                    }
                    if ti - p > self.options.gap_s {
                        gap = true;
                        break;
                    }
                }
                if self.block.count + (end - start) > 0
                    && ti >= self.block.t_first_s + self.options.block_s
                {
                    break;
                }
                prev = Some(ti);
                end += 1;
            }
            if end > start {
                self.accumulate(&columns, start, end);
                self.last_t_s = Some(t[end - 1]);
            }
            if end == t.len() {
                break;
            }
            // The row at `end` starts a new block (and maybe a new run).
            self.close_block();
            if gap {
                self.close_run();
                self.last_t_s = None;
            }
            if let Some(reason) = split {
                self.close_run();
                self.discarded.push(DiscardedRun {
                    t_start_s: t[end],
                    t_end_s: t[end],
                    rows: 1,
                    reason,
                });
                // Skip the offending row; it belongs to no block.
                self.last_t_s = None;
                start = end + 1;
                continue;
            }
            start = end;
        }
        self.rows += t.len();
    }

    fn accumulate(&mut self, columns: &[(&str, &[f64])], start: usize, end: usize) {
        let b = &mut self.block;
        if b.count == 0 {
            b.first_row = self.rows + start;
            b.t_first_s = columns[0].1[start];
        }
        for (c, (_, values)) in columns.iter().enumerate() {
            let slice = &values[start..end];
            let s: f64 = slice.iter().sum();
            b.sums[c] += s;
        }
        if b.sums.iter().any(|v| !v.is_finite()) {
            b.finite = false;
        }
        if let Some(m) = self.t_magnet {
            for &v in &columns[m].1[start..end] {
                b.t_magnet_min_c = b.t_magnet_min_c.min(v);
                b.t_magnet_max_c = b.t_magnet_max_c.max(v);
            }
        }
        b.count += end - start;
        b.last_row = self.rows + end - 1;
        b.t_last_s = columns[0].1[end - 1];
    }

    fn tolerance(&self, mean: f64, speed: bool) -> f64 {
        if speed {
            self.options.speed_tolerance_rpm * self.rad_s_per_rpm
                + self.options.speed_tolerance_rel * mean.abs()
        } else {
            self.options.current_tolerance_a + self.options.current_tolerance_rel * mean.abs()
        }
    }

    fn close_block(&mut self) {
        if self.block.count == 0 {
            return;
        }
        let n = self.channel_names.len();
        let block = std::mem::replace(&mut self.block, Block::new(n));
        if !block.finite {
            self.close_run();
            self.discarded.push(DiscardedRun {
                t_start_s: block.t_first_s,
                t_end_s: block.t_last_s,
                rows: block.count,
                reason: DiscardReason::NonFinite,
            });
            return;
        }
        if self.run_count > 0 {
            let consistent = self.watched.channels.iter().all(|&(c, speed)| {
                let run_mean = self.run_sums[c] / self.run_count as f64;
                (block.mean(c) - run_mean).abs() <= self.tolerance(run_mean, speed)
            });
            if !consistent {
                // The change began inside the last accepted block (it was still within
                // tolerance, this one is not), so that block holds the start of the
                // transient: it leaves the run.
                let partial = self.run.pop();
                if self.run.is_empty()
                    && let Some(b) = partial
                {
                    // A run of that one block: a transient or a ramp step.
                    self.discarded.push(DiscardedRun {
                        t_start_s: b.t_first_s,
                        t_end_s: b.t_last_s,
                        rows: b.count,
                        reason: DiscardReason::TooShort,
                    });
                }
                self.close_run();
            }
        }
        for (acc, s) in self.run_sums.iter_mut().zip(&block.sums) {
            *acc += s;
        }
        self.run_count += block.count;
        self.run.push(block);
    }

    fn close_run(&mut self) {
        self.run_sums.fill(0.0);
        self.run_count = 0;
        if self.run.is_empty() {
            return;
        }
        let run = std::mem::take(&mut self.run);
        let t0 = run[0].t_first_s;
        let settled: Vec<&Block> = run
            .iter()
            .filter(|b| b.t_first_s >= t0 + self.options.settle_s)
            .collect();
        // Time covered by the rows, each row standing for one sample interval (so five
        // 20 ms blocks last 100 ms, not 100 ms minus one interval).
        let duration = match (settled.first(), settled.last()) {
            (Some(a), Some(b)) => {
                let rows: usize = settled.iter().map(|b| b.count).sum();
                let span = b.t_last_s - a.t_first_s;
                if rows > 1 {
                    span * rows as f64 / (rows - 1) as f64
                } else {
                    0.0
                }
            }
            _ => 0.0,
        };
        if duration < self.options.min_steady_s {
            let last = run.last().expect("non-empty run");
            self.discarded.push(DiscardedRun {
                t_start_s: t0,
                t_end_s: last.t_last_s,
                rows: run.iter().map(|b| b.count).sum(),
                reason: DiscardReason::TooShort,
            });
            return;
        }
        self.runs_used += 1;
        let pieces =
            ((duration / self.options.max_segment_s).ceil() as usize).clamp(1, settled.len());
        let per = settled.len() as f64 / pieces as f64;
        for p in 0..pieces {
            let lo = (p as f64 * per).round() as usize;
            let hi = (((p + 1) as f64 * per).round() as usize).min(settled.len());
            if hi <= lo {
                continue;
            }
            let blocks = &settled[lo..hi];
            let n = self.channel_names.len();
            let mut sums = vec![0.0; n];
            let mut count = 0;
            let mut tmin = f64::INFINITY;
            let mut tmax = f64::NEG_INFINITY;
            for b in blocks {
                for (acc, s) in sums.iter_mut().zip(&b.sums) {
                    *acc += s;
                }
                count += b.count;
                tmin = tmin.min(b.t_magnet_min_c);
                tmax = tmax.max(b.t_magnet_max_c);
            }
            let first = blocks[0];
            let last = blocks[blocks.len() - 1];
            self.segments.push(Segment {
                first_row: first.first_row,
                end_row: last.last_row + 1,
                t_start_s: first.t_first_s,
                t_end_s: last.t_last_s,
                t_run_start_s: t0,
                means: sums.iter().map(|s| s / count as f64).collect(),
                t_magnet_min_c: if self.t_magnet.is_some() {
                    tmin
                } else {
                    f64::NAN
                },
                t_magnet_max_c: if self.t_magnet.is_some() {
                    tmax
                } else {
                    f64::NAN
                },
            });
        }
    }

    /// End of the recording: close what is open and return the findings.
    pub fn finish(mut self) -> SegmentReport {
        self.close_block();
        self.close_run();
        SegmentReport {
            channel_names: self.channel_names,
            segments: self.segments,
            discarded: self.discarded,
            runs_used: self.runs_used,
            rows: self.rows,
        }
    }
}

/// Detect the steady segments of a whole in-memory recording.
pub fn detect_segments(
    recording: &Recording,
    options: SteadyOptions,
    pole_pairs: u32,
) -> SegmentReport {
    let mut d = SegmentDetector::new(recording, options, pole_pairs);
    d.push(recording);
    d.finish()
}
