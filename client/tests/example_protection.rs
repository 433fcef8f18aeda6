//! Runs the example protection program (`target/<profile>/examples/protection`, built by
//! `cargo test`) against a fake daemon whose magnet heats past the trip threshold and
//! then stops publishing.

mod common;

use common::{FakeDaemon, unique_namespace};
use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

#[test]
fn protection_example_derates_trips_and_goes_fail_safe() {
    let exe = std::env::current_exe()
        .unwrap()
        .parent()
        .and_then(|deps| deps.parent())
        .unwrap()
        .join("examples/protection");
    assert!(
        exe.exists(),
        "{} missing: run `cargo test -p pmtemp-client` (which builds examples) or \
         `cargo build -p pmtemp-client --example protection`",
        exe.display()
    );
    let ns = unique_namespace("example");
    let mut daemon = FakeDaemon::start(&ns, 0);
    let mut child = Command::new(&exe)
        .args(["--namespace", &ns, "--drive", "0"])
        .args(["--warn-c", "110", "--derate-c", "120", "--trip-c", "140"])
        .args([
            "--hysteresis-c",
            "2",
            "--min-factor",
            "0.2",
            "--fail-safe",
            "derate:0.5",
        ])
        .args(["--max-age-ms", "100", "--duration-s", "3"])
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    let stdout = child.stdout.take().unwrap();
    let reader = std::thread::spawn(move || {
        BufReader::new(stdout)
            .lines()
            .map_while(Result::ok)
            .collect::<Vec<String>>()
    });

    // Heat from 100 to 150 degC in 1 s, publishing every 2 ms, then fall silent.
    std::thread::sleep(Duration::from_millis(200));
    let start = Instant::now();
    while start.elapsed() < Duration::from_secs(1) {
        let t_c = 100.0 + 50.0 * start.elapsed().as_secs_f64();
        daemon.publish_valid(t_c);
        std::thread::sleep(Duration::from_millis(2));
    }
    daemon.publish_valid(150.0);
    let status = child.wait().unwrap();
    drop(daemon);
    let lines = reader.join().unwrap();
    let text = lines.join("\n");
    assert!(status.success(), "exit {status}:\n{text}");

    let transitions: Vec<&String> = lines
        .iter()
        .filter(|l| l.starts_with("PROTECTION "))
        .collect();
    let field = |line: &str, key: &str| -> String {
        line.split(' ')
            .find_map(|kv| kv.strip_prefix(&format!("{key}=")[..]))
            .unwrap_or("")
            .to_string()
    };
    let levels: Vec<String> = transitions.iter().map(|l| field(l, "level")).collect();
    // A loaded machine may delay the publisher past max_age for a moment: such a
    // FailSafe blip in the middle is correct behaviour, so only the thermal climb, the
    // first and the last transition are pinned down.
    let thermal: Vec<&String> = transitions
        .iter()
        .copied()
        .filter(|l| field(l, "level") != "FailSafe")
        .collect();
    let thermal_levels: Vec<String> = thermal.iter().map(|l| field(l, "level")).collect();
    let mut climb = thermal_levels.clone();
    climb.dedup();
    assert_eq!(climb, ["Normal", "Warn", "Derate", "Trip"], "{text}");
    // The first decision is always reported, from the initial FailSafe; whether the
    // first reading already was fresh depends on how fast the program started.
    assert!(transitions[0].contains("from=FailSafe"), "{text}");
    if levels[0] == "FailSafe" {
        let first_reason = field(transitions[0], "reason");
        assert!(
            first_reason == "NoEstimator" || first_reason == "Stale",
            "{text}"
        );
    }
    assert!(thermal[0].contains("reason=Recovered"), "{text}");
    let derate = thermal
        .iter()
        .find(|l| field(l, "level") == "Derate")
        .unwrap();
    assert!(
        derate.contains("reason=Rising threshold_c=120.00"),
        "{text}"
    );
    let derate_t: f64 = field(derate, "t_c").parse().unwrap();
    assert!((120.0..130.0).contains(&derate_t), "{text}");
    let trip = thermal
        .iter()
        .find(|l| field(l, "level") == "Trip")
        .unwrap();
    assert_eq!(field(trip, "factor"), "0.000");
    // Silence while tripped: fail-safe, and the factor stays at the trip's 0.
    let last = transitions.last().unwrap();
    assert_eq!(field(last, "level"), "FailSafe", "{text}");
    assert!(
        last.contains("from=Trip") && last.contains("reason=Stale age_ms="),
        "{text}"
    );
    assert_eq!(field(last, "factor"), "0.000");
    let summary = lines.last().unwrap();
    assert!(summary.starts_with("SUMMARY drive=0 "), "{text}");
    assert_eq!(field(summary, "max_level"), "Trip");
    let fresh: u64 = field(summary, "fresh").parse().unwrap();
    assert!(fresh > 100, "{summary}");
}

/// Quiet by default: a protection program that connects (here with no daemon, the
/// common case at boot) prints nothing on stderr, not even iceoryx2's "No config file
/// was loaded" warning; with `IOX2_LOG_LEVEL=info`, which the client honours, iceoryx2
/// does talk, so the check can see its output.
#[test]
fn a_connect_prints_nothing_on_stderr_unless_iox2_log_level_asks() {
    let exe = std::env::current_exe()
        .unwrap()
        .parent()
        .and_then(|deps| deps.parent())
        .unwrap()
        .join("examples/protection");
    let run = |iox2_log_level: Option<&str>| {
        let ns = unique_namespace("quiet");
        let mut cmd = Command::new(&exe);
        cmd.args(["--namespace", &ns, "--drive", "0"])
            .args(["--warn-c", "110", "--derate-c", "120", "--trip-c", "140"])
            .args(["--max-age-ms", "50", "--duration-s", "0.3"])
            .env_remove("IOX2_LOG_LEVEL");
        if let Some(level) = iox2_log_level {
            cmd.env("IOX2_LOG_LEVEL", level);
        }
        let out = cmd.output().unwrap();
        assert!(out.status.success(), "{out:?}");
        String::from_utf8_lossy(&out.stderr).into_owned()
    };
    let quiet = run(None);
    assert!(quiet.is_empty(), "a normal connect printed:\n{quiet}");
    let loud = run(Some("info"));
    assert!(
        loud.contains("config"),
        "with IOX2_LOG_LEVEL=info iceoryx2 should report its config lookup:\n{loud}"
    );
}

/// A protection program of a user other than the daemon's (here `nobody`, while the
/// registry and the services belong to root) gets a permission error that says so,
/// not an "unsafe registry" or an opaque node-creation failure. Needs root to start the
/// child as another user (CI and the developer machines run as root).
#[test]
fn another_user_gets_a_permission_error_that_says_so() {
    // SAFETY: geteuid has no preconditions.
    if unsafe { libc::geteuid() } != 0 {
        println!("NOT RUN: needs root to start a child as `nobody`");
        return;
    }
    use std::os::unix::process::CommandExt;
    let exe = std::env::current_exe()
        .unwrap()
        .parent()
        .and_then(|deps| deps.parent())
        .unwrap()
        .join("examples/protection");
    // A copy `nobody` can execute wherever this checkout lies (CI's clone may sit below
    // a directory other users cannot enter).
    use std::os::unix::fs::PermissionsExt;
    let dir = std::env::temp_dir().join(format!("pmtemp-other-user-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::set_permissions(&dir, std::fs::Permissions::from_mode(0o755)).unwrap();
    let copy = dir.join("protection");
    std::fs::copy(&exe, &copy).unwrap();
    std::fs::set_permissions(&copy, std::fs::Permissions::from_mode(0o755)).unwrap();
    let ns = unique_namespace("other-user");
    // The daemon's (root's) registry and services exist.
    let _daemon = FakeDaemon::start(&ns, 0);
    let out = Command::new(&copy)
        .args(["--namespace", &ns, "--drive", "0"])
        .args(["--warn-c", "110", "--derate-c", "120", "--trip-c", "140"])
        .args(["--duration-s", "0.2"])
        .uid(65534)
        .gid(65534)
        .current_dir(&dir)
        .output()
        .unwrap();
    let _ = std::fs::remove_dir_all(&dir);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    assert!(
        stderr.contains("no permission for the iceoryx2 registry")
            && stderr.contains("run this program as the daemon's user"),
        "{stderr}"
    );
    assert!(
        !stderr.contains("refusing the iceoryx2 directory"),
        "{stderr}"
    );
}
