//! A C consumer against the real daemon (issue 15): `client/tests/c/live.c`, compiled
//! against `pmtemp_client.h` and linked with `libpmtemp_client.so`, reads a live
//! `pmtemp serve` fed by `pmtemp produce`; every estimate it prints must be one the
//! daemon published, with the same values (compared with an observer that subscribed to
//! the same service), and it must print nothing on stderr.

use pmtemp_shared::TemperatureEstimate;
use pmtemp_tests::{assert_published, line_field, run_foreign_consumer};
use std::collections::HashMap;
use std::path::PathBuf;
use std::process::Command;
use std::time::Duration;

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

#[test]
fn a_c_consumer_reads_the_values_the_daemon_published() {
    let dir = tempfile::tempdir().unwrap();
    let exe = c_consumer(dir.path());
    const COUNT: usize = 40;
    let run = run_foreign_consumer("c-live", "", Duration::from_secs(30), |ns| {
        let mut cmd = Command::new(&exe);
        cmd.arg(ns)
            .arg(COUNT.to_string())
            .env_remove("LD_LIBRARY_PATH");
        cmd
    });
    let stdout = &run.stdout;
    assert!(stdout.contains("STATUS state=1"), "{stdout}");
    let by_seq: HashMap<u64, &TemperatureEstimate> =
        run.published.iter().map(|e| (e.sequence, e)).collect();
    let lines: Vec<&str> = stdout.lines().filter(|l| l.starts_with("EST ")).collect();
    assert_eq!(lines.len(), COUNT, "{stdout}");
    let mut fresh = 0;
    for line in &lines {
        // %.17g round-trips a double exactly.
        let e = assert_published(line, &by_seq);
        assert_eq!(
            line_field(line, "flags").parse::<u32>().unwrap(),
            e.flags,
            "{line}"
        );
        fresh += usize::from(line_field(line, "kind") == "0");
    }
    println!(
        "{} estimates read in C, all equal to the daemon's ({fresh} fresh); last: {}",
        lines.len(),
        lines.last().unwrap()
    );
    assert!(fresh > 0, "no fresh estimate among them:\n{stdout}");
}
