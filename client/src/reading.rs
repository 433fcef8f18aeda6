//! What the client tells protection software about one drive: [`Reading`].
//!
//! Freshness is judged on the client side against [`crate::ClientConfig::max_age`], by
//! the age of the *data*: `CLOCK_MONOTONIC` now minus the estimate's
//! `sample_timestamp_ns` (when the producer took the sample the estimate was computed
//! from; producer, daemon and client share `CLOCK_MONOTONIC` on one host). The publish
//! time alone is not enough: a daemon that was frozen publishes its backlog with fresh
//! publish times, but those estimates describe the magnet as it was before the freeze.
//! An estimate whose `publish_timestamp_ns` lies in the future, or whose sample is
//! stamped after its own publication, cannot be judged and is never fresh (see
//! [`data_age_at`]).
//!
//! An estimate is only ever reported as [`Reading::Fresh`] when its data is young,
//! flagged [`flags::VALID`](pmtemp_shared::flags::VALID) and its filtered temperature is
//! a finite number; everything else is one of the other variants, none of which carries a
//! temperature that may be used for protection.

use crate::clock::age_at;
use pmtemp_shared::TemperatureEstimate;
use std::time::Duration;

/// Age of the data behind `est` at `now_ns`: now − `sample_timestamp_ns`. `None` when it
/// cannot be judged: `publish_timestamp_ns` in the future (a clock or daemon fault), or
/// the sample stamped after the estimate was published (impossible on one clock, so one
/// of the two stamps is wrong). Since the sample precedes its publication, this age is
/// never smaller than the publish age, so it bounds both.
pub fn data_age_at(est: &TemperatureEstimate, now_ns: u64) -> Option<Duration> {
    if est.sample_timestamp_ns > est.publish_timestamp_ns {
        return None;
    }
    age_at(est.publish_timestamp_ns, now_ns)?;
    age_at(est.sample_timestamp_ns, now_ns)
}

/// The newest knowledge about one drive's magnet temperature.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Reading {
    /// Young data ([`data_age_at`] ≤ `max_age`), flagged valid, finite: use
    /// `t_magnet_filtered_c`.
    Fresh(TemperatureEstimate),
    /// Young, but the estimator says it may not be used (see its `flags`), or it is
    /// flagged valid but holds a non-finite temperature.
    Invalid(TemperatureEstimate),
    /// An estimate whose data is older than `max_age` (even if it was published just
    /// now), or none yet from an estimator that is present.
    ///
    /// * `last: Some, age: Some` — the newest estimate and the age of its data.
    /// * `last: Some, age: None` — its age cannot be judged (publish time in the future,
    ///   or sample stamped after publication: a clock fault); never trusted.
    /// * `last: None, age: None` — an estimator publishes for this drive, but no estimate
    ///   has arrived yet.
    Stale {
        last: Option<TemperatureEstimate>,
        age: Option<Duration>,
    },
    /// No estimator publishes for this drive (no service, or no publisher on it) and this
    /// client has never received an estimate.
    NoEstimator,
}

impl Reading {
    /// Classifies `newest` (if any) at `now_ns`. `estimator_present` only matters when
    /// there is no estimate: it separates "waiting for the first one" from "nobody there".
    pub fn classify(
        newest: Option<&TemperatureEstimate>,
        now_ns: u64,
        max_age: Duration,
        estimator_present: bool,
    ) -> Reading {
        let Some(est) = newest else {
            return if estimator_present {
                Reading::Stale {
                    last: None,
                    age: None,
                }
            } else {
                Reading::NoEstimator
            };
        };
        match data_age_at(est, now_ns) {
            Some(age) if age <= max_age => {
                if est.is_valid() && est.t_magnet_filtered_c.is_finite() {
                    Reading::Fresh(*est)
                } else {
                    Reading::Invalid(*est)
                }
            }
            age => Reading::Stale {
                last: Some(*est),
                age,
            },
        }
    }

    /// The usable magnet temperature: `Some` only for [`Reading::Fresh`].
    pub fn temperature_c(&self) -> Option<f64> {
        match self {
            Reading::Fresh(e) => Some(e.t_magnet_filtered_c),
            _ => None,
        }
    }

    pub fn is_fresh(&self) -> bool {
        matches!(self, Reading::Fresh(_))
    }

    /// True for [`Reading::Stale`] and [`Reading::NoEstimator`]: nothing young arrives.
    pub fn is_stale(&self) -> bool {
        matches!(self, Reading::Stale { .. } | Reading::NoEstimator)
    }

    /// The estimate this reading refers to, fresh or not.
    pub fn estimate(&self) -> Option<&TemperatureEstimate> {
        match self {
            Reading::Fresh(e) | Reading::Invalid(e) => Some(e),
            Reading::Stale { last, .. } => last.as_ref(),
            Reading::NoEstimator => None,
        }
    }

    /// Short stable name of the variant: `fresh`, `invalid`, `stale`, `no_estimator`.
    pub fn kind(&self) -> &'static str {
        match self {
            Reading::Fresh(_) => "fresh",
            Reading::Invalid(_) => "invalid",
            Reading::Stale { .. } => "stale",
            Reading::NoEstimator => "no_estimator",
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use pmtemp_shared::flags;

    const MS: u64 = 1_000_000;

    /// An estimate of a sample taken 1 ms before its publication.
    fn est(flags: u32, t_c: f64, publish_ns: u64) -> TemperatureEstimate {
        TemperatureEstimate {
            flags,
            t_magnet_filtered_c: t_c,
            sample_timestamp_ns: publish_ns.saturating_sub(MS),
            publish_timestamp_ns: publish_ns,
            ..Default::default()
        }
    }

    #[test]
    fn young_valid_is_fresh_and_old_is_stale() {
        let max_age = Duration::from_millis(100);
        let e = est(flags::VALID, 80.0, 1000 * MS);
        // The sample was taken at 999 ms: its data is 100 ms old at 1099 ms.
        let r = Reading::classify(Some(&e), 1099 * MS, max_age, true);
        assert_eq!(r, Reading::Fresh(e));
        assert_eq!(r.temperature_c(), Some(80.0));
        let r = Reading::classify(Some(&e), 1099 * MS + 1, max_age, true);
        assert_eq!(
            r,
            Reading::Stale {
                last: Some(e),
                age: Some(Duration::from_nanos(100 * MS + 1))
            }
        );
        assert_eq!(r.temperature_c(), None);
        assert!(r.is_stale());
    }

    #[test]
    fn not_valid_or_not_finite_is_invalid() {
        let max_age = Duration::from_millis(100);
        for e in [
            est(flags::LOW_SPEED, 80.0, 0),
            est(flags::VALID, f64::NAN, 0),
            est(flags::VALID | flags::SETTLING, f64::INFINITY, 0),
        ] {
            let r = Reading::classify(Some(&e), 10 * MS, max_age, true);
            assert!(matches!(r, Reading::Invalid(_)), "{r:?}");
            assert_eq!(r.temperature_c(), None);
        }
    }

    #[test]
    fn future_timestamp_is_stale_without_age() {
        let e = est(flags::VALID, 80.0, 2000 * MS);
        let r = Reading::classify(Some(&e), 1000 * MS, Duration::from_secs(10), true);
        assert_eq!(
            r,
            Reading::Stale {
                last: Some(e),
                age: None
            }
        );
    }

    #[test]
    fn nothing_received_depends_on_estimator_presence() {
        let d = Duration::from_millis(100);
        assert_eq!(Reading::classify(None, 0, d, false), Reading::NoEstimator);
        assert_eq!(
            Reading::classify(None, 0, d, true),
            Reading::Stale {
                last: None,
                age: None
            }
        );
    }

    #[test]
    fn a_backlog_published_after_a_freeze_is_stale_though_just_published() {
        let max_age = Duration::from_millis(50);
        // The daemon was frozen for 300 ms; on waking it publishes the estimate of a
        // sample taken 280 ms ago. Published 10 µs ago, but the data is old.
        let now = 10_000 * MS;
        let backlog = TemperatureEstimate {
            flags: flags::VALID,
            t_magnet_filtered_c: 80.0,
            sample_timestamp_ns: now - 280 * MS,
            publish_timestamp_ns: now - 10_000,
            ..Default::default()
        };
        assert_eq!(
            Reading::classify(Some(&backlog), now, max_age, true),
            Reading::Stale {
                last: Some(backlog),
                age: Some(Duration::from_millis(280))
            }
        );
        // Once the daemon has caught up with the stream, its estimates are fresh again.
        let caught_up = TemperatureEstimate {
            sample_timestamp_ns: now - 200_000,
            ..backlog
        };
        assert!(Reading::classify(Some(&caught_up), now, max_age, true).is_fresh());
        // A stale-input estimate the daemon publishes now for old data is stale, not
        // merely invalid.
        let held = TemperatureEstimate {
            flags: flags::STALE_INPUT,
            ..backlog
        };
        assert!(Reading::classify(Some(&held), now, max_age, true).is_stale());
    }

    #[test]
    fn inconsistent_timestamps_are_never_fresh() {
        let max_age = Duration::from_secs(10);
        let now = 1000 * MS;
        let sampled_after_publish = TemperatureEstimate {
            flags: flags::VALID,
            t_magnet_filtered_c: 80.0,
            sample_timestamp_ns: now - MS,
            publish_timestamp_ns: now - 2 * MS,
            ..Default::default()
        };
        let published_in_future = TemperatureEstimate {
            sample_timestamp_ns: now - MS,
            publish_timestamp_ns: now + MS,
            ..sampled_after_publish
        };
        for e in [sampled_after_publish, published_in_future] {
            assert_eq!(
                Reading::classify(Some(&e), now, max_age, true),
                Reading::Stale {
                    last: Some(e),
                    age: None
                },
                "{e:?}"
            );
        }
    }
}
