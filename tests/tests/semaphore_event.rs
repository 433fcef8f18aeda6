//! The semaphore event trigger (`ipc::sem`) end to end, as real processes: a daemon with
//! `wait = { strategy = "semaphore" }` serving two drives that one producer publishes
//! with `--event semaphore`, and `pmtemp loadtest --event socket,semaphore` next to the
//! socket baseline. Samples flow, nothing is lost, the daemon's alarm thread still wakes
//! it for the staleness deadline when the samples stop, and every process stops cleanly
//! on SIGTERM. Not a performance test: no latency or CPU bound is asserted.
//!
//! Each test has its own namespace; the semaphore services live under their own iceoryx2
//! prefix (`ipc::sem::PREFIX`), and stopping the processes removes them.

use std::sync::Mutex;
use std::time::{Duration, Instant};

use pmtemp_service::ipc;
use pmtemp_shared::DriveState;
use pmtemp_tests::{Observer, Proc, producer_args, producer_summary, unique_namespace};
use serde_json::Value;

static SERIAL: Mutex<()> = Mutex::new(());

fn serial() -> std::sync::MutexGuard<'static, ()> {
    SERIAL.lock().unwrap_or_else(|e| e.into_inner())
}

#[test]
fn the_semaphore_daemon_serves_two_drives_without_loss_and_still_notices_staleness() {
    let _turn = serial();
    let dir = tempfile::tempdir().unwrap();
    let ns = unique_namespace("sem");
    let config = dir.path().join("pmtemp.toml");
    // A staleness timeout that rides out the stalls of a shared machine.
    std::fs::write(
        &config,
        format!(
            "namespace = \"{ns}\"\nlog_level = \"info\"\nstaleness_timeout_ms = 500.0\n\
             wait = {{ strategy = \"semaphore\" }}\n\n[[drives]]\nid = 0\ntables = \
             \"builtin\"\n\n[[drives]]\nid = 1\ntables = \"builtin\"\n"
        ),
    )
    .unwrap();
    let mut daemon = Proc::pmtemp(
        "daemon",
        dir.path(),
        &[
            "serve".into(),
            "--config".into(),
            config.display().to_string(),
        ],
    );
    let mut obs = [Observer::new(&ns, 0, false), Observer::new(&ns, 1, false)];
    for o in &mut obs {
        o.wait_daemon(&mut daemon, Duration::from_secs(20));
    }
    // The daemon notifies drive 0's semaphore estimate events; listen on them from here.
    let sem_node = ipc::sem::create_node("pmtemp-test-sem-listener").unwrap();
    let sem_svc = ipc::sem::estimate_wake_service(&sem_node, &ns, 0).unwrap();
    let sem_listener = ipc::sem::listener(&sem_svc).unwrap();

    let scenario = dir.path().join("steady.toml");
    std::fs::write(&scenario, pmtemp_tests::STEADY_SCENARIO).unwrap();
    let mut producer = Proc::pmtemp(
        "producer",
        dir.path(),
        &producer_args(
            &ns,
            0,
            scenario.to_str().unwrap(),
            &[
                "--drives",
                "2",
                "--event",
                "semaphore",
                "--notify",
                "every",
                "--rate-hz",
                "2000",
                "--duration",
                "2",
                "--wait-for-subscribers",
                "1",
            ],
        ),
    );
    let mut wakeups = 0u64;
    let end = Instant::now() + Duration::from_secs(60);
    while producer.try_status().is_none() {
        wakeups += sem_listener.try_wait(|_| {}).unwrap_or(0);
        assert!(
            Instant::now() < end,
            "producer did not finish\n{}",
            producer.output()
        );
        std::thread::sleep(Duration::from_millis(2));
    }
    let status = producer.wait_exit(Duration::from_secs(1));
    assert!(status.success(), "{}", producer.output());
    let summary = producer_summary(&producer);
    println!("producer: {summary}");
    let produced = summary["samples"].as_u64().unwrap();
    assert_eq!(produced, 4000, "2 s at 2 kHz per drive");
    assert!(summary["notifications"].as_u64().unwrap() >= produced);
    assert_eq!(summary["notify_errors"].as_u64(), Some(0));

    for (drive, o) in obs.iter_mut().enumerate() {
        let s = o
            .wait_status(Duration::from_secs(10), |s| s.samples_in >= produced)
            .unwrap_or_else(|| {
                panic!(
                    "drive {drive}: daemon status {:?}\n{}",
                    o.last_status,
                    daemon.output()
                )
            });
        println!("drive {drive}: {s:?}");
        assert_eq!(s.samples_in, produced, "drive {drive}");
        assert_eq!(s.samples_lost, 0, "drive {drive}\n{}", daemon.output());
        assert!(s.estimates_out >= produced, "drive {drive}: {s:?}");
    }
    wakeups += sem_listener.try_wait(|_| {}).unwrap_or(0);
    assert!(
        wakeups > 0,
        "no semaphore estimate notification reached the test"
    );

    // No more samples: only the alarm thread can wake the daemon for the staleness
    // deadline, so a stale status shows it does.
    for (drive, o) in obs.iter_mut().enumerate() {
        o.wait_status(Duration::from_secs(20), |s| {
            s.drive_state() == DriveState::Stale
        })
        .unwrap_or_else(|| {
            panic!(
                "drive {drive} never went stale: {:?}\n{}",
                o.last_status,
                daemon.output()
            )
        });
    }
    assert!(
        daemon.terminate(Duration::from_secs(10)).success(),
        "{}",
        daemon.output()
    );
    assert!(
        daemon.stderr().contains("wait strategy Semaphore"),
        "{}",
        daemon.output()
    );
}

/// The sample wake-up service has room for two listeners; a daemon killed with `kill -9`
/// leaves its listener behind until the dead-node cleanup of the semaphore service type
/// removes it. Two kills in a row would fill both places if that cleanup did not run,
/// so the third daemon starting and serving a producer shows that it does.
#[test]
fn a_semaphore_daemon_killed_twice_with_sigkill_is_replaced_and_serves_again() {
    let _turn = serial();
    let dir = tempfile::tempdir().unwrap();
    let ns = unique_namespace("semkill");
    let config = pmtemp_tests::write_config(
        dir.path(),
        &ns,
        0,
        "staleness_timeout_ms = 500.0\nwait = { strategy = \"semaphore\" }",
    );
    let start = |name: &str| {
        Proc::pmtemp(
            name,
            dir.path(),
            &[
                "serve".into(),
                "--config".into(),
                config.display().to_string(),
            ],
        )
    };
    let mut obs = Observer::new(&ns, 0, false);
    for k in 0..2 {
        let mut d = start(&format!("daemon-{k}"));
        obs.wait_daemon(&mut d, Duration::from_secs(20));
        d.kill9();
    }
    let mut d = start("daemon-2");
    obs.wait_daemon(&mut d, Duration::from_secs(20));
    let mut producer = Proc::pmtemp(
        "producer",
        dir.path(),
        &producer_args(
            &ns,
            0,
            "demo-heatup",
            &[
                "--event",
                "semaphore",
                "--rate-hz",
                "2000",
                "--duration",
                "1",
                "--wait-for-subscribers",
                "1",
            ],
        ),
    );
    assert!(
        producer.wait_exit(Duration::from_secs(60)).success(),
        "{}",
        producer.output()
    );
    let produced = producer_summary(&producer)["samples"].as_u64().unwrap();
    assert_eq!(produced, 2000);
    let s = obs
        .wait_status(Duration::from_secs(10), |s| s.samples_in >= produced)
        .unwrap_or_else(|| panic!("status {:?}\n{}", obs.last_status, d.output()));
    assert_eq!(s.samples_in, produced);
    assert_eq!(s.samples_lost, 0, "{}", d.output());
    assert!(
        d.terminate(Duration::from_secs(10)).success(),
        "{}",
        d.output()
    );
}

#[test]
fn loadtest_runs_the_semaphore_event_side_by_side_with_the_default_and_sockets() {
    let _turn = serial();
    let dir = tempfile::tempdir().unwrap();
    let report = dir.path().join("report");
    let args: Vec<String> = [
        "loadtest",
        "--rate",
        "1000",
        "--duration",
        "2",
        "--floor-s",
        "0",
        "--transport",
        "both",
        "--wait",
        "event",
        "--event",
        "socket,semaphore",
        "--json",
        "--require-zero-loss",
        "--report",
        report.to_str().unwrap(),
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    let mut p = Proc::pmtemp("loadtest", dir.path(), &args);
    assert!(
        p.wait_exit(Duration::from_secs(240)).success(),
        "{}",
        p.output()
    );
    let json: Value = serde_json::from_str(&p.stdout())
        .unwrap_or_else(|e| panic!("--json output does not parse: {e}\n{}", p.output()));
    let runs = json["runs"].as_array().expect("runs");
    let labels: Vec<&str> = runs.iter().filter_map(|r| r["label"].as_str()).collect();
    assert_eq!(
        labels,
        [
            "iceoryx2 event/event 1 kHz",
            "iceoryx2(sem) event/event 1 kHz",
            "uds event/event 1 kHz"
        ],
        "{json}"
    );
    for run in runs {
        let label = run["label"].as_str().unwrap();
        assert_eq!(run["zero_loss"], true, "{label}: {run}");
        let samples = run["producer"]["samples"].as_f64().unwrap();
        assert!((samples - 2000.0).abs() <= 20.0, "{label}: {samples}");
        let sub = &run["subscriber"];
        assert_eq!(
            sub["daemon"]["samples_in"].as_f64(),
            Some(samples),
            "{label}"
        );
        assert_eq!(
            sub["sample_to_estimate"]["count"].as_f64(),
            Some(samples),
            "{label}: an estimate per sample"
        );
        assert_eq!(
            sub["sample_to_subscriber"]["count"].as_f64(),
            Some(samples),
            "{label}: every estimate reached the subscriber"
        );
        for k in [
            "producer_us_per_sample",
            "daemon_us_per_sample",
            "subscriber_us_per_sample",
        ] {
            assert!(
                run["cpu"][k].as_f64().is_some_and(|v| v >= 0.0),
                "{label}: {k} in {}",
                run["cpu"]
            );
        }
    }
    assert_eq!(runs[1]["spec"]["event"], "semaphore");
    let ratios = json["ratios"].as_array().expect("ratios");
    assert_eq!(ratios.len(), 2, "uds ÷ each iceoryx2 trigger: {json}");
    let er = json["event_ratios"].as_array().expect("event_ratios");
    assert_eq!(er.len(), 1, "{json}");
    assert!(er[0]["sample_to_estimate_p99"].as_f64().unwrap() > 0.0);
    let md = std::fs::read_to_string(report.join("loadtest.md")).unwrap();
    assert!(md.contains("default event ÷ semaphore event"), "{md}");
}
