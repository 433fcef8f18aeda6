//! Process faults with real processes and `kill -9`, beyond what `pipeline.rs` (producer
//! killed → stale → fail-safe → a new producer resumes) and `daemon.rs` (a killed daemon
//! restarts) cover:
//!
//! * the daemon killed under a running producer and a connected client: the client reads
//!   stale and its protection fails safe; a restarted daemon is picked up by the same
//!   `Client` by itself, and the dead daemon's node is gone from `Node::list`; a clean
//!   stop afterwards is announced to the client by a last STALE_INPUT estimate;
//! * producer and daemon killed together: both restart on the leftovers, estimates flow
//!   again, no node of a killed process remains, and after a clean stop none of the
//!   drive's services is left in the system.

mod faults_support;

use std::time::{Duration, Instant};

use faults_support::{
    existing_services, nodes_of_pid, serial, serve, steady_scenario, write_daemon_config,
};
use pmtemp_client::protection::{FailSafeAction, Protection, ProtectionConfig, ProtectionLevel};
use pmtemp_client::{Client, ClientConfig, Reading};
use pmtemp_shared::DriveState;
use pmtemp_tests::{Observer, Proc, producer_args, realtime_thread, unique_namespace};

/// Staleness timeout that rides out the stalls of a loaded 2-core machine, and real-time
/// priority where granted (as in `pipeline.rs`).
const DAEMON_TOP: &str = "staleness_timeout_ms = 500.0\npublish_decimation = 10\n\
                          [rt]\nsched_fifo_priority = 40\n";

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

fn producer(dir: &std::path::Path, ns: &str, name: &str) -> Proc {
    let scenario = steady_scenario(dir);
    Proc::pmtemp(
        name,
        dir,
        &producer_args(
            ns,
            0,
            scenario.to_str().unwrap(),
            &["--wait-for-subscribers", "1", "--rt-priority", "45"],
        ),
    )
}

/// Reads until the protection sees a fresh temperature (the estimator has settled).
fn wait_fresh(client: &mut Client, prot: &mut Protection, what: &str, daemon: &Proc) {
    let end = Instant::now() + Duration::from_secs(40);
    loop {
        let r = client.wait_next(Duration::from_millis(20));
        let decision = prot.update(&r);
        if matches!(r, Reading::Fresh(_)) && decision.level != ProtectionLevel::FailSafe {
            return;
        }
        assert!(
            Instant::now() < end,
            "{what}: no fresh reading within 40 s ({r:?})\n{}",
            daemon.output()
        );
    }
}

#[test]
fn killed_daemon_makes_the_client_stale_and_the_same_client_picks_up_its_restart() {
    let _turn = serial();
    let dir = tempfile::tempdir().unwrap();
    let ns = unique_namespace("dkill");
    let config = write_daemon_config(dir.path(), &ns, "builtin", DAEMON_TOP, "");
    let mut d1 = serve(dir.path(), "daemon-1", &config, false);
    let mut obs = Observer::new(&ns, 0, false);
    obs.wait_daemon(&mut d1, Duration::from_secs(20));
    let max_age = Duration::from_millis(100);
    let mut client = Client::connect(
        0,
        &ClientConfig {
            namespace: ns.clone(),
            max_age,
            ..Default::default()
        },
    )
    .unwrap();
    let mut prot = protection();
    let _rt = realtime_thread(30);
    let mut p = producer(dir.path(), &ns, "producer");
    wait_fresh(&mut client, &mut prot, "first daemon", &d1);
    let connects_before = client.stats().connects;

    let d1_pid = d1.pid().unwrap();
    d1.kill9();
    let killed = Instant::now();
    // Nothing announces a killed daemon: the client must notice by the estimates' age.
    let end = Instant::now() + Duration::from_secs(5);
    let reading = loop {
        let r = client.wait_next(Duration::from_millis(20));
        let decision = prot.update(&r);
        if decision.level == ProtectionLevel::FailSafe {
            assert!(decision.t_c.is_none(), "{decision:?}");
            assert!(decision.derate_factor <= 0.3, "{decision:?}");
            break r;
        }
        assert!(Instant::now() < end, "protection did not fail safe: {r:?}");
    };
    let to_fail_safe = killed.elapsed();
    println!("fail-safe {to_fail_safe:?} after kill -9 of the daemon: {reading:?}");
    assert!(
        matches!(reading, Reading::Stale { .. } | Reading::NoEstimator),
        "{reading:?}"
    );
    // max_age plus the scheduling slack of a loaded machine.
    assert!(
        to_fail_safe < max_age + Duration::from_secs(2),
        "{to_fail_safe:?}"
    );
    assert!(
        p.try_status().is_none(),
        "the producer died with the daemon\n{}",
        p.output()
    );

    // Restart: the same client object, no reconnect call.
    let restarted_at = pmtemp_service::ipc::now_ns();
    let mut d2 = serve(dir.path(), "daemon-2", &config, false);
    obs.wait_status(Duration::from_secs(20), |s| {
        s.publish_timestamp_ns > restarted_at && s.drive_state() == DriveState::Running
    })
    .unwrap_or_else(|| panic!("restarted daemon does not run\n{}", d2.output()));
    let t = Instant::now();
    wait_fresh(&mut client, &mut prot, "restarted daemon", &d2);
    println!(
        "fresh again {:?} after the restart; client stats {:?}",
        t.elapsed(),
        client.stats()
    );
    assert!(client.stats().connects >= connects_before);
    // The restarted daemon removed the killed one's node (and with it its ports).
    let left = nodes_of_pid(d1_pid);
    assert!(left.is_empty(), "left behind after the restart: {left:?}");

    // A clean stop (SIGTERM) is announced: a last estimate flagged STALE_INPUT, so that
    // the client fails safe at once rather than after max_age.
    assert!(
        d2.terminate(Duration::from_secs(10)).success(),
        "{}",
        d2.output()
    );
    let end = Instant::now() + Duration::from_secs(3);
    loop {
        let r = client.wait_next(Duration::from_millis(20));
        let last = match &r {
            Reading::Invalid(e) => Some(*e),
            Reading::Stale { last, .. } => *last,
            _ => None,
        };
        if last.is_some_and(|e| e.flags & pmtemp_shared::flags::STALE_INPUT != 0) {
            assert_eq!(prot.update(&r).level, ProtectionLevel::FailSafe);
            break;
        }
        assert!(Instant::now() < end, "no shutdown estimate: {r:?}");
    }
    p.terminate(Duration::from_secs(10));
}

#[test]
fn producer_and_daemon_killed_together_restart_on_their_leftovers_and_leave_nothing() {
    let _turn = serial();
    let dir = tempfile::tempdir().unwrap();
    let ns = unique_namespace("bothkill");
    let config = write_daemon_config(dir.path(), &ns, "builtin", DAEMON_TOP, "");
    let killed_pids = {
        let mut d = serve(dir.path(), "daemon-1", &config, false);
        let mut obs = Observer::new(&ns, 0, false);
        obs.wait_daemon(&mut d, Duration::from_secs(20));
        let mut p = producer(dir.path(), &ns, "producer-1");
        obs.wait_status(Duration::from_secs(20), |s| s.samples_in > 20_000)
            .unwrap_or_else(|| panic!("no stream\n{}\n{}", d.output(), p.output()));
        let pids = [d.pid().unwrap(), p.pid().unwrap()];
        // Mid-stream, both at once: every port and segment they had stays behind.
        d.signal(libc::SIGKILL);
        p.signal(libc::SIGKILL);
        d.kill9();
        p.kill9();
        // Leftovers to restart on (unless another iceoryx2 process on this machine
        // already cleaned them: any node creation removes every dead node).
        for pid in pids {
            println!("left by pid {pid}: {:?}", nodes_of_pid(pid));
        }
        pids
    };

    // Restarts must not fail on the leftovers.
    let mut d = serve(dir.path(), "daemon-2", &config, false);
    let mut obs = Observer::new(&ns, 0, false);
    let restarted_at = pmtemp_service::ipc::now_ns();
    obs.wait_status(Duration::from_secs(20), |s| {
        s.publish_timestamp_ns > restarted_at
    })
    .unwrap_or_else(|| panic!("restarted daemon publishes nothing\n{}", d.output()));
    let mut p = producer(dir.path(), &ns, "producer-2");
    let running = obs
        .wait_status(Duration::from_secs(20), |s| {
            s.drive_state() == DriveState::Running && s.samples_in > 20_000
        })
        .unwrap_or_else(|| {
            panic!(
                "no stream after the restart\n{}\n{}",
                d.output(),
                p.output()
            )
        });
    assert!(running.estimates_out > 0);
    for pid in killed_pids {
        let left = nodes_of_pid(pid);
        assert!(left.is_empty(), "left behind after the restart: {left:?}");
    }

    // A clean stop of everything removes every service of the drive.
    assert!(
        p.terminate(Duration::from_secs(10)).success(),
        "{}",
        p.output()
    );
    assert!(
        d.terminate(Duration::from_secs(10)).success(),
        "{}",
        d.output()
    );
    drop(obs);
    let end = Instant::now() + Duration::from_secs(5);
    let mut left = existing_services(&ns, 0);
    while !left.is_empty() && Instant::now() < end {
        std::thread::sleep(Duration::from_millis(50));
        left = existing_services(&ns, 0);
    }
    assert!(
        left.is_empty(),
        "services left after a clean stop: {left:?}"
    );
}
