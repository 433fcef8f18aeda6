//! What the client tells protection software about one drive: [`Reading`].
//!
//! Freshness is judged on the client side, from `CLOCK_MONOTONIC` now minus the
//! estimate's `publish_timestamp_ns`, against [`crate::ClientConfig::max_age`]. An
//! estimate is only ever reported as [`Reading::Fresh`] when it is young, flagged
//! [`flags::VALID`](pmtemp_shared::flags::VALID) and its filtered temperature is a finite
//! number; everything else is one of the other variants, none of which carries a
//! temperature that may be used for protection.

use crate::clock::age_at;
use pmtemp_shared::TemperatureEstimate;
use std::time::Duration;

/// The newest knowledge about one drive's magnet temperature.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Reading {
    /// Young (`age <= max_age`), flagged valid, finite: use
    /// `t_magnet_filtered_c`.
    Fresh(TemperatureEstimate),
    /// Young, but the estimator says it may not be used (see its `flags`), or it is
    /// flagged valid but holds a non-finite temperature.
    Invalid(TemperatureEstimate),
    /// An estimate older than `max_age`, or none yet from an estimator that is present.
    ///
    /// * `last: Some, age: Some` — the newest estimate and its age.
    /// * `last: Some, age: None` — its timestamp lies in the future, so its age cannot be
    ///   judged (a clock fault); never trusted.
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
        match age_at(est.publish_timestamp_ns, now_ns) {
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

    fn est(flags: u32, t_c: f64, publish_ns: u64) -> TemperatureEstimate {
        TemperatureEstimate {
            flags,
            t_magnet_filtered_c: t_c,
            publish_timestamp_ns: publish_ns,
            ..Default::default()
        }
    }

    #[test]
    fn young_valid_is_fresh_and_old_is_stale() {
        let max_age = Duration::from_millis(100);
        let e = est(flags::VALID, 80.0, 1000 * MS);
        let r = Reading::classify(Some(&e), 1100 * MS, max_age, true);
        assert_eq!(r, Reading::Fresh(e));
        assert_eq!(r.temperature_c(), Some(80.0));
        let r = Reading::classify(Some(&e), 1100 * MS + 1, max_age, true);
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
}
