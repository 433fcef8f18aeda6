//! Protection logic: from a [`Reading`] to a protection level and a derating factor.
//!
//! Pure logic: no IPC, no clock except in [`Protection::update`], which reads
//! `CLOCK_MONOTONIC` and calls [`Protection::update_at`].
//!
//! # The temperature judged
//!
//! The thresholds are compared with an upper bound of the magnet temperature, not with
//! the estimate itself:
//!
//! ```text
//! t = t_magnet_filtered_c + uncertainty_margin_sigmas · uncertainty_c
//! ```
//!
//! `uncertainty_c` is the estimator's one-sigma uncertainty; with the default margin of
//! 2 sigmas the drive derates when the magnet is *probably* (about 97.7 % one-sided, if
//! the uncertainty is calibrated) below `derate_c` no more. A margin of 0 judges the
//! estimate alone (the behaviour before the margin existed). The bound is reported as
//! [`Decision::t_upper_c`], the estimate as [`Decision::t_c`].
//!
//! # Levels
//!
//! With a fresh, usable reading and `t` the temperature judged (above):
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
//! The temperature counts as unknown, and the level is `FailSafe`, when
//!
//! * the reading is not [`Reading::Fresh`]: stale (the estimate is older than the
//!   client's `max_age`, or the daemon flagged `STALE_INPUT`), invalid (not `VALID`,
//!   e.g. `BAD_INPUT`, `SETTLING`, or an estimator whose own uncertainty limit was
//!   exceeded), or no estimator ([`Reason::Stale`], [`Reason::Invalid`],
//!   [`Reason::NoEstimator`]);
//! * a `VALID` reading nevertheless carries `BAD_INPUT`, `STALE_INPUT` or
//!   `OUT_OF_ORDER` (the daemon never publishes that; checked so that a reading built
//!   by hand, e.g. through the C ABI, cannot bypass it) ([`Reason::Invalid`]);
//! * its `uncertainty_c` exceeds `max_uncertainty_c`, or is not a finite number `>= 0`
//!   ([`Reason::UncertaintyTooLarge`]).
//!
//! It is **not** fail-safe when a `VALID` estimate is also flagged `TRANSIENT`,
//! `LOW_SPEED`, `OUT_OF_RANGE` or `PREDICTED`: with the fusion estimator the thermal
//! model carries the value through current steps, low speed and standstill, and its
//! growing `uncertainty_c` (in the margin above, and against `max_uncertainty_c`) is
//! what limits how long that is trusted.
//!
//! While fail-safe, the configured [`FailSafeAction`] applies:
//!
//! * `Trip`: factor 0.0.
//! * `Derate(f)`: factor `min(f, last fresh factor)`: going fail-safe never raises the
//!   factor above what the last known temperature allowed (so a trip stays at 0).
//! * `HoldLast { max_hold }`: the last fresh factor is held for `max_hold` after the last
//!   fresh reading (for short gaps, e.g. a few lost estimates); then factor 0.0, with a `HoldExpired` transition. With no fresh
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
use pmtemp_shared::flags;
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
    /// The thresholds are compared with `t_magnet_filtered_c + uncertainty_margin_sigmas
    /// · uncertainty_c` (finite, >= 0; default
    /// [`ProtectionConfig::DEFAULT_UNCERTAINTY_MARGIN_SIGMAS`]; 0: the estimate alone).
    pub uncertainty_margin_sigmas: f64,
    /// A fresh estimate whose `uncertainty_c` (one sigma, °C) exceeds this is not used:
    /// fail-safe with [`Reason::UncertaintyTooLarge`] (finite, > 0; default
    /// [`ProtectionConfig::DEFAULT_MAX_UNCERTAINTY_C`]; a second line behind the
    /// estimator, which stops flagging `VALID` above its own `max_valid_uncertainty_c`,
    /// 2 °C by default).
    pub max_uncertainty_c: f64,
}

/// Every field that has a sensible default has it; the thresholds have none and are
/// NaN, so [`Protection::new`] refuses a configuration that does not set them
/// ([`ConfigError::NotFinite`] naming the field). Write
/// `ProtectionConfig { warn_c, derate_c, trip_c, ..Default::default() }`.
///
/// Defaults: `hysteresis_c` 0, `min_derate_factor` 0, `fail_safe` [`FailSafeAction::Trip`],
/// `uncertainty_margin_sigmas` 2, `max_uncertainty_c` 5 °C.
impl Default for ProtectionConfig {
    fn default() -> Self {
        Self {
            warn_c: f64::NAN,
            derate_c: f64::NAN,
            trip_c: f64::NAN,
            hysteresis_c: 0.0,
            min_derate_factor: 0.0,
            fail_safe: FailSafeAction::Trip,
            uncertainty_margin_sigmas: Self::DEFAULT_UNCERTAINTY_MARGIN_SIGMAS,
            max_uncertainty_c: Self::DEFAULT_MAX_UNCERTAINTY_C,
        }
    }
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
    #[error("protection config: `uncertainty_margin_sigmas` is {0}, it must be >= 0")]
    NegativeMargin(f64),
    #[error("protection config: `max_uncertainty_c` is {0}, it must be > 0")]
    NonPositiveUncertaintyLimit(f64),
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
    /// `t_c` reached `threshold_c` (the threshold of the new level). `t_c` here and in
    /// `Falling` and `Recovered` is the temperature judged: estimate plus margin.
    Rising { t_c: f64, threshold_c: f64 },
    /// `t_c` fell below `threshold_c` (threshold of the level left, minus hysteresis).
    Falling { t_c: f64, threshold_c: f64 },
    /// The estimate is older than the client's `max_age` (`age: None`: not judgeable, or
    /// no estimate yet from a present estimator).
    Stale { age: Option<Duration> },
    /// The estimator flagged the estimate not valid (or valid together with
    /// `BAD_INPUT`, `STALE_INPUT` or `OUT_OF_ORDER`).
    Invalid { flags: u32 },
    /// The estimate is valid, but its one-sigma `uncertainty_c` exceeds `limit_c`
    /// (`max_uncertainty_c`), or is not a finite number >= 0.
    UncertaintyTooLarge { uncertainty_c: f64, limit_c: f64 },
    /// No estimator publishes for the drive.
    NoEstimator,
    /// A fresh temperature is available again (or for the first time).
    Recovered { t_c: f64 },
    /// A `HoldLast` fail-safe held the last factor for `held` and gave up.
    HoldExpired { held: Duration },
}

/// Machine-parsable: the variant name, then `key=value` fields separated by spaces (no
/// `t_c`, which callers print with the decision), e.g. `Rising threshold_c=130.00`,
/// `Stale age_ms=153.2`, `Stale age_ms=unknown`, `Invalid flags=LOW_SPEED|SETTLING`,
/// `UncertaintyTooLarge uncertainty_c=7.31 limit_c=5.00`.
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
            Reason::UncertaintyTooLarge {
                uncertainty_c,
                limit_c,
            } => write!(
                f,
                "UncertaintyTooLarge uncertainty_c={uncertainty_c:.2} limit_c={limit_c:.2}"
            ),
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
    /// The fresh estimate (`t_magnet_filtered_c`) this decision is based on; `None`
    /// when the reading was not used (fail-safe).
    pub t_c: Option<f64>,
    /// Its one-sigma uncertainty (`uncertainty_c`); `None` like `t_c`.
    pub uncertainty_c: Option<f64>,
    /// The temperature compared with the thresholds: `t_c + uncertainty_margin_sigmas ·
    /// uncertainty_c`; `None` like `t_c`.
    pub t_upper_c: Option<f64>,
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

/// Flags that make an estimate unusable even if it is also flagged `VALID`.
const NEVER_USABLE: u32 = flags::BAD_INPUT | flags::STALE_INPUT | flags::OUT_OF_ORDER;

/// A reading protection may act on; see [`ProtectionConfig::assess`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Usable {
    /// `t_magnet_filtered_c`.
    pub t_c: f64,
    /// `uncertainty_c`, one sigma.
    pub uncertainty_c: f64,
    /// `t_c + uncertainty_margin_sigmas · uncertainty_c`: what the thresholds see.
    pub t_upper_c: f64,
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
        check_finite("uncertainty_margin_sigmas", self.uncertainty_margin_sigmas)?;
        if self.uncertainty_margin_sigmas < 0.0 {
            return Err(ConfigError::NegativeMargin(self.uncertainty_margin_sigmas));
        }
        check_finite("max_uncertainty_c", self.max_uncertainty_c)?;
        if self.max_uncertainty_c <= 0.0 {
            return Err(ConfigError::NonPositiveUncertaintyLimit(
                self.max_uncertainty_c,
            ));
        }
        Ok(())
    }

    /// Default of [`ProtectionConfig::uncertainty_margin_sigmas`].
    pub const DEFAULT_UNCERTAINTY_MARGIN_SIGMAS: f64 = 2.0;
    /// Default of [`ProtectionConfig::max_uncertainty_c`], °C.
    pub const DEFAULT_MAX_UNCERTAINTY_C: f64 = 5.0;

    /// What `reading` gives protection: the estimate, its uncertainty and the
    /// temperature to judge, or why it gives nothing usable (the fail-safe reason).
    pub fn assess(&self, reading: &Reading) -> Result<Usable, Reason> {
        let e = match reading {
            Reading::Fresh(e) => e,
            Reading::Invalid(e) => return Err(Reason::Invalid { flags: e.flags }),
            Reading::Stale { age, .. } => return Err(Reason::Stale { age: *age }),
            Reading::NoEstimator => return Err(Reason::NoEstimator),
        };
        let t_c = e.t_magnet_filtered_c;
        if !e.is_valid() || !t_c.is_finite() || e.flags & NEVER_USABLE != 0 {
            return Err(Reason::Invalid { flags: e.flags });
        }
        let sigma = e.uncertainty_c;
        // `!(sigma <= limit)` also catches NaN.
        if !(sigma >= 0.0 && sigma <= self.max_uncertainty_c) {
            return Err(Reason::UncertaintyTooLarge {
                uncertainty_c: sigma,
                limit_c: self.max_uncertainty_c,
            });
        }
        Ok(Usable {
            t_c,
            uncertainty_c: sigma,
            t_upper_c: t_c + self.uncertainty_margin_sigmas * sigma,
        })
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
    /// `HoldLast` fail-safe uses it, to time its hold). Never allocates.
    pub fn update_at(&mut self, reading: &Reading, now_ns: u64) -> Decision {
        let assessed = self.cfg.assess(reading);
        let (level, factor, reason) = match assessed {
            Ok(u) => self.fresh(u.t_upper_c, now_ns),
            Err(reason) => self.not_fresh(reason, now_ns),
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
        let usable = assessed.ok();
        Decision {
            level,
            derate_factor: factor,
            t_c: usable.map(|u| u.t_c),
            uncertainty_c: usable.map(|u| u.uncertainty_c),
            t_upper_c: usable.map(|u| u.t_upper_c),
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

    fn not_fresh(&mut self, reason: Reason, now_ns: u64) -> (ProtectionLevel, f64, Option<Reason>) {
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
            ..ProtectionConfig::default()
        }
    }

    /// A `VALID` estimate with extra `flags` and one-sigma `sigma_c`.
    fn fresh_with(t_c: f64, sigma_c: f64, extra: u32) -> Reading {
        Reading::Fresh(TemperatureEstimate {
            flags: flags::VALID | extra,
            t_magnet_filtered_c: t_c,
            uncertainty_c: sigma_c,
            ..Default::default()
        })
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

    #[test]
    fn default_config_needs_thresholds_and_has_the_documented_defaults() {
        let d = ProtectionConfig::default();
        assert_eq!(d.uncertainty_margin_sigmas, 2.0);
        assert_eq!(d.max_uncertainty_c, 5.0);
        assert_eq!(d.fail_safe, FailSafeAction::Trip);
        assert!(matches!(
            Protection::new(d),
            Err(ConfigError::NotFinite {
                field: "warn_c",
                ..
            })
        ));
        let c = ProtectionConfig {
            warn_c: 100.0,
            derate_c: 120.0,
            trip_c: 140.0,
            ..Default::default()
        };
        assert!(Protection::new(c).is_ok());
    }

    #[test]
    fn uncertainty_config_errors_name_the_field() {
        for (margin, limit, field) in [
            (-0.1, 5.0, "uncertainty_margin_sigmas"),
            (f64::NAN, 5.0, "uncertainty_margin_sigmas"),
            (f64::INFINITY, 5.0, "uncertainty_margin_sigmas"),
            (2.0, 0.0, "max_uncertainty_c"),
            (2.0, -1.0, "max_uncertainty_c"),
            (2.0, f64::INFINITY, "max_uncertainty_c"),
        ] {
            let c = ProtectionConfig {
                uncertainty_margin_sigmas: margin,
                max_uncertainty_c: limit,
                ..cfg(FailSafeAction::Trip)
            };
            let msg = Protection::new(c).unwrap_err().to_string();
            assert!(msg.contains(field), "{margin} {limit}: {msg}");
        }
        let c = ProtectionConfig {
            uncertainty_margin_sigmas: 0.0,
            ..cfg(FailSafeAction::Trip)
        };
        assert!(Protection::new(c).is_ok(), "margin 0 is allowed");
    }

    #[test]
    fn thresholds_see_the_estimate_plus_the_margin() {
        // Default margin: 2 sigmas. 96 + 2·2 = 100 reaches warn_c.
        let mut p = Protection::new(cfg(FailSafeAction::Trip)).unwrap();
        let d = p.update_at(&fresh_with(95.9, 2.0, 0), 0);
        assert_eq!(d.level, ProtectionLevel::Normal);
        assert_eq!(d.t_c, Some(95.9));
        assert_eq!(d.uncertainty_c, Some(2.0));
        assert!((d.t_upper_c.unwrap() - 99.9).abs() < 1e-9);
        let d = p.update_at(&fresh_with(96.0, 2.0, 0), 0);
        assert_eq!(d.level, ProtectionLevel::Warn);
        assert_eq!(
            d.transition.unwrap().reason,
            Reason::Rising {
                t_c: 100.0,
                threshold_c: 100.0
            }
        );
        // Derate factor from the bound too: 126 + 2·2 = 130, half way 120..140.
        let d = p.update_at(&fresh_with(126.0, 2.0, 0), 0);
        assert_eq!(d.level, ProtectionLevel::Derate);
        assert!((d.derate_factor - 0.6).abs() < 1e-12, "{}", d.derate_factor);
        // Same estimate, larger uncertainty: lower factor; beyond the limit: fail-safe.
        let d = p.update_at(&fresh_with(126.0, 4.0, 0), 0);
        assert!(
            (d.derate_factor - 0.44).abs() < 1e-12,
            "{}",
            d.derate_factor
        );
        let d = p.update_at(&fresh_with(136.0, 2.0, 0), 0);
        assert_eq!(d.level, ProtectionLevel::Trip);

        // Margin 0: the estimate alone, as before the margin existed.
        let c = ProtectionConfig {
            uncertainty_margin_sigmas: 0.0,
            ..cfg(FailSafeAction::Trip)
        };
        let mut p = Protection::new(c).unwrap();
        let d = p.update_at(&fresh_with(99.9, 4.9, 0), 0);
        assert_eq!(d.level, ProtectionLevel::Normal);
        assert_eq!(d.t_upper_c, Some(99.9));
        assert_eq!(
            p.update_at(&fresh_with(100.0, 4.9, 0), 0).level,
            ProtectionLevel::Warn
        );
    }

    #[test]
    fn hysteresis_works_on_the_bound() {
        // hysteresis 5: Warn (100) is left only when estimate + 2σ < 95.
        let mut p = Protection::new(cfg(FailSafeAction::Trip)).unwrap();
        assert_eq!(
            p.update_at(&fresh_with(97.0, 1.5, 0), 0).level,
            ProtectionLevel::Warn
        );
        // The estimate falls below 95, but with its margin it is not below 95: stays.
        for (t, s) in [(94.0, 1.0), (93.0, 1.0), (91.0, 2.0), (93.5, 0.75)] {
            let d = p.update_at(&fresh_with(t, s, 0), 0);
            assert_eq!(d.level, ProtectionLevel::Warn, "t={t} sigma={s}");
            assert_eq!(d.transition, None);
        }
        let d = p.update_at(&fresh_with(92.9, 1.0, 0), 0);
        assert_eq!(d.level, ProtectionLevel::Normal);
        assert_eq!(
            d.transition.unwrap().reason,
            Reason::Falling {
                t_c: 94.9,
                threshold_c: 95.0
            }
        );
        // A bound wobbling by less than the hysteresis around the warn threshold, with
        // estimate and sigma both moving (97 ± 1 + 2·(1 ± 0.3): 97.4..100.6), rises to
        // Warn once and never falls back.
        let mut p = Protection::new(cfg(FailSafeAction::Trip)).unwrap();
        let levels: Vec<ProtectionLevel> = (0..200)
            .map(|k| {
                let t = 97.0 + ((k as f64) * 0.7).sin();
                let s = 1.0 + 0.3 * ((k as f64) * 1.3).cos();
                p.update_at(&fresh_with(t, s, 0), 0).level
            })
            .collect();
        assert!(levels.contains(&ProtectionLevel::Warn));
        assert!(
            !levels.windows(2).any(|w| w[1] < w[0]),
            "level fell back: {levels:?}"
        );
    }

    #[test]
    fn uncertainty_above_the_limit_fails_safe_with_its_reason() {
        let mut p = Protection::new(cfg(FailSafeAction::Derate(0.5))).unwrap();
        assert_eq!(
            p.update_at(&fresh_with(50.0, 5.0, 0), 0).level,
            ProtectionLevel::Normal,
            "at the limit is still usable"
        );
        let d = p.update_at(&fresh_with(50.0, 5.01, flags::PREDICTED), 0);
        assert_eq!(d.level, ProtectionLevel::FailSafe);
        assert_eq!(d.derate_factor, 0.5);
        assert_eq!(d.t_c, None);
        assert_eq!(d.t_upper_c, None);
        assert_eq!(
            d.transition.unwrap().reason,
            Reason::UncertaintyTooLarge {
                uncertainty_c: 5.01,
                limit_c: 5.0
            }
        );
        assert_eq!(
            d.transition.unwrap().reason.to_string(),
            "UncertaintyTooLarge uncertainty_c=5.01 limit_c=5.00"
        );
        // Uncertainty that is not a number >= 0 is never trusted (a negative one would
        // even lower the bound).
        for s in [f64::NAN, f64::INFINITY, -1.0] {
            let mut p = Protection::new(cfg(FailSafeAction::Trip)).unwrap();
            p.update_at(&fresh(50.0), 0);
            let d = p.update_at(&fresh_with(50.0, s, 0), 0);
            assert_eq!(d.level, ProtectionLevel::FailSafe, "sigma={s}");
            assert!(matches!(
                d.transition.unwrap().reason,
                Reason::UncertaintyTooLarge { .. }
            ));
        }
        // A tighter limit than the estimator's.
        let c = ProtectionConfig {
            max_uncertainty_c: 2.0,
            ..cfg(FailSafeAction::Trip)
        };
        let mut p = Protection::new(c).unwrap();
        assert_eq!(
            p.update_at(&fresh_with(50.0, 2.5, 0), 0).level,
            ProtectionLevel::FailSafe
        );
        let d = p.update_at(&fresh_with(50.0, 1.5, 0), 0);
        assert_eq!(d.level, ProtectionLevel::Normal);
        assert_eq!(
            d.transition.unwrap().reason,
            Reason::Recovered { t_c: 53.0 }
        );
    }

    #[test]
    fn valid_transient_low_speed_predicted_readings_do_not_fail_safe() {
        use crate::reading::Reading as R;
        // Through reading.rs's classification, as the client produces them.
        let max_age = Duration::from_millis(100);
        let mut p = Protection::new(cfg(FailSafeAction::Trip)).unwrap();
        p.update_at(&fresh(60.0), 0);
        for extra in [
            flags::TRANSIENT,
            flags::PREDICTED,
            flags::LOW_SPEED,
            flags::TRANSIENT | flags::PREDICTED,
            flags::LOW_SPEED | flags::PREDICTED,
            flags::OUT_OF_RANGE | flags::PREDICTED,
        ] {
            let e = TemperatureEstimate {
                flags: flags::VALID | extra,
                t_magnet_filtered_c: 60.0,
                uncertainty_c: 3.0,
                sample_timestamp_ns: 1000 * MS,
                publish_timestamp_ns: 1000 * MS,
                ..Default::default()
            };
            let r = R::classify(Some(&e), 1050 * MS, max_age, true);
            assert!(r.is_fresh(), "{extra:#x}: {r:?}");
            let d = p.update_at(&r, 0);
            assert_eq!(d.level, ProtectionLevel::Normal, "{extra:#x}");
            assert_eq!(d.derate_factor, 1.0);
            assert_eq!(d.transition, None, "{extra:#x}");
            assert_eq!(d.t_upper_c, Some(66.0));
        }
    }

    #[test]
    fn valid_with_bad_input_or_stale_input_still_fails_safe() {
        for bad in [flags::BAD_INPUT, flags::STALE_INPUT, flags::OUT_OF_ORDER] {
            let mut p = Protection::new(cfg(FailSafeAction::Trip)).unwrap();
            p.update_at(&fresh(60.0), 0);
            let d = p.update_at(&fresh_with(60.0, 1.0, bad), 0);
            assert_eq!(d.level, ProtectionLevel::FailSafe, "{bad:#x}");
            assert_eq!(
                d.transition.unwrap().reason,
                Reason::Invalid {
                    flags: flags::VALID | bad
                }
            );
        }
        // BAD_INPUT without VALID, as the daemon publishes it.
        let mut p = Protection::new(cfg(FailSafeAction::Trip)).unwrap();
        p.update_at(&fresh(60.0), 0);
        let r = Reading::Invalid(TemperatureEstimate {
            flags: flags::BAD_INPUT,
            t_magnet_filtered_c: 60.0,
            ..Default::default()
        });
        assert_eq!(p.update_at(&r, 0).level, ProtectionLevel::FailSafe);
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
                ..ProtectionConfig::default()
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
        fn more_uncertainty_never_gives_a_larger_factor(
            cfg in arb_config(),
            history in prop::collection::vec(-100.0..300.0f64, 0..20),
            t in -100.0..300.0f64,
            a in 0.0..5.0f64,
            b in 0.0..5.0f64,
        ) {
            let (lo, hi) = if a <= b { (a, b) } else { (b, a) };
            let mut p = Protection::new(cfg).unwrap();
            run(&mut p, &history);
            let dl = p.clone().update_at(&fresh_with(t, lo, 0), 0);
            let dh = p.clone().update_at(&fresh_with(t, hi, 0), 0);
            prop_assert!(dl.derate_factor >= dh.derate_factor);
            prop_assert!(dl.level <= dh.level);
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
