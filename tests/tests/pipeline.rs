//! Producer → daemon → client, as real processes: estimates for every (Nth) sample that
//! follow the simulated thermocouple, no loss at 20 kHz, protection that derates and
//! trips on an overheating magnet, and fail-safe plus recovery when the producer is
//! killed with `kill -9` and restarted.
//!
//! The tests take turns (one lock): each runs a 20 kHz stream, and on a 2-core machine
//! two of them at once would test the scheduler rather than pmtemp.

use std::sync::Mutex;
use std::time::{Duration, Instant};

use pmtemp_client::protection::{FailSafeAction, Protection, ProtectionConfig, ProtectionLevel};
use pmtemp_client::{Client, ClientConfig, Reading};
use pmtemp_shared::{DriveState, TemperatureEstimate, flags};
use pmtemp_tests::{
    ACCURACY_TOLERANCE_C, Observer, Proc, collect, fast_heatup, producer_args, producer_summary,
    realtime_thread, unique_namespace, write_config,
};

static SERIAL: Mutex<()> = Mutex::new(());

fn serial() -> std::sync::MutexGuard<'static, ()> {
    SERIAL.lock().unwrap_or_else(|e| e.into_inner())
}

/// Real-time settings for the daemon (granted as root or with CAP_SYS_NICE, otherwise the
/// daemon logs a warning and runs normally), and a staleness timeout that rides out the
/// 50-150 ms stalls a shared virtual machine inflicts even on SCHED_FIFO processes (a
/// stall would otherwise reset the estimator and restart its settling time).
const DAEMON_RT: &str = "staleness_timeout_ms = 500.0\n[rt]\nsched_fifo_priority = 40\n";

/// As [`DAEMON_RT`] with the production staleness timeout, for the fault test.
const DAEMON_RT_50MS: &str = "staleness_timeout_ms = 50.0\n[rt]\nsched_fifo_priority = 40\n";

fn daemon(dir: &std::path::Path, namespace: &str, extra: &str) -> Proc {
    let config = write_config(dir, namespace, 0, extra);
    Proc::pmtemp(
        "daemon",
        dir,
        &[
            "serve".into(),
            "--config".into(),
            config.display().to_string(),
        ],
    )
}

#[test]
fn estimates_arrive_for_every_nth_sample_and_follow_the_thermocouple() {
    let _turn = serial();
    // 400 estimates/s: the observer's 256-estimate buffer then rides out 640 ms stalls
    // of this (test) process on a loaded machine.
    const N: u64 = 50;
    let dir = tempfile::tempdir().unwrap();
    let ns = unique_namespace("nth");
    let mut d = daemon(
        dir.path(),
        &ns,
        &format!("publish_decimation = {N}\n{DAEMON_RT}"),
    );
    let mut obs = Observer::new(&ns, 0, true);
    obs.wait_daemon(&mut d, Duration::from_secs(20));
    let mut p = Proc::pmtemp(
        "producer",
        dir.path(),
        &producer_args(
            &ns,
            0,
            "demo-heatup",
            &[
                "--duration",
                "8",
                "--wait-for-subscribers",
                "2",
                "--rt-priority",
                "45",
            ],
        ),
    );

    let (truth, estimates) = collect(
        &mut obs,
        Duration::from_secs(60),
        |seq| seq % N == 0,
        |_, _| p.try_status().is_some(),
    );
    assert!(
        p.wait_exit(Duration::from_secs(5)).success(),
        "{}",
        p.output()
    );
    let produced = producer_summary(&p)["samples"].as_u64().unwrap();
    assert_eq!(produced, 8 * 20_000, "{}", p.output());
    let status = obs
        .wait_status(Duration::from_secs(5), |s| s.samples_in == produced)
        .unwrap_or_else(|| panic!("daemon status {:?}\n{}", obs.last_status, d.output()));
    assert_eq!(status.samples_lost, 0);
    assert!(status.estimates_out >= produced.div_ceil(N));

    // Every Nth sample, exactly, and nothing else.
    let mut more = Vec::new();
    obs.drain_estimates(&mut more);
    // Stale estimates (published when a stalled machine held the producer back for longer
    // than the timeout) are extra; every sample estimate must be there.
    let estimates: Vec<TemperatureEstimate> = estimates
        .into_iter()
        .chain(more)
        .filter(|e| e.flags & flags::STALE_INPUT == 0)
        .collect();
    let seqs: Vec<u64> = estimates.iter().map(|e| e.sample_sequence).collect();
    let expected: Vec<u64> = (0..produced.div_ceil(N)).map(|k| k * N).collect();
    assert_eq!(seqs.len(), expected.len(), "estimates received");
    assert_eq!(seqs, expected);
    assert!(
        estimates
            .windows(2)
            .all(|w| w[1].sequence == w[0].sequence + 1)
    );

    // Valid estimates match the thermocouple.
    let mut compared = 0;
    let mut worst: f64 = 0.0;
    for e in estimates.iter().filter(|e| e.is_valid()) {
        if let Some(s) = truth.get(&e.sample_sequence) {
            compared += 1;
            worst = worst.max((e.t_magnet_filtered_c - s.t_magnet_c).abs());
        }
    }
    let valid = estimates.iter().filter(|e| e.is_valid()).count();
    println!("{valid} valid estimates, {compared} compared, worst error {worst:.2} °C");
    assert!(
        valid > estimates.len() / 4,
        "only {valid} of {} valid",
        estimates.len()
    );
    assert!(
        compared > valid / 2,
        "only {compared} of {valid} had a thermocouple sample"
    );
    assert!(
        worst <= ACCURACY_TOLERANCE_C,
        "worst error {worst:.2} °C > {ACCURACY_TOLERANCE_C} °C"
    );
    assert!(
        d.terminate(Duration::from_secs(10)).success(),
        "{}",
        d.output()
    );
}

#[test]
fn no_sample_is_lost_at_20_khz_over_10_s() {
    let _turn = serial();
    let dir = tempfile::tempdir().unwrap();
    let ns = unique_namespace("noloss");
    let mut d = daemon(dir.path(), &ns, DAEMON_RT);
    let mut obs = Observer::new(&ns, 0, false);
    obs.wait_daemon(&mut d, Duration::from_secs(20));
    let mut p = Proc::pmtemp(
        "producer",
        dir.path(),
        &producer_args(
            &ns,
            0,
            "demo-heatup",
            &[
                "--rate-hz",
                "20000",
                "--duration",
                "10",
                "--wait-for-subscribers",
                "1",
                "--rt-priority",
                "45",
            ],
        ),
    );
    assert!(
        p.wait_exit(Duration::from_secs(60)).success(),
        "{}",
        p.output()
    );
    let summary = producer_summary(&p);
    let produced = summary["samples"].as_u64().unwrap();
    println!("producer: {summary}");
    assert_eq!(produced, 200_000);
    let status = obs
        .wait_status(Duration::from_secs(5), |s| s.samples_in >= produced)
        .unwrap_or_else(|| panic!("daemon status {:?}\n{}", obs.last_status, d.output()));
    println!("daemon: {status:?}");
    assert_eq!(status.samples_in, produced);
    assert_eq!(status.samples_lost, 0, "{}", d.output());
    // One estimate per sample, plus any stale ones.
    assert!(status.estimates_out >= produced);
    assert!(
        d.terminate(Duration::from_secs(10)).success(),
        "{}",
        d.output()
    );
}

fn protection() -> Protection {
    Protection::new(ProtectionConfig {
        warn_c: 80.0,
        derate_c: 90.0,
        trip_c: 105.0,
        hysteresis_c: 3.0,
        min_derate_factor: 0.2,
        fail_safe: FailSafeAction::Derate(0.3),
        ..ProtectionConfig::default()
    })
    .unwrap()
}

#[test]
fn protection_derates_and_trips_when_the_magnet_overheats() {
    let _turn = serial();
    let dir = tempfile::tempdir().unwrap();
    let scenario = dir.path().join("fast-heatup.toml");
    std::fs::write(&scenario, fast_heatup(1)).unwrap();
    let ns = unique_namespace("trip");
    let mut d = daemon(
        dir.path(),
        &ns,
        &format!("publish_decimation = 10\n{DAEMON_RT}"),
    );
    let mut obs = Observer::new(&ns, 0, true);
    obs.wait_daemon(&mut d, Duration::from_secs(20));
    let config = ClientConfig {
        namespace: ns.clone(),
        max_age: Duration::from_millis(100),
        ..Default::default()
    };
    let mut client = Client::connect(0, &config).unwrap();
    let mut prot = protection();
    let _rt = realtime_thread(30);
    let mut p = Proc::pmtemp(
        "producer",
        dir.path(),
        &producer_args(
            &ns,
            0,
            scenario.to_str().unwrap(),
            &["--wait-for-subscribers", "2", "--rt-priority", "45"],
        ),
    );

    let mut reached = Vec::new();
    let mut hottest = f64::NEG_INFINITY;
    let mut buf = Vec::new();
    let end = Instant::now() + Duration::from_secs(90);
    while Instant::now() < end && p.try_status().is_none() {
        let reading = client.wait_next(Duration::from_millis(20));
        let decision = prot.update(&reading);
        if let Some(t) = decision.transition {
            println!(
                "{:?} -> {:?}: {:?} (t_c {:?})",
                t.from, t.to, t.reason, decision.t_c
            );
            reached.push(t.to);
        }
        buf.clear();
        obs.drain_samples(&mut buf);
        hottest = buf.iter().map(|s| s.t_magnet_c).fold(hottest, f64::max);
        if decision.level == ProtectionLevel::Trip {
            assert_eq!(decision.derate_factor, 0.0);
            break;
        }
        if decision.level == ProtectionLevel::Derate {
            assert!(
                (0.2..=1.0).contains(&decision.derate_factor),
                "{decision:?}"
            );
        }
    }
    println!("levels {reached:?}, thermocouple at most {hottest:.1} °C");
    let pos = |l| reached.iter().position(|&x| x == l);
    let (derate, trip) = (pos(ProtectionLevel::Derate), pos(ProtectionLevel::Trip));
    assert!(
        derate.is_some(),
        "never derated: {reached:?}\n{}",
        d.output()
    );
    assert!(trip.is_some(), "never tripped: {reached:?}\n{}", d.output());
    assert!(derate < trip, "tripped before derating: {reached:?}");
    // The trip is real: the magnet was hot (within the accuracy) when it happened.
    assert!(
        hottest >= 105.0 - ACCURACY_TOLERANCE_C,
        "tripped at a cool magnet ({hottest} °C)"
    );
    p.terminate(Duration::from_secs(10));
    assert!(
        d.terminate(Duration::from_secs(10)).success(),
        "{}",
        d.output()
    );
}

#[test]
fn killed_producer_makes_the_drive_stale_and_protection_fail_safe_and_a_new_one_resumes() {
    let _turn = serial();
    let dir = tempfile::tempdir().unwrap();
    let ns = unique_namespace("kill");
    let stale_ms = 50;
    let mut d = daemon(
        dir.path(),
        &ns,
        &format!("publish_decimation = 10\n{DAEMON_RT_50MS}"),
    );
    let mut obs = Observer::new(&ns, 0, false);
    obs.wait_daemon(&mut d, Duration::from_secs(20));
    let config = ClientConfig {
        namespace: ns.clone(),
        max_age: Duration::from_millis(100),
        ..Default::default()
    };
    let mut client = Client::connect(0, &config).unwrap();
    let mut prot = protection();
    let _rt = realtime_thread(30);
    let scenario = dir.path().join("steady.toml");
    std::fs::write(&scenario, pmtemp_tests::STEADY_SCENARIO).unwrap();
    let start_producer = |name: &str| {
        Proc::pmtemp(
            name,
            dir.path(),
            &producer_args(
                &ns,
                0,
                scenario.to_str().unwrap(),
                &["--wait-for-subscribers", "1", "--rt-priority", "45"],
            ),
        )
    };

    // Runs until the protection sees a fresh temperature (the estimator has settled).
    let wait_fresh = |client: &mut Client, prot: &mut Protection, what: &str| {
        let end = Instant::now() + Duration::from_secs(30);
        loop {
            let r = client.wait_next(Duration::from_millis(20));
            let decision = prot.update(&r);
            if matches!(r, Reading::Fresh(_)) && decision.level != ProtectionLevel::FailSafe {
                return;
            }
            assert!(
                Instant::now() < end,
                "{what}: no fresh reading within 30 s ({r:?})"
            );
        }
    };

    let t0 = Instant::now();
    let mut p1 = start_producer("producer-1");
    wait_fresh(&mut client, &mut prot, "first producer");
    println!("first fresh reading after {:?}", t0.elapsed());
    let running = obs
        .wait_status(Duration::from_secs(5), |s| {
            s.drive_state() == DriveState::Running
        })
        .expect("running status");
    assert!(running.samples_in > 0);

    p1.kill9();
    let killed = Instant::now();
    let stale = obs
        .wait_status(Duration::from_secs(5), |s| {
            s.drive_state() == DriveState::Stale
        })
        .unwrap_or_else(|| panic!("no stale status\n{}", d.output()));
    let to_stale = killed.elapsed();
    println!("stale status {to_stale:?} after kill -9 (timeout {stale_ms} ms)");
    assert!(stale.last_sample_age_ns >= stale_ms * 1_000_000);
    // Staleness timeout + one status period + scheduling slack of a loaded machine.
    assert!(
        to_stale < Duration::from_millis(stale_ms + 100 + 900),
        "{to_stale:?}"
    );

    // The daemon publishes a stale estimate; the protection goes fail-safe.
    let end = Instant::now() + Duration::from_secs(3);
    let mut saw_stale_flag = false;
    loop {
        let r = client.wait_next(Duration::from_millis(20));
        if let Reading::Invalid(e) = r {
            saw_stale_flag |= e.flags & flags::STALE_INPUT != 0;
        }
        let decision = prot.update(&r);
        if decision.level == ProtectionLevel::FailSafe {
            assert!(decision.derate_factor <= 0.3);
            assert!(decision.t_c.is_none());
            break;
        }
        assert!(Instant::now() < end, "protection did not fail safe: {r:?}");
    }
    println!(
        "fail-safe {:?} after kill -9 (stale flag seen: {saw_stale_flag})",
        killed.elapsed()
    );

    // A new producer (sequence from 0): the same daemon and client resume by themselves.
    let p2 = start_producer("producer-2");
    let resumed = obs
        .wait_status(Duration::from_secs(10), |s| {
            s.drive_state() == DriveState::Running && s.samples_in > running.samples_in
        })
        .unwrap_or_else(|| panic!("daemon did not resume\n{}", d.output()));
    let t1 = Instant::now();
    wait_fresh(&mut client, &mut prot, "restarted producer");
    println!("fresh again {:?} after the restart", t1.elapsed());
    let after = obs.poll_status().unwrap_or(resumed);
    assert_eq!(
        after.samples_lost, 0,
        "a restart is a new stream, not a loss"
    );
    drop(p2);
    assert!(
        d.terminate(Duration::from_secs(10)).success(),
        "{}",
        d.output()
    );
}

#[test]
fn a_replayed_recording_is_published_row_by_row_at_its_own_pace() {
    let _turn = serial();
    let dir = tempfile::tempdir().unwrap();
    let csv = dir.path().join("bench.csv");
    let rows = 3000;
    let mut text =
        String::from("# pole_pairs=4\nt_s,id_a,iq_a,vd_ref_v,vq_ref_v,omega_e_rad_s,t_magnet_c\n");
    for k in 0..rows {
        // 10 kHz, a steady point at 3000 min^-1 (ωe = 1257 rad/s).
        text.push_str(&format!(
            "{},-100,160,-75,105,1256.6,{}\n",
            k as f64 * 1e-4,
            60.0 + k as f64 * 1e-3
        ));
    }
    std::fs::write(&csv, text).unwrap();
    let ns = unique_namespace("replay");
    let mut d = daemon(dir.path(), &ns, DAEMON_RT);
    let mut obs = Observer::new(&ns, 0, true);
    obs.wait_daemon(&mut d, Duration::from_secs(20));
    let mut p = Proc::pmtemp(
        "producer",
        dir.path(),
        &[
            "produce".into(),
            "--namespace".into(),
            ns.clone(),
            "--replay".into(),
            csv.display().to_string(),
            "--wait-for-subscribers".into(),
            "2".into(),
        ],
    );
    let (truth, _) = collect(
        &mut obs,
        Duration::from_secs(30),
        |_| true,
        |_, _| p.try_status().is_some(),
    );
    assert!(
        p.wait_exit(Duration::from_secs(5)).success(),
        "{}",
        p.output()
    );
    let summary = producer_summary(&p);
    assert_eq!(summary["samples"].as_u64(), Some(rows));
    // Paced by the file's t_s: 3000 rows at 10 kHz take 0.3 s.
    let elapsed = summary["elapsed_s"].as_f64().unwrap();
    assert!(elapsed >= 0.29, "replayed too fast: {elapsed} s");
    let status = obs
        .wait_status(Duration::from_secs(5), |s| s.samples_in == rows)
        .unwrap_or_else(|| panic!("{:?}\n{}", obs.last_status, d.output()));
    assert_eq!(status.samples_lost, 0);
    // Row k arrives as sequence k, the thermocouple column carried along.
    let s = truth.get(&1234).expect("sample 1234 observed");
    assert!((s.t_magnet_c - (60.0 + 1.234)).abs() < 1e-9);
    assert_eq!(s.vq_ref_v, 105.0);
    assert!(
        d.terminate(Duration::from_secs(10)).success(),
        "{}",
        d.output()
    );
}
