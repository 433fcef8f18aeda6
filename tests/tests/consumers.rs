//! Consumer limits that speak, with the real daemon: when every subscriber slot of a
//! drive's estimates is taken, the next client is refused at once with an error that
//! names the limit and the nodes holding the slots, and the daemon logs that the table is
//! full (and when it has room again).
//!
//! And the daemon cannot be kept down by a consumer (issue 15): a program that creates a
//! drive's estimates service with iceoryx2's default settings (`open_or_create()`) before
//! the daemon starts does not make `pmtemp serve` exit; the daemon names the node holding
//! the service and what to do, keeps retrying, and serves as soon as that node is gone.
//! A client meanwhile is told who holds the service, not that the daemon is of another
//! release.

mod faults_support;

use std::time::{Duration, Instant};

use faults_support::{serve, write_daemon_config};
use iceoryx2::prelude::*;
use pmtemp_client::{Client, ClientConfig, ClientError};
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

#[test]
fn a_client_beyond_the_limit_is_refused_at_once_and_the_daemon_logs_the_full_table() {
    let dir = tempfile::tempdir().unwrap();
    let ns = unique_namespace("full");
    let config = write_daemon_config(dir.path(), &ns, "builtin", "", "");
    let mut daemon = serve(dir.path(), "daemon", &config, false);
    // The observer is one subscriber itself.
    let mut obs = Observer::new(&ns, 0, false);
    obs.wait_daemon(&mut daemon, Duration::from_secs(20));
    let cfg = ClientConfig {
        namespace: ns.clone(),
        ..Default::default()
    };
    let mut clients: Vec<Client> = (1..qos::ESTIMATE_MAX_SUBSCRIBERS)
        .map(|k| Client::connect(0, &cfg).unwrap_or_else(|e| panic!("client {k}: {e}")))
        .collect();
    let started = Instant::now();
    let e = match Client::connect(0, &cfg) {
        Ok(_) => panic!("a client beyond the limit connected"),
        Err(e) => e,
    };
    let took = started.elapsed();
    println!("refused after {took:?}: {e}");
    assert!(matches!(e, ClientError::PortLimit { .. }), "{e:?}");
    assert!(took < Duration::from_secs(2), "{took:?}");
    let text = e.to_string();
    let me = format!("pid {}", std::process::id());
    assert!(
        text.contains("`pmtemp-client`") && text.contains(&me),
        "{text}"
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
    assert!(Client::connect(0, &cfg).is_ok());
    daemon.terminate(Duration::from_secs(10));
}

#[test]
fn a_consumer_creating_the_estimates_service_first_does_not_keep_the_daemon_down() {
    let dir = tempfile::tempdir().unwrap();
    let ns = unique_namespace("squat");
    let names = ServiceNames::new(&ns, 0);
    let squatter = NodeBuilder::new()
        .name(&NodeName::new("pmtemp-test-squatter").unwrap())
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Svc>()
        .unwrap();
    let squatted = squatter
        .service_builder(&ServiceName::new(&names.estimates).unwrap())
        .publish_subscribe::<TemperatureEstimate>()
        .open_or_create()
        .unwrap();
    let squatter_sub = squatted.subscriber_builder().create().unwrap();

    let config = write_daemon_config(dir.path(), &ns, "builtin", "", "");
    let mut daemon = serve(dir.path(), "daemon", &config, false);
    let me = format!("`pmtemp-test-squatter` pid {}", std::process::id());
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
    let gone = Instant::now();
    drop(squatter_sub);
    drop(squatted);
    drop(squatter);
    let mut obs = Observer::new(&ns, 0, false);
    obs.wait_daemon(&mut daemon, Duration::from_secs(20));
    println!("serving {:?} after the squatter left", gone.elapsed());
    assert!(wait_for_log(&daemon, "the blocking service is gone"));
    assert!(Client::connect(0, &cfg).is_ok());
    daemon.terminate(Duration::from_secs(10));
}
