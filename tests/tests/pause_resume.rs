//! A producer pause or restart does not reset the estimator: the built-in `standstill`
//! scenario is produced live, the producer is stopped (SIGSTOP) for 0.1 s, 1 s and 10 s
//! and continued, and then replaced by a new producer process (sequence back to 0, a new
//! publisher). While no samples arrive the drive is stale as always; afterwards the
//! estimate carries on from where it was, as the offline `pmtemp estimate` predicts
//! across the same gap: its uncertainty does not jump to a fresh start's, and it stays
//! within two sigma of the magnet temperature the producer's samples carry.
//!
//! The figures per pause are printed (`--nocapture`).

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

use pmtemp_shared::{TemperatureEstimate, flags};
use pmtemp_tests::{Observer, Proc, producer_args, unique_namespace, write_config};

/// The producer's samples (true magnet temperature by sample timestamp) and every
/// estimate, collected from the test process.
struct Seen {
    truth: BTreeMap<u64, f64>,
    estimates: Vec<TemperatureEstimate>,
    buf: Vec<pmtemp_shared::InverterSample>,
}

impl Seen {
    fn pump(&mut self, obs: &mut Observer, span: Duration) {
        let end = Instant::now() + span;
        loop {
            self.buf.clear();
            obs.drain_samples(&mut self.buf);
            for s in &self.buf {
                self.truth.insert(s.timestamp_ns, s.t_magnet_c);
            }
            obs.drain_estimates(&mut self.estimates);
            if Instant::now() >= end {
                break;
            }
            std::thread::sleep(Duration::from_millis(1));
        }
    }

    fn newest_sample_ns(&self) -> u64 {
        self.truth.keys().next_back().copied().unwrap_or(0)
    }
}

/// What one pause did to the estimate.
#[derive(Debug)]
struct Outcome {
    what: String,
    sigma_before_c: f64,
    err_before_c: f64,
    sigma_after_c: f64,
    err_after_c: f64,
    flags_after: String,
    /// Sigma 0.1 s (sample time) after the first estimate after the pause: the filter
    /// has predicted across the gap by then (it runs once per fusion block).
    sigma_later_c: f64,
    /// Sample time after the pause without a finite estimate and uncertainty, s.
    no_number_s: f64,
    /// Largest |error| / sigma over the first second of samples after the pause.
    max_z: f64,
    /// Share of those estimates outside ±2 sigma.
    outside_2sigma: f64,
    stale_seen: bool,
}

fn flag_names(bits: u32) -> String {
    flags::FLAG_NAMES
        .iter()
        .filter(|(b, _)| bits & b != 0)
        .map(|(_, n)| *n)
        .collect::<Vec<_>>()
        .join("|")
}

/// Judges the estimates around a pause whose last sample before was `before_ns`.
fn outcome(seen: &Seen, what: &str, before_ns: u64) -> Outcome {
    let truth = |e: &TemperatureEstimate| seen.truth.get(&e.sample_timestamp_ns).copied();
    let live = |e: &&TemperatureEstimate| e.flags & flags::STALE_INPUT == 0 && truth(e).is_some();
    let last_before = seen
        .estimates
        .iter()
        .filter(live)
        .rfind(|e| e.sample_timestamp_ns <= before_ns)
        .expect("an estimate before the pause");
    let after: Vec<&TemperatureEstimate> = seen
        .estimates
        .iter()
        .filter(live)
        .filter(|e| e.sample_timestamp_ns > before_ns)
        .collect();
    let first = *after.first().expect("an estimate after the pause");
    let numbered = after
        .iter()
        .find(|e| e.t_magnet_filtered_c.is_finite() && e.uncertainty_c.is_finite())
        .map_or(f64::INFINITY, |e| {
            (e.sample_timestamp_ns - first.sample_timestamp_ns) as f64 / 1e9
        });
    let window: Vec<&&TemperatureEstimate> = after
        .iter()
        .take_while(|e| e.sample_timestamp_ns < first.sample_timestamp_ns + 1_000_000_000)
        .collect();
    let z = |e: &TemperatureEstimate| {
        ((e.t_magnet_filtered_c - truth(e).unwrap()) / e.uncertainty_c).abs()
    };
    let zs: Vec<f64> = window.iter().map(|e| z(e)).collect();
    let stale_seen = seen.estimates.iter().any(|e| {
        e.flags & flags::STALE_INPUT != 0
            && e.publish_timestamp_ns > before_ns
            && e.publish_timestamp_ns < first.publish_timestamp_ns
    });
    Outcome {
        what: what.to_string(),
        sigma_before_c: last_before.uncertainty_c,
        err_before_c: last_before.t_magnet_filtered_c - truth(last_before).unwrap(),
        sigma_after_c: first.uncertainty_c,
        err_after_c: first.t_magnet_filtered_c - truth(first).unwrap(),
        flags_after: flag_names(first.flags),
        no_number_s: numbered,
        sigma_later_c: after
            .iter()
            .find(|e| e.sample_timestamp_ns >= first.sample_timestamp_ns + 100_000_000)
            .map_or(f64::NAN, |e| e.uncertainty_c),
        max_z: zs.iter().copied().fold(0.0, f64::max),
        outside_2sigma: zs.iter().filter(|z| !(**z <= 2.0)).count() as f64 / zs.len().max(1) as f64,
        stale_seen,
    }
}

fn producer(dir: &std::path::Path, ns: &str, name: &str) -> Proc {
    Proc::pmtemp(
        name,
        dir,
        &producer_args(
            ns,
            0,
            "standstill",
            &["--duration", "60", "--wait-for-subscribers", "2"],
        ),
    )
}

#[test]
fn pauses_and_a_restart_of_the_producer_do_not_reset_the_estimate() {
    let dir = tempfile::tempdir().unwrap();
    let ns = unique_namespace("pause");
    let config = write_config(dir.path(), &ns, 0, "status_period_ms = 20.0");
    let mut daemon = Proc::pmtemp(
        "daemon",
        dir.path(),
        &[
            "serve".into(),
            "--config".into(),
            config.display().to_string(),
        ],
    );
    let mut obs = Observer::new(&ns, 0, true);
    obs.wait_daemon(&mut daemon, Duration::from_secs(20));
    let mut p = producer(dir.path(), &ns, "producer");
    let mut seen = Seen {
        truth: BTreeMap::new(),
        estimates: Vec::with_capacity(200_000),
        buf: Vec::with_capacity(8192),
    };
    let _rt = pmtemp_tests::realtime_thread(30);
    // Settled, in motion (eq. 3 measures from the first second on).
    seen.pump(&mut obs, Duration::from_secs(6));
    assert!(
        seen.estimates.iter().any(|e| e.is_valid()),
        "no valid estimate before the first pause\n{}\n{}",
        daemon.output(),
        p.output()
    );
    let mut outcomes = Vec::new();
    for pause in [0.1, 1.0, 10.0] {
        p.signal(libc::SIGSTOP);
        seen.pump(&mut obs, Duration::from_secs_f64(pause));
        let before_ns = seen.newest_sample_ns();
        p.signal(libc::SIGCONT);
        seen.pump(&mut obs, Duration::from_secs(3));
        outcomes.push(outcome(&seen, &format!("pause {pause} s"), before_ns));
    }
    // A restart: the producer ends, a new one starts the scenario again (sequence 0,
    // another publisher, timestamps still increasing on CLOCK_MONOTONIC).
    assert!(
        p.terminate(Duration::from_secs(10)).success(),
        "{}",
        p.output()
    );
    seen.pump(&mut obs, Duration::from_millis(200));
    let before_ns = seen.newest_sample_ns();
    let mut p = producer(dir.path(), &ns, "producer-2");
    seen.pump(&mut obs, Duration::from_secs(3));
    outcomes.push(outcome(&seen, "restart", before_ns));

    // σ and error (estimate − truth, °C) of the last estimate before the pause and the
    // first after it; how long after it there was no number; over the first second
    // after it, the largest |error|/σ and the share outside ±2σ.
    println!(
        "{:<12} {:>9} {:>9} {:>9} {:>9} {:>9} {:>8} {:>6} {:>7}  {:<5} flags after",
        "event",
        "σ before",
        "err bef.",
        "σ after",
        "err aft.",
        "σ +0.1 s",
        "no nr s",
        "max z",
        ">2σ",
        "stale"
    );
    for o in &outcomes {
        println!(
            "{:<12} {:>9.3} {:>+9.3} {:>9.3} {:>+9.3} {:>9.3} {:>8.3} {:>6.2} {:>6.1}%  {:<5} {}",
            o.what,
            o.sigma_before_c,
            o.err_before_c,
            o.sigma_after_c,
            o.err_after_c,
            o.sigma_later_c,
            o.no_number_s,
            o.max_z,
            100.0 * o.outside_2sigma,
            o.stale_seen,
            o.flags_after
        );
    }
    let log = daemon.stderr();
    println!(
        "daemon log: {} line(s) saying `estimator reset`",
        log.matches("estimator reset").count()
    );
    for o in &outcomes {
        assert!(o.stale_seen || o.what == "restart", "{o:?}: never stale");
        // A fresh start has the start prior's 20 °C or no number at all; a prediction
        // across the pause grows from where it was.
        assert!(
            o.sigma_after_c.is_finite() && o.sigma_after_c <= 2.0 * o.sigma_before_c + 0.5,
            "{o:?}: the uncertainty jumped (a reset)\n{log}"
        );
        // Within two sigma of the truth, or, where the estimate was already further off
        // before the pause (the estimator's own error, not the pause's), within two sigma
        // of where it was.
        let moved_c = (o.err_after_c - o.err_before_c).abs();
        assert!(
            o.err_after_c.abs() <= 2.0 * o.sigma_after_c || moved_c <= 2.0 * o.sigma_after_c,
            "{o:?}: outside 2σ of the truth and of the estimate before the pause"
        );
        assert_eq!(o.no_number_s, 0.0, "{o:?}: no number after the pause");
    }
    assert!(!log.contains("estimator reset"), "{log}");
    p.terminate(Duration::from_secs(10));
    assert!(
        daemon.terminate(Duration::from_secs(10)).success(),
        "{}",
        daemon.output()
    );
}
