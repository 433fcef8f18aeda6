//! The per-drive pipeline of the daemon: sequence tracking, staleness, counters, the
//! estimator and decimation. No IPC here: the runtime feeds samples in and publishes what
//! comes out, so the whole state machine is unit-tested without shared memory.
//!
//! Rules (documented for operators in the example configuration):
//! - Sequence numbers increase by one per sample. A jump forward counts the missing ones as
//!   lost. A repeat or a step backwards is out of order: the sample is not given to the
//!   estimator, and its estimate is the held value flagged `OUT_OF_ORDER`, never `VALID`.
//!   Sequence 0 after a higher one is a restarted producer: counting starts again
//!   (nothing counted as lost); the estimator carries on (the pause rule below).
//! - A sample whose `timestamp_ns` is older than the staleness timeout on arrival counts
//!   as late (it is still estimated; its estimate carries its own timestamp).
//! - Estimates flagged `BAD_INPUT` or `OUT_OF_ORDER` count as invalid samples.
//! - Silence while the daemon itself was frozen (it woke more than half a timeout later
//!   than it asked to: a hypervisor descheduling the machine, a stopped process) does not
//!   count: whatever froze the daemon most likely froze the producer too. The staleness
//!   window restarts when the daemon runs again, so a producer that really died is found
//!   one timeout later.
//! - No sample within the staleness timeout: the drive becomes `Stale`, and an estimate
//!   holding the last value, flagged `STALE_INPUT` and not `VALID`, is published at once
//!   and then once per status period, so that waiting clients wake up and fail safe. With
//!   the first sample afterwards the drive is `Running` again.
//! - A pause (the drive went stale, or the producer restarted) does not reset the
//!   estimator: what it knows of the magnet still holds, and its fusion filter predicts
//!   across the gap through the thermal model, its uncertainty growing with the gap, as
//!   the offline `pmtemp estimate` does across the same gap (timestamps that go backwards
//!   re-anchor its time base). Only a gap longer than `max_pause_prediction_s`
//!   ([`DriveSettings::max_pause_prediction_ns`]; between the sample timestamps, or
//!   between the arrivals where the timestamps went backwards) resets it, and a reload
//!   replaces it only when the drive's tables or estimator settings changed
//!   ([`DrivePipeline::replace`]).
//! - With decimation N, the estimates of samples whose sequence is a multiple of N are
//!   published (so a restarted stream, which begins at 0, keeps the same phase); the
//!   estimator still runs on every sample.
//! - Every sample comes with the identity of the producer that published it (the iceoryx2
//!   publisher id; [`ProducerId::UNKNOWN`] where the transport has none). A new identity
//!   after the current one is a producer restart (or a replacement): sequence tracking
//!   starts again with the new stream, whatever its first sequence number, and the
//!   estimator carries on as after a pause. A sample of the identity that was replaced,
//!   after the new one has started, means two producers publish at once on one drive:
//!   their samples interleave, and an estimate would mix two drives' data. The drive goes
//!   to `Fault`: nothing is estimated, every estimate holds the last value flagged
//!   `OUT_OF_ORDER` and never `VALID`, and `last_error` names both producers. The fault
//!   ends when one producer alone has published for a staleness timeout; the estimator
//!   is reset (samples of two drives reached it) and estimates come from that
//!   producer's samples only. (iceoryx2 already refuses a second sample publisher,
//!   `qos::SAMPLE_MAX_PUBLISHERS`; this catches a samples service that was created by
//!   someone else with more publishers allowed.)

use pmtemp_shared::{DriveState, DriveStatus, InverterSample, TemperatureEstimate, flags};

/// What the pipeline needs from an estimator; `pmtemp_tables::Estimator` in the daemon,
/// a fake in unit tests.
pub trait SampleEstimator {
    /// Estimate for one sample; fills everything but `sequence` and
    /// `publish_timestamp_ns`.
    fn step(&mut self, sample: &InverterSample) -> TemperatureEstimate;
    /// Forget all history (filter state, previous sample).
    fn reset(&mut self);
}

impl SampleEstimator for pmtemp_tables::Estimator {
    fn step(&mut self, sample: &InverterSample) -> TemperatureEstimate {
        pmtemp_tables::Estimator::step(self, sample)
    }

    fn reset(&mut self) {
        pmtemp_tables::Estimator::reset(self)
    }
}

/// Who published a sample: the iceoryx2 publisher id (unique on this machine, new for
/// every producer process and every restart), or the uds hub's serial number of the
/// producer's connection.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct ProducerId(pub u128);

impl ProducerId {
    /// No identity known; every sample is taken to come from the same producer.
    pub const UNKNOWN: ProducerId = ProducerId(0);
}

/// Producers named for logs and status, newest last; a handful is plenty (a restart adds
/// one, a conflict two).
const PRODUCER_NAMES_KEPT: usize = 4;

/// Timing settings of one drive.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DriveSettings {
    /// Publish every Nth estimate (N ≥ 1).
    pub decimation: u32,
    pub staleness_timeout_ns: u64,
    /// Stale estimates are repeated at this period.
    pub status_period_ns: u64,
    /// The longest gap between two samples the estimator predicts across; a longer one
    /// resets it (`max_pause_prediction_s`).
    pub max_pause_prediction_ns: u64,
}

/// Counters reported in `DriveStatus`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Counters {
    pub samples_in: u64,
    pub samples_lost: u64,
    pub samples_invalid: u64,
    pub samples_late: u64,
    pub out_of_order: u64,
    pub estimates_out: u64,
    pub stale_events: u64,
    pub streams: u64,
    /// Times the drive went to `Fault` because two producers' samples interleaved.
    pub producer_conflicts: u64,
}

#[derive(Debug)]
pub struct DrivePipeline<E> {
    drive_id: u32,
    estimator: E,
    settings: DriveSettings,
    state: DriveState,
    counters: Counters,
    last_sequence: Option<u64>,
    /// Arrival time of the newest sample (daemon clock).
    last_arrival_ns: Option<u64>,
    /// Producer timestamp of the newest sample.
    last_sample_timestamp_ns: Option<u64>,
    /// Silence before this (daemon clock) does not count towards staleness: the daemon
    /// was frozen until then.
    watched_since_ns: u64,
    last_estimate: Option<TemperatureEstimate>,
    next_estimate_sequence: u64,
    started_ns: u64,
    last_stale_publish_ns: u64,
    gap_events: u64,
    last_error: String,
    table_label: String,
    /// Whose stream is estimated.
    producer: Option<ProducerId>,
    /// The producer `producer` replaced; its samples afterwards are a conflict.
    replaced_producer: Option<ProducerId>,
    /// In `Fault`: when the publishing producer last changed (daemon clock).
    last_producer_switch_ns: u64,
    producer_names: Vec<(ProducerId, String)>,
    /// What `last_error` says while in `Fault` (a reload's error text must not hide it).
    fault_text: String,
}

impl<E: SampleEstimator> DrivePipeline<E> {
    pub fn new(drive_id: u32, estimator: E, settings: DriveSettings, now_ns: u64) -> Self {
        Self {
            drive_id,
            estimator,
            settings: DriveSettings {
                decimation: settings.decimation.max(1),
                ..settings
            },
            state: DriveState::Waiting,
            counters: Counters::default(),
            last_sequence: None,
            last_arrival_ns: None,
            last_sample_timestamp_ns: None,
            watched_since_ns: 0,
            last_estimate: None,
            next_estimate_sequence: 0,
            started_ns: now_ns,
            last_stale_publish_ns: 0,
            gap_events: 0,
            last_error: String::new(),
            table_label: String::new(),
            producer: None,
            replaced_producer: None,
            last_producer_switch_ns: 0,
            producer_names: Vec::new(),
            fault_text: String::new(),
        }
    }

    /// Whether `id` has a name already (see [`Self::name_producer`]); the runtime looks
    /// a name up only for identities it has not named yet.
    pub fn knows_producer(&self, id: ProducerId) -> bool {
        self.producer_names.iter().any(|(p, _)| *p == id)
    }

    /// Names a producer for logs and status (`pmtemp-produce-0 pid 1234`).
    pub fn name_producer(&mut self, id: ProducerId, name: impl Into<String>) {
        if self.knows_producer(id) {
            return;
        }
        if self.producer_names.len() == PRODUCER_NAMES_KEPT {
            self.producer_names.remove(0);
        }
        self.producer_names.push((id, name.into()));
    }

    fn producer_name(&self, id: ProducerId) -> String {
        self.producer_names
            .iter()
            .find(|(p, _)| *p == id)
            .map_or_else(|| format!("publisher {:x}", id.0), |(_, n)| n.clone())
    }

    /// Follows the producer identity. Returns true when the sample must not be estimated
    /// (the drive is in `Fault`).
    fn track_producer(&mut self, id: ProducerId, sample: &InverterSample, now_ns: u64) -> bool {
        if self.state == DriveState::Fault {
            if self.producer != Some(id) {
                self.replaced_producer = self.producer;
                self.producer = Some(id);
                self.last_producer_switch_ns = now_ns;
            }
            if now_ns.saturating_sub(self.last_producer_switch_ns)
                < self.settings.staleness_timeout_ns
            {
                return true;
            }
            tracing::warn!(
                "drive {}: only {} has published for {:.1} ms: producer conflict over, \
                 estimator reset",
                self.drive_id,
                self.producer_name(id),
                self.settings.staleness_timeout_ns as f64 / 1e6
            );
            self.state = DriveState::Running;
            self.begin_stream();
            self.estimator.reset();
            self.fault_text.clear();
            return false;
        }
        match self.producer {
            None => self.producer = Some(id),
            Some(current) if current == id => {}
            Some(current) if self.replaced_producer == Some(id) => {
                self.state = DriveState::Fault;
                self.counters.producer_conflicts += 1;
                self.last_producer_switch_ns = now_ns;
                self.replaced_producer = Some(current);
                self.producer = Some(id);
                let (a, b) = (self.producer_name(current), self.producer_name(id));
                tracing::error!(
                    "drive {}: two producers publish samples at once: {a} and {b}; their \
                     streams mix two drives' data, nothing is estimated until one of them \
                     stops (give each producer its own --drive)",
                    self.drive_id
                );
                self.fault_text = format!("2 producers: {a} & {b}");
                return true;
            }
            Some(current) => {
                tracing::info!(
                    "drive {}: new producer {} (sequence {}) replaces {}: new stream, the \
                     estimator carries on",
                    self.drive_id,
                    self.producer_name(id),
                    sample.sequence,
                    self.producer_name(current)
                );
                self.replaced_producer = Some(current);
                self.producer = Some(id);
                self.begin_stream();
            }
        }
        false
    }

    /// A new producer stream: its sequence numbers are not compared with the previous
    /// one's. The estimator carries on: the magnet is the same one.
    fn begin_stream(&mut self) {
        self.last_sequence = None;
        self.counters.streams += 1;
    }

    pub fn drive_id(&self) -> u32 {
        self.drive_id
    }

    pub fn state(&self) -> DriveState {
        self.state
    }

    pub fn counters(&self) -> &Counters {
        &self.counters
    }

    pub fn settings(&self) -> &DriveSettings {
        &self.settings
    }

    pub fn last_estimate(&self) -> Option<&TemperatureEstimate> {
        self.last_estimate.as_ref()
    }

    pub fn last_sample_timestamp_ns(&self) -> Option<u64> {
        self.last_sample_timestamp_ns
    }

    pub fn set_last_error(&mut self, text: impl Into<String>) {
        self.last_error = text.into();
    }

    pub fn last_error(&self) -> &str {
        &self.last_error
    }

    /// Describes the tables in use (for logs; status carries the index).
    pub fn set_table_label(&mut self, label: impl Into<String>) {
        self.table_label = label.into();
    }

    pub fn table_label(&self) -> &str {
        &self.table_label
    }

    /// The estimator in use.
    pub fn estimator(&self) -> &E {
        &self.estimator
    }

    /// Takes the settings of a configuration reload, and `estimator` when there is one:
    /// the caller passes it only when the drive's tables or estimator settings changed,
    /// since the running estimator's state is still true otherwise. Counters and
    /// sequence tracking carry on, so a reload is not mistaken for lost samples.
    pub fn replace(&mut self, estimator: Option<E>, settings: DriveSettings) {
        if let Some(e) = estimator {
            self.estimator = e;
        }
        self.settings = DriveSettings {
            decimation: settings.decimation.max(1),
            ..settings
        };
    }

    fn next_sequence(&mut self) -> u64 {
        let s = self.next_estimate_sequence;
        self.next_estimate_sequence += 1;
        s
    }

    /// Handles one received sample; returns the estimate to publish, if any (the runtime
    /// sets `publish_timestamp_ns` just before sending).
    pub fn on_sample(
        &mut self,
        sample: &InverterSample,
        producer: ProducerId,
        now_ns: u64,
    ) -> Option<TemperatureEstimate> {
        self.counters.samples_in += 1;
        let gap_ns = self.gap_before(sample, now_ns);
        let silent_ns = self.last_arrival_ns.map_or(0, |t| now_ns.saturating_sub(t));
        self.last_arrival_ns = Some(now_ns);
        self.last_sample_timestamp_ns = Some(sample.timestamp_ns);
        if self.state == DriveState::Stale && self.producer.is_some_and(|p| p != producer) {
            // Resuming with another producer: the restart rule below logs it, not this.
            self.state = DriveState::Running;
        }
        if self.track_producer(producer, sample, now_ns) {
            self.counters.samples_invalid += 1;
            let mut held = self.held_estimate(sample);
            held.flags = (held.flags & !flags::VALID) | flags::OUT_OF_ORDER;
            return self.decimate(held, sample.sequence);
        }
        match self.state {
            DriveState::Waiting => {
                tracing::info!(
                    "drive {}: first sample (sequence {}), running",
                    self.drive_id,
                    sample.sequence
                );
                self.counters.streams += 1;
            }
            DriveState::Stale => {
                tracing::info!(
                    "drive {}: samples resumed after {:.3} s (sequence {}); the estimator \
                     predicts across the pause",
                    self.drive_id,
                    silent_ns as f64 / 1e9,
                    sample.sequence
                );
            }
            DriveState::Running | DriveState::Fault => {}
        }
        self.state = DriveState::Running;

        if now_ns.saturating_sub(sample.timestamp_ns) > self.settings.staleness_timeout_ns {
            self.counters.samples_late += 1;
        }

        match self.last_sequence {
            Some(last) if sample.sequence == 0 && last > 0 => {
                tracing::info!(
                    "drive {}: sequence restarted at 0 after {last}: new producer stream, \
                     the estimator carries on",
                    self.drive_id
                );
                self.counters.streams += 1;
            }
            Some(last) if sample.sequence <= last => {
                self.counters.out_of_order += 1;
                self.counters.samples_invalid += 1;
                if self.counters.out_of_order == 1
                    || self.counters.out_of_order.is_multiple_of(10_000)
                {
                    tracing::warn!(
                        "drive {}: sample sequence {} after {last} (repeated or backwards; \
                         {} so far): not estimated",
                        self.drive_id,
                        sample.sequence,
                        self.counters.out_of_order
                    );
                }
                let mut held = self.held_estimate(sample);
                held.flags = (held.flags & !flags::VALID) | flags::OUT_OF_ORDER;
                return self.decimate(held, sample.sequence);
            }
            Some(last) => {
                let lost = sample.sequence - last - 1;
                if lost > 0 {
                    self.counters.samples_lost += lost;
                    self.gap_events += 1;
                    if self.gap_events <= 10 || self.gap_events.is_multiple_of(1000) {
                        tracing::warn!(
                            "drive {}: {lost} sample(s) lost before sequence {} ({} in total, \
                             {} gaps)",
                            self.drive_id,
                            sample.sequence,
                            self.counters.samples_lost,
                            self.gap_events
                        );
                    }
                }
            }
            None => {}
        }
        self.last_sequence = Some(sample.sequence);

        if gap_ns > self.settings.max_pause_prediction_ns {
            tracing::warn!(
                "drive {}: {:.1} s without samples, longer than the {:.1} s a prediction may \
                 run (max_pause_prediction_s): estimator reset",
                self.drive_id,
                gap_ns as f64 / 1e9,
                self.settings.max_pause_prediction_ns as f64 / 1e9
            );
            self.estimator.reset();
        }
        let mut estimate = self.estimator.step(sample);
        estimate.drive_id = self.drive_id;
        estimate.sample_sequence = sample.sequence;
        estimate.sample_timestamp_ns = sample.timestamp_ns;
        if estimate.flags & (flags::BAD_INPUT | flags::OUT_OF_ORDER) != 0 {
            self.counters.samples_invalid += 1;
            // A sample flagged by the estimator can never be a valid temperature.
            estimate.flags &= !flags::VALID;
        }
        self.last_estimate = Some(estimate);
        self.decimate(estimate, sample.sequence)
    }

    /// The gap before `sample` that the estimator predicts across: the step of the
    /// sample timestamps; when they went backwards (a producer whose clock restarted;
    /// the estimator re-anchors its time base) the time since the last arrival on the
    /// daemon's clock, the only measure of that pause left. 0 for the first sample.
    fn gap_before(&self, sample: &InverterSample, now_ns: u64) -> u64 {
        match (self.last_sample_timestamp_ns, self.last_arrival_ns) {
            (Some(t), _) if sample.timestamp_ns >= t => sample.timestamp_ns - t,
            (_, Some(arrived)) => now_ns.saturating_sub(arrived),
            _ => 0,
        }
    }

    /// The last estimate, re-addressed to `sample`, or an empty invalid one.
    fn held_estimate(&self, sample: &InverterSample) -> TemperatureEstimate {
        let mut held = self.last_estimate.unwrap_or(TemperatureEstimate {
            t_magnet_filtered_c: f64::NAN,
            t_magnet_raw_c: f64::NAN,
            uncertainty_c: f64::INFINITY,
            ..Default::default()
        });
        held.drive_id = self.drive_id;
        held.sample_sequence = sample.sequence;
        held.sample_timestamp_ns = sample.timestamp_ns;
        held
    }

    fn decimate(
        &mut self,
        mut estimate: TemperatureEstimate,
        sample_sequence: u64,
    ) -> Option<TemperatureEstimate> {
        if !sample_sequence.is_multiple_of(u64::from(self.settings.decimation)) {
            return None;
        }
        estimate.sequence = self.next_sequence();
        self.counters.estimates_out += 1;
        Some(estimate)
    }

    /// The daemon woke `overslept_ns` later than it had asked to, at `now_ns`. More than
    /// half a staleness timeout late, the silence so far is not the producer's doing (see
    /// the module rules) and the staleness window restarts now. Returns whether it did.
    pub fn excuse_own_freeze(&mut self, overslept_ns: u64, now_ns: u64) -> bool {
        if self.state != DriveState::Running
            || overslept_ns <= self.settings.staleness_timeout_ns / 2
        {
            return false;
        }
        self.watched_since_ns = now_ns;
        tracing::info!(
            "drive {}: the daemon was frozen for {:.1} ms; staleness window restarted",
            self.drive_id,
            overslept_ns as f64 / 1e6
        );
        true
    }

    /// When the drive turns stale if no sample arrives before.
    pub fn stale_deadline_ns(&self) -> Option<u64> {
        match self.state {
            DriveState::Running | DriveState::Fault => self
                .last_arrival_ns
                .map(|t| t.max(self.watched_since_ns) + self.settings.staleness_timeout_ns),
            _ => None,
        }
    }

    /// Time-driven checks; returns a stale estimate to publish when the drive has just
    /// turned stale, or once per status period while it stays stale.
    pub fn on_tick(&mut self, now_ns: u64) -> Option<TemperatureEstimate> {
        match self.state {
            DriveState::Running | DriveState::Fault => {
                let deadline = self.stale_deadline_ns()?;
                if now_ns < deadline {
                    return None;
                }
                self.state = DriveState::Stale;
                self.counters.stale_events += 1;
                let age_ms = now_ns.saturating_sub(self.last_arrival_ns.unwrap_or(0)) as f64 / 1e6;
                tracing::warn!(
                    "drive {}: no sample for {age_ms:.1} ms (timeout {:.1} ms): stale",
                    self.drive_id,
                    self.settings.staleness_timeout_ns as f64 / 1e6
                );
                self.last_stale_publish_ns = now_ns;
                Some(self.stale_estimate())
            }
            DriveState::Stale => {
                if now_ns.saturating_sub(self.last_stale_publish_ns)
                    < self.settings.status_period_ns
                {
                    return None;
                }
                self.last_stale_publish_ns = now_ns;
                Some(self.stale_estimate())
            }
            DriveState::Waiting => None,
        }
    }

    fn stale_estimate(&mut self) -> TemperatureEstimate {
        let mut e = self.last_estimate.unwrap_or(TemperatureEstimate {
            drive_id: self.drive_id,
            t_magnet_filtered_c: f64::NAN,
            t_magnet_raw_c: f64::NAN,
            uncertainty_c: f64::INFINITY,
            ..Default::default()
        });
        e.flags = (e.flags & !flags::VALID) | flags::STALE_INPUT;
        e.sequence = self.next_sequence();
        self.counters.estimates_out += 1;
        e
    }

    /// The daemon is stopping: the drive is reported stale (its input is no longer
    /// watched) and, if anything was ever published, a last stale estimate is returned so
    /// that clients fail safe at once instead of after their own age limit.
    pub fn on_shutdown(&mut self) -> Option<TemperatureEstimate> {
        self.state = DriveState::Stale;
        self.last_error = "daemon stopped".into();
        self.last_estimate?;
        Some(self.stale_estimate())
    }

    /// The status message for `now_ns` (the runtime publishes it).
    pub fn status(&self, now_ns: u64) -> DriveStatus {
        let mut s = DriveStatus {
            drive_id: self.drive_id,
            state: self.state as u8,
            table_in_use: self.last_estimate.map_or(0, |e| e.table_in_use),
            publish_timestamp_ns: now_ns,
            uptime_ns: now_ns.saturating_sub(self.started_ns),
            samples_in: self.counters.samples_in,
            samples_lost: self.counters.samples_lost,
            samples_invalid: self.counters.samples_invalid,
            samples_late: self.counters.samples_late,
            estimates_out: self.counters.estimates_out,
            last_sample_age_ns: self
                .last_arrival_ns
                .map_or(u64::MAX, |t| now_ns.saturating_sub(t)),
            ..Default::default()
        };
        if self.state == DriveState::Fault {
            s.set_last_error(&self.fault_text);
        } else {
            s.set_last_error(&self.last_error);
        }
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Echoes vq as the temperature; flags NaN input as bad; counts resets.
    #[derive(Default)]
    struct Fake {
        resets: u32,
        steps: u32,
    }

    impl SampleEstimator for Fake {
        fn step(&mut self, s: &InverterSample) -> TemperatureEstimate {
            self.steps += 1;
            let bad = !s.vq_ref_v.is_finite();
            TemperatureEstimate {
                flags: if bad { flags::BAD_INPUT } else { flags::VALID },
                t_magnet_filtered_c: s.vq_ref_v,
                t_magnet_raw_c: s.vq_ref_v,
                table_in_use: 1,
                ..Default::default()
            }
        }
        fn reset(&mut self) {
            self.resets += 1;
        }
    }

    const MS: u64 = 1_000_000;
    const A: ProducerId = ProducerId(0xa);
    const B: ProducerId = ProducerId(0xb);
    const C: ProducerId = ProducerId(0xc);

    fn pipeline(decimation: u32) -> DrivePipeline<Fake> {
        DrivePipeline::new(
            7,
            Fake::default(),
            DriveSettings {
                decimation,
                staleness_timeout_ns: 50 * MS,
                status_period_ns: 100 * MS,
                max_pause_prediction_ns: 10_000 * MS,
            },
            0,
        )
    }

    fn sample(seq: u64, t_ns: u64, vq: f64) -> InverterSample {
        InverterSample {
            drive_id: 7,
            sequence: seq,
            timestamp_ns: t_ns,
            vq_ref_v: vq,
            ..Default::default()
        }
    }

    #[test]
    fn every_sample_is_estimated_and_published() {
        let mut p = pipeline(1);
        for k in 0..100u64 {
            let e = p
                .on_sample(&sample(k, k * 50_000, k as f64), A, k * 50_000)
                .unwrap();
            assert_eq!(e.sample_sequence, k);
            assert_eq!(e.sequence, k);
            assert_eq!(e.drive_id, 7);
            assert!(e.is_valid());
            assert_eq!(e.t_magnet_filtered_c, k as f64);
        }
        let c = p.counters();
        assert_eq!(
            (c.samples_in, c.samples_lost, c.estimates_out),
            (100, 0, 100)
        );
        assert_eq!(p.state(), DriveState::Running);
    }

    #[test]
    fn decimation_publishes_every_nth_but_estimates_all() {
        let mut p = pipeline(4);
        let published: Vec<u64> = (0..10)
            .filter_map(|k| p.on_sample(&sample(k, 0, 1.0), A, 0))
            .map(|e| e.sample_sequence)
            .collect();
        assert_eq!(published, vec![0, 4, 8]);
        assert_eq!(p.estimator.steps, 10);
        assert_eq!(p.counters().estimates_out, 3);
    }

    #[test]
    fn decimation_keeps_its_phase_across_a_stall_and_a_restart() {
        let mut p = pipeline(5);
        let mut published = Vec::new();
        for k in 0..7 {
            published.extend(
                p.on_sample(&sample(k, 0, 1.0), A, 0)
                    .map(|e| e.sample_sequence),
            );
        }
        assert!(p.on_tick(100 * MS).is_some(), "stale");
        for k in 7..12 {
            published.extend(
                p.on_sample(&sample(k, 0, 1.0), A, 200 * MS)
                    .map(|e| e.sample_sequence),
            );
        }
        for k in 0..3 {
            published.extend(
                p.on_sample(&sample(k, 0, 1.0), A, 200 * MS)
                    .map(|e| e.sample_sequence),
            );
        }
        assert_eq!(published, vec![0, 5, 10, 0]);
    }

    #[test]
    fn gaps_count_as_lost_and_repeats_are_never_valid() {
        let mut p = pipeline(1);
        p.on_sample(&sample(0, 0, 1.0), A, 0);
        p.on_sample(&sample(1, 0, 1.0), A, 0);
        p.on_sample(&sample(5, 0, 2.0), A, 0);
        assert_eq!(p.counters().samples_lost, 3);
        let e = p.on_sample(&sample(5, 0, 99.0), A, 0).unwrap();
        assert!(!e.is_valid());
        assert_ne!(e.flags & flags::OUT_OF_ORDER, 0);
        // The repeat was not given to the estimator: the value is the held one.
        assert_eq!(e.t_magnet_filtered_c, 2.0);
        let e = p.on_sample(&sample(3, 0, 99.0), A, 0).unwrap();
        assert!(!e.is_valid());
        assert_eq!(p.counters().out_of_order, 2);
        assert_eq!(p.counters().samples_invalid, 2);
        assert_eq!(p.estimator.steps, 3);
        // The stream continues normally after the disorder.
        assert!(p.on_sample(&sample(6, 0, 3.0), A, 0).unwrap().is_valid());
        assert_eq!(p.counters().samples_lost, 3);
    }

    #[test]
    fn bad_input_counts_invalid_and_is_not_valid() {
        let mut p = pipeline(1);
        let e = p.on_sample(&sample(0, 0, f64::NAN), A, 0).unwrap();
        assert!(!e.is_valid());
        assert_eq!(p.counters().samples_invalid, 1);
    }

    #[test]
    fn a_freeze_of_the_daemon_itself_restarts_the_staleness_window() {
        let mut p = pipeline(1);
        p.on_sample(&sample(0, 0, 80.0), A, 0);
        // Woke 20 ms late: within half the 50 ms timeout, an ordinary late wake-up.
        assert!(!p.excuse_own_freeze(20 * MS, 45 * MS));
        assert_eq!(p.stale_deadline_ns(), Some(50 * MS));
        // Woke 80 ms late at 130 ms: the silence so far is not the producer's.
        assert!(p.excuse_own_freeze(80 * MS, 130 * MS));
        assert!(p.on_tick(130 * MS).is_none());
        assert_eq!(p.state(), DriveState::Running);
        // The true age is still reported.
        assert_eq!(p.status(130 * MS).last_sample_age_ns, 130 * MS);
        // A producer that really died is found one timeout after the daemon woke.
        assert!(p.on_tick(179 * MS).is_none());
        assert!(p.on_tick(180 * MS).is_some());
        assert_eq!(p.state(), DriveState::Stale);
        // Once stale, a freeze changes nothing.
        assert!(!p.excuse_own_freeze(80 * MS, 300 * MS));
    }

    #[test]
    fn stale_after_timeout_then_resumes_without_reset() {
        let mut p = pipeline(1);
        p.on_sample(&sample(0, 0, 80.0), A, 0);
        assert_eq!(p.stale_deadline_ns(), Some(50 * MS));
        assert!(p.on_tick(49 * MS).is_none());
        let e = p.on_tick(50 * MS).expect("stale estimate");
        assert_eq!(p.state(), DriveState::Stale);
        assert!(!e.is_valid());
        assert_ne!(e.flags & flags::STALE_INPUT, 0);
        assert_eq!(e.t_magnet_filtered_c, 80.0);
        // Repeated once per status period while stale.
        assert!(p.on_tick(100 * MS).is_none());
        let again = p.on_tick(150 * MS).expect("repeated stale estimate");
        assert!(again.sequence > e.sequence);
        let status = p.status(150 * MS);
        assert_eq!(status.drive_state(), DriveState::Stale);
        assert_eq!(status.last_sample_age_ns, 150 * MS);
        // Samples come back: running again, the estimator carries on, no loss counted.
        let e = p
            .on_sample(&sample(1, 200 * MS, 81.0), A, 200 * MS)
            .unwrap();
        assert!(e.is_valid());
        assert_eq!(p.state(), DriveState::Running);
        assert_eq!(p.estimator.resets, 0);
        assert_eq!(p.counters().samples_lost, 0);
        assert_eq!(p.counters().stale_events, 1);
    }

    #[test]
    fn restarted_producer_is_a_new_stream_not_a_disorder() {
        let mut p = pipeline(1);
        for k in 0..10 {
            p.on_sample(&sample(k, 0, 1.0), A, 0);
        }
        let e = p.on_sample(&sample(0, 0, 1.0), A, 0).unwrap();
        assert!(e.is_valid());
        assert_eq!(p.counters().out_of_order, 0);
        assert_eq!(p.counters().streams, 2);
        assert_eq!(p.estimator.resets, 0);
    }

    #[test]
    fn only_a_gap_longer_than_the_prediction_bound_resets() {
        let mut p = pipeline(1);
        p.on_sample(&sample(0, 0, 1.0), A, 0);
        // 9 s of silence, then the same producer: predicted across.
        let t = 9_000 * MS;
        assert!(p.on_tick(t).is_some(), "stale");
        p.on_sample(&sample(1, t, 1.0), A, t);
        assert_eq!(p.estimator.resets, 0);
        // A restarted producer 11 s later: longer than the 10 s bound.
        let t2 = t + 11_000 * MS;
        p.on_sample(&sample(0, t2, 1.0), B, t2);
        assert_eq!(p.estimator.resets, 1);
        // A producer whose clock restarted (timestamps back at 0): the arrival gap counts.
        let t3 = t2 + 12_000 * MS;
        p.on_sample(&sample(0, 5 * MS, 1.0), C, t3);
        assert_eq!(p.estimator.resets, 2);
        let t4 = t3 + 50 * MS;
        p.on_sample(&sample(1, 10 * MS, 1.0), C, t4);
        assert_eq!(p.estimator.resets, 2);
        // A producer clock that jumps 20 s ahead while samples keep arriving.
        p.on_sample(&sample(2, 20_010 * MS, 1.0), C, t4 + MS);
        assert_eq!(p.estimator.resets, 3);
    }

    #[test]
    fn a_reload_without_a_new_estimator_keeps_the_running_one() {
        let mut p = pipeline(1);
        p.on_sample(&sample(0, 0, 1.0), A, 0);
        let settings = *p.settings();
        p.replace(None, settings);
        assert_eq!(p.estimator().steps, 1, "the running estimator stays");
        p.replace(Some(Fake::default()), settings);
        assert_eq!(p.estimator().steps, 0);
    }

    #[test]
    fn late_samples_are_counted() {
        let mut p = pipeline(1);
        p.on_sample(&sample(0, 0, 1.0), A, 60 * MS);
        p.on_sample(&sample(1, 59 * MS, 1.0), A, 60 * MS);
        assert_eq!(p.counters().samples_late, 1);
    }

    #[test]
    fn waiting_drive_publishes_nothing_and_reports_waiting() {
        let mut p = pipeline(1);
        assert!(p.on_tick(10_000 * MS).is_none());
        let s = p.status(10 * MS);
        assert_eq!(s.drive_state(), DriveState::Waiting);
        assert_eq!(s.last_sample_age_ns, u64::MAX);
        assert_eq!(s.uptime_ns, 10 * MS);
    }

    #[test]
    fn reload_keeps_counting_without_false_loss() {
        let mut p = pipeline(1);
        p.on_sample(&sample(0, 0, 1.0), A, 0);
        p.replace(
            Some(Fake::default()),
            DriveSettings {
                decimation: 2,
                staleness_timeout_ns: 50 * MS,
                status_period_ns: 100 * MS,
                max_pause_prediction_ns: 10_000 * MS,
            },
        );
        assert!(p.on_sample(&sample(1, 0, 1.0), A, 0).is_none());
        assert!(p.on_sample(&sample(2, 0, 1.0), A, 0).is_some());
        assert_eq!(p.counters().samples_lost, 0);
        p.set_last_error("reload failed: x");
        assert_eq!(p.status(0).last_error(), "reload failed: x");
    }

    #[test]
    fn a_new_producer_identity_is_a_restart_whatever_its_first_sequence() {
        let mut p = pipeline(1);
        for k in 0..10 {
            p.on_sample(&sample(k, 0, 1.0), A, 0);
        }
        // The replacement's first sequence is not 0 and lies below the old one's: still
        // a new stream, not a disorder and no loss.
        let e = p.on_sample(&sample(3, 0, 2.0), B, 0).unwrap();
        assert!(e.is_valid());
        assert!(p.on_sample(&sample(4, 0, 2.0), B, 0).unwrap().is_valid());
        let c = p.counters();
        assert_eq!((c.out_of_order, c.samples_lost, c.streams), (0, 0, 2));
        assert_eq!(p.estimator.resets, 0);
        assert_eq!(p.state(), DriveState::Running);
        // A third producer later (the second restarted): another restart, no fault.
        assert!(p.on_sample(&sample(0, 0, 3.0), C, 0).unwrap().is_valid());
        assert_eq!(p.state(), DriveState::Running);
        assert_eq!(p.counters().producer_conflicts, 0);
    }

    #[test]
    fn interleaved_producers_are_a_fault_naming_both_and_never_valid() {
        let mut p = pipeline(1);
        p.name_producer(A, "pmtemp-produce-0 pid 100");
        p.name_producer(B, "pmtemp-produce-0 pid 200");
        for k in 0..10 {
            p.on_sample(&sample(k, k * MS / 20, 1.0), A, k * MS / 20);
        }
        let steps_before = p.estimator.steps;
        // B starts while A goes on: the first B sample looks like a restart...
        p.on_sample(&sample(0, MS, 50.0), B, MS);
        // ...until A shows up again.
        let mut t = MS;
        for k in 0..100u64 {
            t += MS / 20;
            let (seq, who) = if k % 2 == 0 {
                (10 + k / 2, A)
            } else {
                (1 + k / 2, B)
            };
            if let Some(e) = p.on_sample(&sample(seq, t, 99.0), who, t) {
                assert!(!e.is_valid(), "{e:?}");
                assert_ne!(e.flags & flags::OUT_OF_ORDER, 0);
            }
            assert_eq!(p.state(), DriveState::Fault);
        }
        // Only the first B sample reached the (reset) estimator.
        assert_eq!(p.estimator.steps, steps_before + 1);
        let status = p.status(t);
        assert_eq!(status.drive_state(), DriveState::Fault);
        let text = status.last_error();
        assert!(
            text.contains("pid 100") && text.contains("pid 200"),
            "{text}"
        );
        assert_eq!(p.counters().producer_conflicts, 1);
        // A reload does not hide the fault.
        p.set_last_error("");
        assert!(p.status(t).last_error().contains("pid 200"));
        // The timeout passes with samples of both: still a fault.
        for k in 0..40u64 {
            t += 5 * MS;
            let who = if k % 2 == 0 { A } else { B };
            p.on_sample(&sample(200 + k, t, 99.0), who, t);
        }
        assert_eq!(p.state(), DriveState::Fault);
        // B stops; A alone for a staleness timeout: running on A's samples only.
        let last_b = t;
        let mut valid = false;
        for k in 0..20u64 {
            t += 5 * MS;
            let e = p.on_sample(&sample(300 + k, t, 42.0), A, t).unwrap();
            if t - last_b < 50 * MS {
                assert!(!e.is_valid());
                assert_eq!(p.state(), DriveState::Fault);
            } else {
                valid |= e.is_valid();
            }
        }
        assert!(valid);
        assert_eq!(p.state(), DriveState::Running);
        assert_eq!(p.status(t).last_error(), "");
        // B coming back is a conflict at once, not a restart.
        p.on_sample(&sample(500, t, 1.0), B, t);
        assert_eq!(p.state(), DriveState::Fault);
        assert_eq!(p.counters().producer_conflicts, 2);
    }

    #[test]
    fn a_fault_without_samples_turns_stale() {
        let mut p = pipeline(1);
        p.on_sample(&sample(0, 0, 1.0), A, 0);
        p.on_sample(&sample(0, 0, 1.0), B, 0);
        p.on_sample(&sample(1, 0, 1.0), A, 0);
        assert_eq!(p.state(), DriveState::Fault);
        let e = p.on_tick(50 * MS).expect("stale estimate");
        assert!(!e.is_valid());
        assert_eq!(p.state(), DriveState::Stale);
    }
}
