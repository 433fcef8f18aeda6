//! The bridge of one cabinet: reads every drive's observer services, judges levels with
//! the cabinet's thresholds, and publishes to Zenoh.
//!
//! One thread does everything on iceoryx2's side (its ports are single-threaded): every
//! `poll_interval_ms` it takes the newest estimate and status of each drive, runs them
//! through a [`Protection`] (the client library's, so levels and reasons are the ones the
//! drive's protection software reaches), and publishes an alarm at once for every
//! transition and every change of the daemon's drive state. Estimates and status go out
//! at `estimate_rate_hz`, the newest in between wins. Zenoh's own threads send, route and
//! answer queries; a network outage only makes the bridge's puts go nowhere.
//!
//! Alarms across an outage: every alarm is kept in a bounded per-drive outbox. Zenoh
//! tells the bridge (matching listener) whether any subscriber of the drive's alarm key
//! is reachable; when one becomes reachable again after none was, the alarms raised since
//! the last moment one was reachable, minus `alarm_replay_window_ms` (the ones that may
//! have gone into a connection that was already dead), are sent again, flagged
//! `replayed`. Subscribers drop the ones they have by (`bridge_run`, `drive`, `seq`).

use crate::config::BridgeConfig;
use crate::feed::{DriveFeeds, create_node};
use crate::messages::{AlarmMsg, EstimateMsg, MESSAGE_VERSION, StatusMsg, unix_ms_now};
use pmtemp_client::clock::monotonic_now_ns;
use pmtemp_client::protection::{Decision, Protection};
use pmtemp_client::{FlagNames, Reading};
use pmtemp_shared::{DriveState, DriveStatus, TemperatureEstimate};
use std::collections::{HashMap, VecDeque};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use zenoh::Wait;
use zenoh::bytes::Encoding;
use zenoh::pubsub::Publisher;
use zenoh::qos::{CongestionControl, Priority};

/// Last value per key, for the queryable. Holds drives × 3 entries at most.
type LastValues = Arc<Mutex<HashMap<String, Vec<u8>>>>;

/// Whether a subscriber of a drive's alarms is reachable, as Zenoh's matching listener
/// reports it; `changes` counts its reports, so that a loss and return between two polls
/// is not missed.
#[derive(Default)]
struct Reach {
    matching: AtomicBool,
    changes: AtomicU64,
}

/// An alarm kept for replay after an outage.
struct Kept {
    raised: Instant,
    msg: AlarmMsg,
}

/// Bounded per-drive store of recent alarms.
pub struct Outbox {
    kept: VecDeque<Kept>,
    cap: usize,
    /// Alarms pushed out by newer ones before the network came back.
    pub dropped: u64,
}

impl Outbox {
    pub fn new(cap: usize) -> Self {
        Self {
            kept: VecDeque::with_capacity(cap.min(4096)),
            cap,
            dropped: 0,
        }
    }

    /// Keeps `msg`, dropping the oldest beyond the bound; `network_seen` (when a
    /// subscriber was last reachable) tells whether a dropped one ever had a chance.
    fn keep(&mut self, raised: Instant, msg: AlarmMsg, network_seen: Option<Instant>) {
        if self.kept.len() == self.cap
            && let Some(oldest) = self.kept.pop_front()
        {
            // Only an alarm that never had a chance to be delivered counts as lost.
            if network_seen.is_none_or(|seen| oldest.raised > seen) {
                self.dropped += 1;
            }
        }
        self.kept.push_back(Kept { raised, msg });
    }

    /// The alarms to send again, oldest first: raised at or after `since` (all with
    /// `None`).
    fn since(&self, since: Option<Instant>) -> impl Iterator<Item = &AlarmMsg> {
        self.kept
            .iter()
            .filter(move |k| since.is_none_or(|s| k.raised >= s))
            .map(|k| &k.msg)
    }

    pub fn len(&self) -> usize {
        self.kept.len()
    }

    pub fn is_empty(&self) -> bool {
        self.kept.is_empty()
    }
}

/// Counters of one run, logged at the end.
#[derive(Debug, Default, Clone, Copy)]
pub struct BridgeStats {
    pub polls: u64,
    pub estimates_sent: u64,
    pub status_sent: u64,
    pub alarms_raised: u64,
    pub alarms_replayed: u64,
    pub alarms_dropped: u64,
    pub put_errors: u64,
}

struct DriveLink {
    id: u32,
    prefix: String,
    feeds: DriveFeeds,
    protection: Protection,
    decision: Option<Decision>,
    newest: Option<TemperatureEstimate>,
    sent_estimate_ns: u64,
    status: Option<DriveStatus>,
    status_dirty: bool,
    state: String,
    seq: u64,
    outbox: Outbox,
    reach: Arc<Reach>,
    seen_changes: u64,
    /// Last poll at which a subscriber of the alarms was reachable.
    network_seen: Option<Instant>,
    estimate_pub: Publisher<'static>,
    status_pub: Publisher<'static>,
    alarm_pub: Publisher<'static>,
    reported_errors: (Option<String>, Option<String>),
}

fn state_name(status: Option<&DriveStatus>, present: bool) -> &'static str {
    match status {
        Some(s) if present => match s.drive_state() {
            DriveState::Waiting => "Waiting",
            DriveState::Running => "Running",
            DriveState::Stale => "Stale",
            DriveState::Fault => "Fault",
        },
        _ => "Absent",
    }
}

/// Runs until `stop` is set (SIGTERM, SIGINT); waits for the Zenoh network first if it
/// cannot be reached.
pub fn run(cfg: &BridgeConfig, stop: &AtomicBool) -> anyhow::Result<BridgeStats> {
    crate::rt::sched_fifo_or_warn(cfg.sched_fifo_priority, "bridge");
    let node = create_node(cfg.iceoryx2_config_file.as_deref())?;
    let zcfg = crate::zconf::session_config(
        cfg.zenoh.mode.as_deref().unwrap_or("client"),
        &cfg.zenoh.connect,
        &cfg.zenoh.listen,
        cfg.zenoh.config_file.as_deref(),
    )?;
    // Retried here, not only by Zenoh's own settings: with a `config_file` those are the
    // file's, and Zenoh's client default gives up when the first connection fails.
    let Some(session) = crate::zconf::open_retrying(zcfg, stop)
        .map_err(|e| anyhow::anyhow!("{e}; check [zenoh] in bridge.toml"))?
    else {
        return Ok(BridgeStats::default());
    };
    let bridge_run = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| u64::try_from(d.as_nanos()).unwrap_or(u64::MAX));

    let last: LastValues = Arc::default();
    let answer = Arc::clone(&last);
    let _queryable = session
        .declare_queryable(cfg.cabinet_keys())
        .callback(move |query| {
            let asked = query.key_expr().clone();
            // Copied out first: replying under the lock would hold the main loop up.
            let matches: Vec<(String, Vec<u8>)> = match answer.lock() {
                Ok(map) => map
                    .iter()
                    .filter(|(k, _)| {
                        zenoh::key_expr::KeyExpr::try_from(k.as_str())
                            .is_ok_and(|k| asked.intersects(&k))
                    })
                    .map(|(k, v)| (k.clone(), v.clone()))
                    .collect(),
                Err(_) => Vec::new(),
            };
            for (k, v) in matches {
                if let Err(e) = query
                    .reply(k, v)
                    .encoding(Encoding::APPLICATION_JSON)
                    .wait()
                {
                    tracing::debug!("query reply failed: {e}");
                }
            }
        })
        .wait()
        .map_err(|e| anyhow::anyhow!("cannot declare the queryable {}: {e}", cfg.cabinet_keys()))?;

    let mut drives = Vec::with_capacity(cfg.drives.len());
    for &id in &cfg.drives {
        let prefix = cfg.drive_prefix(id);
        let declare = |suffix: &str, alarm: bool| -> anyhow::Result<Publisher<'static>> {
            let key = format!("{prefix}/{suffix}");
            let b = session
                .declare_publisher(key.clone())
                .encoding(Encoding::APPLICATION_JSON);
            let b = if alarm {
                // Alarms wait for room in Zenoh's queue (never dropped there), skip
                // batching (express: sent at once, not held for a batch to fill) and
                // take Zenoh's highest priority queue, ahead of the estimates and status.
                b.congestion_control(CongestionControl::Block)
                    .priority(Priority::RealTime)
                    .express(true)
            } else {
                b.congestion_control(CongestionControl::Drop)
                    .priority(Priority::Data)
            };
            b.wait()
                .map_err(|e| anyhow::anyhow!("cannot declare the Zenoh publisher {key}: {e}"))
        };
        let estimate_pub = declare("estimate", false)?;
        let status_pub = declare("status", false)?;
        let alarm_pub = declare("alarm", true)?;
        let reach = Arc::new(Reach::default());
        let r = Arc::clone(&reach);
        alarm_pub
            .matching_listener()
            .callback(move |status| {
                r.matching.store(status.matching(), Ordering::SeqCst);
                r.changes.fetch_add(1, Ordering::SeqCst);
            })
            .background()
            .wait()
            .map_err(|e| anyhow::anyhow!("cannot watch the subscribers of {prefix}/alarm: {e}"))?;
        drives.push(DriveLink {
            id,
            prefix,
            feeds: DriveFeeds::new(&cfg.namespace, id)?,
            protection: Protection::new(cfg.protection_config())
                .map_err(|e| anyhow::anyhow!("[protection]: {e}"))?,
            decision: None,
            newest: None,
            sent_estimate_ns: 0,
            status: None,
            status_dirty: false,
            state: "Absent".into(),
            seq: 0,
            outbox: Outbox::new(cfg.alarm_buffer),
            reach,
            seen_changes: 0,
            network_seen: None,
            estimate_pub,
            status_pub,
            alarm_pub,
            reported_errors: (None, None),
        });
    }
    tracing::info!(
        site = %cfg.site,
        cabinet = %cfg.cabinet,
        drives = ?cfg.drives,
        namespace = %cfg.namespace,
        "bridge running: {} on Zenoh, estimates at {} Hz",
        cfg.cabinet_keys(),
        cfg.estimate_rate_hz
    );

    let ctx = Ctx {
        cfg,
        bridge_run,
        last: &last,
        max_age: cfg.max_age(),
        replay_window: cfg.replay_window(),
    };
    let mut stats = BridgeStats::default();
    let poll = cfg.poll_interval();
    let period = cfg.estimate_period();
    let mut next_poll = Instant::now();
    let mut next_publish = Instant::now() + period;
    while !stop.load(Ordering::Relaxed) {
        let now = Instant::now();
        stats.polls += 1;
        let publish = now >= next_publish;
        if publish {
            next_publish += period;
            if next_publish < now {
                next_publish = now + period;
            }
        }
        for d in &mut drives {
            d.poll(&ctx, &node, now, &mut stats);
            if publish {
                d.publish_periodic(&ctx, &mut stats);
            }
        }
        next_poll += poll;
        let after = Instant::now();
        if next_poll <= after {
            // Behind (a stall): start again from now rather than polling in a burst.
            next_poll = after + poll;
        }
        std::thread::sleep(next_poll - after);
    }
    stats.alarms_dropped = drives.iter().map(|d| d.outbox.dropped).sum();
    drop(drives);
    if let Err(e) = session.close().wait() {
        tracing::warn!("closing the Zenoh session: {e}");
    }
    Ok(stats)
}

struct Ctx<'a> {
    cfg: &'a BridgeConfig,
    bridge_run: u64,
    last: &'a LastValues,
    max_age: Duration,
    replay_window: Duration,
}

impl Ctx<'_> {
    fn remember(&self, key: String, bytes: &[u8]) {
        if let Ok(mut map) = self.last.lock() {
            map.insert(key, bytes.to_vec());
        }
    }
}

impl DriveLink {
    fn poll(
        &mut self,
        ctx: &Ctx<'_>,
        node: &iceoryx2::prelude::Node<iceoryx2::prelude::ipc::Service>,
        now: Instant,
        stats: &mut BridgeStats,
    ) {
        self.replay_if_back(ctx, now, stats);

        let fresh = self.feeds.estimates.newest(node, now);
        if let Some(e) = fresh {
            self.newest = Some(e);
        }
        if let Some(s) = self.feeds.status.newest(node, now) {
            self.status = Some(s);
            self.status_dirty = true;
        }
        self.report_feed_errors();

        // After receiving: an estimate published since the loop began must not look as
        // if it came from the future (age unknown: stale).
        let now_ns = monotonic_now_ns();
        let present = self.feeds.estimates.publisher_present();
        let reading = Reading::classify(self.newest.as_ref(), now_ns, ctx.max_age, present);
        let decision = self.protection.update_at(&reading, now_ns);
        if let Some(t) = decision.transition {
            let source = fresh.map_or(0, |e| e.publish_timestamp_ns);
            let flags = self.newest.map_or(0, |e| e.flags);
            let alarm = self.alarm(
                ctx,
                "level",
                t.from.name(),
                t.to.name(),
                t.reason.to_string(),
                &decision,
                flags,
                source,
            );
            self.raise(ctx, alarm, now, stats);
        }
        self.decision = Some(decision);

        let state = state_name(self.status.as_ref(), self.feeds.status.publisher_present());
        if state != self.state {
            let from = std::mem::replace(&mut self.state, state.to_string());
            let source = self.status.map_or(0, |s| s.publish_timestamp_ns);
            let flags = self.newest.map_or(0, |e| e.flags);
            let alarm = self.alarm(
                ctx,
                "state",
                &from,
                state,
                "state".into(),
                &decision,
                flags,
                source,
            );
            self.raise(ctx, alarm, now, stats);
            self.status_dirty = true;
        }
    }

    fn report_feed_errors(&mut self) {
        let now = (
            self.feeds.estimates.error.clone(),
            self.feeds.status.error.clone(),
        );
        if now != self.reported_errors {
            for e in [&now.0, &now.1].into_iter().flatten() {
                tracing::warn!(drive = self.id, "{e}");
            }
            self.reported_errors = now;
        }
    }

    #[allow(clippy::too_many_arguments)]
    fn alarm(
        &mut self,
        ctx: &Ctx<'_>,
        kind: &str,
        from: &str,
        to: &str,
        reason: String,
        decision: &Decision,
        flags: u32,
        source_mono_ns: u64,
    ) -> AlarmMsg {
        self.seq += 1;
        AlarmMsg {
            v: MESSAGE_VERSION,
            site: ctx.cfg.site.clone(),
            cabinet: ctx.cfg.cabinet.clone(),
            drive: self.id,
            bridge_run: ctx.bridge_run,
            seq: self.seq,
            kind: kind.into(),
            from: from.into(),
            to: to.into(),
            reason,
            t_magnet_c: decision.t_c,
            uncertainty_c: decision.uncertainty_c,
            t_upper_c: decision.t_upper_c,
            flags,
            source_mono_ns,
            raised_mono_ns: monotonic_now_ns(),
            raised_unix_ms: unix_ms_now(),
            replayed: false,
        }
    }

    fn raise(&mut self, ctx: &Ctx<'_>, alarm: AlarmMsg, now: Instant, stats: &mut BridgeStats) {
        stats.alarms_raised += 1;
        if self.reach.matching.load(Ordering::SeqCst) {
            self.send_alarm(ctx, &alarm, stats);
        }
        // Logged after the put: the log is a write to a file or the journal, which can
        // block, and the alarm must not wait for it.
        tracing::info!(
            drive = self.id,
            seq = alarm.seq,
            "alarm {} {} -> {}: {}",
            alarm.kind,
            alarm.from,
            alarm.to,
            alarm.reason
        );
        // Kept whether sent or not: the last ones before a loss may not have arrived.
        self.outbox.keep(now, alarm, self.network_seen);
    }

    fn send_alarm(&self, ctx: &Ctx<'_>, alarm: &AlarmMsg, stats: &mut BridgeStats) {
        let Ok(bytes) = serde_json::to_vec(alarm) else {
            return;
        };
        if let Err(e) = self.alarm_pub.put(bytes.clone()).wait() {
            stats.put_errors += 1;
            tracing::warn!(drive = self.id, "alarm put failed: {e}");
        }
        ctx.remember(format!("{}/alarm", self.prefix), &bytes);
    }

    /// Sends again what a returning subscriber may have missed (module docs).
    fn replay_if_back(&mut self, ctx: &Ctx<'_>, now: Instant, stats: &mut BridgeStats) {
        let matching = self.reach.matching.load(Ordering::SeqCst);
        let changes = self.reach.changes.load(Ordering::SeqCst);
        if !matching {
            return;
        }
        if changes != self.seen_changes {
            self.seen_changes = changes;
            let since = self
                .network_seen
                .map(|seen| seen.checked_sub(ctx.replay_window).unwrap_or(seen));
            let again: Vec<AlarmMsg> = self
                .outbox
                .since(since)
                .map(|a| AlarmMsg {
                    replayed: true,
                    ..a.clone()
                })
                .collect();
            if !again.is_empty() {
                tracing::info!(
                    drive = self.id,
                    "alarm subscribers reachable again: sending {} alarms again",
                    again.len()
                );
            }
            for a in &again {
                self.send_alarm(ctx, a, stats);
                stats.alarms_replayed += 1;
            }
        }
        self.network_seen = Some(now);
    }

    fn publish_periodic(&mut self, ctx: &Ctx<'_>, stats: &mut BridgeStats) {
        if let Some(e) = self.newest
            && e.publish_timestamp_ns != self.sent_estimate_ns
        {
            self.sent_estimate_ns = e.publish_timestamp_ns;
            let (level, factor) = self
                .decision
                .as_ref()
                .map_or(("Unknown", 0.0), |d| (d.level.name(), d.derate_factor));
            let msg = EstimateMsg {
                v: MESSAGE_VERSION,
                site: ctx.cfg.site.clone(),
                cabinet: ctx.cfg.cabinet.clone(),
                drive: self.id,
                t_magnet_c: e.t_magnet_filtered_c,
                uncertainty_c: e.uncertainty_c,
                flags: e.flags,
                flag_names: FlagNames(e.flags).to_string(),
                level: level.into(),
                derate_factor: factor,
                sequence: e.sequence,
                sample_mono_ns: e.sample_timestamp_ns,
                daemon_publish_mono_ns: e.publish_timestamp_ns,
                bridge_unix_ms: unix_ms_now(),
            };
            if let Ok(bytes) = serde_json::to_vec(&msg) {
                match self.estimate_pub.put(bytes.clone()).wait() {
                    Ok(()) => stats.estimates_sent += 1,
                    Err(_) => stats.put_errors += 1,
                }
                ctx.remember(format!("{}/estimate", self.prefix), &bytes);
            }
        }
        if self.status_dirty {
            self.status_dirty = false;
            let s = self.status.unwrap_or_default();
            let msg = StatusMsg {
                v: MESSAGE_VERSION,
                site: ctx.cfg.site.clone(),
                cabinet: ctx.cfg.cabinet.clone(),
                drive: self.id,
                state: self.state.clone(),
                samples_in: s.samples_in,
                samples_lost: s.samples_lost,
                samples_invalid: s.samples_invalid,
                samples_late: s.samples_late,
                estimates_out: s.estimates_out,
                last_sample_age_ms: (s.last_sample_age_ns != u64::MAX)
                    .then(|| s.last_sample_age_ns as f64 / 1e6),
                last_error: s.last_error().to_string(),
                daemon_publish_mono_ns: s.publish_timestamp_ns,
                bridge_unix_ms: unix_ms_now(),
            };
            if let Ok(bytes) = serde_json::to_vec(&msg) {
                match self.status_pub.put(bytes.clone()).wait() {
                    Ok(()) => stats.status_sent += 1,
                    Err(_) => stats.put_errors += 1,
                }
                ctx.remember(format!("{}/status", self.prefix), &bytes);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn alarm(seq: u64) -> AlarmMsg {
        AlarmMsg {
            v: 1,
            site: "s".into(),
            cabinet: "c".into(),
            drive: 0,
            bridge_run: 1,
            seq,
            kind: "level".into(),
            from: "Normal".into(),
            to: "Warn".into(),
            reason: "Rising".into(),
            t_magnet_c: None,
            uncertainty_c: None,
            t_upper_c: None,
            flags: 0,
            source_mono_ns: 0,
            raised_mono_ns: 0,
            raised_unix_ms: 0,
            replayed: false,
        }
    }

    #[test]
    fn the_outbox_is_bounded_and_counts_only_undelivered_losses() {
        let t0 = Instant::now();
        let mut o = Outbox::new(3);
        for seq in 1..=5 {
            o.keep(
                t0 + Duration::from_millis(seq),
                alarm(seq),
                Some(t0 + Duration::from_millis(10)),
            );
        }
        assert_eq!(o.len(), 3);
        // 1 and 2 were raised while the network was there (seen at t0 + 10 ms).
        assert_eq!(o.dropped, 0);
        let mut o = Outbox::new(2);
        for seq in 1..=4 {
            o.keep(t0 + Duration::from_millis(seq), alarm(seq), None);
        }
        assert_eq!(o.dropped, 2);
        let seqs: Vec<u64> = o.since(None).map(|a| a.seq).collect();
        assert_eq!(seqs, [3, 4]);
        let seqs: Vec<u64> = o
            .since(Some(t0 + Duration::from_millis(4)))
            .map(|a| a.seq)
            .collect();
        assert_eq!(seqs, [4]);
    }
}
