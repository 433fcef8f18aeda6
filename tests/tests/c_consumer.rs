//! A C consumer against the real daemon: `client/tests/c/live.c`, compiled
//! against `pmtemp_client.h` and linked with `libpmtemp_client.so`, reads a live
//! `pmtemp serve` fed by `pmtemp produce`; every estimate it prints must be one the
//! daemon published, with the same values (compared with an observer that subscribed to
//! the same service), and it must print nothing on stderr.

use pmtemp_shared::TemperatureEstimate;
use pmtemp_tests::{assert_published, compile_c_consumer, line_field, run_foreign_consumer};
use std::collections::HashMap;
use std::process::Command;
use std::time::Duration;

#[test]
fn a_c_consumer_reads_the_values_the_daemon_published() {
    let dir = tempfile::tempdir().unwrap();
    let exe = compile_c_consumer("c/live.c", dir.path());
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
