//! Message layouts shared by every pmtemp process.
//!
//! These types cross process boundaries through iceoryx2 shared memory without being
//! copied or serialised, so they are `#[repr(C)]`, contain no pointers, and carry a
//! layout version in their iceoryx2 type name. A process built with a different layout
//! sees a different type name and iceoryx2 refuses to connect it (instead of letting it
//! read garbage). Change a field, and you must bump [`LAYOUT_VERSION`].
//!
//! Units are in the field names: `_a` ampere, `_v` volt, `_rad_s` radian per second
//! (electrical), `_rad` radian (electrical), `_c` degree Celsius, `_ns` nanoseconds on
//! `CLOCK_MONOTONIC`. dq quantities are power-invariant, as in the paper.
//!
//! This crate holds layouts only: no maths, no I/O. [`board`] adds the layout of the
//! consumer-group board and the seqlock that reads and writes its cells, the one place
//! that needs `unsafe` (a value copied in and out as words). [`wake`] says how long an
//! event-driven wait on these services may block (iceoryx2 0.10 can lose a wake-up).

#![deny(unsafe_code)]

#[allow(unsafe_code)]
pub mod board;
pub mod wake;

use iceoryx2::prelude::ZeroCopySend;
use serde::{Deserialize, Serialize};

/// Bumped whenever any layout in this crate changes, or the shape of a service's payload
/// (2: `estimates` carries slices of [`TemperatureEstimate`]); part of every iceoryx2 type
/// name.
pub const LAYOUT_VERSION: u32 = 2;

/// Number of spare auxiliary channels in [`InverterSample`]. The daemon maps them to
/// named recording channels through its configuration.
pub const AUX_CHANNELS: usize = 4;

/// Largest number of voltage-error tables (calibration temperatures) an estimate reports.
pub const MAX_TABLES: usize = 4;

/// Validity bits of the optional channels of [`InverterSample::valid_mask`].
pub mod channel {
    /// `t_magnet_c` holds a thermocouple reading (bench only; never used to estimate).
    pub const MAGNET: u32 = 1 << 0;
    /// `t_winding_c` is valid.
    pub const WINDING: u32 = 1 << 1;
    /// `t_coolant_c` is valid.
    pub const COOLANT: u32 = 1 << 2;
    /// `id_ref_a` and `iq_ref_a` are valid (otherwise use the measured currents).
    pub const CURRENT_REF: u32 = 1 << 3;
    /// `theta_e_rad` is valid.
    pub const THETA: u32 = 1 << 4;
    /// `vdc_v` is valid.
    pub const VDC: u32 = 1 << 5;
    /// First auxiliary channel; channel `k` is `AUX0 << k`.
    pub const AUX0: u32 = 1 << 8;

    /// Validity bit of auxiliary channel `k` (`k < AUX_CHANNELS`).
    pub const fn aux(k: usize) -> u32 {
        AUX0 << k
    }
}

/// One inverter state sample, published by the producer at the control rate.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize, ZeroCopySend)]
#[type_name("pmtemp::InverterSample.v2")]
pub struct InverterSample {
    pub drive_id: u32,
    /// Bit set of [`channel`] flags saying which optional channels hold data.
    pub valid_mask: u32,
    /// Increments by one per sample of a drive; a gap means lost samples.
    pub sequence: u64,
    /// When the sample was taken, `CLOCK_MONOTONIC`.
    pub timestamp_ns: u64,
    pub id_a: f64,
    pub iq_a: f64,
    pub id_ref_a: f64,
    pub iq_ref_a: f64,
    pub vd_ref_v: f64,
    pub vq_ref_v: f64,
    pub omega_e_rad_s: f64,
    pub theta_e_rad: f64,
    pub vdc_v: f64,
    pub t_magnet_c: f64,
    pub t_winding_c: f64,
    pub t_coolant_c: f64,
    pub aux: [f64; AUX_CHANNELS],
}

impl InverterSample {
    /// True when every bit of `channels` is set in `valid_mask`.
    pub fn has(&self, channels: u32) -> bool {
        self.valid_mask & channels == channels
    }
}

/// Why an estimate is or is not valid. Several bits may be set at once.
pub mod flags {
    /// The estimate may be used as a magnet temperature.
    pub const VALID: u32 = 1 << 0;
    /// |ωe| below the configured minimum: eq. (3) divides by ωe and is ill-conditioned.
    pub const LOW_SPEED: u32 = 1 << 1;
    /// Currents or speed changing faster than the steady-state assumption allows.
    pub const TRANSIENT: u32 = 1 << 2;
    /// The operating point lies outside the calibrated (speed, id, iq) range.
    pub const OUT_OF_RANGE: u32 = 1 << 3;
    /// The sample held NaN, infinities or physically implausible values.
    pub const BAD_INPUT: u32 = 1 << 4;
    /// No fresh sample within the staleness timeout; the value is the last one held.
    pub const STALE_INPUT: u32 = 1 << 5;
    /// The output filter has not yet seen enough valid samples to settle.
    pub const SETTLING: u32 = 1 << 6;
    /// The sample's timestamp went backwards or its sequence repeated.
    pub const OUT_OF_ORDER: u32 = 1 << 7;
    /// The thermal model carried the estimate: no voltage-model measurement entered it
    /// recently (standstill, low speed, a transient, a gap). The value is a prediction
    /// whose `uncertainty_c` grows with the time since the last measurement; it may be
    /// `VALID` while that uncertainty stays within the estimator's limit.
    pub const PREDICTED: u32 = 1 << 8;
    /// The voltage model's latest measurements disagree with the estimate by more than
    /// three sigma (a jump across a gap, a remapped signal, tables that do not fit the
    /// motor). Never set together with `VALID`. A disagreement that lasts re-seeds the
    /// fusion filter from the measurements; the bit clears once they agree again.
    pub const INCONSISTENT: u32 = 1 << 9;

    /// Every flag bit with its name, in bit order.
    pub const FLAG_NAMES: [(u32, &str); 10] = [
        (VALID, "VALID"),
        (LOW_SPEED, "LOW_SPEED"),
        (TRANSIENT, "TRANSIENT"),
        (OUT_OF_RANGE, "OUT_OF_RANGE"),
        (BAD_INPUT, "BAD_INPUT"),
        (STALE_INPUT, "STALE_INPUT"),
        (SETTLING, "SETTLING"),
        (OUT_OF_ORDER, "OUT_OF_ORDER"),
        (PREDICTED, "PREDICTED"),
        (INCONSISTENT, "INCONSISTENT"),
    ];

    /// Displays a flag set as `NAME|NAME`, `none` when empty, and unknown bits as hex
    /// (`VALID|0x1000`), without allocating, so protection code can log it on its hot path.
    #[derive(Debug, Clone, Copy, PartialEq, Eq)]
    pub struct FlagNames(pub u32);

    impl core::fmt::Display for FlagNames {
        fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
            if self.0 == 0 {
                return f.write_str("none");
            }
            let mut known = 0u32;
            let mut first = true;
            for (bit, name) in FLAG_NAMES {
                known |= bit;
                if self.0 & bit != 0 {
                    if !first {
                        f.write_str("|")?;
                    }
                    f.write_str(name)?;
                    first = false;
                }
            }
            let unknown = self.0 & !known;
            if unknown != 0 {
                if !first {
                    f.write_str("|")?;
                }
                write!(f, "{unknown:#x}")?;
            }
            Ok(())
        }
    }
}

/// How the estimator combined its voltage-error tables.
#[repr(u8)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub enum SelectionMode {
    /// Paper, Fig. 6: the table whose estimate lies closest to its own calibration
    /// temperature wins.
    #[default]
    Nearest = 0,
    /// Weighted by distance to each calibration temperature; continuous, so the output
    /// cannot jump when the nearest table changes.
    Blend = 1,
}

/// One magnet temperature estimate, published by the estimator daemon.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize, ZeroCopySend)]
#[type_name("pmtemp::TemperatureEstimate.v2")]
pub struct TemperatureEstimate {
    pub drive_id: u32,
    /// Bit set of [`flags`].
    pub flags: u32,
    /// Increments by one per published estimate of a drive.
    pub sequence: u64,
    pub sample_sequence: u64,
    pub sample_timestamp_ns: u64,
    pub publish_timestamp_ns: u64,
    /// Low-pass filtered estimate: what protection should use.
    pub t_magnet_filtered_c: f64,
    /// Eq. (3) on this sample alone, after table selection.
    pub t_magnet_raw_c: f64,
    /// Eq. (3) with each table; only the first `table_count` entries are meaningful.
    pub t_magnet_per_table_c: [f64; MAX_TABLES],
    /// One-sigma uncertainty of the filtered estimate, from the sensitivity of eq. (3)
    /// at this operating point (paper, Table 1).
    pub uncertainty_c: f64,
    pub table_count: u8,
    /// Index of the table that decided the output (nearest, or heaviest in blend mode).
    pub table_in_use: u8,
    /// A [`SelectionMode`] as `u8`.
    pub selection_mode: u8,
    /// Index of the parameter set (operating condition and current region) used.
    pub parameter_set: u8,
    pub _reserved: [u8; 4],
}

impl TemperatureEstimate {
    pub fn is_valid(&self) -> bool {
        self.flags & flags::VALID != 0
    }
}

/// State of a drive as seen by the daemon.
#[repr(u8)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub enum DriveState {
    /// No sample received yet.
    #[default]
    Waiting = 0,
    /// Samples arriving within the staleness timeout.
    Running = 1,
    /// No sample within the staleness timeout.
    Stale = 2,
    /// Samples of more than one producer interleave on this drive's sample service: the
    /// stream is a mix of two drives' data, so nothing is estimated from it (estimates
    /// hold the last value, flagged `OUT_OF_ORDER`, never `VALID`) and `last_error` names
    /// the producers. Ends once one producer alone has published for a staleness timeout.
    Fault = 3,
}

/// Length of [`DriveStatus::last_error`], in bytes (UTF-8, NUL padded).
pub const STATUS_TEXT_LEN: usize = 96;

/// Low-rate health report of one drive, published by the daemon.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, ZeroCopySend)]
#[type_name("pmtemp::DriveStatus.v2")]
pub struct DriveStatus {
    pub drive_id: u32,
    /// A [`DriveState`] as `u8`.
    pub state: u8,
    pub table_in_use: u8,
    pub _reserved: [u8; 2],
    pub publish_timestamp_ns: u64,
    pub uptime_ns: u64,
    pub samples_in: u64,
    /// Samples missing according to sequence numbers.
    pub samples_lost: u64,
    pub samples_invalid: u64,
    /// Samples older than the staleness timeout on arrival.
    pub samples_late: u64,
    pub estimates_out: u64,
    /// Time since the last sample; `u64::MAX` before the first one.
    pub last_sample_age_ns: u64,
    #[serde(with = "text_bytes")]
    pub last_error: [u8; STATUS_TEXT_LEN],
}

impl Default for DriveStatus {
    fn default() -> Self {
        Self {
            drive_id: 0,
            state: DriveState::Waiting as u8,
            table_in_use: 0,
            _reserved: [0; 2],
            publish_timestamp_ns: 0,
            uptime_ns: 0,
            samples_in: 0,
            samples_lost: 0,
            samples_invalid: 0,
            samples_late: 0,
            estimates_out: 0,
            last_sample_age_ns: u64::MAX,
            last_error: [0; STATUS_TEXT_LEN],
        }
    }
}

impl DriveStatus {
    /// Stores `text`, cut at a character boundary to fit.
    pub fn set_last_error(&mut self, text: &str) {
        self.last_error = [0; STATUS_TEXT_LEN];
        let mut end = text.len().min(STATUS_TEXT_LEN);
        while !text.is_char_boundary(end) {
            end -= 1;
        }
        self.last_error[..end].copy_from_slice(&text.as_bytes()[..end]);
    }

    pub fn last_error(&self) -> &str {
        let end = self
            .last_error
            .iter()
            .position(|&b| b == 0)
            .unwrap_or(STATUS_TEXT_LEN);
        std::str::from_utf8(&self.last_error[..end]).unwrap_or("<invalid utf-8>")
    }

    pub fn drive_state(&self) -> DriveState {
        match self.state {
            1 => DriveState::Running,
            2 => DriveState::Stale,
            3 => DriveState::Fault,
            _ => DriveState::Waiting,
        }
    }
}

mod text_bytes {
    use super::STATUS_TEXT_LEN;
    use serde::{Deserialize, Deserializer, Serializer};

    pub fn serialize<S: Serializer>(
        bytes: &[u8; STATUS_TEXT_LEN],
        s: S,
    ) -> Result<S::Ok, S::Error> {
        s.serialize_bytes(bytes)
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<[u8; STATUS_TEXT_LEN], D::Error> {
        let v: Vec<u8> = Deserialize::deserialize(d)?;
        let mut out = [0; STATUS_TEXT_LEN];
        let n = v.len().min(STATUS_TEXT_LEN);
        out[..n].copy_from_slice(&v[..n]);
        Ok(out)
    }
}

// The layouts are part of the wire contract: a change here must come with a new
// LAYOUT_VERSION and new type names.
const _: () = {
    use core::mem::{align_of, size_of};
    assert!(size_of::<InverterSample>() == 152);
    assert!(align_of::<InverterSample>() == 8);
    assert!(size_of::<TemperatureEstimate>() == 104);
    assert!(align_of::<TemperatureEstimate>() == 8);
    assert!(size_of::<DriveStatus>() == 168);
    assert!(align_of::<DriveStatus>() == 8);
    assert!(
        AUX_CHANNELS <= 8,
        "validity bits 8..16 hold the auxiliary channels"
    );
};

/// The payload type of a pmtemp publish-subscribe service, for code that reads several
/// of them alike (`pmtemp watch`, bridges): a status travels alone, estimates as slices
/// of up to [`qos::ESTIMATE_SLICE_MAX`], oldest first.
pub trait ServicePayload:
    core::fmt::Debug + ZeroCopySend + iceoryx2::prelude::IceoryxSend + 'static
{
    /// One message.
    type Message: Copy;
    /// Receives everything waiting on `subscriber`: the newest message, if any arrived.
    fn drain_newest(
        subscriber: &PubSubSubscriber<Self>,
    ) -> Result<Option<Self::Message>, ReceiveError>;
    /// Opens the service `builder` describes (iceoryx2 has one `open` for sized payloads
    /// and another for slices).
    fn open(builder: PubSubBuilder<Self>) -> Result<PubSubFactory<Self>, PubSubOpenError>;
}

/// Builder of a pmtemp publish-subscribe service carrying `P`.
pub type PubSubBuilder<P> =
    iceoryx2::service::builder::publish_subscribe::Builder<P, (), iceoryx2::service::ipc::Service>;
/// An opened pmtemp publish-subscribe service carrying `P`.
pub type PubSubFactory<P> = iceoryx2::service::port_factory::publish_subscribe::PortFactory<
    iceoryx2::service::ipc::Service,
    P,
    (),
>;
/// A subscriber of a pmtemp publish-subscribe service carrying `P`.
pub type PubSubSubscriber<P> =
    iceoryx2::port::subscriber::Subscriber<iceoryx2::service::ipc::Service, P, ()>;
pub use iceoryx2::port::ReceiveError;
pub use iceoryx2::service::builder::publish_subscribe::PublishSubscribeOpenError as PubSubOpenError;

impl ServicePayload for DriveStatus {
    type Message = DriveStatus;
    fn drain_newest(subscriber: &PubSubSubscriber<Self>) -> Result<Option<Self>, ReceiveError> {
        let mut newest = None;
        while let Some(s) = subscriber.receive()? {
            newest = Some(*s.payload());
        }
        Ok(newest)
    }
    fn open(builder: PubSubBuilder<Self>) -> Result<PubSubFactory<Self>, PubSubOpenError> {
        builder.open()
    }
}

impl ServicePayload for [TemperatureEstimate] {
    type Message = TemperatureEstimate;
    fn drain_newest(
        subscriber: &PubSubSubscriber<Self>,
    ) -> Result<Option<TemperatureEstimate>, ReceiveError> {
        let mut newest = None;
        while let Some(s) = subscriber.receive()? {
            newest = s.payload().last().copied().or(newest);
        }
        Ok(newest)
    }
    fn open(builder: PubSubBuilder<Self>) -> Result<PubSubFactory<Self>, PubSubOpenError> {
        builder.open()
    }
}

/// iceoryx2 service names of one drive.
///
/// `namespace` separates installations (and parallel test runs) on one machine; the
/// default is `pmtemp`. Names look like `pmtemp/drive-0/samples`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ServiceNames {
    pub samples: String,
    pub estimates: String,
    pub status: String,
    /// Event service the daemon notifies on each estimate, for event-driven clients.
    pub estimate_events: String,
    /// Event service the producer notifies on each sample, for event-driven daemons.
    pub sample_events: String,
    /// The same estimates for observers (`pmtemp watch`, bridges, recorders), on a service
    /// with a subscriber limit of its own ([`qos::OBSERVER_MAX_SUBSCRIBERS`] by default), so
    /// that an observer never takes a protection client's slot on `estimates`.
    pub observer_estimates: String,
    /// The same status for observers (see `observer_estimates`).
    pub observer_status: String,
}

/// Namespace used when none is configured.
pub const DEFAULT_NAMESPACE: &str = "pmtemp";

impl ServiceNames {
    pub fn new(namespace: &str, drive_id: u32) -> Self {
        let base = format!("{namespace}/drive-{drive_id}");
        Self {
            samples: format!("{base}/samples"),
            estimates: format!("{base}/estimates"),
            status: format!("{base}/status"),
            estimate_events: format!("{base}/estimates/events"),
            sample_events: format!("{base}/samples/events"),
            observer_estimates: format!("{base}/observers/estimates"),
            observer_status: format!("{base}/observers/status"),
        }
    }
}

/// iceoryx2 service settings. Every process that opens a pmtemp service must use these,
/// because iceoryx2 refuses to open a service whose settings do not match its creator's.
/// Daemon, producer, client and tools all read them from here.
pub mod qos {
    /// Samples: one producer per drive, the daemon and a few observers. One publisher
    /// only, so that iceoryx2 itself refuses a second producer on the same drive (its
    /// samples would interleave with the first one's: two motors' data in one estimate);
    /// the daemon still detects interleaved publishers on a service someone else created
    /// with more.
    pub const SAMPLE_MAX_PUBLISHERS: usize = 1;
    pub const SAMPLE_MAX_SUBSCRIBERS: usize = 8;
    /// Samples the daemon may fall behind by before the producer's oldest one is
    /// overwritten (counted as lost): 410 ms at 20 kHz, because a shared 2-core virtual
    /// machine stalls even SCHED_FIFO processes for 50-170 ms. Costs about 10 MB of
    /// shared memory per drive (the publisher preallocates every subscriber's buffer).
    pub const SAMPLE_BUFFER: usize = 8192;
    /// Estimates and status: one daemon, many protection clients. Observers (`pmtemp
    /// watch`, bridges) have services of their own ([`OBSERVER_MAX_SUBSCRIBERS`]).
    pub const ESTIMATE_MAX_PUBLISHERS: usize = 2;
    /// Protection clients per drive by default (the daemon's `[limits] clients`): the
    /// subscriber slots of `estimates` and `status`, the listener slots of
    /// `estimates/events`. A client beyond them is refused at once
    /// (`ClientError::PortLimit`, C `PMTEMP_ERR_PORT_LIMIT`).
    pub const ESTIMATE_MAX_SUBSCRIBERS: usize = 16;
    /// Observers per drive by default (the daemon's `[limits] observers`): subscriber
    /// slots of `observers/estimates` and `observers/status`.
    pub const OBSERVER_MAX_SUBSCRIBERS: usize = 4;
    /// Largest `[limits] clients` and `[limits] observers` the daemon accepts: every slot
    /// preallocates its share of the publisher's pool (about 0.4 MB per estimates slot).
    pub const MAX_CLIENTS_LIMIT: usize = 64;
    pub const MAX_OBSERVERS_LIMIT: usize = 16;
    /// Slices of estimates (see [`ESTIMATE_SLICE_MAX`]) a subscriber that wants every
    /// estimate (a recorder, `pmtemp loadtest`) may fall behind by: at least 205 ms at
    /// 20 kHz (one estimate per slice, event-driven), for the same stalls as
    /// [`SAMPLE_BUFFER`]. Protection clients ask for a buffer of a few (they want the
    /// newest), so this only sizes the publisher's preallocated pool; shared memory is
    /// only taken for the slots that are used.
    pub const ESTIMATE_BUFFER: usize = 4096;
    /// Most estimates of one drive in one iceoryx2 sample. The daemon publishes what one
    /// wake-up produced for a drive as one slice (split after this many): a loan and send
    /// cost about a third of the daemon's CPU per estimate at 16 drives, and the 250 µs
    /// timer produces 5 estimates per drive per wake-up at 20 kHz. Event-driven, a slice
    /// usually holds one. The newest estimate is a slice's last element.
    pub const ESTIMATE_SLICE_MAX: usize = 8;
    /// A subscriber that connects gets the newest estimate at once.
    pub const ESTIMATE_HISTORY: usize = 1;
    pub const STATUS_BUFFER: usize = 4;
    pub const STATUS_HISTORY: usize = 1;
    /// Event services (sample_events, estimate_events).
    pub const EVENT_MAX_NOTIFIERS: usize = 4;
    pub const EVENT_MAX_LISTENERS: usize = 16;
    pub const EVENT_MAX_NODES: usize = 32;
    pub const MAX_NODES: usize = 32;
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn type_names_carry_the_layout_version() {
        let version = format!(".v{LAYOUT_VERSION}");
        // SAFETY: `type_name` is unsafe only because implementing it wrongly could let
        // two layouts share a name; calling it has no preconditions.
        #[allow(unsafe_code)]
        let names = unsafe {
            [
                <InverterSample as ZeroCopySend>::type_name(),
                <TemperatureEstimate as ZeroCopySend>::type_name(),
                <DriveStatus as ZeroCopySend>::type_name(),
            ]
        };
        for name in names {
            assert!(name.ends_with(&version), "{name} lacks {version}");
        }
    }

    #[test]
    fn service_names_are_per_drive_and_namespace() {
        let a = ServiceNames::new("pmtemp", 0);
        let b = ServiceNames::new("pmtemp", 1);
        let c = ServiceNames::new("test-123", 0);
        assert_eq!(a.samples, "pmtemp/drive-0/samples");
        assert_ne!(a.samples, b.samples);
        assert_ne!(a.estimates, c.estimates);
        assert_eq!(a.observer_estimates, "pmtemp/drive-0/observers/estimates");
        assert_ne!(a.observer_status, a.status);
    }

    #[test]
    fn last_error_is_cut_at_char_boundary() {
        let mut s = DriveStatus::default();
        let long = "é".repeat(100);
        s.set_last_error(&long);
        assert!(s.last_error().len() <= STATUS_TEXT_LEN);
        assert!(s.last_error().chars().all(|c| c == 'é'));
        s.set_last_error("table reload failed");
        assert_eq!(s.last_error(), "table reload failed");
    }
}
