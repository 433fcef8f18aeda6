//! A consumer of another message type cannot stop the daemon: a program that creates
//! drive 0's estimates service with a payload type of its own before the daemon starts
//! blocks only drive 0. The daemon serves drive 1 throughout, logs the service, what
//! iceoryx2 said and who holds it, reports in drive 0's status why it has no estimate,
//! and serves drive 0 within one second after that program exited.

use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use pmtemp_service::ipc;
use pmtemp_shared::{ServiceNames, TemperatureEstimate};
use pmtemp_tests::{Observer, Proc, STEADY_SCENARIO, producer_args, unique_namespace};

/// How long the squatter holds drive 0's estimates.
const SQUAT: Duration = Duration::from_secs(5);
/// The longest pause between two of drive 1's estimates that still counts as served
/// throughout (the producer runs at 2 kHz; a loaded 2-core machine stalls for tens of
/// milliseconds at times).
const MAX_DRIVE1_GAP: Duration = Duration::from_millis(500);

/// Drive 1's estimates while `busy` runs, with the longest pause between two arrivals.
struct Drive1Watch {
    last: Option<Instant>,
    longest: Duration,
    count: usize,
    buf: Vec<TemperatureEstimate>,
}

impl Drive1Watch {
    fn poll(&mut self, obs: &Observer) {
        self.buf.clear();
        obs.drain_estimates(&mut self.buf);
        if self.buf.is_empty() {
            return;
        }
        let now = Instant::now();
        if let Some(last) = self.last {
            self.longest = self.longest.max(now - last);
        }
        self.last = Some(now);
        self.count += self.buf.len();
    }
}

fn wait_for_log(daemon: &Proc, needle: &str) -> bool {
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
fn a_consumer_of_another_message_type_blocks_only_its_drive() {
    let dir = tempfile::tempdir().unwrap();
    let ns = unique_namespace("squat-type");
    let names0 = ServiceNames::new(&ns, 0);
    let mut squatter = Command::new(env!("CARGO_BIN_EXE_pmtemp-test-squatter"))
        .args([names0.estimates.as_str(), "--other-type"])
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

    let config = dir.path().join("pmtemp.toml");
    std::fs::write(
        &config,
        format!(
            "namespace = \"{ns}\"\nlog_level = \"info\"\nstatus_period_ms = 20.0\n\n\
             [[drives]]\nid = 0\ntables = \"builtin\"\n\n[[drives]]\nid = 1\ntables = \"builtin\"\n"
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
    let scenario = dir.path().join("steady-2k.toml");
    std::fs::write(
        &scenario,
        STEADY_SCENARIO.replace("sample_rate_hz = 20000", "sample_rate_hz = 2000"),
    )
    .unwrap();
    let mut producer = Proc::pmtemp(
        "producer",
        dir.path(),
        &producer_args(
            &ns,
            0,
            scenario.to_str().unwrap(),
            &["--drives", "2", "--duration", "40"],
        ),
    );

    // Drive 0's status, read directly (the estimates service is the squatter's type).
    let node = ipc::create_node("pmtemp-test-status-reader").unwrap();
    let status0_service = ipc::status_service(&node, &names0.status).unwrap();
    let status0 = ipc::status_subscriber(&status0_service).unwrap();

    let mut obs1 = Observer::new(&ns, 1, false);
    obs1.wait_daemon(&mut daemon, Duration::from_secs(20));
    let mut watch = Drive1Watch {
        last: None,
        longest: Duration::ZERO,
        count: 0,
        buf: Vec::with_capacity(4096),
    };
    let mut blocked_status = None;
    // The squat counts from when the daemon serves (a loaded machine starts it slowly).
    let serving = Instant::now();
    while serving.elapsed() < SQUAT {
        watch.poll(&obs1);
        while let Ok(Some(s)) = status0.receive() {
            if s.payload().last_error().contains("blocked") {
                blocked_status = Some(s.payload().last_error().to_string());
            }
        }
        assert!(
            daemon.try_status().is_none(),
            "the daemon exited\n{}",
            daemon.output()
        );
        std::thread::sleep(Duration::from_millis(2));
    }
    println!(
        "while squatted: drive 1 {} estimates, longest pause {:?}; drive 0 status `{}`",
        watch.count,
        watch.longest,
        blocked_status.as_deref().unwrap_or("-")
    );
    let status_text = blocked_status.unwrap_or_else(|| {
        panic!(
            "drive 0's status never said it is blocked\n{}",
            daemon.output()
        )
    });
    let pid = squatter.id();
    assert!(
        status_text.contains("estimates blocked (other message type)")
            && status_text.contains(&format!("pid {pid}")),
        "{status_text}"
    );
    let log = daemon.stderr();
    for needle in [
        names0.estimates.as_str(),
        "another message type",
        "`acme::Reading`",
        "IncompatibleTypes",
        &format!("`pmtemp-test-squatter` pid {pid}"),
        "the other drives are served",
    ] {
        assert!(log.contains(needle), "the log lacks `{needle}`\n{log}");
    }
    assert!(
        watch.count > 1000,
        "drive 1 was not served\n{}",
        daemon.output()
    );

    // The squatter goes: drive 0 is served within a second, drive 1 serves on.
    drop(squatter.stdin.take());
    assert!(squatter.wait().unwrap().success());
    let gone = Instant::now();
    let obs0 = Observer::new(&ns, 0, false);
    let mut first = Vec::new();
    while first.is_empty() && gone.elapsed() < Duration::from_secs(20) {
        obs0.drain_estimates(&mut first);
        watch.poll(&obs1);
        std::thread::sleep(Duration::from_millis(1));
    }
    let took = gone.elapsed();
    println!("drive 0 served {took:?} after the squatter left");
    assert!(
        !first.is_empty() && took <= Duration::from_secs(1),
        "drive 0 served {took:?} after the squatter left, not within 1 s\n{}",
        daemon.output()
    );
    let until = Instant::now() + Duration::from_millis(500);
    while Instant::now() < until {
        watch.poll(&obs1);
        std::thread::sleep(Duration::from_millis(2));
    }
    println!("drive 1 throughout: longest pause {:?}", watch.longest);
    assert!(
        watch.longest <= MAX_DRIVE1_GAP,
        "drive 1 paused {:?}\n{}",
        watch.longest,
        daemon.output()
    );
    assert!(wait_for_log(
        &daemon,
        "drive 0: the blocking service is gone"
    ));
    producer.terminate(Duration::from_secs(10));
    assert!(
        daemon.terminate(Duration::from_secs(10)).success(),
        "{}",
        daemon.output()
    );
}
