//! The Python consumer against the real daemon (issue 15): `client/examples/consumer.py`,
//! on iceoryx2's own Python bindings (PyPI `iceoryx2==0.10.0`) and nothing of pmtemp's,
//! reads a live `pmtemp serve` fed by `pmtemp produce`; every estimate it prints must be
//! one the daemon published, with the same values (compared with an observer that
//! subscribed to the same service), and it must print nothing on stderr.
//!
//! The bindings: `PMTEMP_PYTHON` names an interpreter that already has them; otherwise
//! `python3 -m pip install --target target/python-iceoryx2-0.10.0 iceoryx2==0.10.0` (what
//! `.ci/run` does before the tests) is run here when that directory does not hold them
//! yet. Without python3, pip or PyPI the test fails saying so: CI must run it.

use pmtemp_shared::TemperatureEstimate;
use pmtemp_tests::{Observer, Proc, producer_args, unique_namespace, write_config};
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

const ICEORYX2_VERSION: &str = "0.10.0";

/// Exits 0 only if the interpreter imports iceoryx2 of exactly the daemon's version
/// (another version is refused by iceoryx2 at open, with a less clear message).
const CHECK_BINDINGS: &str = "import importlib.metadata as m, sys, iceoryx2; \
     v = m.version('iceoryx2'); sys.exit(0 if v == sys.argv[1] else 'iceoryx2 ' + v)";

/// `target/`, from this test's own path (`target/<profile>/deps/<test>`), so that
/// `CARGO_TARGET_DIR` is respected.
fn target_dir() -> PathBuf {
    let exe = std::env::current_exe().unwrap();
    exe.ancestors()
        .nth(3)
        .expect("test executable lives in target/<profile>/deps")
        .to_path_buf()
}

fn has_bindings(python: &Path, pythonpath: Option<&Path>) -> Result<(), String> {
    let mut cmd = Command::new(python);
    cmd.args(["-c", CHECK_BINDINGS, ICEORYX2_VERSION]);
    if let Some(p) = pythonpath {
        cmd.env("PYTHONPATH", p);
    }
    match cmd.output() {
        Ok(out) if out.status.success() => Ok(()),
        Ok(out) => Err(String::from_utf8_lossy(&out.stderr).trim().to_string()),
        Err(e) => Err(format!("cannot run {}: {e}", python.display())),
    }
}

/// The interpreter and the `PYTHONPATH` that give `import iceoryx2` at the daemon's version.
fn python_with_bindings() -> (PathBuf, Option<PathBuf>) {
    if let Some(p) = std::env::var_os("PMTEMP_PYTHON") {
        let python = PathBuf::from(p);
        if let Err(e) = has_bindings(&python, None) {
            panic!(
                "PMTEMP_PYTHON={} cannot import iceoryx2 {ICEORYX2_VERSION} ({e}): install it \
                 there (`{} -m pip install iceoryx2=={ICEORYX2_VERSION}`) or unset \
                 PMTEMP_PYTHON to let the test install it under target/",
                python.display(),
                python.display()
            );
        }
        return (python, None);
    }
    let python = PathBuf::from("python3");
    let site = target_dir().join(format!("python-iceoryx2-{ICEORYX2_VERSION}"));
    if has_bindings(&python, Some(&site)).is_ok() {
        return (python, Some(site));
    }
    // --target installs next to the build, needs neither a venv (Debian ships `venv`
    // separately) nor an environment pip may write to (PEP 668).
    let out = Command::new(&python)
        .args([
            "-m",
            "pip",
            "install",
            "--quiet",
            "--disable-pip-version-check",
            "--upgrade",
            "--target",
        ])
        .arg(&site)
        .arg(format!("iceoryx2=={ICEORYX2_VERSION}"))
        .output();
    let detail = match &out {
        Ok(o) if o.status.success() => None,
        Ok(o) => Some(String::from_utf8_lossy(&o.stderr).trim().to_string()),
        Err(e) => Some(format!("cannot run python3: {e}")),
    };
    if let Some(detail) = detail {
        panic!(
            "the Python consumer test needs python3 (3.8 or newer) with pip and access to PyPI \
             for iceoryx2=={ICEORYX2_VERSION}; installing it into {} failed:\n{detail}\n\
             Install python3 and python3-pip, or set PMTEMP_PYTHON to an interpreter that has \
             iceoryx2=={ICEORYX2_VERSION} (offline: PIP_FIND_LINKS=<dir with the wheel>)",
            site.display()
        );
    }
    if let Err(e) = has_bindings(&python, Some(&site)) {
        panic!(
            "pip installed iceoryx2=={ICEORYX2_VERSION} into {} but python3 cannot import it: \
             {e}",
            site.display()
        );
    }
    (python, Some(site))
}

fn field<'a>(line: &'a str, key: &str) -> &'a str {
    line.split_whitespace()
        .find_map(|kv| kv.strip_prefix(key).and_then(|v| v.strip_prefix('=')))
        .unwrap_or_else(|| panic!("no {key} in {line}"))
}

#[test]
fn the_python_consumer_reads_the_values_the_daemon_published() {
    let (python, pythonpath) = python_with_bindings();
    let script = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../client/examples/consumer.py");
    let dir = tempfile::tempdir().unwrap();
    let ns = unique_namespace("py-live");
    let config = write_config(dir.path(), &ns, 0, "");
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
    const COUNT: usize = 40;
    let mut cmd = Command::new(&python);
    cmd.arg(&script)
        .args(["--namespace", &ns, "--drive", "0", "--fresh"])
        .args(["--count", &COUNT.to_string()])
        // A loaded 2-core test machine: judge values, not latency.
        .args(["--max-age-ms", "500", "--timeout-s", "25"])
        .env_remove("IOX2_LOG_LEVEL")
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    if let Some(p) = &pythonpath {
        cmd.env("PYTHONPATH", p);
    }
    let mut child = cmd.spawn().unwrap();
    let mut published: Vec<TemperatureEstimate> = Vec::new();
    let start = Instant::now();
    let exit = loop {
        obs.drain_estimates(&mut published);
        if let Some(exit) = child.try_wait().unwrap() {
            break exit;
        }
        if start.elapsed() > Duration::from_secs(40) {
            let _ = child.kill();
            panic!("the Python consumer did not finish\n{}", daemon.output());
        }
        std::thread::sleep(Duration::from_millis(2));
    };
    obs.drain_estimates(&mut published);
    let out = child.wait_with_output().unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        exit.success(),
        "Python consumer failed ({exit}): {stdout}\n{stderr}\n{}",
        daemon.output()
    );
    assert!(
        stderr.is_empty(),
        "the Python consumer printed on stderr:\n{stderr}"
    );
    assert!(
        stdout
            .lines()
            .any(|l| l.starts_with("STATUS drive=0 state=Running")),
        "no Running status:\n{stdout}"
    );

    let by_seq: HashMap<u64, &TemperatureEstimate> =
        published.iter().map(|e| (e.sequence, e)).collect();
    let lines: Vec<&str> = stdout
        .lines()
        .filter(|l| l.starts_with("ESTIMATE "))
        .collect();
    let mut fresh = 0;
    for line in &lines {
        assert_eq!(field(line, "drive"), "0", "{line}");
        let seq: u64 = field(line, "seq").parse().unwrap();
        let e = by_seq.get(&seq).unwrap_or_else(|| {
            panic!("the Python consumer read estimate {seq}, which the observer never saw: {line}")
        });
        assert_eq!(
            field(line, "sample_seq").parse::<u64>().unwrap(),
            e.sample_sequence,
            "{line}"
        );
        let flags = field(line, "flags");
        assert_eq!(
            u32::from_str_radix(flags.trim_start_matches("0x"), 16).unwrap(),
            e.flags,
            "{line}"
        );
        // repr() of a Python float round-trips the double exactly.
        assert_eq!(
            field(line, "t_c").parse::<f64>().unwrap().to_bits(),
            e.t_magnet_filtered_c.to_bits(),
            "{line}"
        );
        assert_eq!(
            field(line, "sigma_c").parse::<f64>().unwrap().to_bits(),
            e.uncertainty_c.to_bits(),
            "{line}"
        );
        let kind = field(line, "kind");
        // The script's freshness verdict must agree with the contract's flag rule.
        if kind == "fresh" {
            assert_ne!(e.flags & pmtemp_shared::flags::VALID, 0, "{line}");
            fresh += 1;
        }
    }
    assert_eq!(fresh, COUNT, "{stdout}");
    println!(
        "{} estimates read in Python, all equal to the daemon's ({fresh} fresh); last: {}",
        lines.len(),
        lines.last().unwrap()
    );
    producer.terminate(Duration::from_secs(10));
    daemon.terminate(Duration::from_secs(10));
}
