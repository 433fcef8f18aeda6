//! Message layout mismatch: a process built with another layout (simulated by types with
//! the same size and service names but the type names of layout version 0) must be
//! refused by iceoryx2 (`IncompatibleTypes`), and pmtemp must say so in words that name
//! the layout version, instead of reading garbage.

mod faults_support;

use std::time::Duration;

use faults_support::{serve, steady_scenario, write_daemon_config};
use iceoryx2::prelude::*;
use iceoryx2::service::builder::publish_subscribe::{
    PublishSubscribeOpenError, PublishSubscribeOpenOrCreateError,
};
use pmtemp_client::{Client, ClientConfig, ClientError};
use pmtemp_service::ipc;
use pmtemp_shared::{InverterSample, LAYOUT_VERSION, ServiceNames, TemperatureEstimate, qos};
use pmtemp_tests::{Observer, Proc, producer_args, unique_namespace};

/// `InverterSample` as an older build would see it: same size and alignment, older name.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, ZeroCopySend)]
#[type_name("pmtemp::InverterSample.v0")]
struct InverterSampleV0 {
    words: [u64; 19],
}

#[repr(C)]
#[derive(Debug, Clone, Copy, Default, ZeroCopySend)]
#[type_name("pmtemp::TemperatureEstimate.v0")]
struct TemperatureEstimateV0 {
    words: [u64; 13],
}

const _: () = {
    assert!(size_of::<InverterSampleV0>() == size_of::<InverterSample>());
    assert!(align_of::<InverterSampleV0>() == align_of::<InverterSample>());
    assert!(size_of::<TemperatureEstimateV0>() == size_of::<TemperatureEstimate>());
};

fn node() -> Node<ipc::Svc> {
    ipc::create_node("pmtemp-test-old-layout").expect("node")
}

/// Opens a sample service the way an old build would, with the current settings.
fn old_sample_service(
    node: &Node<ipc::Svc>,
    names: &ServiceNames,
) -> Result<
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Svc, InverterSampleV0, ()>,
    PublishSubscribeOpenOrCreateError,
> {
    node.service_builder(&ServiceName::new(&names.samples).unwrap())
        .publish_subscribe::<InverterSampleV0>()
        .enable_safe_overflow(true)
        .max_publishers(qos::SAMPLE_MAX_PUBLISHERS)
        .max_subscribers(qos::SAMPLE_MAX_SUBSCRIBERS)
        .subscriber_max_buffer_size(qos::SAMPLE_BUFFER)
        .history_size(0)
        .max_nodes(qos::MAX_NODES)
        .open_or_create()
}

fn old_estimate_service(
    node: &Node<ipc::Svc>,
    names: &ServiceNames,
) -> Result<
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<
        ipc::Svc,
        TemperatureEstimateV0,
        (),
    >,
    PublishSubscribeOpenOrCreateError,
> {
    node.service_builder(&ServiceName::new(&names.estimates).unwrap())
        .publish_subscribe::<TemperatureEstimateV0>()
        .enable_safe_overflow(true)
        .max_publishers(qos::ESTIMATE_MAX_PUBLISHERS)
        .max_subscribers(qos::ESTIMATE_MAX_SUBSCRIBERS)
        .subscriber_max_buffer_size(qos::ESTIMATE_BUFFER)
        .history_size(qos::ESTIMATE_HISTORY)
        .max_nodes(qos::MAX_NODES)
        .open_or_create()
}

fn is_incompatible_types(e: &PublishSubscribeOpenOrCreateError) -> bool {
    matches!(
        e,
        PublishSubscribeOpenOrCreateError::PublishSubscribeOpenError(
            PublishSubscribeOpenError::IncompatibleTypes
        )
    )
}

/// The producer exits; the daemon, which may serve other drives, keeps running, says the
/// same in its log and retries the drive (`tests/tests/squatter_type.rs`).
#[test]
fn daemon_and_producer_refuse_a_sample_service_of_another_layout() {
    let dir = tempfile::tempdir().unwrap();
    let ns = unique_namespace("layout-start");
    let names = ServiceNames::new(&ns, 0);
    let node = node();
    let _old = old_sample_service(&node, &names).expect("old layout service");

    let config = write_daemon_config(dir.path(), &ns, "builtin", "", "");
    let mut d = serve(dir.path(), "daemon", &config, false);
    let scenario = steady_scenario(dir.path());
    let mut p = Proc::pmtemp(
        "producer",
        dir.path(),
        &producer_args(&ns, 0, scenario.to_str().unwrap(), &["--duration", "1"]),
    );
    let status = p.wait_exit(Duration::from_secs(30));
    assert!(!status.success(), "the producer started\n{}", p.output());
    let needles = [
        names.samples.as_str(),
        "another message type",
        &format!("`pmtemp::InverterSample.v{LAYOUT_VERSION}`"),
        &format!("layout version {LAYOUT_VERSION}"),
        "`pmtemp::InverterSample.v0`",
        "same release",
        "IncompatibleTypes",
    ];
    let end = std::time::Instant::now() + Duration::from_secs(20);
    while !d.stderr().contains("IncompatibleTypes") && std::time::Instant::now() < end {
        std::thread::sleep(Duration::from_millis(20));
    }
    for proc in [&mut d, &mut p] {
        let err = proc.stderr();
        for w in needles {
            assert!(
                err.contains(w),
                "{}: lacks `{w}`\n{}",
                proc.name,
                proc.output()
            );
        }
    }
    assert!(
        d.try_status().is_none(),
        "the daemon exited\n{}",
        d.output()
    );
    assert!(
        d.terminate(Duration::from_secs(10)).success(),
        "{}",
        d.output()
    );
}

#[test]
fn processes_of_another_layout_cannot_join_a_running_daemon() {
    let dir = tempfile::tempdir().unwrap();
    let ns = unique_namespace("layout-join");
    let names = ServiceNames::new(&ns, 0);
    let config = write_daemon_config(dir.path(), &ns, "builtin", "status_period_ms = 20.0", "");
    let mut d = serve(dir.path(), "daemon", &config, false);
    let mut obs = Observer::new(&ns, 0, false);
    obs.wait_daemon(&mut d, Duration::from_secs(20));

    let node = node();
    // An old producer: it cannot publish into the daemon's sample service.
    let e = old_sample_service(&node, &names).expect_err("old producer opened the service");
    assert!(is_incompatible_types(&e), "{e:?}");
    // An old client: it cannot read the estimates.
    let e = old_estimate_service(&node, &names).expect_err("old client opened the service");
    assert!(is_incompatible_types(&e), "{e:?}");

    // Nothing reached the daemon, and it serves on.
    std::thread::sleep(Duration::from_millis(200));
    let st = obs
        .wait_status(Duration::from_secs(5), |_| true)
        .expect("status");
    assert_eq!(st.samples_in, 0);
    assert!(d.try_status().is_none(), "{}", d.output());
    assert!(
        d.terminate(Duration::from_secs(10)).success(),
        "{}",
        d.output()
    );
}

#[test]
fn the_client_names_the_layout_version_when_the_estimates_have_another_layout() {
    let ns = unique_namespace("layout-client");
    let names = ServiceNames::new(&ns, 0);
    let node = node();
    // A daemon of another release created the estimates with the old layout.
    let _old = old_estimate_service(&node, &names).expect("old layout service");
    let err = Client::connect(
        0,
        &ClientConfig {
            namespace: ns.clone(),
            ..Default::default()
        },
    )
    .expect_err("client connected to another layout");
    assert!(matches!(err, ClientError::Incompatible { .. }), "{err:?}");
    let text = err.to_string();
    assert!(
        text.contains(&names.estimates)
            && text.contains(&format!("LAYOUT_VERSION {LAYOUT_VERSION}"))
            && text.contains("IncompatibleTypes"),
        "{text}"
    );
}
