//! Bad samples into the real daemon: a publisher in the test process (a real iceoryx2
//! publisher with the producer's service settings) sends NaN, infinities, values beyond
//! the physical limits, an implausible voltage, time going backwards or far ahead, and
//! repeated, backward and skipped sequence numbers between good samples. Each one must be
//! counted in `DriveStatus` (`samples_invalid`, `samples_lost`), its estimate must not be
//! VALID and must hold the last filtered value, the daemon must stay alive, and good
//! samples must bring VALID estimates back.

mod faults_support;

use std::time::Duration;

use faults_support::{Feeder, serial, serve, steady_sample, write_daemon_config};
use pmtemp_shared::{DriveState, InverterSample, TemperatureEstimate, channel, flags};
use pmtemp_tests::Observer;

/// How a bad sample is derived from the next good one, and which flag must mark it.
struct Case {
    name: &'static str,
    bad: fn(InverterSample, &InverterSample) -> InverterSample,
    flag: u32,
    /// Channels (`valid_mask` bits) the good samples must carry for the case to apply.
    needs: u32,
}

fn cases() -> Vec<Case> {
    vec![
        Case {
            name: "NaN vq_ref_v",
            bad: |s, _| InverterSample {
                vq_ref_v: f64::NAN,
                ..s
            },
            flag: flags::BAD_INPUT,
            needs: 0,
        },
        Case {
            name: "NaN id_a",
            bad: |s, _| InverterSample {
                id_a: f64::NAN,
                ..s
            },
            flag: flags::BAD_INPUT,
            needs: 0,
        },
        Case {
            name: "+inf iq_a",
            bad: |s, _| InverterSample {
                iq_a: f64::INFINITY,
                ..s
            },
            flag: flags::BAD_INPUT,
            needs: 0,
        },
        Case {
            name: "-inf omega_e_rad_s",
            bad: |s, _| InverterSample {
                omega_e_rad_s: f64::NEG_INFINITY,
                ..s
            },
            flag: flags::BAD_INPUT,
            needs: 0,
        },
        Case {
            name: "+inf vd_ref_v",
            bad: |s, _| InverterSample {
                vd_ref_v: f64::INFINITY,
                ..s
            },
            flag: flags::BAD_INPUT,
            needs: 0,
        },
        Case {
            name: "current 5000 A (limit 600 A)",
            bad: |s, _| InverterSample { iq_a: 5000.0, ..s },
            flag: flags::BAD_INPUT,
            needs: 0,
        },
        Case {
            name: "current reference -5000 A",
            bad: |s, _| InverterSample {
                id_ref_a: -5000.0,
                ..s
            },
            flag: flags::BAD_INPUT,
            needs: channel::CURRENT_REF,
        },
        Case {
            name: "voltage 5000 V (limit 1000 V)",
            bad: |s, _| InverterSample {
                vq_ref_v: 5000.0,
                ..s
            },
            flag: flags::BAD_INPUT,
            needs: 0,
        },
        Case {
            name: "speed 1e6 rad/s (limit 4200 rad/s)",
            bad: |s, _| InverterSample {
                omega_e_rad_s: 1e6,
                ..s
            },
            flag: flags::BAD_INPUT,
            needs: 0,
        },
        // Not here: one sample within every input limit whose eq. (3) value is
        // implausible. A single raw value cannot be told from the 6·fe ripple, so
        // plausibility is judged on a pre-filtered value; a held implausible vq* is
        // refused in `tables/tests/estimator_transient.rs`.
        Case {
            name: "timestamp 10 ms before the previous sample",
            bad: |s, prev| InverterSample {
                timestamp_ns: prev.timestamp_ns - 10_000_000,
                ..s
            },
            flag: flags::OUT_OF_ORDER,
            needs: 0,
        },
        Case {
            name: "timestamp equal to the previous sample",
            bad: |s, prev| InverterSample {
                timestamp_ns: prev.timestamp_ns,
                ..s
            },
            flag: flags::OUT_OF_ORDER,
            needs: 0,
        },
        Case {
            name: "sequence repeated",
            bad: |s, prev| InverterSample {
                sequence: prev.sequence,
                ..s
            },
            flag: flags::OUT_OF_ORDER,
            needs: 0,
        },
        Case {
            name: "sequence 5 back",
            bad: |s, prev| InverterSample {
                sequence: prev.sequence - 5,
                ..s
            },
            flag: flags::OUT_OF_ORDER,
            needs: 0,
        },
    ]
}

/// Set explicitly, so that the test knows when VALID may come back.
const SETTLE_TIME_S: f64 = 1.0;

/// Good samples (1 ms apart) that span the settling time.
fn settle_samples() -> usize {
    (SETTLE_TIME_S * 1000.0) as usize
}

#[test]
fn bad_samples_are_counted_never_valid_and_the_daemon_carries_on() {
    let _turn = serial();
    let dir = tempfile::tempdir().unwrap();
    let good = steady_sample(dir.path());
    println!("steady operating point: {good:?}");

    let ns = pmtemp_tests::unique_namespace("badin");
    // A long staleness timeout: a stall of this test process must not make the drive stale
    // (that resets the estimator, which is tested elsewhere).
    let config = write_daemon_config(
        dir.path(),
        &ns,
        "builtin",
        "staleness_timeout_ms = 10000.0\nstatus_period_ms = 20.0",
        &format!("[drives.estimator]\nsettle_time_s = {SETTLE_TIME_S}"),
    );
    let mut d = serve(dir.path(), "daemon", &config, false);
    let mut obs = Observer::new(&ns, 0, false);
    obs.wait_daemon(&mut d, Duration::from_secs(20));
    let mut f = Feeder::new(&ns, obs, good);

    // Synthetic time at 1 kHz, one second more than the settling time.
    let warm = f.feed_good(&mut d, settle_samples() + 1000);
    assert!(
        warm.iter().any(|e| e.is_valid()),
        "good samples never gave a VALID estimate: last {:?}\n{}",
        warm.last(),
        d.output()
    );
    let settled = *warm.last().unwrap();
    assert!(settled.is_valid(), "{settled:?}");
    println!(
        "settled at {:.1} °C (thermocouple {:.1} °C)",
        settled.t_magnet_filtered_c, good.t_magnet_c
    );

    let mut expected_invalid = 0u64;
    let mut prev = settled;
    let mut prev_sample = InverterSample {
        sequence: f.next_sequence - 1,
        timestamp_ns: f.next_timestamp_ns - f.period_ns,
        ..good
    };
    for case in cases() {
        if !good.has(case.needs) {
            println!(
                "skipped `{}`: the producer does not send that channel",
                case.name
            );
            continue;
        }
        let base = f.next_good();
        let bad = (case.bad)(base, &prev_sample);
        if bad.sequence != base.sequence {
            // The bad sample took no sequence number: the next good one reuses it.
            f.next_sequence = base.sequence;
        }
        let e = f.feed(&mut d, &[bad])[0];
        expected_invalid += 1;
        check_bad(case.name, &e, &prev, case.flag);
        // Good samples bring VALID back (after the transient hold-off, where the bad
        // sample restarted it).
        f.feed_until_valid(&mut d, 2000, case.name);
        prev = *f.feed_good(&mut d, 10).last().unwrap();
        assert!(
            prev.is_valid(),
            "{}: VALID did not last: {prev:?}",
            case.name
        );
        prev_sample = InverterSample {
            sequence: f.next_sequence - 1,
            timestamp_ns: f.next_timestamp_ns - f.period_ns,
            ..good
        };
        // Counters are exact: the good samples in between counted nothing.
        let status = f
            .observer
            .wait_status(Duration::from_secs(10), |s| s.samples_in == f.sent)
            .unwrap_or_else(|| panic!("{}: status {:?}", case.name, f.observer.last_status));
        assert_eq!(
            status.samples_invalid, expected_invalid,
            "{}: samples_invalid",
            case.name
        );
        assert_eq!(status.samples_lost, 0, "{}: samples_lost", case.name);
        assert_eq!(status.drive_state(), DriveState::Running);
    }

    // Skipped sequence numbers: counted as lost; the sample itself is good.
    f.next_sequence += 9;
    let e = f.feed_good(&mut d, 1)[0];
    assert!(e.is_valid(), "a gap alone does not invalidate: {e:?}");
    let status = f
        .observer
        .wait_status(Duration::from_secs(10), |s| s.samples_in == f.sent)
        .expect("status after the gap");
    assert_eq!(status.samples_lost, 9);
    assert_eq!(status.samples_invalid, expected_invalid);

    // A timestamp far in the future, then a normal sample, which goes back in time.
    // The voltage-model filters restart at the gap; the fusion filter predicts across it
    // (its block ends before the gap) and, when time goes back, carries on from what it
    // knew. The sample back from the future is OUT_OF_ORDER and never VALID; the estimate
    // is VALID again within a fusion block and stays near the settled value.
    let base = f.next_good();
    let future = InverterSample {
        timestamp_ns: base.timestamp_ns + 3_600_000_000_000,
        ..base
    };
    let after = f.next_good();
    let got = f.feed(&mut d, &[future, after]);
    assert!(!got[1].is_valid(), "back from the future: {:?}", got[1]);
    assert_ne!(got[1].flags & flags::OUT_OF_ORDER, 0, "{:?}", got[1]);
    expected_invalid += 1; // the sample after the jump is out of order
    let back = f.feed_until_valid(&mut d, 2000, "after the future timestamp");
    assert!(
        (back.t_magnet_filtered_c - settled.t_magnet_filtered_c).abs() < 5.0,
        "after the future timestamp: {back:?} (settled {settled:?})"
    );

    let status = f
        .observer
        .wait_status(Duration::from_secs(10), |s| s.samples_in == f.sent)
        .expect("final status");
    println!("final status: {status:?}");
    assert_eq!(status.samples_invalid, expected_invalid);
    assert_eq!(status.samples_lost, 9);
    assert!(d.try_status().is_none(), "daemon died\n{}", d.output());
    assert!(
        d.terminate(Duration::from_secs(10)).success(),
        "{}",
        d.output()
    );
    assert!(
        !d.stderr().contains("panicked"),
        "the daemon panicked\n{}",
        d.output()
    );
}

/// A bad sample's estimate: not VALID, flagged, and holding the last filtered value.
fn check_bad(name: &str, e: &TemperatureEstimate, prev: &TemperatureEstimate, flag: u32) {
    assert!(!e.is_valid(), "{name}: VALID estimate {e:?}");
    assert_ne!(
        e.flags & flag,
        0,
        "{name}: expected flag {} in {}",
        flags::FlagNames(flag),
        flags::FlagNames(e.flags)
    );
    assert_eq!(
        e.t_magnet_filtered_c.to_bits(),
        prev.t_magnet_filtered_c.to_bits(),
        "{name}: filtered value not held ({} → {})",
        prev.t_magnet_filtered_c,
        e.t_magnet_filtered_c
    );
}
