//! `pmtemp-bridge watch --zenoh ENDPOINT`: every drive the Zenoh network knows, one line
//! per drive, refreshed live; alarms printed as they arrive.
//!
//! Subscribes to `pmtemp/**` (or `--key`) and asks the bridges' queryables for the last
//! values once at start, so a drive shows up at once, not at its next estimate. Alarms are
//! deduplicated by (`bridge_run`, drive, `seq`) — a bridge sends the recent ones again
//! after an outage — and gaps in `seq` are counted as missing until they are filled.

use crate::messages::{AlarmMsg, EstimateMsg, StatusMsg, unix_ms_now};
use pmtemp_client::clock::monotonic_now_ns;
use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::io::{IsTerminal, Write};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use zenoh::Wait;
use zenoh::sample::Sample;

#[derive(Debug, Clone)]
pub struct WatchOptions {
    pub endpoints: Vec<String>,
    pub key: String,
    pub interval: Duration,
    pub plain: bool,
    pub duration: Option<Duration>,
    pub zenoh_config: Option<std::path::PathBuf>,
}

#[derive(Default)]
struct Row {
    estimate: Option<EstimateMsg>,
    status: Option<StatusMsg>,
    last_alarm: Option<AlarmMsg>,
    alarms: u64,
}

/// Alarm numbers seen from one bridge run of one drive.
#[derive(Default)]
struct Seen {
    seqs: BTreeSet<u64>,
    first: u64,
}

/// Alarm sequence numbers kept per source: far more than an outage buffer replays.
const SEEN_CAP: usize = 65_536;

impl Seen {
    fn insert(&mut self, seq: u64) -> bool {
        if self.seqs.is_empty() || seq < self.first {
            self.first = seq;
        }
        let new = self.seqs.insert(seq);
        while self.seqs.len() > SEEN_CAP {
            self.seqs.pop_first();
            self.first = self.seqs.first().copied().unwrap_or(0);
        }
        new
    }

    fn missing(&self) -> u64 {
        match self.seqs.last() {
            Some(&max) => (max - self.first + 1) - self.seqs.len() as u64,
            None => 0,
        }
    }
}

#[derive(Default)]
struct State {
    rows: BTreeMap<String, Row>,
    seen: HashMap<(String, u64), Seen>,
    alarms: u64,
    duplicates: u64,
    latencies_us: Vec<u64>,
    /// Source -> raised by the bridge, and raised -> received here, per alarm with both.
    seen_us: Vec<u64>,
    sent_us: Vec<u64>,
}

impl State {
    /// `live`: from the subscription (printed), else a query answer (state only).
    fn take(&mut self, sample: &Sample, live: bool, out: &mut dyn Write) {
        let key = sample.key_expr().as_str();
        let Some((prefix, leaf)) = key.rsplit_once('/') else {
            return;
        };
        let bytes = sample.payload().to_bytes();
        match leaf {
            "estimate" => {
                if let Ok(m) = serde_json::from_slice::<EstimateMsg>(&bytes) {
                    self.rows.entry(prefix.into()).or_default().estimate = Some(m);
                }
            }
            "status" => {
                if let Ok(m) = serde_json::from_slice::<StatusMsg>(&bytes) {
                    self.rows.entry(prefix.into()).or_default().status = Some(m);
                }
            }
            "alarm" => {
                let Ok(m) = serde_json::from_slice::<AlarmMsg>(&bytes) else {
                    return;
                };
                let new = self
                    .seen
                    .entry((prefix.to_string(), m.bridge_run))
                    .or_default()
                    .insert(m.seq);
                if !new {
                    self.duplicates += 1;
                    return;
                }
                let row = self.rows.entry(prefix.into()).or_default();
                row.alarms += 1;
                if row
                    .last_alarm
                    .as_ref()
                    .is_none_or(|l| l.seq < m.seq || l.bridge_run != m.bridge_run)
                {
                    row.last_alarm = Some(m.clone());
                }
                if !live {
                    return;
                }
                self.alarms += 1;
                // Meaningful only on the cabinet's host (its CLOCK_MONOTONIC); elsewhere
                // the difference is arbitrary and shown as unknown when implausible.
                let now = monotonic_now_ns();
                let plausible = |ns: &u64| *ns < 3_600_000_000_000;
                let latency = (m.source_mono_ns > 0 && !m.replayed)
                    .then(|| now.checked_sub(m.source_mono_ns))
                    .flatten()
                    .filter(plausible);
                // Where the latency went: before the bridge saw the estimate (its poll
                // wait), and from there through Zenoh to here.
                let sent = (m.raised_mono_ns > 0 && !m.replayed)
                    .then(|| now.checked_sub(m.raised_mono_ns))
                    .flatten()
                    .filter(plausible);
                let seen = latency.zip(sent).map(|(l, s)| l.saturating_sub(s));
                if let Some(ns) = latency {
                    self.latencies_us.push(ns / 1000);
                }
                if let (Some(seen), Some(sent)) = (seen, sent) {
                    self.seen_us.push(seen / 1000);
                    self.sent_us.push(sent / 1000);
                }
                let ms = |ns: Option<u64>| {
                    ns.map_or("unknown".into(), |ns| format!("{:.3}", ns as f64 / 1e6))
                };
                let _ = writeln!(
                    out,
                    "ALARM key={prefix} run={} seq={} kind={} from={} to={} replayed={} latency_ms={} bridge_seen_ms={} zenoh_ms={} reason={}",
                    m.bridge_run,
                    m.seq,
                    m.kind,
                    m.from,
                    m.to,
                    m.replayed,
                    ms(latency),
                    ms(seen),
                    ms(sent),
                    m.reason
                );
            }
            _ => {}
        }
    }

    fn render(&self, out: &mut String) {
        let now_ms = unix_ms_now();
        for (prefix, r) in &self.rows {
            let (t, sigma, level, flags, age) = match &r.estimate {
                Some(e) => (
                    format!("{:.2}", e.t_magnet_c),
                    format!("{:.2}", e.uncertainty_c),
                    e.level.as_str(),
                    e.flag_names.as_str(),
                    format!(
                        "{:.1}",
                        now_ms.saturating_sub(e.bridge_unix_ms) as f64 / 1e3
                    ),
                ),
                None => ("none".into(), "none".into(), "none", "none", "none".into()),
            };
            let (state, lost) = match &r.status {
                Some(s) => (s.state.as_str(), s.samples_lost.to_string()),
                None => ("unknown", "unknown".into()),
            };
            let last = r
                .last_alarm
                .as_ref()
                .map_or("none".into(), |a| format!("{}->{}", a.from, a.to));
            out.push_str(&format!(
                "DRIVE {prefix} t_c={t} sigma_c={sigma} level={level} flags={flags} state={state} \
                 lost={lost} age_s={age} alarms={} last_alarm={last}\n",
                r.alarms
            ));
        }
    }

    fn summary(&self) -> String {
        let missing: u64 = self.seen.values().map(Seen::missing).sum();
        let sorted = |v: &[u64]| {
            let mut v = v.to_vec();
            v.sort_unstable();
            v
        };
        let pct = |l: &[u64], p: f64| -> String {
            if l.is_empty() {
                return "none".into();
            }
            let i = ((l.len() as f64 * p).ceil() as usize).clamp(1, l.len()) - 1;
            format!("{:.3}", l[i] as f64 / 1e3)
        };
        let (l, seen, sent) = (
            sorted(&self.latencies_us),
            sorted(&self.seen_us),
            sorted(&self.sent_us),
        );
        format!(
            "SUMMARY drives={} alarms={} duplicates={} missing={} latency_n={} latency_p50_ms={} \
             latency_p99_ms={} latency_max_ms={} bridge_seen_p99_ms={} bridge_seen_max_ms={} \
             zenoh_p99_ms={} zenoh_max_ms={}",
            self.rows.len(),
            self.alarms,
            self.duplicates,
            missing,
            l.len(),
            pct(&l, 0.5),
            pct(&l, 0.99),
            pct(&l, 1.0),
            pct(&seen, 0.99),
            pct(&seen, 1.0),
            pct(&sent, 0.99),
            pct(&sent, 1.0)
        )
    }
}

pub fn run(opts: &WatchOptions, stop: &AtomicBool) -> anyhow::Result<()> {
    let cfg =
        crate::zconf::session_config("client", &opts.endpoints, &[], opts.zenoh_config.as_deref())?;
    let Some(session) = crate::zconf::open_retrying(cfg, stop)? else {
        return Ok(());
    };
    let state = Arc::new(Mutex::new(State::default()));
    let s = Arc::clone(&state);
    let _sub = session
        .declare_subscriber(opts.key.as_str())
        .callback(move |sample| {
            let mut out = std::io::stdout().lock();
            if let Ok(mut st) = s.lock() {
                st.take(&sample, true, &mut out);
            }
            let _ = out.flush();
        })
        .wait()
        .map_err(|e| anyhow::anyhow!("cannot subscribe to {}: {e}", opts.key))?;
    // Late joiner: the bridges' queryables answer with the last value of every key.
    match session
        .get(opts.key.as_str())
        .timeout(Duration::from_secs(2))
        .wait()
    {
        Ok(replies) => {
            while let Ok(reply) = replies.recv() {
                if let Ok(sample) = reply.result()
                    && let Ok(mut st) = state.lock()
                {
                    st.take(sample, false, &mut std::io::sink());
                }
            }
        }
        Err(e) => eprintln!("query {} failed: {e}", opts.key),
    }

    let terminal = !opts.plain && std::io::stdout().is_terminal();
    let start = Instant::now();
    let mut next = Instant::now();
    while !stop.load(Ordering::Relaxed) && opts.duration.is_none_or(|d| start.elapsed() < d) {
        if Instant::now() >= next {
            next += opts.interval;
            let mut text = String::new();
            if let Ok(st) = state.lock() {
                st.render(&mut text);
            }
            let mut out = std::io::stdout().lock();
            if terminal {
                let _ = write!(out, "\x1b[H\x1b[2J");
            }
            let _ = out.write_all(text.as_bytes());
            let _ = out.flush();
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    drop(_sub);
    let summary = state.lock().map(|s| s.summary()).unwrap_or_default();
    println!("{summary}");
    let _ = session.close().wait();
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn missing_alarms_are_the_gaps_until_filled() {
        let mut s = Seen::default();
        for seq in [3, 4, 6, 9] {
            assert!(s.insert(seq));
        }
        assert_eq!(s.missing(), 3);
        assert!(!s.insert(4));
        assert!(s.insert(5) && s.insert(7) && s.insert(8));
        assert_eq!(s.missing(), 0);
    }
}
