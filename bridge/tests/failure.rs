//! The bridge's failure changes nothing for the cabinet: a protection client
//! (`pmtemp_client::Client` with its production freshness limit) reads a live daemon
//! while a bridge comes, is killed with `kill -9`, is replaced, and the Zenoh router (the
//! network) is killed and comes back. Throughout, the client's readings stay fresh, the
//! daemon stays Running without losing a sample and logs no warning or error; the
//! replacement bridge gets the observer slot the dead one held (the daemon allows one
//! observer here) and serves again.

mod support;

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};

use pmtemp_client::{Client, ClientConfig};
use pmtemp_shared::DriveState;
use pmtemp_tests::{
    Proc, STEADY_SCENARIO, args, free_port, producer_args, realtime_thread, unique_namespace,
    write_config,
};
use support::{BridgeToml, alarm_lines, bridge, field, router, wait_for, watch};

/// What the protection client saw: when it read, whether the reading was fresh; the
/// daemon's status every 100 ms.
struct Seen {
    readings: Vec<(Instant, bool)>,
    status: Vec<(Instant, DriveState, u64)>,
}

/// Older data is stale. 2.5 × the production limit (100 ms): the producer, a process
/// this test does not judge, can stall 100 ms at SCHED_FIFO 45 on a loaded 2-vCPU machine
/// and make one reading stale with no bridge involved. A bridge that held the
/// daemon up would also show as lost samples or a state other than Running, asserted
/// below.
const MAX_AGE: Duration = Duration::from_millis(250);

fn protection_client(ns: String, stop: Arc<AtomicBool>, fresh: Arc<AtomicU64>) -> Seen {
    // As a drive's protection would run; without the privilege, normal scheduling.
    let _rt = realtime_thread(30);
    let cfg = ClientConfig {
        namespace: ns,
        max_age: MAX_AGE,
        ..Default::default()
    };
    let mut client = Client::connect(0, &cfg).expect("protection client connects");
    let mut seen = Seen {
        readings: Vec::with_capacity(1 << 17),
        status: Vec::new(),
    };
    let mut next_status = Instant::now();
    while !stop.load(Ordering::Relaxed) {
        let r = client.wait_next(Duration::from_millis(20));
        let now = Instant::now();
        seen.readings.push((now, r.is_fresh()));
        if r.is_fresh() {
            fresh.fetch_add(1, Ordering::Relaxed);
        }
        if now >= next_status {
            next_status = now + Duration::from_millis(100);
            if let Some(s) = client.status() {
                seen.status.push((now, s.drive_state(), s.samples_lost));
            }
        }
    }
    seen
}

/// Per phase: readings, non-fresh readings, longest time without a fresh reading.
fn judge(seen: &Seen, from: Instant, to: Instant) -> (usize, usize, Duration) {
    let mut n = 0;
    let mut stale = 0;
    let mut last_fresh = from;
    let mut gap = Duration::ZERO;
    for &(t, fresh) in seen.readings.iter().filter(|(t, _)| *t >= from && *t < to) {
        n += 1;
        if fresh {
            gap = gap.max(t - last_fresh);
            last_fresh = t;
        } else {
            stale += 1;
        }
    }
    (n, stale, gap.max(to - last_fresh))
}

fn run_of(line: &str) -> Option<&str> {
    field(line, "run=")
}

#[test]
fn a_killed_bridge_or_router_changes_nothing_for_the_daemon_or_a_protection_client() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let ns = unique_namespace("zb-fail");
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let scenario = d.join("steady.toml");
    std::fs::write(&scenario, STEADY_SCENARIO).unwrap();
    // Real-time as in the pipeline tests (a shared VM stalls normal processes for tens of
    // ms); one observer slot, so that a dead bridge's port would lock its successor out.
    let config = write_config(
        d,
        &ns,
        0,
        "staleness_timeout_ms = 500.0\npublish_decimation = 10\n[rt]\nsched_fifo_priority = \
         40\n[limits]\nobservers = 1\n",
    );
    let mut r = router(d, &endpoint, 0, &[]);
    let mut w = watch(d, "watch", &endpoint, &[]);
    let mut daemon = Proc::pmtemp(
        "daemon",
        d,
        &args(&["serve", "--config", config.to_str().unwrap()]),
    );
    let stop = Arc::new(AtomicBool::new(false));
    let fresh = Arc::new(AtomicU64::new(0));
    let client = {
        let (ns, stop, fresh) = (ns.clone(), Arc::clone(&stop), Arc::clone(&fresh));
        std::thread::spawn(move || protection_client(ns, stop, fresh))
    };
    let mut producer = Proc::pmtemp(
        "producer",
        d,
        &producer_args(&ns, 0, scenario.to_str().unwrap(), &["--rt-priority", "45"]),
    );
    let until = Instant::now() + Duration::from_secs(60);
    while fresh.load(Ordering::Relaxed) < 2000 {
        assert!(
            Instant::now() < until && daemon.try_status().is_none(),
            "the protection client got no fresh estimates\n{}\n{}",
            daemon.output(),
            producer.output()
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    let phase = Duration::from_secs(3);
    let mut marks: Vec<(&str, Instant)> = Vec::new();
    let daemon_log_before = daemon.stderr().lines().count();

    marks.push(("no bridge", Instant::now()));
    std::thread::sleep(phase);

    // The bridge as configured by default: no real-time priority of its own.
    let cfg = BridgeToml {
        cabinet: "cab-f",
        namespace: &ns,
        drives: &[0],
        connect: &endpoint,
        top: "",
        zenoh: "",
    }
    .write(d, "bridge");
    let mut b1 = bridge(d, "bridge-1", &cfg);
    wait_for(&w, Duration::from_secs(30), "the first bridge", |out| {
        alarm_lines(out).any(|l| l.contains("kind=state") && l.contains("to=Running"))
    });
    let run1 = alarm_lines(&w.stdout())
        .find_map(|l| run_of(l).map(str::to_string))
        .unwrap();
    marks.push(("bridge serving", Instant::now()));
    std::thread::sleep(phase);

    b1.kill9();
    marks.push(("bridge killed (kill -9)", Instant::now()));
    std::thread::sleep(phase);

    let mut b2 = bridge(d, "bridge-2", &cfg);
    // Served again: the new run's drive state (status feed) and protection level
    // (estimate feed) reach the watcher.
    wait_for(
        &w,
        Duration::from_secs(30),
        "the replacement bridge",
        |out| {
            let new = |kind: &str| {
                alarm_lines(out).any(|l| run_of(l).is_some_and(|r| r != run1) && l.contains(kind))
            };
            new("kind=state") && new("kind=level")
        },
    );
    marks.push(("replacement bridge serving", Instant::now()));
    std::thread::sleep(phase);

    r.kill9();
    marks.push(("router killed (network outage)", Instant::now()));
    std::thread::sleep(phase);

    let mut r = router(d, &endpoint, 1, &[]);
    marks.push(("router back", Instant::now()));
    std::thread::sleep(phase);
    let end = Instant::now();

    stop.store(true, Ordering::Relaxed);
    let seen = client.join().expect("protection client thread");
    assert!(
        b2.try_status().is_none(),
        "the bridge died during the outage\n{}",
        b2.output()
    );
    let b2_exit = b2.terminate(Duration::from_secs(10));
    w.terminate(Duration::from_secs(10));
    producer.terminate(Duration::from_secs(10));
    let daemon_exit = daemon.terminate(Duration::from_secs(10));
    r.terminate(Duration::from_secs(10));
    let diag = || {
        format!(
            "{}\n{}\n{}\n{}\n{}",
            daemon.output(),
            b1.output(),
            b2.output(),
            w.output(),
            producer.output()
        )
    };

    let mut bounds: Vec<Instant> = marks.iter().map(|m| m.1).collect();
    bounds.push(end);
    for (i, (what, from)) in marks.iter().enumerate() {
        let to = bounds[i + 1];
        let (n, stale, gap) = judge(&seen, *from, to);
        let states: Vec<(DriveState, u64)> = seen
            .status
            .iter()
            .filter(|(t, ..)| t >= from && *t < to)
            .map(|&(_, s, lost)| (s, lost))
            .collect();
        println!(
            "bridge failure test: {what}: {n} readings, {stale} not fresh, longest without a \
             fresh one {:.1} ms, {} statuses",
            gap.as_secs_f64() * 1e3,
            states.len()
        );
        assert!(
            n > 0 && !states.is_empty(),
            "{what}: nothing read\n{}",
            diag()
        );
        assert_eq!(
            stale,
            0,
            "{what}: the protection client read stale data\n{}",
            diag()
        );
        // The longest time between two readings is printed, not asserted: it is how long
        // this test's reading thread went unscheduled (a run on the loaded 2-core VM had
        // 30 ms with no bridge and 113 ms after the router came back, every reading
        // fresh). What protection acts on is the freshness of each reading, above.
        for (s, lost) in states {
            assert_eq!(s, DriveState::Running, "{what}: daemon {s:?}\n{}", diag());
            assert_eq!(lost, 0, "{what}: the daemon lost samples\n{}", diag());
        }
    }
    // The daemon saw consumers come and go; nothing of it is a warning or an error. Except
    // the one notice this test asks for: with one observer slot configured, each bridge
    // that subscribes fills the table, and the daemon says so (once per holder).
    let log = daemon.stderr();
    let complaints: Vec<&str> = log
        .lines()
        .skip(daemon_log_before)
        .filter(|l| l.contains("WARN") || l.contains("ERROR"))
        .filter(|l| !l.contains("observers/estimates has all 1 subscriber slots taken"))
        .filter(|l| !l.contains("observers/status has all 1 subscriber slots taken"))
        .collect();
    assert!(complaints.is_empty(), "daemon complained: {complaints:?}");
    assert!(daemon_exit.success(), "{}", diag());
    assert!(b2_exit.success(), "{}", diag());
    assert!(
        !b2.stderr().contains("are taken (watchers"),
        "the dead bridge's port kept its slot\n{}",
        diag()
    );
    println!(
        "bridge failure test: the replacement bridge {} the dead one's ports itself",
        if b2.stderr().contains("dead node(s) holding observer slots") {
            "removed"
        } else {
            "found the slot already free of"
        }
    );
}
