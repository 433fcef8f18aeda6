//! Magnet temperature estimates for protection software.
//!
//! The pmtemp daemon (`pmtemp serve`) publishes a [`TemperatureEstimate`] per drive over
//! iceoryx2 shared memory. This crate subscribes to them and tells the caller, without
//! ever presenting an old or invalid value as a temperature, what it knows:
//!
//! * [`Client`]: `connect(drive, &config)`, `latest()` (never blocks), `wait_next(timeout)`
//!   (event-driven), `status()`. See [`Reading`] for the freshness rules.
//! * [`protection`]: warn / derate / trip thresholds with hysteresis applied to the
//!   estimate plus a margin of its uncertainty, a derating factor, and a fail-safe
//!   action when the reading is not fresh or too uncertain. Pure logic, no IPC.
//! * [`registry`]: `connect` refuses an iceoryx2 registry another user could plant fake
//!   services in ([`ClientError::UnsafeRegistry`]).
//! * [`ffi`]: the same client for C (`include/pmtemp_client.h`, `libpmtemp_client.so`).
//! * [`board`]: [`BoardReader`], the read-only path for protection software that runs
//!   under an account of its own (a member of the daemon's `[consumer_group]`).
//!
//! ```no_run
//! use pmtemp_client::protection::{FailSafeAction, Protection, ProtectionConfig};
//! use pmtemp_client::{Client, ClientConfig};
//! use std::time::Duration;
//!
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! let config = ClientConfig { max_age: Duration::from_millis(50), ..Default::default() };
//! let mut client = Client::connect(0, &config)?;
//! let mut protection = Protection::new(ProtectionConfig {
//!     warn_c: 120.0,
//!     derate_c: 130.0,
//!     trip_c: 150.0,
//!     hysteresis_c: 3.0,
//!     min_derate_factor: 0.2,
//!     fail_safe: FailSafeAction::Derate(0.3),
//!     // judged: estimate + 2 sigma; fail-safe above 5 degC of uncertainty
//!     ..ProtectionConfig::default()
//! })?;
//! loop {
//!     let reading = client.wait_next(Duration::from_millis(20));
//!     let decision = protection.update(&reading);
//!     // apply decision.derate_factor to the torque limit; stop on Trip
//!     if let Some(t) = decision.transition {
//!         eprintln!("{:?} -> {:?}: {}", t.from, t.to, t.reason);
//!     }
//! #   break;
//! }
//! # Ok(())
//! # }
//! ```
//!
//! # Services and settings
//!
//! Per drive `N` in namespace `NS` (default [`pmtemp_shared::DEFAULT_NAMESPACE`]), as
//! named by [`pmtemp_shared::ServiceNames`]:
//!
//! | service | kind | payload |
//! |---|---|---|
//! | `NS/drive-N/estimates` | publish-subscribe | slices of [`TemperatureEstimate`] (one per daemon wake-up, newest last) |
//! | `NS/drive-N/estimates/events` | event, notified after each wake-up's estimates | — |
//! | `NS/drive-N/status` | publish-subscribe | [`pmtemp_shared::DriveStatus`] |
//!
//! The daemon creates them with the settings in [`pmtemp_shared::qos`]; the client only
//! opens them and requires: the payload type names of this build (so a daemon built
//! with another message layout is refused with [`ClientError::Incompatible`]), a history
//! of at least [`pmtemp_shared::qos::ESTIMATE_HISTORY`] (a client that connects gets the
//! newest estimate as soon as the daemon next updates its connections), and safe
//! overflow (a slow client loses its oldest buffered estimates and never blocks the
//! daemon). Its subscriber buffers 4 estimates: only the newest matters.

pub mod board;
pub mod client;
pub mod clock;
pub mod ffi;
pub mod flags;
pub mod protection;
pub mod reading;
pub mod registry;

pub use board::{BoardError, BoardReader};
pub use client::{Client, ClientConfig, ClientError, ClientStats, Incompatibility};
pub use flags::FlagNames;
/// iceoryx2's log level, for [`ClientConfig::iceoryx2_log_level`].
pub use iceoryx2::prelude::LogLevel;
pub use pmtemp_shared::{DriveStatus, TemperatureEstimate};
pub use reading::Reading;
pub use registry::{RegistryProblem, RegistryRefusal};
