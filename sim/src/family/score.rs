//! Scores of one scored run of a family machine, from the estimates `pmtemp estimate`
//! wrote and the true magnet temperature the simulator recorded, and the targets they
//! are held to.
//!
//! | score | over | target |
//! |---|---|---|
//! | `within_1_sigma`, `within_2_sigma` | every sample with an estimate and an error bar (σ = `uncertainty_c`), VALID or not | 55–85 %, 90–98.5 % |
//! | `max_abs_valid_error_c` | VALID samples | ≤ 3 °C |
//! | `coverage_at_speed` | samples with \|ωe\| ≥ the estimator's `min_speed_rad_s` | NdFeB ≥ 95 %, at 2 kHz ≥ 90 %; none for SmCo |
//! | `join.valid_beyond_3_sigma` | VALID samples with \|error\| > max(3σ, 2 °C), the whole joined run (`_before_jump`: those before the gap) | none |
//! | `join.valid_again_s` | from the first sample after the gap to the first VALID sample at speed | ≤ 1 s |
//! | `sigma_scale` | median \|error\| / σ of the estimated samples over a Gaussian's (0.674): < 1 the error bar is too wide by that factor, > 1 too narrow | (reported) |
//! | `inconsistent` | samples flagged `INCONSISTENT` (on steady and cycle runs: false alarms) | (reported) |
//! | `join.inconsistent_after_s` | from the first sample after the gap to the first with `INCONSISTENT` | ≤ 0.2 s (n/a while the estimator has no such flag) |

use super::bench::ScoredRun;
use super::{FamilyMachine, MagnetKind};
use serde::{Deserialize, Serialize};

/// VALID bit of the estimate flags.
const VALID: u32 = pmtemp_shared::flags::VALID;
/// An error this small is never called inconsistent with the error bar, °C.
const JOIN_ERROR_FLOOR_C: f64 = 2.0;
/// Error bars a VALID sample of a joined run may be off by.
const JOIN_SIGMAS: f64 = 3.0;

/// The bit of the flag called `name` in [`pmtemp_shared::flags::FLAG_NAMES`], if the
/// estimator has one.
pub fn flag_bit(name: &str) -> Option<u32> {
    pmtemp_shared::flags::FLAG_NAMES
        .iter()
        .find(|(_, n)| *n == name)
        .map(|(bit, _)| *bit)
}

/// One row of `pmtemp estimate --out`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EstimateRow {
    /// Time, s.
    pub t_s: f64,
    /// Filtered estimate, °C; NaN where there is none.
    pub t_magnet_c: f64,
    /// Error bar σ, °C; NaN where there is none.
    pub uncertainty_c: f64,
    /// Flag bits.
    pub flags: u32,
}

/// The samples a run is scored on: what the simulator recorded next to the estimates.
#[derive(Debug, Clone, Copy)]
pub struct Truth<'a> {
    /// Time, s (must equal the estimates' times row by row).
    pub t_s: &'a [f64],
    /// Electrical speed as recorded, rad/s.
    pub omega_e_rad_s: &'a [f64],
    /// True magnet temperature, °C.
    pub t_magnet_c: &'a [f64],
}

/// How the estimator did across the gap of a joined run.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct JoinScore {
    /// Time of the first sample after the gap, s.
    pub jump_at_s: f64,
    /// Gap, s.
    pub gap_s: f64,
    /// Magnet temperature jump, K.
    pub jump_k: f64,
    /// VALID samples with |error| > max(3σ, 2 °C), whole run.
    pub valid_beyond_3_sigma: usize,
    /// Of those, the ones before the gap: an error bar too narrow for the machine
    /// rather than for the jump.
    pub valid_beyond_3_sigma_before_jump: usize,
    /// Time from the jump to the first VALID sample at speed, s; `None`: never.
    pub valid_again_s: Option<f64>,
    /// Whether the estimator has an `INCONSISTENT` flag at all.
    pub inconsistent_flag_known: bool,
    /// Time from the jump to the first sample flagged `INCONSISTENT`, s; `None`: never
    /// (or no such flag).
    pub inconsistent_after_s: Option<f64>,
}

/// The scores of one run.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RunScore {
    /// Rows.
    pub samples: usize,
    /// Rows with a finite estimate and error bar.
    pub estimated: usize,
    /// Share of the estimated rows with |error| ≤ σ.
    pub within_1_sigma: Option<f64>,
    /// Share of the estimated rows with |error| ≤ 2σ.
    pub within_2_sigma: Option<f64>,
    /// Rows flagged VALID.
    pub valid: usize,
    /// Share of the VALID rows with |error| ≤ σ.
    pub valid_within_1_sigma: Option<f64>,
    /// Share of the VALID rows with |error| ≤ 2σ.
    pub valid_within_2_sigma: Option<f64>,
    /// Largest |error| of a VALID row, °C.
    pub max_abs_valid_error_c: Option<f64>,
    /// RMS error of the VALID rows, °C.
    pub rms_valid_error_c: Option<f64>,
    /// Mean σ of the VALID rows, °C.
    pub mean_valid_sigma_c: Option<f64>,
    /// Rows at speed (|ωe| ≥ `min_speed_rad_s`).
    pub at_speed: usize,
    /// Share of the rows at speed flagged VALID.
    pub coverage_at_speed: Option<f64>,
    /// Median of |error| / σ over the estimated rows divided by that of a Gaussian
    /// (0.674): below 1 the error bar is too wide by that factor, above 1 too narrow.
    pub sigma_scale: Option<f64>,
    /// Rows flagged `INCONSISTENT`; `None` while the estimator has no such flag.
    pub inconsistent: Option<usize>,
    /// The joined run's figures.
    pub join: Option<JoinScore>,
}

/// Why a run cannot be scored.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ScoreError {
    /// Estimates and recording differ in length.
    #[error(
        "{estimates} estimate rows for {samples} recorded samples: the estimates are not of this recording"
    )]
    Rows {
        /// Estimate rows.
        estimates: usize,
        /// Recorded samples.
        samples: usize,
    },
    /// A row's time differs.
    #[error(
        "row {row}: estimate at t = {estimate_s} s, recording at t = {recorded_s} s: the estimates are not of this recording"
    )]
    Time {
        /// 0-based row.
        row: usize,
        /// The estimate's time, s.
        estimate_s: f64,
        /// The recording's time, s.
        recorded_s: f64,
    },
    /// A recorded channel is shorter than `t_s`.
    #[error("the recording's speed or true-temperature channel is not one value per row")]
    Channels,
}

/// Share of `hits` in `n`, `None` for none.
fn share(hits: usize, n: usize) -> Option<f64> {
    (n > 0).then(|| hits as f64 / n as f64)
}

#[derive(Default)]
struct Tally {
    estimated: usize,
    within: [usize; 2],
    valid: usize,
    valid_within: [usize; 2],
    max_abs_c: Option<f64>,
    sum_sq: f64,
    sum_sigma: f64,
    at_speed: usize,
    valid_at_speed: usize,
    error_over_sigma: Vec<f64>,
    inconsistent: usize,
    inconsistent_bit: u32,
}

/// Median of |x| / σ of a Gaussian x.
const GAUSSIAN_MEDIAN_ERROR_OVER_SIGMA: f64 = 0.674_489_75;

impl Tally {
    fn add(&mut self, e: &EstimateRow, truth_c: f64, at_speed: bool) {
        let valid = e.flags & VALID != 0;
        let error = e.t_magnet_c - truth_c;
        let scored = error.is_finite() && e.uncertainty_c.is_finite();
        let inside = |k: f64| usize::from(error.abs() <= k * e.uncertainty_c);
        if scored {
            self.estimated += 1;
            self.within[0] += inside(1.0);
            self.within[1] += inside(2.0);
            self.error_over_sigma.push(error.abs() / e.uncertainty_c);
        }
        self.inconsistent += usize::from(self.inconsistent_bit & e.flags != 0);
        if valid && scored {
            self.valid += 1;
            self.valid_within[0] += inside(1.0);
            self.valid_within[1] += inside(2.0);
            self.max_abs_c = Some(self.max_abs_c.unwrap_or(0.0).max(error.abs()));
            self.sum_sq += error * error;
            self.sum_sigma += e.uncertainty_c;
        }
        if at_speed {
            self.at_speed += 1;
            self.valid_at_speed += usize::from(valid);
        }
    }

    fn sigma_scale(&mut self) -> Option<f64> {
        let v = &mut self.error_over_sigma;
        if v.is_empty() {
            return None;
        }
        let mid = v.len() / 2;
        let (_, median, _) = v.select_nth_unstable_by(mid, f64::total_cmp);
        Some(*median / GAUSSIAN_MEDIAN_ERROR_OVER_SIGMA)
    }
}

/// Checks that `estimates` are row by row of the recording in `truth`.
fn check_rows(estimates: &[EstimateRow], truth: &Truth) -> Result<(), ScoreError> {
    let n = truth.t_s.len();
    if estimates.len() != n {
        return Err(ScoreError::Rows {
            estimates: estimates.len(),
            samples: n,
        });
    }
    if truth.omega_e_rad_s.len() != n || truth.t_magnet_c.len() != n {
        return Err(ScoreError::Channels);
    }
    // A tolerance far below any sample interval, above the CSV's rounding.
    if let Some(row) = (0..n).find(|&i| (estimates[i].t_s - truth.t_s[i]).abs() > 1e-3) {
        return Err(ScoreError::Time {
            row,
            estimate_s: estimates[row].t_s,
            recorded_s: truth.t_s[row],
        });
    }
    Ok(())
}

/// Scores one run; `join_at_s` (the first sample after the gap) for a joined run.
pub fn score_run(
    estimates: &[EstimateRow],
    truth: &Truth,
    min_speed_rad_s: f64,
    join: Option<(f64, f64, f64)>,
) -> Result<RunScore, ScoreError> {
    check_rows(estimates, truth)?;
    let inconsistent_bit = flag_bit("INCONSISTENT");
    let mut t = Tally {
        inconsistent_bit: inconsistent_bit.unwrap_or(0),
        ..Tally::default()
    };
    for (i, e) in estimates.iter().enumerate() {
        let at_speed = truth.omega_e_rad_s[i].abs() >= min_speed_rad_s;
        t.add(e, truth.t_magnet_c[i], at_speed);
    }
    let join = join.map(|(jump_at_s, gap_s, jump_k)| JoinScore {
        jump_at_s,
        gap_s,
        jump_k,
        ..score_join(estimates, truth, min_speed_rad_s, jump_at_s)
    });
    Ok(RunScore {
        samples: estimates.len(),
        estimated: t.estimated,
        within_1_sigma: share(t.within[0], t.estimated),
        within_2_sigma: share(t.within[1], t.estimated),
        valid: t.valid,
        valid_within_1_sigma: share(t.valid_within[0], t.valid),
        valid_within_2_sigma: share(t.valid_within[1], t.valid),
        max_abs_valid_error_c: t.max_abs_c,
        rms_valid_error_c: (t.valid > 0).then(|| (t.sum_sq / t.valid as f64).sqrt()),
        mean_valid_sigma_c: (t.valid > 0).then(|| t.sum_sigma / t.valid as f64),
        at_speed: t.at_speed,
        coverage_at_speed: share(t.valid_at_speed, t.at_speed),
        sigma_scale: t.sigma_scale(),
        inconsistent: inconsistent_bit.map(|_| t.inconsistent),
        join,
    })
}

fn score_join(
    estimates: &[EstimateRow],
    truth: &Truth,
    min_speed_rad_s: f64,
    jump_at_s: f64,
) -> JoinScore {
    let beyond = |i: usize, e: &EstimateRow| {
        let error = (e.t_magnet_c - truth.t_magnet_c[i]).abs();
        e.flags & VALID != 0 && error > (JOIN_SIGMAS * e.uncertainty_c).max(JOIN_ERROR_FLOOR_C)
    };
    // Rows from the first after the gap on (times compared with the CSV's rounding).
    let after = |i: &usize| truth.t_s[*i] >= jump_at_s - 1e-4;
    let beyond_rows: Vec<usize> = (0..estimates.len())
        .filter(|&i| beyond(i, &estimates[i]))
        .collect();
    let valid_beyond_3_sigma = beyond_rows.len();
    let valid_beyond_3_sigma_before_jump = beyond_rows.iter().filter(|i| !after(i)).count();
    let first_after = |pred: &dyn Fn(usize) -> bool| {
        (0..estimates.len())
            .filter(after)
            .find(|&i| pred(i))
            .map(|i| (truth.t_s[i] - jump_at_s).max(0.0))
    };
    let valid_again_s = first_after(&|i| {
        estimates[i].flags & VALID != 0 && truth.omega_e_rad_s[i].abs() >= min_speed_rad_s
    });
    let inconsistent = flag_bit("INCONSISTENT");
    let inconsistent_after_s =
        inconsistent.and_then(|bit| first_after(&|i| estimates[i].flags & bit != 0));
    JoinScore {
        jump_at_s,
        gap_s: 0.0,
        jump_k: 0.0,
        valid_beyond_3_sigma,
        valid_beyond_3_sigma_before_jump,
        valid_again_s,
        inconsistent_flag_known: inconsistent.is_some(),
        inconsistent_after_s,
    }
}

/// A target's verdict on one machine.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Verdict {
    /// Met.
    Pass,
    /// Missed (or the score is missing where it is required).
    Fail,
    /// Does not apply to this machine, or the estimator lacks what it needs.
    Na,
}

/// What a target checks.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Rule {
    /// 55–85 % of the estimates within 1σ.
    Within1Sigma,
    /// 90–98.5 % within 2σ.
    Within2Sigma,
    /// Max |error| of VALID samples ≤ 3 °C (n/a without VALID samples: coverage says it).
    MaxError,
    /// VALID coverage at speed ([`coverage_target`]).
    Coverage,
    /// No VALID sample with |error| > max(3σ, 2 °C).
    NoValidBeyond3Sigma,
    /// VALID again at speed ≤ 1 s after the jump.
    ValidAgain,
    /// `INCONSISTENT` ≤ 0.2 s after the jump (n/a while the estimator has no such flag).
    Inconsistent,
}

/// A target a score is held to.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Target {
    /// Key, `<run>.<score>`: what the test's list of enforced targets names.
    pub name: &'static str,
    /// The run it is about.
    pub run: ScoredRun,
    /// What it checks.
    pub rule: Rule,
    /// The rule in words, for the report.
    pub text: &'static str,
}

const fn target(name: &'static str, run: ScoredRun, rule: Rule, text: &'static str) -> Target {
    Target {
        name,
        run,
        rule,
        text,
    }
}

const SIGMA_1: &str = "55-85 % of estimates within 1 sigma";
const SIGMA_2: &str = "90-98.5 % of estimates within 2 sigma";
const MAX_ERROR: &str = "max |error| of VALID samples <= 3 degC";
const COVERAGE: &str = "VALID at speed >= 95 % (NdFeB), >= 90 % at 2 kHz";

/// Every target, in report order.
pub const TARGETS: [Target; 11] = [
    target(
        "steady.within_1_sigma",
        ScoredRun::Steady,
        Rule::Within1Sigma,
        SIGMA_1,
    ),
    target(
        "steady.within_2_sigma",
        ScoredRun::Steady,
        Rule::Within2Sigma,
        SIGMA_2,
    ),
    target(
        "steady.max_error",
        ScoredRun::Steady,
        Rule::MaxError,
        MAX_ERROR,
    ),
    target(
        "steady.coverage",
        ScoredRun::Steady,
        Rule::Coverage,
        COVERAGE,
    ),
    target(
        "cycle.within_1_sigma",
        ScoredRun::Cycle,
        Rule::Within1Sigma,
        SIGMA_1,
    ),
    target(
        "cycle.within_2_sigma",
        ScoredRun::Cycle,
        Rule::Within2Sigma,
        SIGMA_2,
    ),
    target(
        "cycle.max_error",
        ScoredRun::Cycle,
        Rule::MaxError,
        MAX_ERROR,
    ),
    target("cycle.coverage", ScoredRun::Cycle, Rule::Coverage, COVERAGE),
    target(
        "joined.no_valid_beyond_3_sigma",
        ScoredRun::Joined,
        Rule::NoValidBeyond3Sigma,
        "no VALID sample with |error| > max(3 sigma, 2 degC)",
    ),
    target(
        "joined.valid_again",
        ScoredRun::Joined,
        Rule::ValidAgain,
        "VALID again at speed <= 1 s after the jump",
    ),
    target(
        "joined.inconsistent",
        ScoredRun::Joined,
        Rule::Inconsistent,
        "INCONSISTENT <= 0.2 s after the jump (n/a without the flag)",
    ),
];

/// The VALID coverage a machine must reach at speed; `None` for SmCo, whose error bar
/// is three times wider per volt and may rightly stay above the VALID limit.
pub fn coverage_target(m: &FamilyMachine) -> Option<f64> {
    match m.magnet {
        MagnetKind::Smco => None,
        MagnetKind::Ndfeb if m.sample_rate_hz <= 2000.0 => Some(0.90),
        MagnetKind::Ndfeb => Some(0.95),
    }
}

fn within(v: Option<f64>, lo: f64, hi: f64) -> Verdict {
    match v {
        Some(v) if (lo..=hi).contains(&v) => Verdict::Pass,
        _ => Verdict::Fail,
    }
}

fn at_most(v: Option<f64>, limit: f64) -> Verdict {
    within(v, f64::NEG_INFINITY, limit)
}

/// The verdict of `target` on machine `m` with the score of its run.
pub fn verdict(target: &Target, m: &FamilyMachine, s: &RunScore) -> Verdict {
    let join = s.join.as_ref();
    match target.rule {
        Rule::Within1Sigma => within(s.within_1_sigma, 0.55, 0.85),
        Rule::Within2Sigma => within(s.within_2_sigma, 0.90, 0.985),
        Rule::MaxError if s.valid == 0 => Verdict::Na,
        Rule::MaxError => at_most(s.max_abs_valid_error_c, 3.0),
        Rule::Coverage => match coverage_target(m) {
            None => Verdict::Na,
            Some(min) => within(s.coverage_at_speed, min, 1.0),
        },
        Rule::NoValidBeyond3Sigma => match join {
            Some(j) if j.valid_beyond_3_sigma == 0 => Verdict::Pass,
            _ => Verdict::Fail,
        },
        Rule::ValidAgain => at_most(join.and_then(|j| j.valid_again_s), 1.0),
        Rule::Inconsistent => match join {
            Some(j) if !j.inconsistent_flag_known => Verdict::Na,
            j => at_most(j.and_then(|j| j.inconsistent_after_s), 0.2),
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(t_s: f64, est: f64, sigma: f64, flags: u32) -> EstimateRow {
        EstimateRow {
            t_s,
            t_magnet_c: est,
            uncertainty_c: sigma,
            flags,
        }
    }

    #[test]
    fn shares_coverage_and_join_times() {
        let t_s = [0.0, 0.1, 0.2, 0.3, 1.3, 1.4, 1.5];
        let omega = [300.0, 300.0, 100.0, 300.0, 300.0, 300.0, 300.0];
        let truth_c = [50.0, 50.0, 50.0, 50.0, 90.0, 90.0, 90.0];
        let inconsistent = flag_bit("INCONSISTENT").unwrap_or(0);
        let est = [
            row(0.0, 50.5, 1.0, VALID),
            row(0.1, 51.5, 1.0, VALID),
            row(0.2, f64::NAN, f64::NAN, 0),
            row(0.3, 52.5, 1.0, VALID),
            row(1.3, 50.0, 1.0, VALID),
            row(1.4, 60.0, 5.0, inconsistent),
            row(1.5, 89.0, 1.0, VALID),
        ];
        let truth = Truth {
            t_s: &t_s,
            omega_e_rad_s: &omega,
            t_magnet_c: &truth_c,
        };
        let s = score_run(&est, &truth, 200.0, Some((1.3, 1.0, 40.0))).unwrap();
        assert_eq!((s.samples, s.estimated, s.valid, s.at_speed), (7, 6, 5, 6));
        assert_eq!(s.within_1_sigma, Some(2.0 / 6.0));
        assert_eq!(s.coverage_at_speed, Some(5.0 / 6.0));
        assert_eq!(s.max_abs_valid_error_c, Some(40.0));
        let j = s.join.unwrap();
        assert_eq!(j.valid_beyond_3_sigma, 1);
        assert_eq!(j.valid_again_s, Some(0.0));
        if j.inconsistent_flag_known {
            assert!((j.inconsistent_after_s.unwrap() - 0.1).abs() < 1e-9);
        }
    }

    #[test]
    fn foreign_estimates_are_refused() {
        let t_s = [0.0, 0.1];
        let truth = Truth {
            t_s: &t_s,
            omega_e_rad_s: &[0.0, 0.0],
            t_magnet_c: &[20.0, 20.0],
        };
        let one = [row(0.0, 20.0, 1.0, VALID)];
        assert!(matches!(
            score_run(&one, &truth, 200.0, None),
            Err(ScoreError::Rows { .. })
        ));
        let shifted = [row(0.0, 20.0, 1.0, VALID), row(0.5, 20.0, 1.0, VALID)];
        assert!(matches!(
            score_run(&shifted, &truth, 200.0, None),
            Err(ScoreError::Time { row: 1, .. })
        ));
    }
}
