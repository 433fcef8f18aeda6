//! One producer per drive, with real processes:
//!
//! * a second `pmtemp produce` on a drive that already has one is refused by iceoryx2
//!   (`qos::SAMPLE_MAX_PUBLISHERS` = 1) and says which node holds the drive; the first
//!   stream goes on, VALID, untouched; after a `kill -9` of the first producer a new one
//!   takes over (a restart, not a second producer);
//! * on a samples service someone else created allowing two publishers, both producers
//!   publish: the daemon sees two publisher identities interleave, the drive goes to
//!   `Fault` with both producers (pids) in its status, and no VALID estimate is made of
//!   both motors' data; once the second one stops, the first one's stream is estimated
//!   again.
//!
//! The producers simulate two different motors (magnet at 60 °C and at 95 °C), so that a
//! mixed stream would be visible, at 5 kHz to spare the 2-core machine.

mod faults_support;

use std::time::{Duration, Instant};

use faults_support::{serial, serve, write_daemon_config};
use iceoryx2::prelude::*;
use pmtemp_service::ipc;
use pmtemp_shared::{DriveState, InverterSample, ServiceNames, TemperatureEstimate, qos};
use pmtemp_tests::{Observer, Proc, collect, producer_args, unique_namespace};

const DAEMON_TOP: &str = "staleness_timeout_ms = 500.0\npublish_decimation = 5\n\
                          [rt]\nsched_fifo_priority = 40\n";

fn scenario(dir: &std::path::Path, name: &str, magnet_c: f64) -> String {
    let text = format!(
        "name = \"{name}\"\ndescription = \"3000 min^-1, id -100 A, iq 160 A\"\nseed = 7\n\
         sample_rate_hz = 5000\n\n[thermal]\ncoolant_c = {magnet_c}\ninitial_magnet_c = \
         {magnet_c}\ninitial_winding_c = {magnet_c}\ninitial_heatsink_c = {magnet_c}\n\n\
         [[steps]]\nlabel = \"steady\"\nspeed_rpm = 3000\nid_a = -100\niq_a = 160\nhold_s = 60\n"
    );
    let path = dir.join(format!("{name}.toml"));
    std::fs::write(&path, text).unwrap();
    path.display().to_string()
}

fn producer(dir: &std::path::Path, ns: &str, name: &str, scenario: &str, wait: bool) -> Proc {
    let extra: &[&str] = if wait {
        &["--wait-for-subscribers", "1", "--rt-priority", "45"]
    } else {
        &["--rt-priority", "45"]
    };
    Proc::pmtemp(name, dir, &producer_args(ns, 0, scenario, extra))
}

/// Collects estimates until `n` VALID ones arrived after `after_ns` (sample time).
fn valid_after(obs: &mut Observer, after_ns: u64, n: usize, what: &str, procs: &[&Proc]) {
    let (_, est) = collect(
        obs,
        Duration::from_secs(30),
        |_| false,
        |e, _| {
            e.iter()
                .filter(|e| e.is_valid() && e.sample_timestamp_ns > after_ns)
                .count()
                >= n
        },
    );
    let valid: Vec<&TemperatureEstimate> = est
        .iter()
        .filter(|e| e.is_valid() && e.sample_timestamp_ns > after_ns)
        .collect();
    assert!(
        valid.len() >= n,
        "{what}: {} VALID estimates of {} in 30 s\n{}",
        valid.len(),
        est.len(),
        procs.iter().map(|p| p.output()).collect::<String>()
    );
    for e in valid {
        assert!(
            (e.t_magnet_filtered_c - 60.0).abs() < 15.0,
            "{what}: VALID {:.1} °C is not the 60 °C motor's",
            e.t_magnet_filtered_c
        );
    }
}

#[test]
fn a_second_producer_on_a_drive_is_refused_and_names_the_first_and_a_restart_is_not() {
    let _turn = serial();
    let dir = tempfile::tempdir().unwrap();
    let ns = unique_namespace("prod2");
    let cool = scenario(dir.path(), "cool", 60.0);
    let hot = scenario(dir.path(), "hot", 95.0);
    let config = write_daemon_config(dir.path(), &ns, "builtin", DAEMON_TOP, "");
    let mut daemon = serve(dir.path(), "daemon", &config, false);
    let mut obs = Observer::new(&ns, 0, false);
    obs.wait_daemon(&mut daemon, Duration::from_secs(20));
    let mut p1 = producer(dir.path(), &ns, "producer-1", &cool, true);
    valid_after(&mut obs, 0, 20, "first producer", &[&daemon, &p1]);

    let started = ipc::now_ns();
    let mut p2 = producer(dir.path(), &ns, "producer-2", &hot, false);
    let status = p2.wait_exit(Duration::from_secs(20));
    assert!(!status.success(), "second producer ran\n{}", p2.output());
    let err = p2.stderr();
    println!("second producer: {}", err.trim());
    let p1_pid = p1.pid().unwrap().to_string();
    for needle in [
        "drive 0",
        "another producer already publishes",
        "`pmtemp-produce-0`",
        &format!("pid {p1_pid}"),
        "Stop that process",
    ] {
        assert!(err.contains(needle), "`{needle}` missing from:\n{err}");
    }
    // The first stream goes on, estimated as before.
    valid_after(&mut obs, started, 20, "after the refusal", &[&daemon, &p1]);
    let st = obs
        .wait_status(Duration::from_secs(5), |s| {
            s.publish_timestamp_ns > started + 1_000_000
        })
        .expect("status");
    assert_eq!(st.drive_state(), DriveState::Running, "{}", st.last_error());
    assert_eq!(st.last_error(), "");
    assert!(p1.try_status().is_none(), "{}", p1.output());

    // A crashed producer leaves its publisher behind; its replacement is not refused and
    // is a restart (new identity), not a second producer.
    p1.kill9();
    let killed = ipc::now_ns();
    let mut p3 = producer(dir.path(), &ns, "producer-3", &cool, false);
    valid_after(&mut obs, killed, 20, "restarted producer", &[&daemon, &p3]);
    let st = obs
        .wait_status(Duration::from_secs(5), |s| {
            s.publish_timestamp_ns > ipc::now_ns() - 100_000_000
        })
        .expect("status");
    assert_eq!(st.drive_state(), DriveState::Running, "{}", st.last_error());
    assert_eq!(st.last_error(), "");
    assert!(p3.try_status().is_none(), "{}", p3.output());
    p3.terminate(Duration::from_secs(10));
    daemon.terminate(Duration::from_secs(10));
}

/// The samples service of drive 0 as a program with other settings would create it:
/// everything as pmtemp expects except room for two publishers.
fn two_publisher_samples_service(
    node: &Node<ipc::Svc>,
    names: &ServiceNames,
) -> iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Svc, InverterSample, ()> {
    node.service_builder(&ServiceName::new(&names.samples).unwrap())
        .publish_subscribe::<InverterSample>()
        .enable_safe_overflow(true)
        .max_publishers(2)
        .max_subscribers(qos::SAMPLE_MAX_SUBSCRIBERS)
        .subscriber_max_buffer_size(qos::SAMPLE_BUFFER)
        .history_size(0)
        .max_nodes(qos::MAX_NODES)
        .create()
        .expect("create the samples service")
}

#[test]
fn two_producers_publishing_at_once_are_a_fault_naming_both_and_never_valid() {
    let _turn = serial();
    let dir = tempfile::tempdir().unwrap();
    let ns = unique_namespace("mixed");
    let names = ServiceNames::new(&ns, 0);
    let cool = scenario(dir.path(), "cool", 60.0);
    let hot = scenario(dir.path(), "hot", 95.0);
    let node = ipc::create_node("pmtemp-test-foreign").unwrap();
    let samples_svc = two_publisher_samples_service(&node, &names);
    // Sees who published each sample, to find the second producer's first one.
    let samples = ipc::sample_subscriber(&samples_svc).unwrap();

    let config = write_daemon_config(dir.path(), &ns, "builtin", DAEMON_TOP, "");
    let mut daemon = serve(dir.path(), "daemon", &config, false);
    let mut obs = Observer::new(&ns, 0, false);
    obs.wait_daemon(&mut daemon, Duration::from_secs(20));
    let mut p1 = producer(dir.path(), &ns, "producer-1", &cool, false);

    // Every estimate, and the first sample of a second publisher.
    let mut estimates: Vec<TemperatureEstimate> = Vec::new();
    let mut first_publisher = None;
    let mut second_publisher_from_ns: Option<u64> = None;
    let mut drain = |obs: &mut Observer, estimates: &mut Vec<TemperatureEstimate>| {
        while let Ok(Some(s)) = samples.receive() {
            let id = s.header().publisher_id().value();
            let first = *first_publisher.get_or_insert(id);
            if id != first && second_publisher_from_ns.is_none() {
                second_publisher_from_ns = Some(s.payload().timestamp_ns);
            }
        }
        obs.drain_estimates(estimates);
        obs.poll_status();
        second_publisher_from_ns
    };
    let _rt = pmtemp_tests::realtime_thread(30);
    let end = Instant::now() + Duration::from_secs(30);
    while !estimates.iter().any(|e| e.is_valid()) {
        drain(&mut obs, &mut estimates);
        assert!(
            Instant::now() < end,
            "no VALID estimate from the first producer\n{}{}",
            daemon.output(),
            p1.output()
        );
        std::thread::sleep(Duration::from_millis(1));
    }

    let mut p2 = producer(dir.path(), &ns, "producer-2", &hot, false);
    let (pid1, pid2) = (p1.pid().unwrap(), p2.pid().unwrap());
    let end = Instant::now() + Duration::from_secs(20);
    let fault = loop {
        drain(&mut obs, &mut estimates);
        if let Some(s) = obs.last_status
            && s.drive_state() == DriveState::Fault
        {
            break s;
        }
        assert!(
            Instant::now() < end,
            "no Fault within 20 s (status {:?})\n{}{}{}",
            obs.last_status.map(|s| s.last_error().to_string()),
            daemon.output(),
            p1.output(),
            p2.output()
        );
        std::thread::sleep(Duration::from_millis(1));
    };
    let text = fault.last_error().to_string();
    println!("fault status: {text}");
    assert!(
        text.contains(&format!("pid {pid1}")) && text.contains(&format!("pid {pid2}")),
        "status does not name both producers (pids {pid1}, {pid2}): {text}"
    );
    // Two more seconds of both producers: the fault holds, nothing is VALID.
    let until = Instant::now() + Duration::from_secs(2);
    while Instant::now() < until {
        drain(&mut obs, &mut estimates);
        std::thread::sleep(Duration::from_millis(1));
    }
    let st = obs.last_status.expect("status");
    assert_eq!(st.drive_state(), DriveState::Fault);
    let from = drain(&mut obs, &mut estimates).expect("the second producer's samples were seen");
    let mixed: Vec<&TemperatureEstimate> = estimates
        .iter()
        .filter(|e| e.sample_timestamp_ns >= from)
        .collect();
    assert!(mixed.len() > 100, "{} estimates while mixed", mixed.len());
    let valid_mixed = mixed.iter().filter(|e| e.is_valid()).count();
    // A mixed estimate lies between the motors; a VALID one near the 60 °C motor is of
    // its samples alone, estimated before the daemon had received the second
    // producer's first sample (seen under full-suite load: 3 of 4079).
    let valid_of_both = mixed
        .iter()
        .filter(|e| {
            e.is_valid()
                && (e.t_magnet_filtered_c - 60.0).abs() > 10.0
                && (e.t_magnet_filtered_c - 95.0).abs() > 10.0
        })
        .count();
    println!(
        "{} estimates of samples since the second producer's first, {valid_mixed} VALID, \
         {valid_of_both} of them further than 10 °C from both motors",
        mixed.len()
    );
    assert_eq!(
        valid_of_both, 0,
        "VALID estimates made of both motors' data"
    );
    assert!(
        valid_mixed * 100 < mixed.len(),
        "{valid_mixed} of {} estimates VALID while two producers published",
        mixed.len()
    );
    assert!(
        daemon
            .stderr()
            .contains("two producers publish samples at once")
    );

    // The second producer stops: after a staleness timeout of the first one alone, its
    // stream is estimated again.
    p2.terminate(Duration::from_secs(10));
    let stopped = ipc::now_ns();
    let end = Instant::now() + Duration::from_secs(30);
    loop {
        drain(&mut obs, &mut estimates);
        let recovered = estimates
            .iter()
            .filter(|e| e.is_valid() && e.sample_timestamp_ns > stopped)
            .count();
        if recovered >= 20 {
            break;
        }
        assert!(
            Instant::now() < end,
            "not VALID again after the second producer stopped\n{}",
            daemon.output()
        );
        std::thread::sleep(Duration::from_millis(1));
    }
    for e in estimates.iter().filter(|e| e.is_valid()) {
        assert!(
            (e.t_magnet_filtered_c - 60.0).abs() < 15.0,
            "VALID {:.1} °C is not the 60 °C motor's",
            e.t_magnet_filtered_c
        );
    }
    // The status is published at its own period, and the fault clears one staleness
    // timeout after the last mixed sample: wait for it rather than read the last one.
    let st = obs
        .wait_status(Duration::from_secs(10), |s| {
            s.drive_state() == DriveState::Running
        })
        .unwrap_or_else(|| {
            let st = obs.last_status.expect("status");
            panic!("still {:?}: {}", st.drive_state(), st.last_error())
        });
    assert_eq!(st.drive_state(), DriveState::Running, "{}", st.last_error());
    p1.terminate(Duration::from_secs(10));
    daemon.terminate(Duration::from_secs(10));
}

#[test]
fn two_producers_on_the_uds_transport_are_a_fault_naming_both() {
    let _turn = serial();
    let dir = tempfile::tempdir().unwrap();
    let ns = unique_namespace("mixuds");
    let cool = scenario(dir.path(), "cool", 60.0);
    let hot = scenario(dir.path(), "hot", 95.0);
    let config = write_daemon_config(dir.path(), &ns, "builtin", DAEMON_TOP, "");
    let args: Vec<String> = [
        "serve",
        "--config",
        config.to_str().unwrap(),
        "--transport",
        "uds",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    let mut daemon = Proc::pmtemp("daemon", dir.path(), &args);
    // Status stays on iceoryx2 with either transport.
    let mut obs = Observer::new(&ns, 0, false);
    obs.wait_daemon(&mut daemon, Duration::from_secs(20));
    let uds = |name: &str, scenario: &str| {
        Proc::pmtemp(
            name,
            dir.path(),
            &producer_args(&ns, 0, scenario, &["--transport", "uds"]),
        )
    };
    let mut p1 = uds("producer-1", &cool);
    obs.wait_status(Duration::from_secs(20), |s| {
        s.drive_state() == DriveState::Running
    })
    .unwrap_or_else(|| panic!("not running\n{}{}", daemon.output(), p1.output()));
    let mut p2 = uds("producer-2", &hot);
    let (pid1, pid2) = (p1.pid().unwrap(), p2.pid().unwrap());
    let fault = obs
        .wait_status(Duration::from_secs(20), |s| {
            s.drive_state() == DriveState::Fault
        })
        .unwrap_or_else(|| {
            panic!(
                "no Fault\n{}{}{}",
                daemon.output(),
                p1.output(),
                p2.output()
            )
        });
    let text = fault.last_error().to_string();
    println!("uds fault status: {text}");
    assert!(
        text.contains(&format!("pid {pid1}")) && text.contains(&format!("pid {pid2}")),
        "{text}"
    );
    p2.terminate(Duration::from_secs(10));
    obs.wait_status(Duration::from_secs(20), |s| {
        s.drive_state() == DriveState::Running
    })
    .unwrap_or_else(|| panic!("no recovery\n{}", daemon.output()));
    p1.terminate(Duration::from_secs(10));
    daemon.terminate(Duration::from_secs(10));
}

/// SIGTERM ends a producer promptly, both while it publishes and while it waits for its
/// first subscriber (the target is 100 ms; 7 ms measured by hand).
/// The bound here is loose because this machine freezes for up to 100 ms by itself.
#[test]
fn sigterm_ends_a_producer_promptly_publishing_or_waiting() {
    let _turn = serial();
    let dir = tempfile::tempdir().unwrap();
    let motor = scenario(dir.path(), "term", 60.0);
    for wait in [false, true] {
        let ns = unique_namespace("term");
        let mut p = producer(dir.path(), &ns, "producer", &motor, wait);
        std::thread::sleep(Duration::from_millis(500));
        assert!(p.try_status().is_none(), "ended by itself\n{}", p.output());
        let asked = Instant::now();
        let status = p.terminate(Duration::from_millis(500));
        let took = asked.elapsed();
        assert!(status.success(), "wait {wait}: {status:?}\n{}", p.output());
        println!("wait_for_subscribers {wait}: exited {took:?} after SIGTERM");
    }
}

/// The case in full: two producers on one drive for 60 s, each stalling for
/// 100 ms at random moments (SIGSTOP/SIGCONT, as a loaded machine does), so that their
/// sequences cross again and again. No VALID estimate is made of both motors' data (it
/// would lie between them: 24 °C from either motor's truth in the run the issue
/// reports), and the drive is in `Fault` while both publish.
///
/// A VALID estimate of one motor's data alone is allowed: when a stall and a freeze of
/// this machine together silence one producer for longer than the staleness timeout,
/// the fault rightly clears and the other's stream is estimated again (seen once in a
/// full-suite run: 3 of 110 748 estimates).
#[test]
fn two_producers_with_random_stalls_never_give_a_valid_estimate_of_both_in_60_s() {
    let _turn = serial();
    let dir = tempfile::tempdir().unwrap();
    let ns = unique_namespace("stalls");
    let names = ServiceNames::new(&ns, 0);
    let long = |name: &str, magnet_c: f64| {
        let text = std::fs::read_to_string(scenario(dir.path(), name, magnet_c))
            .unwrap()
            .replace("hold_s = 60", "hold_s = 120");
        let path = dir.path().join(format!("{name}-long.toml"));
        std::fs::write(&path, text).unwrap();
        path.display().to_string()
    };
    let (cool, hot) = (long("cool", 60.0), long("hot", 95.0));
    let node = ipc::create_node("pmtemp-test-foreign").unwrap();
    let samples_svc = two_publisher_samples_service(&node, &names);
    let samples = ipc::sample_subscriber(&samples_svc).unwrap();
    let config = write_daemon_config(dir.path(), &ns, "builtin", DAEMON_TOP, "");
    let mut daemon = serve(dir.path(), "daemon", &config, false);
    let mut obs = Observer::new(&ns, 0, false);
    obs.wait_daemon(&mut daemon, Duration::from_secs(20));
    let mut p1 = producer(dir.path(), &ns, "producer-1", &cool, false);
    valid_after(&mut obs, 0, 20, "the first producer alone", &[&daemon, &p1]);

    let mut p2 = producer(dir.path(), &ns, "producer-2", &hot, false);
    // The second publisher's first sample: from then on the stream is mixed.
    let mut first_publisher = None;
    let mut mixed_from_ns: Option<u64> = None;
    let mut estimates: Vec<TemperatureEstimate> = Vec::new();
    let mut drain = |obs: &mut Observer, estimates: &mut Vec<TemperatureEstimate>| {
        while let Ok(Some(s)) = samples.receive() {
            let id = s.header().publisher_id().value();
            if id != *first_publisher.get_or_insert(id) && mixed_from_ns.is_none() {
                mixed_from_ns = Some(s.payload().timestamp_ns);
            }
        }
        obs.drain_estimates(estimates);
        obs.poll_status();
        mixed_from_ns
    };
    let _rt = pmtemp_tests::realtime_thread(30);
    let end = Instant::now() + Duration::from_secs(20);
    while drain(&mut obs, &mut estimates).is_none() {
        assert!(Instant::now() < end, "the second producer never published");
        std::thread::sleep(Duration::from_millis(1));
    }
    // Random stalls: xorshift seeded from the clock (printed, to replay a failure).
    let mut seed = ipc::now_ns() | 1;
    println!("stall seed {seed}");
    let mut next = move || {
        seed ^= seed << 13;
        seed ^= seed >> 7;
        seed ^= seed << 17;
        seed
    };
    let (mut stalls, mut valid_mixed, mut not_fault) = (0usize, 0usize, 0usize);
    // VALID estimates further than this from both motors' truth: made of both.
    const MOTOR_TOLERANCE_C: f64 = 10.0;
    let mut valid_of_both = 0usize;
    let mut checked = 0usize;
    let start = Instant::now();
    let mut next_stall = start + Duration::from_millis(200 + next() % 800);
    while start.elapsed() < Duration::from_secs(60) {
        let mixed = drain(&mut obs, &mut estimates).unwrap();
        if Instant::now() >= next_stall {
            let victim = if next() % 2 == 0 { &p1 } else { &p2 };
            victim.signal(libc::SIGSTOP);
            let stalled = Instant::now();
            while stalled.elapsed() < Duration::from_millis(100) {
                drain(&mut obs, &mut estimates);
                std::thread::sleep(Duration::from_millis(1));
            }
            victim.signal(libc::SIGCONT);
            stalls += 1;
            next_stall = Instant::now() + Duration::from_millis(200 + next() % 800);
        }
        if start.elapsed() > Duration::from_secs(2)
            && obs
                .last_status
                .is_some_and(|s| s.drive_state() != DriveState::Fault)
        {
            not_fault += 1;
        }
        for e in &estimates[checked..] {
            if e.sample_timestamp_ns >= mixed && e.is_valid() {
                valid_mixed += 1;
                let t = e.t_magnet_filtered_c;
                println!(
                    "VALID {t:.1} °C, sample {:.1} ms after the second producer's first, at {:?} of the run",
                    (e.sample_timestamp_ns - mixed) as f64 * 1e-6,
                    start.elapsed()
                );
                if (t - 60.0).abs() > MOTOR_TOLERANCE_C && (t - 95.0).abs() > MOTOR_TOLERANCE_C {
                    valid_of_both += 1;
                }
            }
        }
        checked = estimates.len();
        std::thread::sleep(Duration::from_millis(1));
    }
    let mixed = drain(&mut obs, &mut estimates).unwrap();
    let total = estimates
        .iter()
        .filter(|e| e.sample_timestamp_ns >= mixed)
        .count();
    // Both publish now: the drive is (or within a status period becomes) Fault.
    let st = obs
        .wait_status(Duration::from_secs(2), |s| {
            s.drive_state() == DriveState::Fault
        })
        .or(obs.last_status)
        .expect("status");
    println!(
        "60 s, {stalls} stalls of 100 ms: {total} estimates since the second producer's first \
         sample, {valid_mixed} VALID ({valid_of_both} further than {MOTOR_TOLERANCE_C} °C from \
         both motors); {not_fault} status polls not Fault; status {:?}: {}",
        st.drive_state(),
        st.last_error()
    );
    assert!(stalls >= 30, "only {stalls} stalls");
    assert!(total > 10_000, "{total} estimates while mixed");
    assert_eq!(
        valid_of_both, 0,
        "VALID estimates made of both motors' data"
    );
    assert!(
        valid_mixed * 100 < total,
        "{valid_mixed} of {total} estimates VALID while two producers published"
    );
    assert_eq!(st.drive_state(), DriveState::Fault, "{}", st.last_error());
    p2.terminate(Duration::from_secs(10));
    p1.terminate(Duration::from_secs(10));
    daemon.terminate(Duration::from_secs(10));
}
