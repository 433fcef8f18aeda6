//! The client against a fake daemon over real iceoryx2 shared memory, one namespace per
//! test so that tests run in parallel without seeing each other.

mod common;

use common::{FakeDaemon, unique_namespace};
use iceoryx2::prelude::*;
use pmtemp_client::{Client, ClientConfig, ClientError, Incompatibility, Reading};
use pmtemp_shared::{DriveState, DriveStatus, ServiceNames, TemperatureEstimate, flags};
use std::process::{Child, Command};
use std::time::{Duration, Instant};

const MAX_AGE: Duration = Duration::from_millis(60);
const RETRY: Duration = Duration::from_millis(20);

fn config(namespace: &str) -> ClientConfig {
    ClientConfig {
        namespace: namespace.to_string(),
        max_age: MAX_AGE,
        retry_interval: RETRY,
        ..ClientConfig::default()
    }
}

/// For tests about content rather than age: nothing turns stale even on a loaded machine.
fn config_patient(namespace: &str) -> ClientConfig {
    ClientConfig {
        max_age: Duration::from_secs(30),
        ..config(namespace)
    }
}

/// Calls `latest()` until `pred` holds or `timeout` passes; returns the last reading.
fn poll_until(
    client: &mut Client,
    timeout: Duration,
    mut pred: impl FnMut(&Reading) -> bool,
) -> Reading {
    let start = Instant::now();
    loop {
        let r = client.latest();
        if pred(&r) || start.elapsed() > timeout {
            return r;
        }
        std::thread::sleep(Duration::from_millis(2));
    }
}

fn thread_cpu_time() -> Duration {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: valid timespec pointer.
    let rc = unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut ts) };
    assert_eq!(rc, 0);
    Duration::new(ts.tv_sec as u64, ts.tv_nsec as u32)
}

#[test]
fn without_daemon_connect_succeeds_and_reads_no_estimator() {
    let ns = unique_namespace("none");
    let mut client = Client::connect(0, &config(&ns)).expect("connect without daemon");
    assert!(!client.is_connected());
    assert_eq!(client.latest(), Reading::NoEstimator);
    let start = Instant::now();
    let cpu0 = thread_cpu_time();
    assert_eq!(
        client.wait_next(Duration::from_millis(200)),
        Reading::NoEstimator
    );
    let waited = start.elapsed();
    let cpu = thread_cpu_time() - cpu0;
    assert!(
        waited >= Duration::from_millis(195),
        "returned after {waited:?}"
    );
    assert!(
        waited < Duration::from_millis(800),
        "returned after {waited:?}"
    );
    assert!(
        cpu < Duration::from_millis(60),
        "wait used {cpu:?} CPU: busy loop?"
    );
    assert_eq!(client.status(), None);
}

#[test]
fn latest_drains_to_the_newest_fresh_estimate() {
    let ns = unique_namespace("latest");
    let mut daemon = FakeDaemon::start(&ns, 3);
    let mut client = Client::connect(3, &config_patient(&ns)).unwrap();
    assert!(client.is_connected());
    assert!(client.estimator_present());
    assert_eq!(
        client.latest(),
        Reading::Stale {
            last: None,
            age: None
        },
        "estimator present but nothing sent yet"
    );
    daemon.publish_valid(80.0);
    daemon.publish_valid(81.0);
    let last = daemon.publish_valid(82.0);
    match client.latest() {
        Reading::Fresh(e) => {
            assert_eq!(e, last);
            assert_eq!(e.t_magnet_filtered_c, 82.0);
        }
        r => panic!("expected fresh, got {r:?}"),
    }
    assert_eq!(client.stats().received, 3);
    // Nothing new: still the same estimate while young.
    assert_eq!(client.latest(), Reading::Fresh(last));
}

/// The daemon publishes one wake-up's estimates as one slice: the client takes every
/// one in order, keeps the last, and counts what a slice left out as skipped.
#[test]
fn a_slice_of_estimates_is_taken_in_order_and_its_last_is_the_newest() {
    let ns = unique_namespace("slice");
    let mut daemon = FakeDaemon::start(&ns, 0);
    let mut client = Client::connect(0, &config_patient(&ns)).unwrap();
    let template = daemon.publish_valid(50.0);
    assert_eq!(client.latest(), Reading::Fresh(template));
    let mut slice: Vec<TemperatureEstimate> = Vec::new();
    for k in [1u64, 2, 4] {
        let mut e = template;
        e.sequence += k;
        e.publish_timestamp_ns += k;
        e.t_magnet_filtered_c = 50.0 + k as f64;
        slice.push(e);
    }
    daemon.publish_slice(&slice);
    assert_eq!(client.latest(), Reading::Fresh(slice[2]));
    let stats = client.stats();
    assert_eq!(stats.received, 4);
    assert_eq!(stats.skipped, 1, "sequence 3 was not in the slice");
    assert_eq!(stats.out_of_order, 0);
}

#[test]
fn a_client_connecting_late_gets_the_newest_estimate_from_history() {
    let ns = unique_namespace("history");
    let mut daemon = FakeDaemon::start(&ns, 0);
    daemon.publish_valid(70.0);
    let newest = daemon.publish_valid(71.0);
    let mut client = Client::connect(0, &config_patient(&ns)).unwrap();
    // The publisher hands out history when it next updates its connections.
    daemon.update_connections();
    assert_eq!(client.latest(), Reading::Fresh(newest));
}

#[test]
fn invalid_flags_and_non_finite_values_are_never_fresh() {
    let ns = unique_namespace("invalid");
    let mut daemon = FakeDaemon::start(&ns, 0);
    let mut client = Client::connect(0, &config_patient(&ns)).unwrap();
    let e = daemon.publish(90.0, flags::LOW_SPEED);
    assert_eq!(client.latest(), Reading::Invalid(e));
    let e = daemon.publish(f64::NAN, flags::VALID);
    assert!(matches!(client.latest(), Reading::Invalid(x) if x.sequence == e.sequence));
    let e = daemon.publish(91.0, flags::VALID | flags::SETTLING);
    assert_eq!(
        client.latest(),
        Reading::Fresh(e),
        "VALID decides, other bits inform"
    );
}

#[test]
fn estimates_of_another_drive_are_ignored() {
    let ns = unique_namespace("wrongdrive");
    let mut daemon = FakeDaemon::start(&ns, 0);
    let mut client = Client::connect(0, &config_patient(&ns)).unwrap();
    let good = daemon.publish_valid(60.0);
    let mut other = good;
    other.drive_id = 7;
    other.t_magnet_filtered_c = 200.0;
    other.publish_timestamp_ns += 1;
    daemon.publish_raw(other);
    assert_eq!(client.latest(), Reading::Fresh(good));
    assert_eq!(client.stats().wrong_drive, 1);
}

#[test]
fn a_repeated_or_older_estimate_is_not_new() {
    let ns = unique_namespace("repeat");
    let mut daemon = FakeDaemon::start(&ns, 0);
    let mut client = Client::connect(0, &config_patient(&ns)).unwrap();
    let e = daemon.publish_valid(60.0);
    assert_eq!(client.latest(), Reading::Fresh(e));
    // The same estimate again (as history replays it after a reconnect), and an older one.
    daemon.publish_raw(e);
    let mut older = e;
    older.publish_timestamp_ns -= 1;
    older.t_magnet_filtered_c = 10.0;
    daemon.publish_raw(older);
    let start = Instant::now();
    assert_eq!(
        client.wait_next(Duration::from_millis(100)),
        Reading::Fresh(e)
    );
    assert!(
        start.elapsed() >= Duration::from_millis(95),
        "a repeat counted as new"
    );
    assert_eq!(client.stats().out_of_order, 2);
    assert_eq!(client.stats().received, 1);
}

#[test]
fn wait_next_wakes_on_the_event_and_times_out_without_spinning() {
    let ns = unique_namespace("wait");
    let (ready_tx, ready_rx) = std::sync::mpsc::channel();
    let (go_tx, go_rx) = std::sync::mpsc::channel::<Duration>();
    let ns2 = ns.clone();
    // iceoryx2 ipc ports are single-threaded: the publisher lives on its own thread.
    let publisher = std::thread::spawn(move || {
        let mut daemon = FakeDaemon::start(&ns2, 0);
        ready_tx.send(()).unwrap();
        let mut sent = Vec::new();
        while let Ok(delay) = go_rx.recv() {
            std::thread::sleep(delay);
            sent.push(daemon.publish_valid(75.0));
        }
        sent
    });
    ready_rx.recv().unwrap();
    let mut client = Client::connect(0, &config(&ns)).unwrap();

    go_tx.send(Duration::from_millis(80)).unwrap();
    let start = Instant::now();
    let cpu0 = thread_cpu_time();
    let r = client.wait_next(Duration::from_secs(5));
    let waited = start.elapsed();
    let cpu = thread_cpu_time() - cpu0;
    assert!(r.is_fresh(), "{r:?}");
    assert!(waited >= Duration::from_millis(70), "woke after {waited:?}");
    assert!(waited < Duration::from_secs(2), "woke after {waited:?}");
    assert!(cpu < Duration::from_millis(40), "wait used {cpu:?} CPU");

    // Already returned: the next wait needs a new estimate, and times out without one.
    let start = Instant::now();
    let cpu0 = thread_cpu_time();
    let r = client.wait_next(Duration::from_millis(150));
    let waited = start.elapsed();
    let cpu = thread_cpu_time() - cpu0;
    assert!(
        waited >= Duration::from_millis(145),
        "returned after {waited:?}"
    );
    assert!(cpu < Duration::from_millis(40), "wait used {cpu:?} CPU");
    assert!(
        matches!(r, Reading::Stale { last: Some(_), age: Some(a) } if a > MAX_AGE),
        "{r:?}"
    );

    // An estimate that arrived before the call is returned at once.
    go_tx.send(Duration::ZERO).unwrap();
    std::thread::sleep(Duration::from_millis(30));
    let start = Instant::now();
    let r = client.wait_next(Duration::from_secs(5));
    assert!(
        start.elapsed() < Duration::from_secs(1),
        "waited for the timeout"
    );
    // (Fresh unless the machine is so loaded that it aged past MAX_AGE meanwhile.)
    assert_eq!(r.estimate().map(|e| e.sequence), Some(1), "{r:?}");

    drop(go_tx);
    let sent = publisher.join().unwrap();
    assert_eq!(
        client.latest().estimate().unwrap().sequence,
        sent[1].sequence
    );
}

#[test]
fn readings_turn_stale_when_the_publisher_stops() {
    let ns = unique_namespace("stale");
    let mut daemon = FakeDaemon::start(&ns, 0);
    let max_age = Duration::from_millis(300);
    let mut client = Client::connect(
        0,
        &ClientConfig {
            max_age,
            ..config(&ns)
        },
    )
    .unwrap();
    let e = daemon.publish_valid(100.0);
    assert_eq!(client.latest(), Reading::Fresh(e));
    std::thread::sleep(max_age + Duration::from_millis(10));
    match client.latest() {
        Reading::Stale {
            last: Some(last),
            age: Some(age),
        } => {
            assert_eq!(last, e);
            assert!(age > max_age);
        }
        r => panic!("expected stale, got {r:?}"),
    }
    // The daemon goes away entirely: still stale, with the last estimate kept.
    drop(daemon);
    let r = poll_until(&mut client, Duration::from_millis(300), |_| false);
    assert!(
        matches!(r, Reading::Stale { last: Some(l), .. } if l == e),
        "{r:?}"
    );
    assert!(r.temperature_c().is_none());
}

/// Publishes every 5 ms (as a live daemon does) until the client reads one of these
/// estimates as fresh; returns it.
fn publish_until_received(
    daemon: &mut FakeDaemon,
    client: &mut Client,
    t_c: f64,
) -> Option<pmtemp_shared::TemperatureEstimate> {
    let start = Instant::now();
    while start.elapsed() < Duration::from_secs(3) {
        let sent = daemon.publish_valid(t_c);
        if let Reading::Fresh(got) = client.wait_next(Duration::from_millis(5))
            && got.t_magnet_filtered_c == t_c
        {
            assert!(got.sequence <= sent.sequence);
            return Some(got);
        }
    }
    None
}

#[test]
fn reconnects_when_the_publisher_node_is_dropped_and_recreated() {
    let ns = unique_namespace("recreate");
    let mut client = Client::connect(0, &config(&ns)).unwrap();

    // A restart the client notices (it lets go of the service in between, which
    // removes it), then a quick one, before its next retry (the client keeps the
    // service alive and the new publisher joins it).
    for (round, pause) in [(0, RETRY * 10), (1, Duration::ZERO), (2, Duration::ZERO)] {
        let mut daemon = FakeDaemon::start(&ns, 0);
        let t_c = 50.0 + round as f64;
        let got = publish_until_received(&mut daemon, &mut client, t_c);
        assert!(
            got.is_some(),
            "round {round}: nothing from the new publisher"
        );
        drop(daemon);
        std::thread::sleep(pause);
        if round == 0 {
            let r = client.latest();
            assert!(r.is_stale(), "{r:?}");
        }
    }
    assert!(client.stats().connects >= 2, "{:?}", client.stats());
}

#[test]
fn status_is_received_and_kept() {
    let ns = unique_namespace("status");
    let mut daemon = FakeDaemon::start(&ns, 2);
    let mut client = Client::connect(2, &config(&ns)).unwrap();
    assert_eq!(client.status(), None);
    let mut s = DriveStatus {
        drive_id: 2,
        state: DriveState::Running as u8,
        samples_in: 1234,
        ..Default::default()
    };
    s.set_last_error("table reload failed");
    daemon.publish_status(s);
    let got = client.status().expect("status");
    assert_eq!(got.samples_in, 1234);
    assert_eq!(got.drive_state(), DriveState::Running);
    assert_eq!(got.last_error(), "table reload failed");
    drop(daemon);
    assert_eq!(client.status().map(|s| s.samples_in), Some(1234));
}

#[test]
fn a_service_with_another_layout_is_refused_with_a_clear_error() {
    let ns = unique_namespace("layout");
    let names = ServiceNames::new(&ns, 0);
    let node = NodeBuilder::new()
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
        .unwrap();
    // A "daemon" from another build whose estimate type differs.
    let _other = node
        .service_builder(&ServiceName::new(&names.estimates).unwrap())
        .publish_subscribe::<[u64; 13]>()
        .open_or_create()
        .unwrap();
    let err = Client::connect(0, &config(&ns)).unwrap_err();
    assert!(
        matches!(
            err,
            ClientError::Incompatible {
                cause: Incompatibility::LayoutVersion,
                ..
            }
        ),
        "{err:?}"
    );
    let msg = err.to_string();
    assert!(
        msg.contains(&names.estimates) && msg.contains("LAYOUT_VERSION"),
        "{msg}"
    );
    assert!(!msg.contains("settings this client cannot use"), "{msg}");
}

/// A consumer that created the estimates service itself, with iceoryx2's defaults (no
/// history), as iceoryx2's own examples do: the error says that the settings differ and
/// who holds the service, not that the daemon has another layout.
#[test]
fn a_service_created_with_other_settings_is_named_as_such_with_its_holder() {
    let ns = unique_namespace("squat");
    let names = ServiceNames::new(&ns, 0);
    let node = NodeBuilder::new()
        .name(&NodeName::new("careless-consumer").unwrap())
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
        .unwrap();
    let _squatted = node
        .service_builder(&ServiceName::new(&names.estimates).unwrap())
        .publish_subscribe::<[pmtemp_shared::TemperatureEstimate]>()
        .open_or_create()
        .unwrap();
    let err = Client::connect(0, &config(&ns)).unwrap_err();
    assert!(
        matches!(
            err,
            ClientError::Incompatible {
                cause: Incompatibility::Settings,
                ..
            }
        ),
        "{err:?}"
    );
    let msg = err.to_string();
    let holder = format!("`careless-consumer` pid {}", std::process::id());
    assert!(
        msg.contains("settings this client cannot use")
            && msg.contains("DoesNotSupportRequestedMinHistorySize")
            && msg.contains(&holder)
            && msg.contains("never create"),
        "{msg}"
    );
    assert!(!msg.contains("LAYOUT_VERSION"), "{msg}");
}

#[test]
fn config_errors_are_reported() {
    let mut c = config("pmtemp-test-bad");
    c.max_age = Duration::ZERO;
    assert!(matches!(
        Client::connect(0, &c),
        Err(ClientError::InvalidConfig {
            field: "max_age",
            ..
        })
    ));
    let mut c = config("pmtemp-test-bad");
    c.iceoryx2_config_file = Some("/nonexistent/iceoryx2.toml".into());
    let err = Client::connect(0, &c).unwrap_err();
    assert!(
        err.to_string().contains("/nonexistent/iceoryx2.toml"),
        "{err}"
    );
}

/// Child process body for the `kill -9` test: a fake daemon publishing every 5 ms until
/// killed (or 30 s, so that a lost child cannot run forever).
#[test]
#[ignore = "run as a child process by killed_daemon_goes_stale_and_a_new_one_is_picked_up"]
fn fake_daemon_child_process() {
    let Ok(ns) = std::env::var("PMTEMP_TEST_CHILD_NAMESPACE") else {
        return;
    };
    let mut daemon = FakeDaemon::start(&ns, 0);
    let start = Instant::now();
    let mut i = 0u64;
    while start.elapsed() < Duration::from_secs(30) {
        daemon.publish_valid(90.0);
        if i.is_multiple_of(20) {
            daemon.publish_status(DriveStatus {
                drive_id: 0,
                state: DriveState::Running as u8,
                samples_in: i,
                estimates_out: i,
                uptime_ns: start.elapsed().as_nanos() as u64,
                publish_timestamp_ns: pmtemp_client::clock::monotonic_now_ns(),
                ..Default::default()
            });
        }
        i += 1;
        std::thread::sleep(Duration::from_millis(5));
    }
}

fn spawn_child(ns: &str) -> Child {
    Command::new(std::env::current_exe().unwrap())
        .args([
            "--ignored",
            "--exact",
            "fake_daemon_child_process",
            "--nocapture",
        ])
        .env("PMTEMP_TEST_CHILD_NAMESPACE", ns)
        .stdout(std::process::Stdio::null())
        .spawn()
        .expect("spawn child")
}

struct KillOnDrop(Child);
impl Drop for KillOnDrop {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

#[test]
fn killed_daemon_goes_stale_and_a_new_one_is_picked_up() {
    let ns = unique_namespace("kill9");
    let mut client = Client::connect(0, &config(&ns)).unwrap();
    let mut child = KillOnDrop(spawn_child(&ns));
    let r = poll_until(&mut client, Duration::from_secs(10), Reading::is_fresh);
    assert!(r.is_fresh(), "first child never delivered: {r:?}");

    child.0.kill().unwrap(); // SIGKILL: no cleanup in the child
    child.0.wait().unwrap();
    let r = poll_until(&mut client, Duration::from_secs(3), |r| r.is_stale());
    assert!(
        matches!(r, Reading::Stale { last: Some(_), age: Some(a) } if a > MAX_AGE),
        "{r:?}"
    );

    // The dead publisher's port is cleaned up (by this client after max_age, or by any
    // node created meanwhile), and the reading stays stale with the last estimate.
    let start = Instant::now();
    while client.estimator_present() && start.elapsed() < Duration::from_secs(5) {
        let r = client.wait_next(Duration::from_millis(50));
        assert!(matches!(r, Reading::Stale { last: Some(_), .. }), "{r:?}");
    }
    assert!(
        !client.estimator_present(),
        "dead publisher never cleaned up"
    );

    let second = KillOnDrop(spawn_child(&ns));
    let r = poll_until(&mut client, Duration::from_secs(10), Reading::is_fresh);
    assert!(
        r.is_fresh(),
        "client did not pick up the restarted daemon: {r:?}"
    );

    // Leave nothing behind: kill the second one too and let the client clean it up.
    drop(second);
    let start = Instant::now();
    while client.estimator_present() && start.elapsed() < Duration::from_secs(5) {
        client.wait_next(Duration::from_millis(50));
    }
    assert!(!client.estimator_present());
}

#[test]
fn a_client_beyond_the_subscriber_limit_is_refused_at_once_naming_the_holders() {
    let ns = unique_namespace("limit");
    let mut daemon = FakeDaemon::start(&ns, 0);
    let mut clients: Vec<Client> = (0..pmtemp_shared::qos::ESTIMATE_MAX_SUBSCRIBERS)
        .map(|k| {
            Client::connect(0, &config_patient(&ns))
                .unwrap_or_else(|e| panic!("client {k} refused: {e}"))
        })
        .collect();
    let started = Instant::now();
    let e = match Client::connect(0, &config_patient(&ns)) {
        Ok(_) => panic!("a client beyond the limit connected"),
        Err(e) => e,
    };
    let took = started.elapsed();
    let text = e.to_string();
    println!("refused after {took:?}: {text}");
    assert!(
        matches!(e, ClientError::PortLimit { what: "subscribers", max, .. } if max == pmtemp_shared::qos::ESTIMATE_MAX_SUBSCRIBERS),
        "{e:?}"
    );
    let me = format!(
        "`pmtemp-client` pid {} ×{}",
        std::process::id(),
        clients.len()
    );
    assert!(text.contains(&me), "`{me}` missing: {text}");
    assert!(text.contains("Stop a client"), "{text}");
    assert!(took < Duration::from_secs(2), "refused only after {took:?}");
    // The clients that got in are unaffected.
    let e = daemon.publish_valid(70.0);
    assert_eq!(clients[0].latest(), Reading::Fresh(e));
    // One leaves: the next one gets in.
    clients.pop();
    assert!(Client::connect(0, &config_patient(&ns)).is_ok());
}

/// A client that was waiting for the daemon and loses the race for the last
/// slot does not stay `NoEstimator` silently: `last_error()` names the limit, `latest()`
/// keeps answering (its retries only look at the port counts; the worst call is printed,
/// not asserted: timing belongs in a measurement, see `cargo run --example limit_timing`),
/// and it gets in once a slot frees.
#[test]
fn a_waiting_client_that_loses_the_race_for_a_slot_says_so_and_gets_in_later() {
    let ns = unique_namespace("race");
    let mut late = Client::connect(0, &config_patient(&ns)).expect("connects without daemon");
    assert_eq!(late.latest(), Reading::NoEstimator);
    let mut daemon = FakeDaemon::start(&ns, 0);
    let mut clients: Vec<Client> = (0..pmtemp_shared::qos::ESTIMATE_MAX_SUBSCRIBERS)
        .map(|k| {
            Client::connect(0, &config_patient(&ns))
                .unwrap_or_else(|e| panic!("client {k} refused: {e}"))
        })
        .collect();
    let end = Instant::now() + Duration::from_secs(5);
    let mut worst = Duration::ZERO;
    let mut calls = 0u64;
    while late.last_error().is_none() && Instant::now() < end {
        let t = Instant::now();
        assert_eq!(late.latest(), Reading::NoEstimator);
        worst = worst.max(t.elapsed());
        calls += 1;
    }
    let e = late.last_error().cloned().expect("the refusal is reported");
    assert!(
        matches!(
            e,
            ClientError::PortLimit {
                what: "subscribers",
                ..
            }
        ),
        "{e:?}"
    );
    // In the refused state: every call answers, for a few retry intervals.
    let until = Instant::now() + RETRY * 10;
    let mut worst_full = Duration::ZERO;
    while Instant::now() < until {
        let t = Instant::now();
        assert_eq!(late.latest(), Reading::NoEstimator);
        worst_full = worst_full.max(t.elapsed());
        calls += 1;
    }
    println!(
        "refused state: {calls} latest() calls, slowest {worst:?} until the refusal, \
         {worst_full:?} after it; last_error: {e}"
    );
    assert!(matches!(
        late.last_error(),
        Some(ClientError::PortLimit { .. })
    ));
    // A slot frees: the waiting client gets in and reads estimates.
    clients.pop();
    let end = Instant::now() + Duration::from_secs(5);
    let mut r = late.latest();
    while !r.is_fresh() && Instant::now() < end {
        daemon.publish_valid(71.0);
        std::thread::sleep(Duration::from_millis(2));
        r = late.latest();
    }
    assert!(r.is_fresh(), "{r:?} {:?}", late.last_error());
    assert!(late.last_error().is_none());
}

/// `inline_reconnect: false`: `latest()` never does connection work (a daemon that
/// appears is not picked up by it); `maintain_connection()` does it, wherever the host
/// calls it.
#[test]
fn without_inline_reconnect_only_maintain_connection_connects() {
    let ns = unique_namespace("explicit");
    let cfg = ClientConfig {
        inline_reconnect: false,
        ..config_patient(&ns)
    };
    let mut client = Client::connect(0, &cfg).expect("connects without daemon");
    let mut daemon = FakeDaemon::start(&ns, 0);
    daemon.publish_valid(70.0);
    let end = Instant::now() + RETRY * 5;
    while Instant::now() < end {
        assert_eq!(client.latest(), Reading::NoEstimator);
        std::thread::sleep(Duration::from_millis(1));
    }
    assert!(!client.is_connected());
    client.maintain_connection();
    assert!(client.is_connected(), "{:?}", client.last_error());
    let end = Instant::now() + Duration::from_secs(5);
    let mut r = client.latest();
    while !r.is_fresh() && Instant::now() < end {
        daemon.publish_valid(70.0);
        std::thread::sleep(Duration::from_millis(2));
        r = client.latest();
    }
    assert!(r.is_fresh(), "{r:?}");
}
