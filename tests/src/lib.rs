//! Helpers for the cross-process integration tests in `tests/tests/`.
//!
//! The tests run the real `pmtemp` binary (daemon, producer) as separate processes and
//! watch them through iceoryx2 from the test process, each test in its own namespace so
//! that tests running in parallel never see each other's services. Every child is killed
//! when its [`Proc`] is dropped, so a failing assertion leaves no process behind; its
//! stdout and stderr go to files in the test's temporary directory and are printed when
//! a helper fails.
//!
//! The binary is the one of the test's own profile (`target/<profile>/pmtemp`, the parent
//! of the test executable's `deps/`); it is (re)built once per test executable with
//! `cargo build -p pmtemp-service --bin pmtemp`, so the tests never run a stale daemon.
//! `PMTEMP_BIN` overrides the path (and skips the build).

use std::collections::BTreeMap;
use std::fs::File;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::OnceLock;
use std::time::{Duration, Instant};

use pmtemp_service::ipc;
use pmtemp_shared::{DriveState, DriveStatus, InverterSample, ServiceNames, TemperatureEstimate};

/// Largest |estimate − thermocouple| accepted for a VALID, settled estimate, °C.
///
/// Offline, the built-in calibrated tables stay within 3 °C on steady samples;
/// live, every valid estimate counts, including the first ones after a current step,
/// and the magnet heats up to 1.3 K/s in `demo-heatup`, so the filter lags. The demo
/// measured 2.8–4.9 °C max on loaded machines; the margin covers scheduling noise.
pub const ACCURACY_TOLERANCE_C: f64 = 8.0;

/// The `pmtemp` binary, built on first use.
pub fn pmtemp_bin() -> &'static Path {
    static BIN: OnceLock<PathBuf> = OnceLock::new();
    BIN.get_or_init(|| {
        if let Some(p) = std::env::var_os("PMTEMP_BIN") {
            return PathBuf::from(p);
        }
        let exe = std::env::current_exe().expect("test executable path");
        // target/<profile>/deps/<test>-<hash>
        let profile_dir = exe
            .parent()
            .and_then(Path::parent)
            .expect("test executable lives in target/<profile>/deps")
            .to_path_buf();
        // target/debug is the dev profile; any other directory is named after its profile.
        let profile = profile_dir
            .file_name()
            .and_then(|n| n.to_str())
            .map(|n| if n == "debug" { "dev" } else { n })
            .unwrap_or("dev")
            .to_string();
        let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
        let manifest = Path::new(env!("CARGO_MANIFEST_DIR")).join("../Cargo.toml");
        let mut cmd = Command::new(cargo);
        cmd.args([
            "build",
            "-q",
            "-p",
            "pmtemp-service",
            "--bin",
            "pmtemp",
            "--manifest-path",
        ])
        .arg(&manifest);
        cmd.args(["--profile", &profile]);
        let status = cmd.status().expect("run cargo build for the pmtemp binary");
        assert!(status.success(), "cargo build -p pmtemp-service failed");
        let bin = profile_dir.join("pmtemp");
        assert!(bin.exists(), "{} missing after cargo build", bin.display());
        bin
    })
}

/// Simulator scenario of one steady operating point (3000 min⁻¹, id −100 A, iq 160 A,
/// magnet about 60 °C), so that the estimator settles in its minimum time.
pub const STEADY_SCENARIO: &str = r#"
name = "steady"
description = "3000 min^-1, id -100 A, iq 160 A, magnet about 60 degC"
seed = 7
sample_rate_hz = 20000

[thermal]
coolant_c = 60
initial_magnet_c = 60
initial_winding_c = 60
initial_heatsink_c = 60

[[steps]]
label = "steady"
speed_rpm = 3000
id_a = -100
iq_a = 160
hold_s = 60
"#;

/// `demo-heatup` with a thermal time scale of 180: the magnet passes 110 °C within
/// seconds, so protection levels change in a short test. `repeat` times the three load
/// steps (1.6 s each, at 20 kHz).
pub fn fast_heatup(repeat: u32) -> String {
    format!(
        r#"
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
repeat = {repeat}
"#
    )
}

/// A loopback TCP port nobody listens on right now (for a Zenoh router of a test).
pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .expect("a free loopback port")
}

/// Owned arguments from string slices.
pub fn args(v: &[&str]) -> Vec<String> {
    v.iter().map(|x| x.to_string()).collect()
}

/// A namespace no other test (or earlier run) uses.
pub fn unique_namespace(tag: &str) -> String {
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.subsec_nanos());
    format!("t-{tag}-{}-{nanos}", std::process::id())
}

/// A child process that is killed when dropped.
pub struct Proc {
    pub name: String,
    child: Option<Child>,
    status: Option<ExitStatus>,
    stdout_path: PathBuf,
    stderr_path: PathBuf,
}

impl Proc {
    /// Starts `pmtemp <args>`, with output to `<dir>/<name>.{out,err}`.
    pub fn pmtemp(name: &str, dir: &Path, args: &[String]) -> Proc {
        Proc::start(name, dir, pmtemp_bin(), args)
    }

    /// Starts `bin <args>` (another program of the workspace, such as the bridge), with
    /// output to `<dir>/<name>.{out,err}`.
    pub fn start(name: &str, dir: &Path, bin: &Path, args: &[String]) -> Proc {
        let stdout_path = dir.join(format!("{name}.out"));
        let stderr_path = dir.join(format!("{name}.err"));
        let child = Command::new(bin)
            .args(args)
            .env_remove("RUST_LOG")
            .stdin(Stdio::null())
            .stdout(File::create(&stdout_path).expect("create stdout file"))
            .stderr(File::create(&stderr_path).expect("create stderr file"))
            .spawn()
            .unwrap_or_else(|e| panic!("cannot start {name} ({}): {e}", bin.display()));
        Proc {
            name: name.to_string(),
            child: Some(child),
            status: None,
            stdout_path,
            stderr_path,
        }
    }

    pub fn pid(&self) -> Option<u32> {
        self.child.as_ref().map(Child::id)
    }

    pub fn stdout(&self) -> String {
        std::fs::read_to_string(&self.stdout_path).unwrap_or_default()
    }

    pub fn stderr(&self) -> String {
        std::fs::read_to_string(&self.stderr_path).unwrap_or_default()
    }

    /// Both outputs, for failure messages.
    pub fn output(&self) -> String {
        format!(
            "--- {} stdout ---\n{}\n--- {} stderr ---\n{}",
            self.name,
            self.stdout(),
            self.name,
            self.stderr()
        )
    }

    /// The exit status if the process has ended.
    pub fn try_status(&mut self) -> Option<ExitStatus> {
        if self.status.is_none()
            && let Some(c) = &mut self.child
            && let Ok(Some(s)) = c.try_wait()
        {
            self.status = Some(s);
        }
        self.status
    }

    /// Waits up to `timeout` for the process to end.
    pub fn wait_timeout(&mut self, timeout: Duration) -> Option<ExitStatus> {
        let until = Instant::now() + timeout;
        loop {
            if let Some(s) = self.try_status() {
                return Some(s);
            }
            if Instant::now() > until {
                return None;
            }
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    /// Waits for the process to end by itself; panics with its output after `timeout`.
    pub fn wait_exit(&mut self, timeout: Duration) -> ExitStatus {
        self.wait_timeout(timeout).unwrap_or_else(|| {
            panic!(
                "{} did not exit within {timeout:?}\n{}",
                self.name,
                self.output()
            )
        })
    }

    pub fn signal(&self, signal: i32) {
        if self.status.is_none()
            && let Some(pid) = self.pid()
        {
            // SAFETY: kill() on our own child's pid has no memory effects.
            unsafe {
                libc::kill(pid as libc::pid_t, signal);
            }
        }
    }

    /// `kill -9`.
    pub fn kill9(&mut self) {
        self.signal(SIGKILL);
        self.wait_timeout(Duration::from_secs(10));
    }

    /// SIGTERM, then waits; panics (after SIGKILL) if it does not end within `timeout`.
    pub fn terminate(&mut self, timeout: Duration) -> ExitStatus {
        self.signal(SIGTERM);
        match self.wait_timeout(timeout) {
            Some(s) => s,
            None => {
                let out = self.output();
                self.kill9();
                panic!("{} ignored SIGTERM for {timeout:?}\n{out}", self.name);
            }
        }
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        if self.try_status().is_none() {
            self.signal(SIGKILL);
            if let Some(c) = &mut self.child {
                let _ = c.wait();
            }
        }
    }
}

pub const SIGKILL: i32 = libc::SIGKILL;
pub const SIGTERM: i32 = libc::SIGTERM;
pub const SIGHUP: i32 = libc::SIGHUP;

/// Writes a daemon configuration for drive `drive` with the built-in tables; `extra`
/// is appended to the top-level keys (before `[[drives]]`).
pub fn write_config(dir: &Path, namespace: &str, drive: u32, extra: &str) -> PathBuf {
    let text = format!(
        "namespace = \"{namespace}\"\nlog_level = \"info\"\n{extra}\n\n[[drives]]\nid = \
         {drive}\ntables = \"builtin\"\n"
    );
    let path = dir.join("pmtemp.toml");
    std::fs::write(&path, text).expect("write config");
    path
}

/// Arguments of `pmtemp produce` for a live simulation.
pub fn producer_args(namespace: &str, drive: u32, scenario: &str, extra: &[&str]) -> Vec<String> {
    let mut a: Vec<String> = [
        "produce",
        "--namespace",
        namespace,
        "--drive",
        &drive.to_string(),
        "--scenario",
        scenario,
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    a.extend(extra.iter().map(|s| s.to_string()));
    a
}

/// The JSON summary line a producer prints at the end.
pub fn producer_summary(p: &Proc) -> serde_json::Value {
    let out = p.stdout();
    let line = out
        .lines()
        .rev()
        .find(|l| l.trim_start().starts_with('{'))
        .unwrap_or_else(|| panic!("no JSON summary from {}\n{}", p.name, p.output()));
    serde_json::from_str(line).unwrap_or_else(|e| panic!("bad summary `{line}`: {e}"))
}

/// Subscribes (from the test process) to one drive's services.
pub struct Observer {
    pub names: ServiceNames,
    samples: Option<ipc::SampleSubscriber>,
    estimates: ipc::EstimateSubscriber,
    status: ipc::StatusSubscriber,
    pub last_status: Option<DriveStatus>,
    // Ports before services before the node (drop order).
    _services: Vec<Box<dyn std::any::Any>>,
    _node: iceoryx2::node::Node<ipc::Svc>,
}

impl Observer {
    /// With `samples`, also subscribes to the samples (counts as one more subscriber for
    /// `--wait-for-subscribers`).
    pub fn new(namespace: &str, drive: u32, samples: bool) -> Observer {
        let names = ServiceNames::new(namespace, drive);
        let node = ipc::create_node("pmtemp-test-observer").expect("observer node");
        let est = ipc::estimate_service(&node, &names.estimates).expect("estimate service");
        let st = ipc::status_service(&node, &names.status).expect("status service");
        let estimates = ipc::estimate_subscriber(&est).expect("estimate subscriber");
        let status = ipc::status_subscriber(&st).expect("status subscriber");
        let mut services: Vec<Box<dyn std::any::Any>> = vec![Box::new(est), Box::new(st)];
        let samples = if samples {
            let s = ipc::sample_service(&node, &names.samples).expect("sample service");
            let sub = ipc::sample_subscriber(&s).expect("sample subscriber");
            services.push(Box::new(s));
            Some(sub)
        } else {
            None
        };
        Observer {
            names,
            samples,
            estimates,
            status,
            last_status: None,
            _services: services,
            _node: node,
        }
    }

    pub fn drain_samples(&self, out: &mut Vec<InverterSample>) {
        if let Some(s) = &self.samples {
            while let Ok(Some(x)) = s.receive() {
                out.push(*x.payload());
            }
        }
    }

    pub fn drain_estimates(&self, out: &mut Vec<TemperatureEstimate>) {
        while let Ok(Some(x)) = self.estimates.receive() {
            out.extend_from_slice(x.payload());
        }
    }

    /// The newest status, if one arrived since the last call (kept in `last_status`).
    pub fn poll_status(&mut self) -> Option<DriveStatus> {
        let mut newest = None;
        while let Ok(Some(x)) = self.status.receive() {
            newest = Some(*x.payload());
        }
        if newest.is_some() {
            self.last_status = newest;
        }
        newest
    }

    /// Waits until a status satisfies `pred`; returns it, or `None` after `timeout`.
    pub fn wait_status(
        &mut self,
        timeout: Duration,
        mut pred: impl FnMut(&DriveStatus) -> bool,
    ) -> Option<DriveStatus> {
        let until = Instant::now() + timeout;
        while Instant::now() < until {
            if let Some(s) = self.poll_status()
                && pred(&s)
            {
                return Some(s);
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        None
    }

    /// Waits until the daemon serving this drive has published a status.
    pub fn wait_daemon(&mut self, daemon: &mut Proc, timeout: Duration) -> DriveStatus {
        let until = Instant::now() + timeout;
        while Instant::now() < until {
            if let Some(s) = self.poll_status() {
                return s;
            }
            if let Some(st) = daemon.try_status() {
                panic!("daemon exited early ({st})\n{}", daemon.output());
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        panic!(
            "no status from the daemon within {timeout:?}\n{}",
            daemon.output()
        );
    }
}

/// SCHED_FIFO for the calling thread while the guard lives (best effort: silently
/// nothing without the privilege), so that a test that drains a 20 kHz stream keeps up
/// on a loaded machine.
pub struct RealtimeGuard(bool);

pub fn realtime_thread(priority: u8) -> RealtimeGuard {
    let param = libc::sched_param {
        sched_priority: i32::from(priority),
    };
    // SAFETY: plain system call on the calling thread with a valid sched_param.
    RealtimeGuard(unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) } == 0)
}

impl Drop for RealtimeGuard {
    fn drop(&mut self) {
        if self.0 {
            let param = libc::sched_param { sched_priority: 0 };
            // SAFETY: as above; back to normal scheduling.
            unsafe {
                libc::sched_setscheduler(0, libc::SCHED_OTHER, &param);
            }
        }
    }
}

/// Collects samples (for the thermocouple, by sequence) and estimates from an observer
/// until `until` returns true or `timeout` passes. Samples are kept only where
/// `keep_sample(sequence)` holds, to bound memory at 20 kHz. Runs at real-time priority
/// where permitted.
pub fn collect(
    obs: &mut Observer,
    timeout: Duration,
    keep_sample: impl Fn(u64) -> bool,
    until: impl FnMut(&[TemperatureEstimate], &Observer) -> bool,
) -> (BTreeMap<u64, InverterSample>, Vec<TemperatureEstimate>) {
    let _rt = realtime_thread(30);
    collect_here(obs, timeout, keep_sample, until)
}

fn collect_here(
    obs: &mut Observer,
    timeout: Duration,
    keep_sample: impl Fn(u64) -> bool,
    mut until: impl FnMut(&[TemperatureEstimate], &Observer) -> bool,
) -> (BTreeMap<u64, InverterSample>, Vec<TemperatureEstimate>) {
    let mut truth = BTreeMap::new();
    let mut estimates = Vec::new();
    let mut buf = Vec::with_capacity(4096);
    let end = Instant::now() + timeout;
    while Instant::now() < end {
        buf.clear();
        obs.drain_samples(&mut buf);
        for s in &buf {
            if keep_sample(s.sequence) {
                truth.insert(s.sequence, *s);
            }
        }
        obs.drain_estimates(&mut estimates);
        obs.poll_status();
        if until(&estimates, obs) {
            break;
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    (truth, estimates)
}

/// Is the state in this status `state`?
pub fn is_state(s: &DriveStatus, state: DriveState) -> bool {
    s.drive_state() == state
}

/// What a consumer written by another team printed while it read a live daemon, and
/// every estimate the daemon published meanwhile (see [`run_foreign_consumer`]).
pub struct ForeignConsumerRun {
    pub stdout: String,
    pub published: Vec<TemperatureEstimate>,
}

/// Starts a daemon (top-level configuration text `config_extra` added) and a
/// `demo-heatup` producer on drive 0 of a fresh namespace (`tag`), then the consumer
/// `command(namespace)` builds; collects the daemon's estimates through an [`Observer`]
/// while it runs, and asserts that it exits 0 within `timeout` and prints nothing on
/// stderr.
pub fn run_foreign_consumer(
    tag: &str,
    config_extra: &str,
    timeout: Duration,
    command: impl FnOnce(&str) -> Command,
) -> ForeignConsumerRun {
    let dir = tempfile::tempdir().unwrap();
    let ns = unique_namespace(tag);
    let config = write_config(dir.path(), &ns, 0, config_extra);
    let mut daemon = Proc::pmtemp(
        "daemon",
        dir.path(),
        &[
            "serve".into(),
            "--config".into(),
            config.display().to_string(),
        ],
    );
    let mut obs = Observer::new(&ns, 0, false);
    obs.wait_daemon(&mut daemon, Duration::from_secs(20));
    let mut producer = Proc::pmtemp(
        "producer",
        dir.path(),
        &producer_args(&ns, 0, "demo-heatup", &["--duration", "20"]),
    );
    let mut cmd = command(&ns);
    let mut child = cmd
        .env_remove("IOX2_LOG_LEVEL")
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut published = Vec::new();
    let start = Instant::now();
    let exit = loop {
        obs.drain_estimates(&mut published);
        if let Some(exit) = child.try_wait().unwrap() {
            break exit;
        }
        if start.elapsed() > timeout {
            let _ = child.kill();
            let out = child.wait_with_output().unwrap();
            panic!(
                "the {tag} consumer did not finish; it printed:\n{}\n{}\n{}",
                String::from_utf8_lossy(&out.stdout),
                String::from_utf8_lossy(&out.stderr),
                daemon.output()
            );
        }
        std::thread::sleep(Duration::from_millis(2));
    };
    obs.drain_estimates(&mut published);
    let out = child.wait_with_output().unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        exit.success(),
        "the {tag} consumer failed ({exit}): {stdout}\n{stderr}\n{}",
        daemon.output()
    );
    assert!(
        stderr.is_empty(),
        "the {tag} consumer printed on stderr:\n{stderr}"
    );
    producer.terminate(Duration::from_secs(10));
    daemon.terminate(Duration::from_secs(10));
    ForeignConsumerRun { stdout, published }
}

/// The value of `key=value` in a line of `key=value` words.
pub fn line_field<'a>(line: &'a str, key: &str) -> &'a str {
    line.split_whitespace()
        .find_map(|kv| kv.strip_prefix(key).and_then(|v| v.strip_prefix('=')))
        .unwrap_or_else(|| panic!("no {key} in {line}"))
}

/// Asserts that a consumer's line (`seq=`, `sample_seq=`, `t_c=`, `sigma_c=`; floats
/// printed so that they round-trip) is an estimate the daemon published, with the same
/// values bit for bit, and returns that estimate.
pub fn assert_published<'a>(
    line: &str,
    by_seq: &std::collections::HashMap<u64, &'a TemperatureEstimate>,
) -> &'a TemperatureEstimate {
    let seq: u64 = line_field(line, "seq").parse().unwrap();
    let e = by_seq.get(&seq).unwrap_or_else(|| {
        panic!("the consumer read estimate {seq}, which the observer never saw: {line}")
    });
    assert_eq!(
        line_field(line, "sample_seq").parse::<u64>().unwrap(),
        e.sample_sequence,
        "{line}"
    );
    assert_eq!(
        line_field(line, "t_c").parse::<f64>().unwrap().to_bits(),
        e.t_magnet_filtered_c.to_bits(),
        "{line}"
    );
    assert_eq!(
        line_field(line, "sigma_c")
            .parse::<f64>()
            .unwrap()
            .to_bits(),
        e.uncertainty_c.to_bits(),
        "{line}"
    );
    e
}

/// Compiles the C program `client/tests/<source>` against `pmtemp_client.h` into `dir`,
/// with a copy of the `libpmtemp_client.so` cargo built next to this test under its
/// SONAME beside it (a copy, not a link, so that a process of another user can load it
/// from `dir`), warnings as errors.
pub fn compile_c_consumer(source: &str, dir: &Path) -> PathBuf {
    let deps = std::env::current_exe()
        .unwrap()
        .parent()
        .unwrap()
        .to_path_buf();
    let lib = deps.join("libpmtemp_client.so");
    assert!(
        lib.exists(),
        "no {}: run `cargo test --workspace --release` or build `-p pmtemp-client --release` \
         first",
        lib.display()
    );
    // The program records the SONAME; give the loader that name.
    std::fs::copy(&lib, dir.join("libpmtemp_client.so.0")).unwrap();
    let client = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../client");
    let name = Path::new(source).file_stem().unwrap();
    let exe = dir.join(name);
    let out = Command::new("cc")
        .args(["-std=c11", "-Wall", "-Wextra", "-Werror", "-I"])
        .arg(client.join("include"))
        .arg(client.join("tests").join(source))
        .arg("-L")
        .arg(&deps)
        .arg(format!("-Wl,--disable-new-dtags,-rpath,{}", dir.display()))
        .args(["-lpmtemp_client", "-o"])
        .arg(&exe)
        .output()
        .expect("run cc");
    assert!(
        out.status.success(),
        "cc failed:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    exe
}
