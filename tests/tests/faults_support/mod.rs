//! Helpers of the fault tests (`faults*.rs`, `security*.rs`): a sample publisher in the
//! test process that stands in for the producer and can send anything, a steady
//! operating point taken from the real simulator, daemon configurations and table
//! files.

#![allow(dead_code)] // each test file uses a different subset

use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::time::{Duration, Instant};

use iceoryx2::node::{NodeState, NodeView};
use iceoryx2::prelude::*;
use pmtemp_service::ipc;
use pmtemp_shared::{InverterSample, ServiceNames, TemperatureEstimate, flags};
use pmtemp_tests::{Observer, Proc, producer_args, unique_namespace};

/// The tests of one file take turns: several of them run a 20 kHz stream or a daemon
/// at real-time priority, and on a 2-core machine two at once would test the scheduler.
static SERIAL: Mutex<()> = Mutex::new(());

pub fn serial() -> std::sync::MutexGuard<'static, ()> {
    SERIAL.lock().unwrap_or_else(|e| e.into_inner())
}

/// The built-in table file as shipped (`service/assets/default-tables.bin`).
pub fn builtin_table_bytes() -> Vec<u8> {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../service/assets/default-tables.bin");
    std::fs::read(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// Writes a daemon configuration serving drive 0 from `tables` (a path or "builtin");
/// `top` goes before `[[drives]]`, `drive` into it.
pub fn write_daemon_config(
    dir: &Path,
    namespace: &str,
    tables: &str,
    top: &str,
    drive: &str,
) -> PathBuf {
    let text = format!(
        "namespace = \"{namespace}\"\nlog_level = \"info\"\n{top}\n\n[[drives]]\nid = 0\n\
         tables = \"{tables}\"\n{drive}\n"
    );
    let path = dir.join("pmtemp.toml");
    std::fs::write(&path, text).expect("write config");
    path
}

pub fn serve(dir: &Path, name: &str, config: &Path, check: bool) -> Proc {
    let mut args = vec![
        "serve".to_string(),
        "--config".into(),
        config.display().to_string(),
    ];
    if check {
        args.push("--check".into());
    }
    Proc::pmtemp(name, dir, &args)
}

/// One steady operating point (3000 min⁻¹, id −100 A, iq 160 A, magnet 60 °C).
pub const STEADY: &str = pmtemp_tests::STEADY_SCENARIO;

pub fn steady_scenario(dir: &Path) -> PathBuf {
    let path = dir.join("steady.toml");
    std::fs::write(&path, STEADY).expect("write scenario");
    path
}

/// A sample the built-in tables estimate as a valid temperature: the mean of 0.2 s of
/// the real producer's steady operating point, taken in a namespace of its own (so that
/// the values follow the simulator and the tables rather than being typed in here).
pub fn steady_sample(dir: &Path) -> InverterSample {
    let ns = unique_namespace("capture");
    let obs = Observer::new(&ns, 0, true);
    let scenario = steady_scenario(dir);
    let mut p = Proc::pmtemp(
        "capture-producer",
        dir,
        &producer_args(
            &ns,
            0,
            scenario.to_str().unwrap(),
            &["--duration", "0.3", "--wait-for-subscribers", "1"],
        ),
    );
    let mut samples = Vec::new();
    let end = Instant::now() + Duration::from_secs(30);
    while samples.len() < 4000 && Instant::now() < end {
        obs.drain_samples(&mut samples);
        if p.try_status().is_some() {
            obs.drain_samples(&mut samples);
            break;
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    assert!(
        samples.len() >= 1000,
        "captured only {} samples\n{}",
        samples.len(),
        p.output()
    );
    p.wait_exit(Duration::from_secs(10));
    let n = samples.len() as f64;
    let mean = |f: fn(&InverterSample) -> f64| samples.iter().map(f).sum::<f64>() / n;
    InverterSample {
        drive_id: 0,
        valid_mask: samples[0].valid_mask,
        id_a: mean(|s| s.id_a),
        iq_a: mean(|s| s.iq_a),
        id_ref_a: mean(|s| s.id_ref_a),
        iq_ref_a: mean(|s| s.iq_ref_a),
        vd_ref_v: mean(|s| s.vd_ref_v),
        vq_ref_v: mean(|s| s.vq_ref_v),
        omega_e_rad_s: mean(|s| s.omega_e_rad_s),
        theta_e_rad: 0.0,
        vdc_v: mean(|s| s.vdc_v),
        t_magnet_c: mean(|s| s.t_magnet_c),
        t_winding_c: mean(|s| s.t_winding_c),
        t_coolant_c: mean(|s| s.t_coolant_c),
        ..Default::default()
    }
}

/// A producer stand-in in the test process: a real iceoryx2 publisher on a drive's sample
/// service (same settings as `pmtemp produce`), plus the `sample_events` notifier the
/// event-driven daemon waits on.
pub struct TestPublisher {
    publisher: ipc::SamplePublisher,
    notifier: ipc::EventNotifier,
    _services: (
        iceoryx2::service::port_factory::publish_subscribe::PortFactory<
            ipc::Svc,
            InverterSample,
            (),
        >,
        iceoryx2::service::port_factory::event::PortFactory<ipc::Svc>,
    ),
    _node: Node<ipc::Svc>,
}

impl TestPublisher {
    pub fn new(namespace: &str, drive: u32) -> TestPublisher {
        let names = ServiceNames::new(namespace, drive);
        let node = ipc::create_node("pmtemp-test-publisher").expect("node");
        let samples = ipc::sample_service(&node, &names.samples).expect("sample service");
        let events = ipc::event_service(&node, &names.sample_events).expect("event service");
        TestPublisher {
            publisher: ipc::sample_publisher(&samples).expect("publisher"),
            notifier: ipc::notifier(&events).expect("notifier"),
            _services: (samples, events),
            _node: node,
        }
    }

    pub fn send(&self, sample: InverterSample) {
        ipc::publish(&self.publisher, sample).expect("publish");
    }

    pub fn notify(&self) {
        self.notifier.notify().expect("notify");
    }
}

/// Feeds a daemon sample by sample and pairs every sample with its estimate (decimation
/// 1: the daemon publishes exactly one estimate per sample, in order).
pub struct Feeder {
    pub publisher: TestPublisher,
    pub observer: Observer,
    /// Template of the good samples.
    pub good: InverterSample,
    /// Sequence and timestamp of the next good sample.
    pub next_sequence: u64,
    pub next_timestamp_ns: u64,
    /// Sample period of the synthetic timeline (faster than real time is fine: the
    /// estimator runs on the sample timestamps).
    pub period_ns: u64,
    pub sent: u64,
}

impl Feeder {
    pub fn new(namespace: &str, observer: Observer, good: InverterSample) -> Feeder {
        Feeder {
            publisher: TestPublisher::new(namespace, 0),
            observer,
            good,
            next_sequence: 0,
            next_timestamp_ns: ipc::now_ns(),
            period_ns: 1_000_000,
            sent: 0,
        }
    }

    /// The next good sample (not yet sent).
    pub fn next_good(&mut self) -> InverterSample {
        let s = InverterSample {
            sequence: self.next_sequence,
            timestamp_ns: self.next_timestamp_ns,
            ..self.good
        };
        self.next_sequence += 1;
        self.next_timestamp_ns += self.period_ns;
        s
    }

    /// Sends `samples` (at most 200, within the observer's estimate buffer) and returns
    /// their estimates, checking that each one answers its sample.
    pub fn feed(
        &mut self,
        daemon: &mut Proc,
        samples: &[InverterSample],
    ) -> Vec<TemperatureEstimate> {
        assert!(samples.len() <= 200);
        for s in samples {
            self.publisher.send(*s);
        }
        self.publisher.notify();
        self.sent += samples.len() as u64;
        let mut got = Vec::new();
        let end = Instant::now() + Duration::from_secs(20);
        while got.len() < samples.len() {
            let mut batch = Vec::new();
            self.observer.drain_estimates(&mut batch);
            // Stale estimates (a stall of this process longer than the timeout) answer no
            // sample.
            got.extend(
                batch
                    .into_iter()
                    .filter(|e| e.flags & flags::STALE_INPUT == 0),
            );
            if let Some(st) = daemon.try_status() {
                panic!("daemon died ({st})\n{}", daemon.output());
            }
            assert!(
                Instant::now() < end,
                "{} of {} estimates within 20 s\n{}",
                got.len(),
                samples.len(),
                daemon.output()
            );
            std::thread::sleep(Duration::from_millis(1));
        }
        for (s, e) in samples.iter().zip(&got) {
            assert_eq!(e.sample_sequence, s.sequence, "estimates out of step");
        }
        got
    }

    /// Sends `n` good samples; returns their estimates.
    pub fn feed_good(&mut self, daemon: &mut Proc, n: usize) -> Vec<TemperatureEstimate> {
        let mut out = Vec::with_capacity(n);
        let mut left = n;
        while left > 0 {
            let k = left.min(200);
            let batch: Vec<InverterSample> = (0..k).map(|_| self.next_good()).collect();
            out.extend(self.feed(daemon, &batch));
            left -= k;
        }
        out
    }

    /// Sends good samples until one is estimated VALID; panics after `max`.
    pub fn feed_until_valid(
        &mut self,
        daemon: &mut Proc,
        max: usize,
        what: &str,
    ) -> TemperatureEstimate {
        let mut sent = 0;
        while sent < max {
            let got = self.feed_good(daemon, 100);
            sent += 100;
            if let Some(e) = got.iter().find(|e| e.is_valid()) {
                return *e;
            }
        }
        panic!(
            "{what}: no VALID estimate within {max} good samples\n{}",
            daemon.output()
        );
    }
}

/// The iceoryx2 nodes (alive or dead) that belong to process `pid`, as `iox2 node list`
/// would show them.
pub fn nodes_of_pid(pid: u32) -> Vec<String> {
    let mut found = Vec::new();
    Node::<ipc::Svc>::list(Config::global_config(), |state| {
        let (kind, details) = match &state {
            NodeState::Alive(v) => ("alive", v.details().clone()),
            NodeState::Dead(v) => ("dead", v.details().clone()),
            NodeState::Inaccessible(_) | NodeState::Undefined(_) => {
                return CallbackProgression::Continue;
            }
        };
        if let Some(d) = details
            && d.process_id().value() as u32 == pid
        {
            found.push(format!("{kind} node `{}` of pid {pid}", d.name().as_str()));
        }
        CallbackProgression::Continue
    })
    .expect("list iceoryx2 nodes");
    found
}

/// Which of a drive's services still exist.
pub fn existing_services(namespace: &str, drive: u32) -> Vec<String> {
    let names = ServiceNames::new(namespace, drive);
    let pubsub = [&names.samples, &names.estimates, &names.status];
    let events = [&names.sample_events, &names.estimate_events];
    let exists = |name: &str, pattern: MessagingPattern| {
        ipc::Svc::does_exist(
            &ServiceName::new(name).unwrap(),
            Config::global_config(),
            pattern,
        )
        .unwrap_or(true)
    };
    let mut out = Vec::new();
    for n in pubsub {
        if exists(n, MessagingPattern::PublishSubscribe) {
            out.push(n.clone());
        }
    }
    for n in events {
        if exists(n, MessagingPattern::Event) {
            out.push(n.clone());
        }
    }
    out
}
