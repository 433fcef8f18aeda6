//! A C consumer against the real daemon (issue 15): `client/tests/c/live.c`, compiled
//! against `pmtemp_client.h` and linked with `libpmtemp_client.so`, reads a live
//! `pmtemp serve` fed by `pmtemp produce`; every estimate it prints must be one the
//! daemon published, with the same values (compared with an observer that subscribed to
//! the same service), and it must print nothing on stderr.

use pmtemp_shared::TemperatureEstimate;
use pmtemp_tests::{Observer, Proc, producer_args, unique_namespace, write_config};
use std::collections::HashMap;
use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// The cdylib cargo built next to this test (`cargo test --workspace` builds it), made
/// loadable under its SONAME.
fn c_consumer(dir: &std::path::Path) -> PathBuf {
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
    std::os::unix::fs::symlink(&lib, dir.join("libpmtemp_client.so.0")).unwrap();
    let client = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../client");
    let exe = dir.join("live");
    let out = Command::new("cc")
        .args(["-std=c11", "-Wall", "-Wextra", "-Werror", "-I"])
        .arg(client.join("include"))
        .arg(client.join("tests/c/live.c"))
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

fn field<'a>(line: &'a str, key: &str) -> &'a str {
    line.split_whitespace()
        .find_map(|kv| kv.strip_prefix(key).and_then(|v| v.strip_prefix('=')))
        .unwrap_or_else(|| panic!("no {key} in {line}"))
}

#[test]
fn a_c_consumer_reads_the_values_the_daemon_published() {
    let dir = tempfile::tempdir().unwrap();
    let exe = c_consumer(dir.path());
    let ns = unique_namespace("c-live");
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
    let mut child = Command::new(&exe)
        .arg(&ns)
        .arg(COUNT.to_string())
        .env_remove("LD_LIBRARY_PATH")
        .env_remove("IOX2_LOG_LEVEL")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut published: Vec<TemperatureEstimate> = Vec::new();
    let start = Instant::now();
    let exit = loop {
        obs.drain_estimates(&mut published);
        if let Some(exit) = child.try_wait().unwrap() {
            break exit;
        }
        if start.elapsed() > Duration::from_secs(30) {
            let _ = child.kill();
            panic!("the C consumer did not finish\n{}", daemon.output());
        }
        std::thread::sleep(Duration::from_millis(2));
    };
    obs.drain_estimates(&mut published);
    let out = child.wait_with_output().unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        exit.success(),
        "C consumer failed ({exit}): {stdout}\n{stderr}"
    );
    assert!(
        stderr.is_empty(),
        "the C consumer printed on stderr:\n{stderr}"
    );
    assert!(stdout.contains("STATUS state=1"), "{stdout}");

    let by_seq: HashMap<u64, &TemperatureEstimate> =
        published.iter().map(|e| (e.sequence, e)).collect();
    let lines: Vec<&str> = stdout.lines().filter(|l| l.starts_with("EST ")).collect();
    assert_eq!(lines.len(), COUNT, "{stdout}");
    let mut fresh = 0;
    for line in &lines {
        let seq: u64 = field(line, "seq").parse().unwrap();
        let e = by_seq.get(&seq).unwrap_or_else(|| {
            panic!("the C consumer read estimate {seq}, which the observer never saw: {line}")
        });
        assert_eq!(
            field(line, "sample_seq").parse::<u64>().unwrap(),
            e.sample_sequence
        );
        assert_eq!(
            field(line, "flags").parse::<u32>().unwrap(),
            e.flags,
            "{line}"
        );
        // %.17g round-trips a double exactly.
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
        fresh += usize::from(field(line, "kind") == "0");
    }
    println!(
        "{} estimates read in C, all equal to the daemon's ({fresh} fresh); last: {}",
        lines.len(),
        lines.last().unwrap()
    );
    assert!(fresh > 0, "no fresh estimate among them:\n{stdout}");
    producer.terminate(Duration::from_secs(10));
    daemon.terminate(Duration::from_secs(10));
}
