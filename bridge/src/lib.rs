//! `pmtemp-bridge`: a cabinet's magnet temperatures, levels and alarms on a plant's Zenoh
//! network.
//!
//! The only pmtemp crate that depends on Zenoh: the daemon, the producer and the client
//! library build and test without it. Inside the cabinet the bridge is an observer of the
//! daemon's iceoryx2 services (its own subscriber slots, never a protection client's);
//! outside it publishes under `pmtemp/<site>/<cabinet>/drive-<n>/{estimate,status,alarm}`
//! (JSON, [`messages`]) and answers queries for the last value of each key.
//!
//! * `config`: `bridge.toml`.
//! * `feed`: reading the observer services.
//! * `bridge`: the loop, decimation, alarms and their replay after an outage.
//! * `watch`: the plant view (`pmtemp-bridge watch --zenoh ENDPOINT`).
//! * `rt`: SCHED_FIFO for the alarm path.
//! * `zconf`: Zenoh session configurations.

pub mod bridge;
pub mod config;
pub mod feed;
pub mod messages;
pub mod rt;
pub mod watch;
pub mod zconf;
