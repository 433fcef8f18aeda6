//! Running the estimator offline over a recording and scoring it against the magnet
//! thermocouple: the numbers of `pmtemp estimate` and of the calibration report.
//!
//! Scored samples are the *valid steady* ones: rows inside a steady segment
//! ([`super::segments`], the same detection calibration uses) on which the estimator
//! says `VALID`. Coverage is valid steady rows over steady rows, so an estimator that
//! stays silent does not score well by saying nothing.

use super::segments::SegmentReport;
use crate::estimator::{Estimator, EstimatorConfig};
use crate::params::CurrentRegion;
use crate::recording::Recording;
use pmtemp_shared::{AUX_CHANNELS, TemperatureEstimate};

/// Run `estimator` over every row of `recording`, in order. `aux_map[k]` names the
/// recording's auxiliary channel carried in sample slot `k`.
pub fn run_estimator(
    estimator: &mut Estimator,
    recording: &Recording,
    aux_map: &[Option<usize>; AUX_CHANNELS],
) -> Vec<TemperatureEstimate> {
    (0..recording.len())
        .map(|i| estimator.step(&recording.sample(i, aux_map)))
        .collect()
}

/// Error statistics over a group of scored samples, °C.
#[derive(Debug, Clone, PartialEq, Default, serde::Serialize)]
pub struct GroupStats {
    /// Group label (a speed, a region, "all").
    pub label: String,
    pub steady_samples: usize,
    pub valid_steady_samples: usize,
    pub coverage: f64,
    pub rms_c: f64,
    pub max_abs_c: f64,
    pub mean_c: f64,
}

#[derive(Default)]
struct Acc {
    steady: usize,
    valid: usize,
    sum: f64,
    sum_sq: f64,
    max_abs: f64,
}

impl Acc {
    fn add(&mut self, error: Option<f64>) {
        self.steady += 1;
        if let Some(e) = error {
            self.valid += 1;
            self.sum += e;
            self.sum_sq += e * e;
            self.max_abs = self.max_abs.max(e.abs());
        }
    }

    fn stats(&self, label: String) -> GroupStats {
        let n = self.valid.max(1) as f64;
        GroupStats {
            label,
            steady_samples: self.steady,
            valid_steady_samples: self.valid,
            coverage: if self.steady > 0 {
                self.valid as f64 / self.steady as f64
            } else {
                0.0
            },
            rms_c: if self.valid > 0 {
                (self.sum_sq / n).sqrt()
            } else {
                f64::NAN
            },
            max_abs_c: if self.valid > 0 {
                self.max_abs
            } else {
                f64::NAN
            },
            mean_c: if self.valid > 0 {
                self.sum / n
            } else {
                f64::NAN
            },
        }
    }
}

/// Error statistics of one estimation run.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct ErrorStats {
    pub rows: usize,
    pub all: GroupStats,
    /// Per mechanical speed of the steady segments (rounded to 10 min⁻¹).
    pub per_speed: Vec<GroupStats>,
    /// Per current region (small / large by the region boundary).
    pub per_region: Vec<GroupStats>,
}

/// Score estimates against the thermocouple over the steady segments of `segments`.
/// `None` when the recording has no `t_magnet_c`.
pub fn error_stats(
    recording: &Recording,
    estimates: &[TemperatureEstimate],
    segments: &SegmentReport,
    pole_pairs: u32,
    region_boundary_a: f64,
) -> Option<ErrorStats> {
    error_stats_after(
        recording,
        estimates,
        segments,
        pole_pairs,
        region_boundary_a,
        0.0,
    )
}

/// How long after a step the estimator is still in its own transient (hold-off after
/// the last excessive slew, plus the slew detector's smoothing and a margin), s. Rows
/// of a segment earlier than this after its run's start are not scored, so the
/// estimator's designed hold-off is not counted as missing coverage.
pub fn scoring_holdoff_s(config: &EstimatorConfig) -> f64 {
    config.transient_holdoff_s + 5.0 * config.slew_filter_time_constant_s + 0.05
}

/// [`error_stats`], skipping the rows of each segment within `holdoff_s` of the start
/// of its steady run ([`Segment::t_run_start_s`](super::segments::Segment)); see
/// [`scoring_holdoff_s`].
pub fn error_stats_after(
    recording: &Recording,
    estimates: &[TemperatureEstimate],
    segments: &SegmentReport,
    pole_pairs: u32,
    region_boundary_a: f64,
    holdoff_s: f64,
) -> Option<ErrorStats> {
    let t_magnet = recording.t_magnet_c.as_ref()?;
    let rpm_per_rad_s = 60.0 / (std::f64::consts::TAU * pole_pairs.max(1) as f64);
    let i_omega = segments.channel_index(crate::recording::names::OMEGA_E_RAD_S);
    let (i_d, i_q) = match (
        segments.channel_index(crate::recording::names::ID_REF_A),
        segments.channel_index(crate::recording::names::IQ_REF_A),
    ) {
        (Some(d), Some(q)) => (Some(d), Some(q)),
        _ => (
            segments.channel_index(crate::recording::names::ID_A),
            segments.channel_index(crate::recording::names::IQ_A),
        ),
    };
    let mut all = Acc::default();
    let mut speeds: Vec<(i64, Acc)> = Vec::new();
    let mut regions = [Acc::default(), Acc::default()];
    for s in &segments.segments {
        let rpm = i_omega.map_or(0.0, |i| s.means[i] * rpm_per_rad_s);
        let key = (rpm / 10.0).round() as i64 * 10;
        let magnitude = match (i_d, i_q) {
            (Some(d), Some(q)) => s.means[d].hypot(s.means[q]),
            _ => 0.0,
        };
        let region = if magnitude <= region_boundary_a {
            CurrentRegion::Small
        } else {
            CurrentRegion::Large
        };
        let slot = match speeds.iter().position(|(k, _)| *k == key) {
            Some(p) => p,
            None => {
                speeds.push((key, Acc::default()));
                speeds.len() - 1
            }
        };
        let t_scored_s = s.t_run_start_s + holdoff_s;
        for row in s.first_row..s.end_row.min(estimates.len()).min(t_magnet.len()) {
            if recording.t_s[row] < t_scored_s {
                continue;
            }
            let e = &estimates[row];
            let error = (e.is_valid() && t_magnet[row].is_finite())
                .then(|| e.t_magnet_filtered_c - t_magnet[row]);
            all.add(error);
            speeds[slot].1.add(error);
            regions[region as usize].add(error);
        }
    }
    speeds.sort_by_key(|(k, _)| *k);
    Some(ErrorStats {
        rows: recording.len(),
        all: all.stats("all".into()),
        per_speed: speeds
            .iter()
            .map(|(k, a)| a.stats(format!("{k} rpm")))
            .collect(),
        per_region: CurrentRegion::ALL
            .iter()
            .zip(&regions)
            .filter(|(_, a)| a.steady > 0)
            .map(|(r, a)| a.stats(r.name().to_string()))
            .collect(),
    })
}
