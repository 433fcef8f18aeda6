//! Consumer limits that speak, with the real daemon: when every subscriber slot of a
//! drive's estimates is taken, the next client is refused at once with an error that
//! names the limit and the nodes holding the slots, and the daemon logs that the table is
//! full (and when it has room again).
//!
//! And the daemon cannot be kept down by a consumer: a program that creates a
//! drive's estimates service with iceoryx2's default settings (`open_or_create()`) before
//! the daemon starts does not make `pmtemp serve` exit; the daemon names the node holding
//! the service and what to do, keeps retrying, and serves within one second after that
//! process exited or was killed.
//! A client meanwhile is told who holds the service, not that the daemon is of another
//! release.

mod faults_support;

use std::io::{BufRead, BufReader};
use std::os::unix::process::ExitStatusExt;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use faults_support::{serve, write_daemon_config};
use iceoryx2::prelude::*;
use pmtemp_client::{Client, ClientConfig, ClientError, Reading};
use pmtemp_service::ipc;
use pmtemp_shared::{ServiceNames, TemperatureEstimate, qos};
use pmtemp_tests::{Observer, unique_namespace};

fn wait_for_log(daemon: &pmtemp_tests::Proc, needle: &str) -> bool {
    let end = Instant::now() + Duration::from_secs(10);
    while Instant::now() < end {
        if daemon.stderr().contains(needle) {
            return true;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    false
}

/// min / median / max of `d`, for the printout.
fn spread(d: &mut [Duration]) -> String {
    d.sort();
    format!(
        "min {:?} median {:?} max {:?} (n={})",
        d[0],
        d[d.len() / 2],
        d[d.len() - 1],
        d.len()
    )
}

/// The C ABI's connect beyond the limit: its return code and message.
fn c_connect(ns: &str) -> (i32, String) {
    use pmtemp_client::ffi::*;
    let ns = std::ffi::CString::new(ns).unwrap();
    let mut c = std::mem::MaybeUninit::<PmtempClientConfig>::uninit();
    // SAFETY: valid out pointer, filled on PMTEMP_OK.
    assert_eq!(
        unsafe { pmtemp_client_config_default(c.as_mut_ptr()) },
        PMTEMP_OK
    );
    // SAFETY: initialised above.
    let mut c = unsafe { c.assume_init() };
    c.namespace_ = ns.as_ptr();
    let mut err = [0 as std::ffi::c_char; 2048];
    let mut handle = std::ptr::null_mut();
    // SAFETY: valid pointers; `ns` outlives the call.
    let rc = unsafe { pmtemp_client_connect_with(0, &c, &mut handle, err.as_mut_ptr(), err.len()) };
    if !handle.is_null() {
        // SAFETY: a handle the library returned, freed once.
        unsafe { pmtemp_client_free(handle) };
    }
    // SAFETY: NUL-terminated by the library.
    let text = unsafe { std::ffi::CStr::from_ptr(err.as_ptr()) };
    (rc, text.to_string_lossy().into_owned())
}

/// 17th subscriber: with the daemon's subscriber limit full, a client (Rust
/// and C) is refused with the limit's own error at once, a client that was waiting for
/// the daemon and lost the race reports the refusal and its `latest()` keeps answering,
/// and the daemon logs the full table. Times are printed (`--nocapture`), not asserted;
/// only "never blocks" is, with a generous bound.
#[test]
fn a_client_beyond_the_limit_is_refused_at_once_and_the_daemon_logs_the_full_table() {
    let dir = tempfile::tempdir().unwrap();
    let ns = unique_namespace("full");
    let cfg = ClientConfig {
        namespace: ns.clone(),
        ..Default::default()
    };
    // Waits for the daemon; it will find the table full.
    let mut early = Client::connect(0, &cfg).expect("connects before the daemon runs");
    let config = write_daemon_config(dir.path(), &ns, "builtin", "", "");
    let mut daemon = serve(dir.path(), "daemon", &config, false);
    // The observer is one subscriber itself.
    let mut obs = Observer::new(&ns, 0, false);
    obs.wait_daemon(&mut daemon, Duration::from_secs(20));
    let mut clients: Vec<Client> = (1..qos::ESTIMATE_MAX_SUBSCRIBERS)
        .map(|k| Client::connect(0, &cfg).unwrap_or_else(|e| panic!("client {k}: {e}")))
        .collect();

    let mut rust_times = Vec::new();
    let mut c_times = Vec::new();
    for _ in 0..20 {
        let started = Instant::now();
        let e = match Client::connect(0, &cfg) {
            Ok(_) => panic!("a client beyond the limit connected"),
            Err(e) => e,
        };
        let took = started.elapsed();
        rust_times.push(took);
        assert!(matches!(e, ClientError::PortLimit { .. }), "{e:?}");
        assert!(took < Duration::from_secs(2), "{took:?}");
        let text = e.to_string();
        let me = format!("pid {}", std::process::id());
        assert!(
            text.contains("`pmtemp-client`") && text.contains(&me),
            "{text}"
        );
        let started = Instant::now();
        let (rc, text) = c_connect(&ns);
        c_times.push(started.elapsed());
        assert_eq!(rc, pmtemp_client::ffi::PMTEMP_ERR_PORT_LIMIT, "{text}");
        assert!(text.contains("maximum of 16 subscribers"), "{text}");
    }
    println!(
        "17th subscriber, Rust Client::connect refused: {}",
        spread(&mut rust_times)
    );
    println!(
        "17th subscriber, C pmtemp_client_connect_with refused: {}",
        spread(&mut c_times)
    );

    // The early client: refused on its first retry, and says so; latest() answers.
    let mut calls = Vec::new();
    let end = Instant::now() + Duration::from_secs(10);
    while early.last_error().is_none() && Instant::now() < end {
        let t = Instant::now();
        assert_eq!(early.latest(), Reading::NoEstimator);
        calls.push(t.elapsed());
    }
    assert!(
        matches!(early.last_error(), Some(ClientError::PortLimit { .. })),
        "{:?}",
        early.last_error()
    );
    let first = calls.iter().max().copied().unwrap_or_default();
    let mut full = Vec::new();
    let until = Instant::now() + Duration::from_secs(2);
    while Instant::now() < until {
        let t = Instant::now();
        assert_eq!(early.latest(), Reading::NoEstimator);
        let took = t.elapsed();
        assert!(took < Duration::from_secs(1), "latest() blocked {took:?}");
        full.push(took);
        std::thread::sleep(Duration::from_micros(200));
    }
    full.sort();
    let p99 = full[full.len() * 99 / 100];
    println!(
        "refused waiting client: slowest latest() {first:?} up to the refusal; then p50 {:?} \
         p99 {p99:?} p100 {:?} over {} calls in 2 s (retry every 100 ms)",
        full[full.len() / 2],
        full[full.len() - 1],
        full.len()
    );
    assert!(
        wait_for_log(&daemon, "has all 16 subscriber slots taken"),
        "the daemon did not log the full table\n{}",
        daemon.output()
    );
    clients.truncate(3);
    assert!(
        wait_for_log(&daemon, "has room for clients again"),
        "{}",
        daemon.output()
    );
    // The early client gets in by itself (no producer runs: connected is all it can be).
    let end = Instant::now() + Duration::from_secs(10);
    while !early.is_connected() && Instant::now() < end {
        early.latest();
        std::thread::sleep(Duration::from_millis(5));
    }
    assert!(early.is_connected(), "{:?}", early.last_error());
    assert!(early.last_error().is_none());
    assert!(Client::connect(0, &cfg).is_ok());
    daemon.terminate(Duration::from_secs(10));
}

/// How the squatting consumer goes away.
#[derive(Clone, Copy, Debug)]
enum Leave {
    /// Exits normally, removing its node.
    Exit,
    /// `kill -9`: its node stays registered until someone's dead-node cleanup.
    Kill9,
}

/// a consumer process that created the estimates service with
/// iceoryx2's defaults before the daemon started; the daemon logs who holds it and keeps
/// running, and serves within one second after that process is gone.
fn squatter_blocks_the_daemon_until_it_leaves(leave: Leave) {
    let dir = tempfile::tempdir().unwrap();
    let ns = unique_namespace("squat");
    let names = ServiceNames::new(&ns, 0);
    let mut squatter = Command::new(env!("CARGO_BIN_EXE_pmtemp-test-squatter"))
        .arg(&names.estimates)
        .env("IOX2_LOG_LEVEL", "Error")
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    let mut line = String::new();
    BufReader::new(squatter.stdout.take().unwrap())
        .read_line(&mut line)
        .unwrap();
    assert!(line.starts_with("SQUATTING"), "squatter: {line:?}");

    let config = write_daemon_config(dir.path(), &ns, "builtin", "", "");
    let mut daemon = serve(dir.path(), "daemon", &config, false);
    let me = format!("`pmtemp-test-squatter` pid {}", squatter.id());
    assert!(
        wait_for_log(&daemon, &me),
        "the daemon does not name the holder\n{}",
        daemon.output()
    );
    let log = daemon.stderr();
    assert!(
        log.contains("DoesNotSupportRequestedAmountOfSubscribers")
            && log.contains("Stop that process"),
        "{log}"
    );
    std::thread::sleep(Duration::from_secs(2));
    assert!(
        daemon.try_status().is_none(),
        "the daemon exited\n{}",
        daemon.output()
    );
    // Retried every 200 ms, but the unchanged message is logged once, not per retry.
    assert_eq!(
        daemon.stderr().matches(&me).count(),
        1,
        "{}",
        daemon.stderr()
    );
    let cfg = ClientConfig {
        namespace: ns.clone(),
        ..Default::default()
    };
    let e = match Client::connect(0, &cfg) {
        Ok(_) => panic!("the client opened the squatted service"),
        Err(e) => e,
    };
    println!("client: {e}");
    assert!(matches!(e, ClientError::Incompatible { .. }), "{e:?}");
    assert!(e.to_string().contains(&me), "{e}");

    // The squatter goes: the daemon creates the service properly and serves.
    match leave {
        Leave::Exit => drop(squatter.stdin.take()),
        Leave::Kill9 => squatter.kill().unwrap(),
    }
    let exit = squatter.wait().unwrap();
    let gone = Instant::now();
    match leave {
        Leave::Exit => assert!(exit.success(), "squatter: {exit}"),
        Leave::Kill9 => assert_eq!(exit.signal(), Some(libc::SIGKILL), "squatter: {exit}"),
    }
    // While blocked the drive's status says so; served, it no longer does.
    let mut obs = Observer::new(&ns, 0, false);
    let served = obs.wait_status(Duration::from_secs(20), |s| {
        !s.last_error().contains("blocked")
    });
    assert!(
        served.is_some(),
        "the daemon did not serve\n{}",
        daemon.output()
    );
    let took = gone.elapsed();
    println!("{leave:?}: serving {took:?} after the squatter left");
    assert!(
        took <= Duration::from_secs(1),
        "the daemon served {took:?} after the squatter left ({leave:?}), not within 1 s\n{}",
        daemon.output()
    );
    assert!(wait_for_log(&daemon, "the blocking service is gone"));
    assert!(Client::connect(0, &cfg).is_ok());
    daemon.terminate(Duration::from_secs(10));
}

#[test]
fn a_consumer_creating_the_estimates_service_first_does_not_keep_the_daemon_down() {
    squatter_blocks_the_daemon_until_it_leaves(Leave::Exit);
}

#[test]
fn a_killed_consumer_holding_the_estimates_service_does_not_keep_the_daemon_down() {
    squatter_blocks_the_daemon_until_it_leaves(Leave::Kill9);
}

/// Observers use a separate limit: with `[limits] clients = 2, observers = 1`,
/// two protection clients fill their table and a third is refused naming the limit of 2,
/// while `pmtemp watch --once` still shows the drive (it reads the observer services);
/// with the one observer slot taken, a watcher is refused with a message about the
/// observer limit, not "is the daemon running". A bad limit is refused by `--check` and
/// `serve` naming the key and its range.
#[test]
fn observers_have_a_limit_of_their_own_and_limits_are_configurable() {
    let _turn = faults_support::serial();
    let dir = tempfile::tempdir().unwrap();
    let ns = unique_namespace("observers");
    for bad in [
        "clients = 0",
        "clients = 65",
        "observers = 0",
        "observers = 17",
    ] {
        let config = write_daemon_config(
            dir.path(),
            &ns,
            "builtin",
            &format!("[limits]\n{bad}\n"),
            "",
        );
        for check in [true, false] {
            let mut p = serve(dir.path(), "bad-limits", &config, check);
            let status = p.wait_exit(Duration::from_secs(20));
            assert!(
                !status.success(),
                "{bad} accepted (check {check})\n{}",
                p.output()
            );
            let key = format!("limits.{bad}");
            assert!(
                p.stderr().contains(&key) && p.stderr().contains("must be between 1 and"),
                "{bad}: {}",
                p.output()
            );
        }
    }
    let config = write_daemon_config(
        dir.path(),
        &ns,
        "builtin",
        "[limits]\nclients = 2\nobservers = 1\n",
        "",
    );
    let mut daemon = serve(dir.path(), "daemon", &config, false);
    let scenario = faults_support::steady_scenario(dir.path());
    let mut producer = pmtemp_tests::Proc::pmtemp(
        "producer",
        dir.path(),
        &pmtemp_tests::producer_args(&ns, 0, &scenario.display().to_string(), &[]),
    );
    let cfg = ClientConfig {
        namespace: ns.clone(),
        ..Default::default()
    };
    let mut first = Client::connect(0, &cfg).expect("first client");
    let end = Instant::now() + Duration::from_secs(30);
    while !first.latest().is_fresh() {
        assert!(
            Instant::now() < end,
            "no fresh estimate\n{}{}",
            daemon.output(),
            producer.output()
        );
        std::thread::sleep(Duration::from_millis(5));
    }
    let _second = Client::connect(0, &cfg).expect("second client");
    let e = match Client::connect(0, &cfg) {
        Ok(_) => panic!("a third client got in with limits.clients = 2"),
        Err(e) => e,
    };
    assert!(matches!(e, ClientError::PortLimit { max: 2, .. }), "{e:?}");
    assert!(
        wait_for_log(&daemon, "further clients are refused"),
        "{}",
        daemon.output()
    );

    let watch = |name: &str| {
        let mut w = pmtemp_tests::Proc::pmtemp(
            name,
            dir.path(),
            &[
                "watch".to_string(),
                "--namespace".into(),
                ns.clone(),
                "--once".into(),
                "--wait-ms".into(),
                "3000".into(),
            ],
        );
        let status = w.wait_exit(Duration::from_secs(30));
        (status, w.stdout(), w.stderr())
    };
    // The protection table is full; the watcher still sees the drive.
    let (status, out, err) = watch("watch");
    assert!(status.success(), "{out}{err}");
    assert!(out.contains("drive=0"), "{out}");
    // The one observer slot taken by someone else: a watcher is told why.
    let node = ipc::create_node("pmtemp-test-bridge").unwrap();
    let names = ServiceNames::new(&ns, 0);
    let bridge_svc = node
        .service_builder(&ServiceName::new(&names.observer_estimates).unwrap())
        .publish_subscribe::<[TemperatureEstimate]>()
        .open()
        .expect("observer estimates service");
    let bridge = bridge_svc
        .subscriber_builder()
        .create()
        .expect("bridge subscriber");
    let (status, out, err) = watch("watch-refused");
    assert!(!status.success(), "{out}{err}");
    assert!(err.contains("observer slots"), "{out}{err}");
    assert!(
        wait_for_log(&daemon, "further observers are refused"),
        "{}",
        daemon.output()
    );
    // The protection clients never noticed.
    assert!(first.latest().is_fresh());
    drop(bridge);
    drop(bridge_svc);
    producer.terminate(Duration::from_secs(10));
    daemon.terminate(Duration::from_secs(10));
}
