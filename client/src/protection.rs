//! Protection logic: from a [`Reading`] to a protection level and a derating factor.
//!
//! Pure logic: no IPC, no clock except in [`Protection::update`], which reads
//! `CLOCK_MONOTONIC` and calls [`Protection::update_at`].
//!
//! # Levels
//!
//! With a fresh temperature `t` (the filtered estimate):
//!
//! | level | entered when | left (downwards) when | `derate_factor` |
//! |---|---|---|---|
//! | `Normal` | `t < warn_c` | — | 1.0 |
//! | `Warn` | `t >= warn_c` | `t < warn_c - hysteresis_c` | 1.0 |
//! | `Derate` | `t >= derate_c` | `t < derate_c - hysteresis_c` | linear from 1.0 at `derate_c` to `min_derate_factor` at `trip_c` |
//! | `Trip` | `t >= trip_c` | `t < trip_c - hysteresis_c` | 0.0 |
//!
//! Rising takes effect at the threshold itself; falling only below threshold minus
//! hysteresis, so a temperature wobbling by less than `hysteresis_c` around a threshold
//! cannot make the level chatter. A drop may skip levels (from `Trip` straight to `Warn`
//! when `t < derate_c - hysteresis_c`).
//!
//! **Trip latches**: once tripped, the factor stays 0 until a *fresh* temperature below
//! `trip_c - hysteresis_c` arrives. A reading that is not fresh does not release it: the
//! level turns `FailSafe` (the temperature is unknown) but the factor stays 0 whatever
//! the fail-safe action, and when fresh readings return the level is `Trip` again until
//! the temperature has fallen below `trip_c - hysteresis_c`.
//!
//! # Fail-safe
//!
//! Any reading that is not [`Reading::Fresh`] (stale, invalid, no estimator) leads to
//! level `FailSafe` with the configured [`FailSafeAction`]:
//!
//! * `Trip`: factor 0.0.
//! * `Derate(f)`: factor `min(f, last fresh factor)`: going fail-safe never raises the
//!   factor above what the last known temperature allowed (so a trip stays at 0).
//! * `HoldLast { max_hold }`: the last fresh factor is held for `max_hold` after the last
//!   fresh reading (for short gaps such as a drive standing still, where the estimate is
//!   flagged low-speed); then factor 0.0, with a `HoldExpired` transition. With no fresh
//!   reading ever, there is nothing to hold: factor 0.0.
//!
//! A fresh reading ends fail-safe (reason `Recovered`); the level is then chosen with
//! the hysteresis of the last level held before fail-safe.
//!
//! # Transitions
//!
//! [`Decision::transition`] is `Some` whenever the level changes, on the very first update
//! (a new `Protection` starts in `FailSafe`, so the first decision is always reported), and
//! when a `HoldLast` hold expires (level stays `FailSafe`, factor drops to 0). Each carries
//! a [`Reason`].

use crate::clock::monotonic_now_ns;
use crate::flags::FlagNames;
use crate::reading::Reading;
use std::fmt;
use std::time::Duration;

/// What to do while the reading is not fresh.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum FailSafeAction {
    /// Factor 0.0 at once.
    Trip,
    /// Limit the factor to this value (0.0..=1.0), never above the last fresh factor.
    Derate(f64),
    /// Keep the last fresh factor for up to `max_hold`, then factor 0.0.
    HoldLast { max_hold: Duration },
}

/// Thresholds and fail-safe policy; checked by [`Protection::new`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ProtectionConfig {
    pub warn_c: f64,
    pub derate_c: f64,
    pub trip_c: f64,
    /// Falling below a threshold counts only below `threshold - hysteresis_c` (>= 0).
    pub hysteresis_c: f64,
    /// Derating factor reached at `trip_c` (0.0..=1.0); at `Trip` itself the factor is 0.
    pub min_derate_factor: f64,
    pub fail_safe: FailSafeAction,
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ConfigError {
    #[error("protection config: `{field}` is {value}, which is not a finite number")]
    NotFinite { field: &'static str, value: f64 },
    #[error(
        "protection config: thresholds must satisfy warn_c <= derate_c < trip_c, got \
         warn_c={warn_c}, derate_c={derate_c}, trip_c={trip_c}"
    )]
    ThresholdOrder {
        warn_c: f64,
        derate_c: f64,
        trip_c: f64,
    },
    #[error("protection config: `hysteresis_c` is {0}, it must be >= 0")]
    NegativeHysteresis(f64),
    #[error("protection config: `{field}` is {value}, it must lie in 0.0..=1.0")]
    FactorRange { field: &'static str, value: f64 },
}

/// Protection level, in increasing order of severity of the thermal levels; `FailSafe`
/// means "temperature unknown".
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum ProtectionLevel {
    Normal,
    Warn,
    Derate,
    Trip,
    FailSafe,
}

impl ProtectionLevel {
    pub fn name(self) -> &'static str {
        match self {
            ProtectionLevel::Normal => "Normal",
            ProtectionLevel::Warn => "Warn",
            ProtectionLevel::Derate => "Derate",
            ProtectionLevel::Trip => "Trip",
            ProtectionLevel::FailSafe => "FailSafe",
        }
    }
}

impl fmt::Display for ProtectionLevel {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// Why a transition happened.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Reason {
    /// `t_c` reached `threshold_c` (the threshold of the new level).
    Rising { t_c: f64, threshold_c: f64 },
    /// `t_c` fell below `threshold_c` (threshold of the level left, minus hysteresis).
    Falling { t_c: f64, threshold_c: f64 },
    /// The estimate is older than the client's `max_age` (`age: None`: not judgeable, or
    /// no estimate yet from a present estimator).
    Stale { age: Option<Duration> },
    /// The estimator flagged the estimate not valid.
    Invalid { flags: u32 },
    /// No estimator publishes for the drive.
    NoEstimator,
    /// A fresh temperature is available again (or for the first time).
    Recovered { t_c: f64 },
    /// A `HoldLast` fail-safe held the last factor for `held` and gave up.
    HoldExpired { held: Duration },
}

/// Machine-parsable: the variant name, then `key=value` fields separated by spaces (no
/// `t_c`, which callers print with the decision), e.g. `Rising threshold_c=130.00`,
/// `Stale age_ms=153.2`, `Stale age_ms=unknown`, `Invalid flags=LOW_SPEED|SETTLING`.
impl fmt::Display for Reason {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Reason::Rising { threshold_c, .. } => write!(f, "Rising threshold_c={threshold_c:.2}"),
            Reason::Falling { threshold_c, .. } => {
                write!(f, "Falling threshold_c={threshold_c:.2}")
            }
            Reason::Stale { age: Some(age) } => {
                write!(f, "Stale age_ms={:.1}", age.as_secs_f64() * 1e3)
            }
            Reason::Stale { age: None } => f.write_str("Stale age_ms=unknown"),
            Reason::Invalid { flags } => write!(f, "Invalid flags={}", FlagNames(*flags)),
            Reason::NoEstimator => f.write_str("NoEstimator"),
            Reason::Recovered { .. } => f.write_str("Recovered"),
            Reason::HoldExpired { held } => {
                write!(f, "HoldExpired held_ms={:.1}", held.as_secs_f64() * 1e3)
            }
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Transition {
    pub from: ProtectionLevel,
    pub to: ProtectionLevel,
    pub reason: Reason,
}

/// The outcome of one update.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Decision {
    pub level: ProtectionLevel,
    /// Multiply the torque (or current) limit by this; 0.0 means stop.
    pub derate_factor: f64,
    /// The fresh temperature this decision is based on; `None` when the reading was not
    /// fresh.
    pub t_c: Option<f64>,
    pub transition: Option<Transition>,
}

/// The protection state machine of one drive.
#[derive(Debug, Clone)]
pub struct Protection {
    cfg: ProtectionConfig,
    level: ProtectionLevel,
    factor: f64,
    /// Last thermal level (never `FailSafe`) reached with a fresh temperature; the
    /// hysteresis after a fail-safe episode starts from it.
    thermal: Option<ProtectionLevel>,
    last_fresh_ns: Option<u64>,
    last_fresh_factor: Option<f64>,
    hold_expired: bool,
    started: bool,
}

fn check_finite(field: &'static str, value: f64) -> Result<(), ConfigError> {
    if value.is_finite() {
        Ok(())
    } else {
        Err(ConfigError::NotFinite { field, value })
    }
}

fn check_factor(field: &'static str, value: f64) -> Result<(), ConfigError> {
    check_finite(field, value)?;
    if (0.0..=1.0).contains(&value) {
        Ok(())
    } else {
        Err(ConfigError::FactorRange { field, value })
    }
}

impl ProtectionConfig {
    pub fn validate(&self) -> Result<(), ConfigError> {
        check_finite("warn_c", self.warn_c)?;
        check_finite("derate_c", self.derate_c)?;
        check_finite("trip_c", self.trip_c)?;
        check_finite("hysteresis_c", self.hysteresis_c)?;
        if !(self.warn_c <= self.derate_c && self.derate_c < self.trip_c) {
            return Err(ConfigError::ThresholdOrder {
                warn_c: self.warn_c,
                derate_c: self.derate_c,
                trip_c: self.trip_c,
            });
        }
        if self.hysteresis_c < 0.0 {
            return Err(ConfigError::NegativeHysteresis(self.hysteresis_c));
        }
        check_factor("min_derate_factor", self.min_derate_factor)?;
        if let FailSafeAction::Derate(f) = self.fail_safe {
            check_factor("fail_safe derate factor", f)?;
        }
        Ok(())
    }

    fn threshold(&self, level: ProtectionLevel) -> f64 {
        match level {
            ProtectionLevel::Normal | ProtectionLevel::FailSafe => f64::NEG_INFINITY,
            ProtectionLevel::Warn => self.warn_c,
            ProtectionLevel::Derate => self.derate_c,
            ProtectionLevel::Trip => self.trip_c,
        }
    }

    /// The level for `t_c` without any history.
    fn level_without_history(&self, t_c: f64) -> ProtectionLevel {
        if t_c >= self.trip_c {
            ProtectionLevel::Trip
        } else if t_c >= self.derate_c {
            ProtectionLevel::Derate
        } else if t_c >= self.warn_c {
            ProtectionLevel::Warn
        } else {
            ProtectionLevel::Normal
        }
    }

    /// The level for `t_c` coming from thermal level `prev` (hysteresis on the way down).
    fn thermal_level(&self, prev: Option<ProtectionLevel>, t_c: f64) -> ProtectionLevel {
        let up = self.level_without_history(t_c);
        let Some(mut level) = prev else {
            return up;
        };
        if up >= level {
            return up;
        }
        while level != ProtectionLevel::Normal && t_c < self.threshold(level) - self.hysteresis_c {
            level = match level {
                ProtectionLevel::Trip => ProtectionLevel::Derate,
                ProtectionLevel::Derate => ProtectionLevel::Warn,
                _ => ProtectionLevel::Normal,
            };
        }
        level
    }

    /// Derating factor of a thermal level at `t_c`.
    pub fn factor(&self, level: ProtectionLevel, t_c: f64) -> f64 {
        match level {
            ProtectionLevel::Normal | ProtectionLevel::Warn => 1.0,
            ProtectionLevel::Derate => {
                let x = ((t_c - self.derate_c) / (self.trip_c - self.derate_c)).clamp(0.0, 1.0);
                1.0 - (1.0 - self.min_derate_factor) * x
            }
            ProtectionLevel::Trip | ProtectionLevel::FailSafe => 0.0,
        }
    }
}

impl Protection {
    pub fn new(cfg: ProtectionConfig) -> Result<Self, ConfigError> {
        cfg.validate()?;
        Ok(Self {
            cfg,
            level: ProtectionLevel::FailSafe,
            factor: 0.0,
            thermal: None,
            last_fresh_ns: None,
            last_fresh_factor: None,
            hold_expired: false,
            started: false,
        })
    }

    pub fn config(&self) -> &ProtectionConfig {
        &self.cfg
    }

    pub fn level(&self) -> ProtectionLevel {
        self.level
    }

    pub fn derate_factor(&self) -> f64 {
        self.factor
    }

    /// [`Protection::update_at`] at `CLOCK_MONOTONIC` now.
    pub fn update(&mut self, reading: &Reading) -> Decision {
        self.update_at(reading, monotonic_now_ns())
    }

    /// Feeds one reading, observed at `now_ns` (`CLOCK_MONOTONIC` nanoseconds; only the
    /// `HoldLast` fail-safe uses it, to time its hold).
    pub fn update_at(&mut self, reading: &Reading, now_ns: u64) -> Decision {
        let fresh_t = reading.temperature_c().filter(|t| t.is_finite());
        let (level, factor, reason) = match fresh_t {
            Some(t) => self.fresh(t, now_ns),
            None => self.not_fresh(reading, now_ns),
        };
        let first = !self.started;
        self.started = true;
        let transition = reason
            .filter(|_| {
                first || level != self.level || matches!(reason, Some(Reason::HoldExpired { .. }))
            })
            .map(|reason| Transition {
                from: self.level,
                to: level,
                reason,
            });
        self.level = level;
        self.factor = factor;
        Decision {
            level,
            derate_factor: factor,
            t_c: fresh_t,
            transition,
        }
    }

    fn fresh(&mut self, t: f64, now_ns: u64) -> (ProtectionLevel, f64, Option<Reason>) {
        let level = self.cfg.thermal_level(self.thermal, t);
        let factor = self.cfg.factor(level, t);
        let reason = if self.level == ProtectionLevel::FailSafe {
            Reason::Recovered { t_c: t }
        } else if level > self.level {
            Reason::Rising {
                t_c: t,
                threshold_c: self.cfg.threshold(level),
            }
        } else {
            Reason::Falling {
                t_c: t,
                threshold_c: self.cfg.threshold(self.level) - self.cfg.hysteresis_c,
            }
        };
        self.thermal = Some(level);
        self.last_fresh_ns = Some(now_ns);
        self.last_fresh_factor = Some(factor);
        self.hold_expired = false;
        (level, factor, Some(reason))
    }

    fn not_fresh(
        &mut self,
        reading: &Reading,
        now_ns: u64,
    ) -> (ProtectionLevel, f64, Option<Reason>) {
        let reason = match reading {
            Reading::Fresh(e) | Reading::Invalid(e) => Reason::Invalid { flags: e.flags },
            Reading::Stale { age, .. } => Reason::Stale { age: *age },
            Reading::NoEstimator => Reason::NoEstimator,
        };
        let factor = match self.cfg.fail_safe {
            FailSafeAction::Trip => 0.0,
            FailSafeAction::Derate(f) => self.last_fresh_factor.map_or(f, |last| last.min(f)),
            FailSafeAction::HoldLast { max_hold } => {
                match (self.last_fresh_ns, self.last_fresh_factor) {
                    (Some(t0), Some(last)) => {
                        let held = Duration::from_nanos(now_ns.saturating_sub(t0));
                        if held <= max_hold {
                            last
                        } else {
                            if !self.hold_expired && self.level == ProtectionLevel::FailSafe {
                                self.hold_expired = true;
                                return (
                                    ProtectionLevel::FailSafe,
                                    0.0,
                                    Some(Reason::HoldExpired { held }),
                                );
                            }
                            self.hold_expired = true;
                            0.0
                        }
                    }
                    _ => 0.0,
                }
            }
        };
        (ProtectionLevel::FailSafe, factor, Some(reason))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use pmtemp_shared::{TemperatureEstimate, flags};
    use proptest::prelude::*;

    const MS: u64 = 1_000_000;

    fn cfg(fail_safe: FailSafeAction) -> ProtectionConfig {
        ProtectionConfig {
            warn_c: 100.0,
            derate_c: 120.0,
            trip_c: 140.0,
            hysteresis_c: 5.0,
            min_derate_factor: 0.2,
            fail_safe,
        }
    }

    fn fresh(t_c: f64) -> Reading {
        Reading::Fresh(TemperatureEstimate {
            flags: flags::VALID,
            t_magnet_filtered_c: t_c,
            ..Default::default()
        })
    }

    fn stale() -> Reading {
        Reading::Stale {
            last: None,
            age: Some(Duration::from_millis(250)),
        }
    }

    fn invalid() -> Reading {
        Reading::Invalid(TemperatureEstimate {
            flags: flags::LOW_SPEED,
            t_magnet_filtered_c: 90.0,
            ..Default::default()
        })
    }

    #[test]
    fn config_errors_name_the_field() {
        let mut c = cfg(FailSafeAction::Trip);
        c.derate_c = f64::NAN;
        assert!(
            Protection::new(c)
                .unwrap_err()
                .to_string()
                .contains("derate_c")
        );
        let mut c = cfg(FailSafeAction::Trip);
        c.trip_c = c.derate_c;
        assert!(matches!(
            Protection::new(c),
            Err(ConfigError::ThresholdOrder { .. })
        ));
        let mut c = cfg(FailSafeAction::Trip);
        c.hysteresis_c = -1.0;
        assert_eq!(
            Protection::new(c).unwrap_err(),
            ConfigError::NegativeHysteresis(-1.0)
        );
        let mut c = cfg(FailSafeAction::Trip);
        c.min_derate_factor = 1.5;
        assert!(
            Protection::new(c)
                .unwrap_err()
                .to_string()
                .contains("min_derate_factor")
        );
        let c = cfg(FailSafeAction::Derate(-0.1));
        assert!(
            Protection::new(c)
                .unwrap_err()
                .to_string()
                .contains("fail_safe")
        );
        let mut c = cfg(FailSafeAction::Trip);
        c.warn_c = c.derate_c;
        assert!(Protection::new(c).is_ok(), "warn == derate is allowed");
    }

    #[test]
    fn levels_rise_at_thresholds_with_reasons() {
        let mut p = Protection::new(cfg(FailSafeAction::Trip)).unwrap();
        let d = p.update_at(&fresh(50.0), 0);
        assert_eq!(d.level, ProtectionLevel::Normal);
        assert_eq!(
            d.transition,
            Some(Transition {
                from: ProtectionLevel::FailSafe,
                to: ProtectionLevel::Normal,
                reason: Reason::Recovered { t_c: 50.0 }
            })
        );
        assert_eq!(p.update_at(&fresh(99.9), 0).transition, None);
        let d = p.update_at(&fresh(100.0), 0);
        assert_eq!(d.level, ProtectionLevel::Warn);
        assert_eq!(
            d.transition.unwrap().reason,
            Reason::Rising {
                t_c: 100.0,
                threshold_c: 100.0
            }
        );
        assert_eq!(d.derate_factor, 1.0);
        let d = p.update_at(&fresh(130.0), 0);
        assert_eq!(d.level, ProtectionLevel::Derate);
        assert!((d.derate_factor - 0.6).abs() < 1e-12, "{}", d.derate_factor);
        let d = p.update_at(&fresh(140.0), 0);
        assert_eq!(d.level, ProtectionLevel::Trip);
        assert_eq!(d.derate_factor, 0.0);
    }

    #[test]
    fn trip_latches_until_below_trip_minus_hysteresis() {
        let mut p = Protection::new(cfg(FailSafeAction::Derate(0.5))).unwrap();
        p.update_at(&fresh(141.0), 0);
        assert_eq!(p.level(), ProtectionLevel::Trip);
        for t in [139.0, 136.0, 135.0] {
            let d = p.update_at(&fresh(t), 0);
            assert_eq!(d.level, ProtectionLevel::Trip, "t={t}");
            assert_eq!(d.derate_factor, 0.0);
        }
        // Not fresh: fail-safe must not relax the trip to its derate factor.
        let d = p.update_at(&stale(), 0);
        assert_eq!(d.level, ProtectionLevel::FailSafe);
        assert_eq!(d.derate_factor, 0.0);
        assert_eq!(
            d.transition.unwrap().reason,
            Reason::Stale {
                age: Some(Duration::from_millis(250))
            }
        );
        for r in [invalid(), Reading::NoEstimator] {
            let d = p.update_at(&r, 0);
            assert_eq!(d.derate_factor, 0.0);
            assert_eq!(d.transition, None);
        }
        // Fresh again but not cool enough: back to Trip.
        let d = p.update_at(&fresh(136.0), 0);
        assert_eq!(d.level, ProtectionLevel::Trip);
        assert_eq!(d.derate_factor, 0.0);
        assert_eq!(
            d.transition.unwrap().reason,
            Reason::Recovered { t_c: 136.0 }
        );
        let d = p.update_at(&fresh(134.9), 0);
        assert_eq!(d.level, ProtectionLevel::Derate);
        assert_eq!(
            d.transition.unwrap().reason,
            Reason::Falling {
                t_c: 134.9,
                threshold_c: 135.0
            }
        );
        assert!((d.derate_factor - (1.0 - 0.8 * 14.9 / 20.0)).abs() < 1e-12);
    }

    #[test]
    fn a_big_drop_skips_levels() {
        let mut p = Protection::new(cfg(FailSafeAction::Trip)).unwrap();
        p.update_at(&fresh(150.0), 0);
        let d = p.update_at(&fresh(110.0), 0);
        assert_eq!(d.level, ProtectionLevel::Warn);
        let d = p.update_at(&fresh(94.0), 0);
        assert_eq!(d.level, ProtectionLevel::Normal);
    }

    #[test]
    fn not_fresh_goes_fail_safe_with_its_reason() {
        let mut p = Protection::new(cfg(FailSafeAction::Trip)).unwrap();
        p.update_at(&fresh(50.0), 0);
        let d = p.update_at(&stale(), 0);
        assert_eq!(d.level, ProtectionLevel::FailSafe);
        assert_eq!(d.derate_factor, 0.0);
        assert_eq!(
            d.transition.unwrap().reason,
            Reason::Stale {
                age: Some(Duration::from_millis(250))
            }
        );
        // Staying fail-safe for another reason is not a transition.
        assert_eq!(p.update_at(&invalid(), 0).transition, None);
        let d = p.update_at(&fresh(50.0), 0);
        assert_eq!(
            d.transition.unwrap().reason,
            Reason::Recovered { t_c: 50.0 }
        );

        let mut p = Protection::new(cfg(FailSafeAction::Trip)).unwrap();
        p.update_at(&fresh(50.0), 0);
        assert_eq!(
            p.update_at(&invalid(), 0).transition.unwrap().reason,
            Reason::Invalid {
                flags: flags::LOW_SPEED
            }
        );
    }

    #[test]
    fn the_first_update_is_always_reported() {
        let mut p = Protection::new(cfg(FailSafeAction::Trip)).unwrap();
        let d = p.update_at(&Reading::NoEstimator, 0);
        assert_eq!(
            d.transition,
            Some(Transition {
                from: ProtectionLevel::FailSafe,
                to: ProtectionLevel::FailSafe,
                reason: Reason::NoEstimator
            })
        );
        assert_eq!(p.update_at(&Reading::NoEstimator, 0).transition, None);
    }

    #[test]
    fn derate_fail_safe_never_raises_the_factor() {
        let mut p = Protection::new(cfg(FailSafeAction::Derate(0.5))).unwrap();
        assert_eq!(p.update_at(&Reading::NoEstimator, 0).derate_factor, 0.5);
        p.update_at(&fresh(50.0), 0);
        assert_eq!(p.update_at(&stale(), 0).derate_factor, 0.5);
        p.update_at(&fresh(135.0), 0); // factor 0.4
        let d = p.update_at(&stale(), 0);
        assert!((d.derate_factor - 0.4).abs() < 1e-12);
    }

    #[test]
    fn hold_last_holds_then_expires() {
        let hold = Duration::from_millis(500);
        let mut p = Protection::new(cfg(FailSafeAction::HoldLast { max_hold: hold })).unwrap();
        p.update_at(&fresh(130.0), 1000 * MS); // factor 0.6
        let d = p.update_at(&invalid(), 1200 * MS);
        assert_eq!(d.level, ProtectionLevel::FailSafe);
        assert!((d.derate_factor - 0.6).abs() < 1e-12);
        assert!(d.transition.is_some());
        let d = p.update_at(&invalid(), 1500 * MS);
        assert!((d.derate_factor - 0.6).abs() < 1e-12);
        assert_eq!(d.transition, None);
        let d = p.update_at(&invalid(), 1501 * MS);
        assert_eq!(d.derate_factor, 0.0);
        assert_eq!(
            d.transition,
            Some(Transition {
                from: ProtectionLevel::FailSafe,
                to: ProtectionLevel::FailSafe,
                reason: Reason::HoldExpired {
                    held: Duration::from_millis(501)
                }
            })
        );
        assert_eq!(p.update_at(&stale(), 1600 * MS).transition, None);
        assert_eq!(p.update_at(&stale(), 1600 * MS).derate_factor, 0.0);
        // Recovery keeps the hysteresis of the level held before the gap.
        let d = p.update_at(&fresh(118.0), 1700 * MS);
        assert_eq!(d.level, ProtectionLevel::Derate);
        assert_eq!(
            d.transition.unwrap().reason,
            Reason::Recovered { t_c: 118.0 }
        );
    }

    #[test]
    fn hold_last_with_nothing_to_hold_is_zero() {
        let hold = Duration::from_secs(10);
        let mut p = Protection::new(cfg(FailSafeAction::HoldLast { max_hold: hold })).unwrap();
        assert_eq!(p.update_at(&stale(), 0).derate_factor, 0.0);
    }

    #[test]
    fn fresh_with_non_finite_temperature_is_treated_as_invalid() {
        let mut p = Protection::new(cfg(FailSafeAction::Trip)).unwrap();
        p.update_at(&fresh(50.0), 0);
        let d = p.update_at(&fresh(f64::NAN), 0);
        assert_eq!(d.level, ProtectionLevel::FailSafe);
        assert!(matches!(
            d.transition.unwrap().reason,
            Reason::Invalid { .. }
        ));
    }

    #[test]
    fn reasons_display_machine_parsable() {
        let r = Reason::Rising {
            t_c: 1.0,
            threshold_c: 130.0,
        };
        assert_eq!(r.to_string(), "Rising threshold_c=130.00");
        assert_eq!(
            Reason::Stale { age: None }.to_string(),
            "Stale age_ms=unknown"
        );
        assert_eq!(
            Reason::Invalid {
                flags: flags::LOW_SPEED | flags::SETTLING
            }
            .to_string(),
            "Invalid flags=LOW_SPEED|SETTLING"
        );
    }

    fn arb_config() -> impl Strategy<Value = ProtectionConfig> {
        (
            -50.0..200.0f64,
            0.0..40.0f64,
            0.1..40.0f64,
            0.0..10.0f64,
            0.0..=1.0f64,
        )
            .prop_map(|(warn_c, d1, d2, hysteresis_c, min)| ProtectionConfig {
                warn_c,
                derate_c: warn_c + d1,
                trip_c: warn_c + d1 + d2,
                hysteresis_c,
                min_derate_factor: min,
                fail_safe: FailSafeAction::Trip,
            })
    }

    fn run(p: &mut Protection, temps: &[f64]) -> Vec<Decision> {
        temps.iter().map(|&t| p.update_at(&fresh(t), 0)).collect()
    }

    proptest! {
        #[test]
        fn factor_lies_between_min_and_one_below_trip(
            cfg in arb_config(),
            temps in prop::collection::vec(-100.0..300.0f64, 1..40),
        ) {
            let mut p = Protection::new(cfg).unwrap();
            for d in run(&mut p, &temps) {
                match d.level {
                    ProtectionLevel::Trip => prop_assert_eq!(d.derate_factor, 0.0),
                    ProtectionLevel::FailSafe => prop_assert!(false, "fresh reading gave FailSafe"),
                    _ => prop_assert!(
                        d.derate_factor >= cfg.min_derate_factor && d.derate_factor <= 1.0,
                        "factor {} outside [{}, 1]", d.derate_factor, cfg.min_derate_factor
                    ),
                }
            }
        }

        #[test]
        fn hotter_never_gives_a_larger_factor_or_lower_level(
            cfg in arb_config(),
            history in prop::collection::vec(-100.0..300.0f64, 0..20),
            a in -100.0..300.0f64,
            b in -100.0..300.0f64,
        ) {
            let (cold, hot) = if a <= b { (a, b) } else { (b, a) };
            let mut p = Protection::new(cfg).unwrap();
            run(&mut p, &history);
            let dc = p.clone().update_at(&fresh(cold), 0);
            let dh = p.clone().update_at(&fresh(hot), 0);
            prop_assert!(dc.derate_factor >= dh.derate_factor,
                "factor({cold})={} < factor({hot})={}", dc.derate_factor, dh.derate_factor);
            prop_assert!(dc.level <= dh.level);
        }

        #[test]
        fn wobble_narrower_than_hysteresis_never_reverses(
            cfg in arb_config().prop_filter("needs hysteresis", |c| c.hysteresis_c > 0.01),
            history in prop::collection::vec(-100.0..300.0f64, 0..10),
            base in -100.0..300.0f64,
            offsets in prop::collection::vec(0.0..1.0f64, 2..50),
        ) {
            let mut p = Protection::new(cfg).unwrap();
            run(&mut p, &history);
            let width = cfg.hysteresis_c * 0.999;
            let temps: Vec<f64> = offsets.iter().map(|o| base + o * width).collect();
            let levels: Vec<ProtectionLevel> = run(&mut p, &temps).iter().map(|d| d.level).collect();
            let rises = levels.windows(2).any(|w| w[1] > w[0]);
            let falls = levels.windows(2).any(|w| w[1] < w[0]);
            prop_assert!(!(rises && falls), "level chattered: {:?} for {:?}", levels, temps);
        }

        #[test]
        fn not_fresh_never_raises_the_factor_nor_releases_trip(
            cfg in arb_config(),
            f in 0.0..=1.0f64,
            history in prop::collection::vec(-100.0..300.0f64, 0..20),
        ) {
            let cfg = ProtectionConfig { fail_safe: FailSafeAction::Derate(f), ..cfg };
            let mut p = Protection::new(cfg).unwrap();
            run(&mut p, &history);
            let before = (p.level(), p.derate_factor());
            for r in [stale(), invalid(), Reading::NoEstimator] {
                let d = p.clone().update_at(&r, 0);
                prop_assert_eq!(d.level, ProtectionLevel::FailSafe);
                prop_assert!(d.derate_factor <= f);
                if !history.is_empty() {
                    prop_assert!(d.derate_factor <= before.1);
                }
                if before.0 == ProtectionLevel::Trip {
                    prop_assert_eq!(d.derate_factor, 0.0);
                    // ...and fresh again just below the trip threshold is still Trip.
                    let mut q = p.clone();
                    q.update_at(&r, 0);
                    let back = q.update_at(&fresh(cfg.trip_c - cfg.hysteresis_c * 0.5), 0);
                    prop_assert_eq!(back.level, ProtectionLevel::Trip);
                }
            }
        }

        #[test]
        fn every_level_change_is_a_transition(
            cfg in arb_config(),
            steps in prop::collection::vec((any::<bool>(), -100.0..300.0f64), 1..40),
        ) {
            let mut p = Protection::new(cfg).unwrap();
            let mut prev = p.level();
            for (i, (is_fresh, t)) in steps.iter().enumerate() {
                let r = if *is_fresh { fresh(*t) } else { stale() };
                let d = p.update_at(&r, 0);
                match d.transition {
                    Some(tr) => {
                        prop_assert_eq!(tr.from, prev);
                        prop_assert_eq!(tr.to, d.level);
                        prop_assert!(i == 0 || tr.from != tr.to);
                    }
                    None => prop_assert!(i > 0 && d.level == prev),
                }
                prev = d.level;
            }
        }
    }
}
