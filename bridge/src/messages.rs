//! What the bridge puts on Zenoh, as JSON (encoding `application/json`).
//!
//! JSON, not bincode: plant monitoring (historians, dashboards, Python, Node-RED, `z_sub`)
//! reads it without pmtemp's types, and at 10 Hz per drive its size and encoding cost do
//! not matter. Fields are added, never renamed; `v` is the message version.
//!
//! Timestamps: `*_mono_ns` are `CLOCK_MONOTONIC` of the cabinet's host (the daemon's own
//! stamps), comparable only on that host; `bridge_unix_ms` is the bridge's wall clock,
//! for ages across hosts (as good as their clock synchronisation).

use serde::{Deserialize, Serialize};

pub const MESSAGE_VERSION: u32 = 1;

/// `pmtemp/<site>/<cabinet>/drive-<n>/estimate`, decimated (newest wins).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EstimateMsg {
    pub v: u32,
    pub site: String,
    pub cabinet: String,
    pub drive: u32,
    /// Filtered magnet temperature, °C (the value protection uses).
    pub t_magnet_c: f64,
    /// One sigma, °C.
    pub uncertainty_c: f64,
    pub flags: u32,
    /// `flags` as names, e.g. `VALID|PREDICTED`.
    pub flag_names: String,
    /// The level the bridge judges with the cabinet's thresholds (`[protection]`).
    pub level: String,
    pub derate_factor: f64,
    /// The estimate's sequence (restarts with the daemon).
    pub sequence: u64,
    pub sample_mono_ns: u64,
    pub daemon_publish_mono_ns: u64,
    pub bridge_unix_ms: u64,
}

/// `pmtemp/<site>/<cabinet>/drive-<n>/status`, decimated (newest wins).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StatusMsg {
    pub v: u32,
    pub site: String,
    pub cabinet: String,
    pub drive: u32,
    /// `Waiting`, `Running`, `Stale`, `Fault`, or `Absent` (no daemon reachable).
    pub state: String,
    pub samples_in: u64,
    pub samples_lost: u64,
    pub samples_invalid: u64,
    pub samples_late: u64,
    pub estimates_out: u64,
    /// `None`: no sample yet.
    pub last_sample_age_ms: Option<f64>,
    pub last_error: String,
    pub daemon_publish_mono_ns: u64,
    pub bridge_unix_ms: u64,
}

/// `pmtemp/<site>/<cabinet>/drive-<n>/alarm`: every change of protection level (with its
/// reason: rising, falling, stale, invalid, uncertainty too large, no estimator,
/// recovered) and of the daemon's drive state, at once.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AlarmMsg {
    pub v: u32,
    pub site: String,
    pub cabinet: String,
    pub drive: u32,
    /// Identifies one run of the bridge (its start, Unix ns): `seq` restarts with it.
    pub bridge_run: u64,
    /// 1, 2, 3, … per drive and bridge run, without gaps: a subscriber sees a lost alarm as
    /// a gap, and a replayed one (after an outage) as a number it already has.
    pub seq: u64,
    /// `level` (protection level) or `state` (the daemon's drive state).
    pub kind: String,
    pub from: String,
    pub to: String,
    /// Machine-parsable reason, e.g. `Rising threshold_c=130.00`, `Invalid
    /// flags=STALE_INPUT`, `state`.
    pub reason: String,
    pub t_magnet_c: Option<f64>,
    pub uncertainty_c: Option<f64>,
    pub t_upper_c: Option<f64>,
    pub flags: u32,
    /// Daemon's publish stamp of the estimate or status that raised it (0 when none,
    /// e.g. no estimator): alarm latency = subscriber's `CLOCK_MONOTONIC` − this, on the
    /// cabinet's host.
    pub source_mono_ns: u64,
    /// The bridge's `CLOCK_MONOTONIC` when it raised the alarm (0 from a bridge before
    /// this field): `raised_mono_ns − source_mono_ns` is the part of the latency spent
    /// before the bridge saw the estimate, the rest is the put and the network.
    #[serde(default)]
    pub raised_mono_ns: u64,
    pub raised_unix_ms: u64,
    /// Sent again after a network outage (deduplicate by `bridge_run`, `drive`, `seq`).
    pub replayed: bool,
}

pub fn unix_ms_now() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| u64::try_from(d.as_millis()).unwrap_or(u64::MAX))
}
