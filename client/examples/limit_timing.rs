//! Where a refused connect spends its time: a stand-in daemon's services with
//! every subscriber slot taken (16 nodes, as 16 clients), then each step of a connect
//! timed on its own, with and without iceoryx2's automatic dead-node scans, and then
//! `Client::connect` and a waiting client's `latest()` as a whole.
//!
//! `cargo run --release -p pmtemp-client --example limit_timing`

use iceoryx2::prelude::*;
use pmtemp_client::{Client, ClientConfig};
use pmtemp_shared::{DriveStatus, ServiceNames, TemperatureEstimate, qos};
use std::time::{Duration, Instant};

fn t<R>(label: &str, f: impl FnOnce() -> R) -> R {
    let s = Instant::now();
    let r = f();
    println!("  {label}: {:?}", s.elapsed());
    r
}

fn main() {
    set_log_level(LogLevel::Error);
    let ns = format!("limit-timing-{}", std::process::id());
    let names = ServiceNames::new(&ns, 0);
    let cfg = ClientConfig {
        namespace: ns.clone(),
        ..Default::default()
    };
    // Connected before the "daemon" runs: it waits, and will find the table full.
    let late = Client::connect(0, &cfg).unwrap();
    let node = NodeBuilder::new()
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
        .unwrap();
    let est = node
        .service_builder(&ServiceName::new(&names.estimates).unwrap())
        .publish_subscribe::<[TemperatureEstimate]>()
        .enable_safe_overflow(true)
        .max_publishers(qos::ESTIMATE_MAX_PUBLISHERS)
        .max_subscribers(qos::ESTIMATE_MAX_SUBSCRIBERS)
        .subscriber_max_buffer_size(qos::ESTIMATE_BUFFER)
        .history_size(qos::ESTIMATE_HISTORY)
        .max_nodes(qos::MAX_NODES)
        .create()
        .unwrap();
    let events = node
        .service_builder(&ServiceName::new(&names.estimate_events).unwrap())
        .event()
        .max_notifiers(qos::EVENT_MAX_NOTIFIERS)
        .max_listeners(qos::EVENT_MAX_LISTENERS)
        .max_nodes(qos::EVENT_MAX_NODES)
        .create()
        .unwrap();
    let status = node
        .service_builder(&ServiceName::new(&names.status).unwrap())
        .publish_subscribe::<DriveStatus>()
        .enable_safe_overflow(true)
        .max_publishers(qos::ESTIMATE_MAX_PUBLISHERS)
        .max_subscribers(qos::ESTIMATE_MAX_SUBSCRIBERS)
        .subscriber_max_buffer_size(qos::STATUS_BUFFER)
        .history_size(qos::STATUS_HISTORY)
        .max_nodes(qos::MAX_NODES)
        .create()
        .unwrap();
    let _p = est.publisher_builder().create().unwrap();
    let _sp = status.publisher_builder().create().unwrap();
    let _n = events.notifier_builder().create().unwrap();
    let clients: Vec<Client> = (0..qos::ESTIMATE_MAX_SUBSCRIBERS)
        .map(|_| Client::connect(0, &cfg).unwrap())
        .collect();
    let name = ServiceName::new(&names.estimates).unwrap();
    for scans in [true, false] {
        println!(
            "steps with iceoryx2's dead-node scans {}:",
            if scans { "on (default)" } else { "off" }
        );
        let mut config = Config::global_config().clone();
        config.global.node.cleanup_dead_nodes_on_creation = scans;
        config.global.node.cleanup_dead_nodes_on_destruction = scans;
        config.global.service.cleanup_dead_nodes_on_open = scans;
        for _ in 0..2 {
            let cnode = t("node create", || {
                NodeBuilder::new()
                    .config(&config)
                    .signal_handling_mode(SignalHandlingMode::Disabled)
                    .create::<ipc::Service>()
                    .unwrap()
            });
            let f = t("open estimates", || {
                cnode
                    .service_builder(&name)
                    .publish_subscribe::<[TemperatureEstimate]>()
                    .history_size(1)
                    .enable_safe_overflow(true)
                    .open()
                    .unwrap()
            });
            t("count subscribers", || {
                f.dynamic_config().number_of_subscribers() >= f.static_config().max_subscribers()
            });
            t("subscriber create (refused)", || {
                f.subscriber_builder().buffer_size(4).create().is_err()
            });
            t("Node::list (holder names)", || {
                let mut n = 0;
                Node::<ipc::Service>::list(&config, |_| {
                    n += 1;
                    CallbackProgression::Continue
                })
                .unwrap();
                n
            });
            drop(f);
            t("node drop", || drop(cnode));
        }
    }
    let mut times = Vec::new();
    for _ in 0..20 {
        let s = Instant::now();
        assert!(Client::connect(0, &cfg).is_err());
        times.push(s.elapsed());
    }
    times.sort();
    println!(
        "Client::connect refused (n=20): min {:?} median {:?} max {:?}",
        times[0], times[10], times[19]
    );
    // A client that was waiting for the daemon and found the table full: latest() in
    // that state, every call timed. Its retries run once per retry interval (100 ms) in
    // the first call after the interval passed; those calls are told apart from the
    // others, whose worst times are the machine's (preemption, a descheduled VM).
    let mut waiting = late;
    let start = Instant::now();
    let mut calls: Vec<(Duration, Duration)> = Vec::new();
    while start.elapsed() < Duration::from_secs(3) {
        let s = Instant::now();
        waiting.latest();
        calls.push((s.elapsed(), s - start));
    }
    assert!(
        waiting.last_error().is_some(),
        "the waiting client was not refused"
    );
    let (first, t0) = calls[0];
    let retry = cfg.retry_interval;
    let mut retries = Vec::new();
    let mut others = Vec::new();
    let mut next = t0 + retry;
    for &(took, at) in &calls[1..] {
        if at >= next {
            retries.push(took);
            next = at + retry;
        } else {
            others.push(took);
        }
    }
    let pct = |mut v: Vec<Duration>| {
        v.sort();
        let n = v.len();
        format!(
            "n={n} p50 {:?} p99 {:?} p99.99 {:?} p100 {:?}",
            v[n / 2],
            v[n * 99 / 100],
            v[n * 9999 / 10000],
            v[n - 1]
        )
    };
    println!("waiting client: the retry that found the services and the full table: {first:?}");
    println!(
        "waiting client, refused state, 3 s:\n  retry calls      {}\n  all other calls  {}",
        pct(retries),
        pct(others)
    );
    drop(clients);
}
