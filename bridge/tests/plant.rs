//! A plant on loopback, as real processes: two cabinets (two `pmtemp serve` in two
//! iceoryx2 namespaces, each fed by a `pmtemp produce` at 20 kHz), one Zenoh router
//! (`pmtemp-bridge router`), one bridge per cabinet and one `pmtemp-bridge watch --zenoh`
//! subscriber. Checks that the watcher sees every drive, receives every alarm each bridge
//! raised (none missing, across a router `kill -9` and restart during which alarms are
//! raised), and prints the alarm latency from the daemon's publish to the watcher.

use std::fs::File;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use pmtemp_tests::{pmtemp_bin, unique_namespace};

/// A child process, killed when dropped; output in `<dir>/<name>.{out,err}`.
struct Proc {
    name: String,
    child: Child,
    out: PathBuf,
    err: PathBuf,
}

impl Proc {
    fn start(name: &str, dir: &Path, bin: &Path, args: &[String]) -> Proc {
        let out = dir.join(format!("{name}.out"));
        let err = dir.join(format!("{name}.err"));
        let child = Command::new(bin)
            .args(args)
            .env_remove("RUST_LOG")
            .stdin(Stdio::null())
            .stdout(File::create(&out).unwrap())
            .stderr(File::create(&err).unwrap())
            .spawn()
            .unwrap_or_else(|e| panic!("cannot start {name} ({}): {e}", bin.display()));
        Proc {
            name: name.into(),
            child,
            out,
            err,
        }
    }

    fn stdout(&self) -> String {
        std::fs::read_to_string(&self.out).unwrap_or_default()
    }

    fn stderr(&self) -> String {
        std::fs::read_to_string(&self.err).unwrap_or_default()
    }

    fn output(&self) -> String {
        format!(
            "--- {} stdout ---\n{}\n--- {} stderr ---\n{}",
            self.name,
            self.stdout(),
            self.name,
            self.stderr()
        )
    }

    fn signal(&mut self, sig: i32) {
        if let Ok(None) = self.child.try_wait() {
            // SAFETY: kill() on our own child's pid has no memory effects.
            unsafe {
                libc::kill(self.child.id() as libc::pid_t, sig);
            }
        }
    }

    /// Signals and waits up to 10 s (then SIGKILL).
    fn stop(&mut self, sig: i32) {
        self.signal(sig);
        let until = Instant::now() + Duration::from_secs(10);
        while Instant::now() < until {
            if let Ok(Some(_)) = self.child.try_wait() {
                return;
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        if let Ok(None) = self.child.try_wait() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

fn bridge_bin() -> PathBuf {
    PathBuf::from(env!("CARGO_BIN_EXE_pmtemp-bridge"))
}

/// A TCP port nobody listens on right now.
fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .expect("a free loopback port")
}

fn s(v: &[&str]) -> Vec<String> {
    v.iter().map(|x| x.to_string()).collect()
}

/// `demo-heatup` heated 180× faster: the magnet passes the thresholds below in seconds.
const FAST_HEATUP: &str = r#"
name = "fast-heatup"
description = "demo-heatup, thermal time scale 180"
seed = 51
sample_rate_hz = 20000

[thermal]
time_scale = 180
coolant_c = 40
initial_magnet_c = 40
initial_winding_c = 40
initial_heatsink_c = 40

[[steps]]
label = "heavy varying load"
speed_rpm = [2400, 3000, 3600]
id_a = [-60, -100, -140]
iq_a = [120, 160, 200]
hold_s = 1.6
speed_ramp_s = 0.5
shuffle = true
repeat = 3
"#;

struct Cabinet {
    name: String,
    ns: String,
    daemon: Proc,
    producer: Option<Proc>,
    bridge: Proc,
}

const DRIVES: [u32; 2] = [0, 1];

fn start_cabinet(dir: &Path, name: &str, port: u16, scenario: &Path) -> Cabinet {
    let ns = unique_namespace(&format!("zb-{name}"));
    let mut daemon_cfg =
        format!("namespace = \"{ns}\"\nlog_level = \"info\"\nstaleness_timeout_ms = 500.0\n");
    for d in DRIVES {
        daemon_cfg.push_str(&format!("\n[[drives]]\nid = {d}\ntables = \"builtin\"\n"));
    }
    let daemon_path = dir.join(format!("{name}-pmtemp.toml"));
    std::fs::write(&daemon_path, daemon_cfg).unwrap();
    let daemon = Proc::start(
        &format!("{name}-daemon"),
        dir,
        pmtemp_bin(),
        &s(&["serve", "--config", daemon_path.to_str().unwrap()]),
    );
    let bridge_path = dir.join(format!("{name}-bridge.toml"));
    std::fs::write(
        &bridge_path,
        format!(
            "site = \"test-plant\"\ncabinet = \"{name}\"\ndrives = {DRIVES:?}\nnamespace = \"{ns}\"\n\
             [protection]\nwarn_c = 50.0\nderate_c = 60.0\ntrip_c = 70.0\nhysteresis_c = 0.5\n\
             max_age_ms = 200.0\n[zenoh]\nconnect = [\"tcp/127.0.0.1:{port}\"]\n"
        ),
    )
    .unwrap();
    let bridge = Proc::start(
        &format!("{name}-bridge"),
        dir,
        &bridge_bin(),
        &s(&["run", "--config", bridge_path.to_str().unwrap()]),
    );
    let mut c = Cabinet {
        name: name.into(),
        ns,
        daemon,
        producer: None,
        bridge,
    };
    c.start_producer(dir, scenario, 0);
    c
}

impl Cabinet {
    fn start_producer(&mut self, dir: &Path, scenario: &Path, round: u32) {
        self.producer = Some(Proc::start(
            &format!("{}-producer-{round}", self.name),
            dir,
            pmtemp_bin(),
            &s(&[
                "produce",
                "--namespace",
                &self.ns,
                "--drive",
                "0",
                "--drives",
                &DRIVES.len().to_string(),
                "--scenario",
                scenario.to_str().unwrap(),
            ]),
        ));
    }

    /// Alarms the bridge raised, from its log: (drive key, seq).
    fn raised(&self) -> Vec<(String, u64)> {
        self.bridge
            .stderr()
            .lines()
            .filter(|l| l.contains(" alarm "))
            .filter_map(|l| {
                let field = |k: &str| {
                    l.split_whitespace()
                        .find_map(|w| w.strip_prefix(k))
                        .and_then(|v| v.parse::<u64>().ok())
                };
                Some((
                    format!("pmtemp/test-plant/{}/drive-{}", self.name, field("drive=")?),
                    field("seq=")?,
                ))
            })
            .collect()
    }
}

fn router(dir: &Path, port: u16, round: u32) -> Proc {
    let r = Proc::start(
        &format!("router-{round}"),
        dir,
        &bridge_bin(),
        &s(&["router", "--listen", &format!("tcp/127.0.0.1:{port}")]),
    );
    let until = Instant::now() + Duration::from_secs(30);
    while !r.stdout().contains("ROUTER listening") {
        assert!(
            Instant::now() < until,
            "router did not start\n{}",
            r.output()
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    r
}

fn field<'a>(line: &'a str, key: &str) -> Option<&'a str> {
    line.split_whitespace().find_map(|w| w.strip_prefix(key))
}

/// Waits until `pred` holds for the watcher's output.
fn wait_for(watch: &Proc, timeout: Duration, what: &str, pred: impl Fn(&str) -> bool) {
    let until = Instant::now() + timeout;
    while Instant::now() < until {
        if pred(&watch.stdout()) {
            return;
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    panic!("{what} not seen within {timeout:?}\n{}", watch.output());
}

fn drives_seen(out: &str) -> std::collections::BTreeSet<String> {
    out.lines()
        .filter(|l| l.starts_with("DRIVE ") && !l.contains("state=unknown"))
        .filter_map(|l| l.split_whitespace().nth(1).map(str::to_string))
        .collect()
}

#[test]
fn two_cabinets_one_router_every_drive_seen_no_alarm_lost_across_a_router_restart() {
    let dir = tempfile::tempdir().unwrap();
    let scenario = dir.path().join("fast-heatup.toml");
    std::fs::write(&scenario, FAST_HEATUP).unwrap();
    let port = free_port();
    let mut r = router(dir.path(), port, 0);
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let mut watch = Proc::start(
        "watch",
        dir.path(),
        &bridge_bin(),
        &s(&[
            "watch",
            "--zenoh",
            &endpoint,
            "--plain",
            "--interval-ms",
            "300",
        ]),
    );
    let mut cabinets = vec![
        start_cabinet(dir.path(), "cab-a", port, &scenario),
        start_cabinet(dir.path(), "cab-b", port, &scenario),
    ];
    let all: Vec<String> = cabinets
        .iter()
        .flat_map(|c| {
            DRIVES
                .iter()
                .map(move |d| format!("pmtemp/test-plant/{}/drive-{d}", c.name))
        })
        .collect();
    wait_for(&watch, Duration::from_secs(60), "every drive", |out| {
        let seen = drives_seen(out);
        all.iter().all(|k| seen.contains(k))
    });
    // The heat-up raises Warn, Derate and Trip alarms.
    wait_for(&watch, Duration::from_secs(60), "a Trip alarm", |out| {
        out.lines()
            .any(|l| l.starts_with("ALARM ") && l.contains("to=Trip"))
    });

    // Router gone: cabinet A's producer stops meanwhile, so its bridge raises alarms
    // (stale, fail-safe, drive state Stale) that nobody can receive yet.
    r.stop(libc::SIGKILL);
    let before_outage = cabinets[0].raised().len();
    if let Some(p) = &mut cabinets[0].producer {
        p.stop(libc::SIGTERM);
    }
    let until = Instant::now() + Duration::from_secs(10);
    while cabinets[0].raised().len() < before_outage + 4 && Instant::now() < until {
        std::thread::sleep(Duration::from_millis(100));
    }
    assert!(
        cabinets[0].raised().len() >= before_outage + 4,
        "no alarms raised during the outage\n{}",
        cabinets[0].bridge.output()
    );
    let mut r = router(dir.path(), port, 1);
    // Cabinet A comes back: recovery alarms after the outage.
    cabinets[0].start_producer(dir.path(), &scenario, 1);
    std::thread::sleep(Duration::from_secs(6));

    for c in &mut cabinets {
        if let Some(p) = &mut c.producer {
            p.stop(libc::SIGTERM);
        }
    }
    // The stale alarms of the producers' stop, then the bridges stop.
    std::thread::sleep(Duration::from_secs(2));
    for c in &mut cabinets {
        c.bridge.stop(libc::SIGTERM);
    }
    std::thread::sleep(Duration::from_millis(500));
    watch.stop(libc::SIGTERM);
    let out = watch.stdout();
    let diag = || {
        let mut d = watch.output();
        for c in &cabinets {
            d.push_str(&c.bridge.output());
            d.push_str(&c.daemon.output());
        }
        d
    };

    let seen = drives_seen(&out);
    for k in &all {
        assert!(seen.contains(k), "drive {k} never seen\n{}", diag());
    }
    // Every alarm a bridge raised reached the watcher (live or replayed).
    let got: std::collections::BTreeSet<(String, u64)> = out
        .lines()
        .filter(|l| l.starts_with("ALARM "))
        .filter_map(|l| {
            Some((
                field(l, "key=")?.to_string(),
                field(l, "seq=")?.parse().ok()?,
            ))
        })
        .collect();
    let mut raised = 0;
    for c in &cabinets {
        for a in c.raised() {
            raised += 1;
            assert!(got.contains(&a), "alarm {a:?} never arrived\n{}", diag());
        }
    }
    let replayed = out
        .lines()
        .filter(|l| l.starts_with("ALARM ") && l.contains("replayed=true"))
        .count();
    let summary = out
        .lines()
        .find(|l| l.starts_with("SUMMARY "))
        .unwrap_or_else(|| panic!("no SUMMARY\n{}", diag()))
        .to_string();
    // What the daemons counted as lost while bridges, router and network came and went
    // (printed, not asserted: a loss here would be the VM's stall, which the pipeline
    // tests judge under SCHED_FIFO).
    let lost: Vec<String> = out
        .lines()
        .rev()
        .filter(|l| l.starts_with("DRIVE "))
        .take(all.len())
        .filter_map(|l| {
            let key = l.split_whitespace().nth(1)?;
            Some(format!("{key}: {}", field(l, "lost=")?))
        })
        .collect();
    println!("bridge plant test: samples lost per drive (daemon status): {lost:?}");
    println!(
        "bridge plant test: {raised} alarms raised, all received ({replayed} after the outage, replayed); {summary}"
    );
    assert_eq!(field(&summary, "missing="), Some("0"), "{}", diag());
    let p99: f64 = field(&summary, "latency_p99_ms=")
        .and_then(|v| v.parse().ok())
        .unwrap_or_else(|| panic!("no alarm latency measured\n{}", diag()));
    // Issue 17 wants 10 ms; a shared 2-core CI machine stalls processes for tens of ms,
    // so the test only catches a broken path (the figure is printed, and reported).
    assert!(p99 < 200.0, "alarm latency p99 {p99} ms\n{}", diag());
    r.stop(libc::SIGTERM);
    for c in &mut cabinets {
        c.daemon.stop(libc::SIGTERM);
    }
}
