//! The Python consumer against the real daemon: `client/examples/consumer.py`,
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
use pmtemp_tests::{assert_published, line_field, run_foreign_consumer};
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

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

#[test]
fn the_python_consumer_reads_the_values_the_daemon_published() {
    let (python, pythonpath) = python_with_bindings();
    let script = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../client/examples/consumer.py");
    const COUNT: usize = 40;
    let run = run_foreign_consumer("py-live", "", Duration::from_secs(40), |ns| {
        let mut cmd = Command::new(&python);
        cmd.arg(&script)
            .args(["--namespace", ns, "--drive", "0", "--fresh"])
            .args(["--count", &COUNT.to_string()])
            // A loaded 2-core test machine: judge values, not latency.
            .args(["--max-age-ms", "500", "--timeout-s", "25"]);
        if let Some(p) = &pythonpath {
            cmd.env("PYTHONPATH", p);
        }
        cmd
    });
    let stdout = &run.stdout;
    assert!(
        stdout
            .lines()
            .any(|l| l.starts_with("STATUS drive=0 state=Running")),
        "no Running status:\n{stdout}"
    );
    let by_seq: HashMap<u64, &TemperatureEstimate> =
        run.published.iter().map(|e| (e.sequence, e)).collect();
    let lines: Vec<&str> = stdout
        .lines()
        .filter(|l| l.starts_with("ESTIMATE "))
        .collect();
    let mut fresh = 0;
    for line in &lines {
        assert_eq!(line_field(line, "drive"), "0", "{line}");
        // repr() of a Python float round-trips the double exactly.
        let e = assert_published(line, &by_seq);
        let flags = line_field(line, "flags");
        assert_eq!(
            u32::from_str_radix(flags.trim_start_matches("0x"), 16).unwrap(),
            e.flags,
            "{line}"
        );
        // The script's freshness verdict must agree with the contract's flag rule.
        if line_field(line, "kind") == "fresh" {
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
}
