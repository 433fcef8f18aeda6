//! How an offline estimation run is scored.
//!
//! With the magnet thermocouple in the input, the error is scored over the valid
//! samples of steady segments (the same detection calibration and diagnosis use; rows
//! within the estimator's own hold-off after a step are not scored), per speed and per
//! current region, with coverage = valid steady samples / steady samples.
//!
//! Continuous operation is scored over *every* sample as well, in
//! `continuous` of the `--json` output ([`ContinuousScore`]) and in the text summary:
//!
//! | key | meaning |
//! |---|---|
//! | `min_speed_rad_s` | the estimator's `min_speed_rad_s` (electrical) that splits the samples |
//! | `moving.samples`, `.valid`, `.coverage` | samples with \|ωe\| ≥ `min_speed_rad_s`, those flagged VALID, their share |
//! | `low_speed.samples`, `.valid`, `.coverage` | the same below `min_speed_rad_s` (standstill and creeping), where eq. (3) cannot be solved |
//! | `standstill_samples` | samples of `low_speed` with \|ωe\| < 1 rad/s |
//! | `valid_error.samples`, `.rms_c`, `.max_abs_c`, `.mean_c` | estimate − thermocouple over every VALID sample, steady or not |
//! | `uncertainty.samples` | VALID samples with a thermocouple reading and a finite `uncertainty_c` |
//! | `uncertainty.within_1_sigma`, `.within_2_sigma` | share of them with \|estimate − t_magnet_c\| ≤ 1σ, ≤ 2σ (σ = `uncertainty_c`; 0.683 / 0.954 if σ is a calibrated Gaussian sigma) |
//! | `after_restart.events`, `.samples`, `.max_abs_c` | restarts (the first row, a step in `t_s` beyond `max_sample_gap_s` or backwards), VALID samples within 1 s of the first VALID sample after each, and their max \|error\| |
//! | `after_invalid.events`, `.samples`, `.max_abs_c` | the same after every stretch of at least `invalid_gap_s` (1 s) without VALID (standstill, a transient) that ends without a restart |
//! | `every_estimate.samples`, `.estimated`, `.share` | every row, VALID or not; those with a finite estimate and `uncertainty_c` (`PREDICTED`, `LOW_SPEED`, ... included), their share: what protection gets all the time |
//! | `every_estimate.scored`, `.within_2_sigma`, `.max_abs_c`, `.max_sigma_c` | of those, the ones with a thermocouple reading; the share within ±2σ, the largest \|error\| and the largest σ |
//!
//! Error fields are `null` without a thermocouple or without samples to score.

use pmtemp_shared::TemperatureEstimate;
use pmtemp_tables::EstimatorConfig;
use pmtemp_tables::calibration::evaluate::{self, ErrorStats};
use pmtemp_tables::calibration::segments::SteadyOptions;
use pmtemp_tables::recording::Recording;

/// Median step of the first rows of `t_s` (0 for fewer than two rows).
pub fn median_interval_s(t_s: &[f64]) -> f64 {
    let mut d: Vec<f64> = t_s.windows(2).take(1000).map(|w| w[1] - w[0]).collect();
    if d.is_empty() {
        return 0.0;
    }
    d.sort_by(f64::total_cmp);
    d[d.len() / 2]
}

/// Steady-segment options for scoring: exactly calibration's detection (the
/// `[calibration.steady]` defaults), so that `calibrate`, `diagnose` and `estimate` find
/// the same segments; the estimator's own hold-off after a step is skipped by the
/// scoring ([`evaluate::scoring_holdoff_s`]), not by demanding longer holds.
pub fn scoring_steady_options(sample_interval_s: f64) -> SteadyOptions {
    SteadyOptions::default().for_sample_interval(sample_interval_s)
}

/// Error accumulator of [`ContinuousScore`].
#[derive(Debug, Clone, Copy, Default)]
struct ErrAcc {
    n: usize,
    sum: f64,
    sum_sq: f64,
    max_abs: f64,
}

impl ErrAcc {
    fn add(&mut self, e: f64) {
        self.n += 1;
        self.sum += e;
        self.sum_sq += e * e;
        self.max_abs = self.max_abs.max(e.abs());
    }
    fn some(&self, v: f64) -> Option<f64> {
        (self.n > 0).then_some(v)
    }
}

/// VALID share of a group of samples.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct CoverageGroup {
    pub samples: usize,
    pub valid: usize,
    /// `valid / samples`; `None` for an empty group.
    pub coverage: Option<f64>,
}

impl CoverageGroup {
    fn add(&mut self, valid: bool) {
        self.samples += 1;
        self.valid += usize::from(valid);
    }
    fn finish(mut self) -> Self {
        self.coverage = (self.samples > 0).then(|| self.valid as f64 / self.samples as f64);
        self
    }
}

/// Error over a set of VALID samples, °C.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct ValidError {
    pub samples: usize,
    pub rms_c: Option<f64>,
    pub max_abs_c: Option<f64>,
    pub mean_c: Option<f64>,
}

impl From<ErrAcc> for ValidError {
    fn from(a: ErrAcc) -> Self {
        let n = a.n.max(1) as f64;
        ValidError {
            samples: a.n,
            rms_c: a.some((a.sum_sq / n).sqrt()),
            max_abs_c: a.some(a.max_abs),
            mean_c: a.some(a.sum / n),
        }
    }
}

/// How well `uncertainty_c` describes the real error.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct UncertaintyCalibration {
    pub samples: usize,
    pub within_1_sigma: Option<f64>,
    pub within_2_sigma: Option<f64>,
}

/// Every estimate with a number and an error bar, VALID or not.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct EveryEstimate {
    pub samples: usize,
    pub estimated: usize,
    pub share: Option<f64>,
    pub scored: usize,
    pub within_2_sigma: Option<f64>,
    pub max_abs_c: Option<f64>,
    pub max_sigma_c: Option<f64>,
}

/// The first second of VALID output after events of one kind.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct AfterEvents {
    pub events: usize,
    pub samples: usize,
    pub max_abs_c: Option<f64>,
}

/// Scores of continuous operation over every sample (see the module docs for keys).
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct ContinuousScore {
    pub min_speed_rad_s: f64,
    pub moving: CoverageGroup,
    pub low_speed: CoverageGroup,
    pub standstill_samples: usize,
    pub valid_error: ValidError,
    pub uncertainty: UncertaintyCalibration,
    pub after_restart: AfterEvents,
    pub after_invalid: AfterEvents,
    pub every_estimate: EveryEstimate,
    /// Shortest stretch without VALID that counts as an `after_invalid` event, s.
    pub invalid_gap_s: f64,
}

/// How long after an event the output is watched, s.
const AFTER_EVENT_WINDOW_S: f64 = 1.0;
/// Shortest stretch without VALID that counts as a gap of the output, s: shorter ones
/// are the hold-off after an ordinary step, scored with the steady segments.
const INVALID_GAP_S: f64 = 1.0;
/// Below this |ωe| the motor counts as standing still, rad/s.
const STANDSTILL_RAD_S: f64 = 1.0;

/// Coverage, error, uncertainty calibration and behaviour after restarts and output
/// gaps, over every sample of `rec` (`estimates` one per row).
pub fn continuous_score(
    rec: &Recording,
    estimates: &[TemperatureEstimate],
    config: &EstimatorConfig,
) -> ContinuousScore {
    let t_magnet = rec.t_magnet_c.as_deref();
    let mut moving = CoverageGroup::default();
    let mut low_speed = CoverageGroup::default();
    let mut standstill_samples = 0;
    let mut valid_err = ErrAcc::default();
    let (mut sigma_n, mut within_1, mut within_2) = (0usize, 0usize, 0usize);
    let mut after_restart = (0usize, ErrAcc::default());
    let mut after_invalid = (0usize, ErrAcc::default());
    let mut every = EveryEstimate::default();
    let (mut every_err, mut every_within_2, mut every_max_sigma) =
        (ErrAcc::default(), 0usize, 0.0f64);
    // Watching: which kind of event, and when its window ends (set at the first VALID).
    #[derive(Clone, Copy, PartialEq)]
    enum Watch {
        None,
        AwaitRestart,
        AwaitInvalid,
        Restart(f64),
        Invalid(f64),
    }
    let mut watch = Watch::AwaitRestart;
    after_restart.0 += 1;
    let mut last_valid_t_s: Option<f64> = None;
    let mut prev_t_s: Option<f64> = None;
    for (row, e) in estimates.iter().enumerate().take(rec.len()) {
        let t_s = rec.t_s[row];
        // As the estimator: time standing still or going back, or a gap, restarts it.
        let restarted = prev_t_s.is_some_and(|p| {
            t_s.partial_cmp(&p) != Some(std::cmp::Ordering::Greater)
                || t_s - p > config.max_sample_gap_s
        });
        if restarted {
            after_restart.0 += 1;
            watch = Watch::AwaitRestart;
            last_valid_t_s = None;
        }
        prev_t_s = Some(t_s);
        let omega = rec.omega_e_rad_s[row].abs();
        let valid = e.is_valid();
        if omega >= config.min_speed_rad_s {
            moving.add(valid);
        } else {
            low_speed.add(valid);
            if omega < STANDSTILL_RAD_S {
                standstill_samples += 1;
            }
        }
        every.samples += 1;
        let sigma = e.uncertainty_c;
        if e.t_magnet_filtered_c.is_finite() && sigma.is_finite() && sigma >= 0.0 {
            every.estimated += 1;
            every_max_sigma = every_max_sigma.max(sigma);
            let err = t_magnet
                .map(|m| m[row] - e.t_magnet_filtered_c)
                .filter(|d| d.is_finite());
            if let Some(err) = err {
                every_err.add(err);
                every_within_2 += usize::from(err.abs() <= 2.0 * sigma);
            }
        }
        if !valid {
            continue;
        }
        if let Watch::Restart(end) | Watch::Invalid(end) = watch
            && t_s > end
        {
            watch = Watch::None;
        }
        if watch == Watch::None && last_valid_t_s.is_some_and(|t| t_s - t >= INVALID_GAP_S) {
            after_invalid.0 += 1;
            watch = Watch::AwaitInvalid;
        }
        last_valid_t_s = Some(t_s);
        watch = match watch {
            Watch::AwaitRestart => Watch::Restart(t_s + AFTER_EVENT_WINDOW_S),
            Watch::AwaitInvalid => Watch::Invalid(t_s + AFTER_EVENT_WINDOW_S),
            w => w,
        };
        let Some(truth) = t_magnet.map(|m| m[row]).filter(|v| v.is_finite()) else {
            continue;
        };
        let err = e.t_magnet_filtered_c - truth;
        if !err.is_finite() {
            continue;
        }
        valid_err.add(err);
        match watch {
            Watch::Restart(_) => after_restart.1.add(err),
            Watch::Invalid(_) => after_invalid.1.add(err),
            _ => {}
        }
        let sigma = e.uncertainty_c;
        if sigma.is_finite() && sigma >= 0.0 {
            sigma_n += 1;
            within_1 += usize::from(err.abs() <= sigma);
            within_2 += usize::from(err.abs() <= 2.0 * sigma);
        }
    }
    let share = |k: usize| (sigma_n > 0).then(|| k as f64 / sigma_n as f64);
    let after = |(events, acc): (usize, ErrAcc)| AfterEvents {
        events,
        samples: acc.n,
        max_abs_c: acc.some(acc.max_abs),
    };
    ContinuousScore {
        min_speed_rad_s: config.min_speed_rad_s,
        moving: moving.finish(),
        low_speed: low_speed.finish(),
        standstill_samples,
        valid_error: valid_err.into(),
        uncertainty: UncertaintyCalibration {
            samples: sigma_n,
            within_1_sigma: share(within_1),
            within_2_sigma: share(within_2),
        },
        after_restart: after(after_restart),
        after_invalid: after(after_invalid),
        every_estimate: EveryEstimate {
            share: (every.samples > 0).then(|| every.estimated as f64 / every.samples as f64),
            scored: every_err.n,
            within_2_sigma: (every_err.n > 0).then(|| every_within_2 as f64 / every_err.n as f64),
            max_abs_c: every_err.some(every_err.max_abs),
            max_sigma_c: (every.estimated > 0).then_some(every_max_sigma),
            ..every
        },
        invalid_gap_s: INVALID_GAP_S,
    }
}

/// [`ContinuousScore`] as text lines.
pub fn continuous_text(c: &ContinuousScore) -> String {
    let pct = |v: Option<f64>| v.map_or("—".to_string(), |v| format!("{:.1} %", 100.0 * v));
    let c_ = |v: Option<f64>| v.map_or("—".to_string(), |v| format!("{v:.2} °C"));
    let mut s = format!(
        "continuous operation (every sample):\n  coverage at |ωe| ≥ {:.0} rad/s: {} of {} samples; below it (standstill {} samples): {} of {}\n",
        c.min_speed_rad_s,
        pct(c.moving.coverage),
        c.moving.samples,
        c.standstill_samples,
        pct(c.low_speed.coverage),
        c.low_speed.samples,
    );
    s.push_str(&format!(
        "  error over all {} valid samples: RMS {}, max |e| {}, mean {}\n",
        c.valid_error.samples,
        c_(c.valid_error.rms_c),
        c_(c.valid_error.max_abs_c),
        c_(c.valid_error.mean_c),
    ));
    s.push_str(&format!(
        "  uncertainty_c: |e| ≤ 1σ in {}, ≤ 2σ in {} of {} valid samples (Gaussian: 68.3 %, 95.4 %)\n",
        pct(c.uncertainty.within_1_sigma),
        pct(c.uncertainty.within_2_sigma),
        c.uncertainty.samples,
    ));
    s.push_str(&format!(
        "  first second of valid output after {} (re)start(s): max |e| {} ({} samples); after {} output gap(s) ≥ {} s: max |e| {} ({} samples)\n",
        c.after_restart.events,
        c_(c.after_restart.max_abs_c),
        c.after_restart.samples,
        c.after_invalid.events,
        c.invalid_gap_s,
        c_(c.after_invalid.max_abs_c),
        c.after_invalid.samples,
    ));
    s.push_str(&format!(
        "  every sample, VALID or not: an estimate with an error bar for {} of {}; |e| ≤ 2σ in {} of {} scored, max |e| {}, largest σ {}\n",
        pct(c.every_estimate.share),
        c.every_estimate.samples,
        pct(c.every_estimate.within_2_sigma),
        c.every_estimate.scored,
        c_(c.every_estimate.max_abs_c),
        c_(c.every_estimate.max_sigma_c),
    ));
    s
}

/// Error statistics as an aligned text table.
pub fn stats_text(stats: &ErrorStats) -> String {
    let mut s = String::from(
        "error over valid samples of steady segments (estimate − thermocouple, °C):\n  group          steady    valid  coverage      RMS  max |e|     mean\n",
    );
    let row = |g: &evaluate::GroupStats| {
        format!(
            "  {:<12} {:>8} {:>8} {:>8.1} % {:>8.2} {:>8.2} {:>8.2}\n",
            g.label,
            g.steady_samples,
            g.valid_steady_samples,
            100.0 * g.coverage,
            g.rms_c,
            g.max_abs_c,
            g.mean_c
        )
    };
    s.push_str(&row(&stats.all));
    for g in &stats.per_speed {
        s.push_str(&row(g));
    }
    for g in &stats.per_region {
        s.push_str(&row(g));
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use pmtemp_shared::flags;

    /// 1 kHz rows: `omega` per row, VALID where `valid`, error `err` and σ 1 °C.
    fn case(
        t_s: Vec<f64>,
        omega: impl Fn(usize) -> f64,
        valid: impl Fn(usize) -> bool,
        err: impl Fn(usize) -> f64,
    ) -> ContinuousScore {
        let n = t_s.len();
        let rec = Recording {
            omega_e_rad_s: (0..n).map(&omega).collect(),
            t_magnet_c: Some(vec![50.0; n]),
            t_s,
            ..Recording::default()
        };
        let est: Vec<TemperatureEstimate> = (0..n)
            .map(|i| TemperatureEstimate {
                flags: if valid(i) { flags::VALID } else { 0 },
                t_magnet_filtered_c: 50.0 + err(i),
                uncertainty_c: 1.0,
                ..TemperatureEstimate::default()
            })
            .collect();
        continuous_score(&rec, &est, &EstimatorConfig::default())
    }

    #[test]
    fn coverage_splits_at_the_minimum_speed_and_sigma_shares_count_exactly() {
        // 4000 rows: the first 1000 at standstill (never valid), the rest moving and
        // valid from row 1500; error 0.5 °C, 1.5 °C and 3 °C in equal thirds of rows.
        let t: Vec<f64> = (0..4000).map(|i| i as f64 * 1e-3).collect();
        let c = case(
            t,
            |i| if i < 1000 { 0.0 } else { 500.0 },
            |i| i >= 1500,
            |i| [0.5, 1.5, 3.0][i % 3],
        );
        assert_eq!((c.low_speed.samples, c.low_speed.valid), (1000, 0));
        assert_eq!(c.standstill_samples, 1000);
        assert_eq!((c.moving.samples, c.moving.valid), (3000, 2500));
        assert!((c.moving.coverage.unwrap() - 2500.0 / 3000.0).abs() < 1e-12);
        assert_eq!(c.uncertainty.samples, 2500);
        let w1 = (1500..4000).filter(|i| i % 3 == 0).count() as f64 / 2500.0;
        let w2 = (1500..4000).filter(|i| i % 3 != 2).count() as f64 / 2500.0;
        assert!((c.uncertainty.within_1_sigma.unwrap() - w1).abs() < 1e-12);
        assert!((c.uncertainty.within_2_sigma.unwrap() - w2).abs() < 1e-12);
        assert_eq!(c.valid_error.max_abs_c, Some(3.0));
        // The recording start is a restart; its window is the first second of VALID.
        assert_eq!(c.after_restart.events, 1);
        assert_eq!(c.after_restart.samples, 1001);
        assert_eq!(c.after_invalid.events, 0);
    }

    #[test]
    fn every_estimate_counts_numbers_with_error_bars_whatever_their_flags() {
        // 1000 rows, VALID from row 600; rows below 200 have no number (NaN), the
        // rest an error of 0.5 °C, but 3 °C (beyond 2σ) in rows 200..300.
        let t: Vec<f64> = (0..1000).map(|i| i as f64 * 1e-3).collect();
        let mut c = case(
            t,
            |_| 0.0,
            |i| i >= 600,
            |i| match i {
                0..200 => f64::NAN,
                200..300 => 3.0,
                _ => 0.5,
            },
        );
        let e = c.every_estimate;
        assert_eq!((e.samples, e.estimated, e.scored), (1000, 800, 800));
        assert_eq!(e.share, Some(0.8));
        assert_eq!(e.within_2_sigma, Some(700.0 / 800.0));
        assert_eq!((e.max_abs_c, e.max_sigma_c), (Some(3.0), Some(1.0)));
        // Nothing else changed its meaning: VALID still decides coverage.
        assert_eq!(c.low_speed.valid, 400);
        c.every_estimate = EveryEstimate::default();
        assert!(continuous_text(&c).contains("every sample"));
    }

    #[test]
    fn the_first_second_after_a_restart_and_after_an_output_gap_is_watched() {
        // Valid 0..2 s; invalid 2..3.5 s (an output gap); valid again; a time gap of
        // 2 s at row 6000 restarts; valid again from 1 s after it.
        let t: Vec<f64> = (0..9000)
            .map(|i| i as f64 * 1e-3 + if i >= 6000 { 2.0 } else { 0.0 })
            .collect();
        let c = case(
            t,
            |_| 500.0,
            |i| !(2000..3500).contains(&i) && !(6000..7000).contains(&i),
            // Large errors only right after each event.
            |i| match i {
                3500..=3600 => 4.0,
                7000..=7100 => -6.0,
                0..=100 => 2.0,
                _ => 0.1,
            },
        );
        assert_eq!(c.after_restart.events, 2);
        assert_eq!(c.after_invalid.events, 1);
        assert_eq!(c.after_restart.max_abs_c, Some(6.0));
        assert_eq!(c.after_invalid.max_abs_c, Some(4.0));
        assert_eq!(c.after_invalid.samples, 1001);
        assert_eq!(c.after_restart.samples, 2002);
        // A hold-off shorter than invalid_gap_s is not an output gap.
        let t: Vec<f64> = (0..3000).map(|i| i as f64 * 1e-3).collect();
        let c = case(t, |_| 500.0, |i| !(1500..1800).contains(&i), |_| 0.1);
        assert_eq!(c.after_invalid.events, 0);
    }
}
