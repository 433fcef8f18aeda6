//! A live simulation is stamped with its deadlines, the instants its samples stand
//! for, also through a stall of the producer .
//!
//! Stamped at publish, the catch-up burst after a stall had its intervals compressed
//! (twenty samples of a 10 ms stall published within microseconds): eq. (3)'s
//! Lq·diq/dt then read a current step twenty times too steep and the demo's estimate
//! lagged the heat-up by 9–15 °C. A stall shorter than the catch-up limit must leave
//! every interval at the sample period; only a stall beyond it moves the schedule
//! forward (counted as a resync in the producer's summary).

use std::time::{Duration, Instant};

use pmtemp_shared::InverterSample;
use pmtemp_tests::{Observer, Proc, producer_args, producer_summary, unique_namespace};

/// `steps-2k` is sampled at 2 kHz.
const PERIOD_NS: i64 = 500_000;

#[test]
fn a_live_simulation_keeps_its_sample_spacing_through_a_stall() {
    let dir = tempfile::tempdir().unwrap();
    let ns = unique_namespace("stamps");
    let obs = Observer::new(&ns, 0, true);
    let mut producer = Proc::pmtemp(
        "producer",
        dir.path(),
        &producer_args(
            &ns,
            0,
            "steps-2k",
            &["--duration", "1.5", "--wait-for-subscribers", "1"],
        ),
    );
    let mut samples: Vec<InverterSample> = Vec::new();
    let started = Instant::now();
    let mut stalled = false;
    while producer.try_status().is_none() {
        assert!(
            started.elapsed() < Duration::from_secs(30),
            "producer did not end\n{}",
            producer.output()
        );
        obs.drain_samples(&mut samples);
        if !stalled && samples.len() > 600 {
            // 10 ms: half the producer's 20 ms catch-up limit, so it catches up with a
            // burst of about 20 samples instead of skipping them.
            producer.signal(libc::SIGSTOP);
            std::thread::sleep(Duration::from_millis(10));
            producer.signal(libc::SIGCONT);
            stalled = true;
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    obs.drain_samples(&mut samples);
    assert!(stalled, "the stall was never made\n{}", producer.output());
    assert!(
        producer.wait_exit(Duration::from_secs(5)).success(),
        "{}",
        producer.output()
    );
    let summary = producer_summary(&producer);
    let resyncs = summary["resyncs"].as_u64().unwrap_or(0) as usize;
    assert_eq!(
        samples.len() as u64,
        summary["samples"].as_u64().unwrap(),
        "every sample received"
    );

    let off_period: Vec<(u64, i64)> = samples
        .windows(2)
        .map(|w| {
            (
                w[1].sequence,
                w[1].timestamp_ns as i64 - w[0].timestamp_ns as i64,
            )
        })
        .filter(|(_, dt)| (dt - PERIOD_NS).abs() > 1_000)
        .collect();
    println!(
        "{} samples, {resyncs} resync(s), intervals off the period: {off_period:?}",
        samples.len()
    );
    // A resync (a stall of the machine beyond the catch-up limit) moves the schedule
    // forward: one longer interval each, never a shorter one.
    assert!(
        off_period.iter().all(|(_, dt)| *dt > PERIOD_NS),
        "compressed intervals: {off_period:?}"
    );
    assert!(
        off_period.len() <= resyncs,
        "{} intervals off the period, {resyncs} resync(s): {off_period:?}",
        off_period.len()
    );
}
