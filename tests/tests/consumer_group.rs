//! The consumer group: protection software under an account of its own reads
//! the daemon's estimates from the board (`pmtemp_client::BoardReader`) when its user is
//! in the daemon's `[consumer_group]`, and gets a permission error naming the group when
//! it is not. Real processes: a daemon and producer as root, the readers (Rust:
//! `pmtemp-test-board-reader`; C: `client/tests/c/board.c` on `libpmtemp_client.so`) as
//! `nobody` with the group as its only group, then as `nobody` without it. Needs root (CI
//! runs as root); the group is the system's `users`.

use pmtemp_shared::TemperatureEstimate;
use pmtemp_shared::board::board_path;
use pmtemp_tests::{assert_published, compile_c_consumer, line_field, run_foreign_consumer};
use std::collections::HashMap;
use std::os::unix::fs::{MetadataExt, PermissionsExt};
use std::os::unix::process::CommandExt;
use std::path::PathBuf;
use std::process::Command;
use std::time::Duration;

const NOBODY: u32 = 65534;
const NOGROUP: u32 = 65534;
const GROUP: &str = "users";

fn gid_of(name: &str) -> u32 {
    let groups = std::fs::read_to_string("/etc/group").expect("read /etc/group");
    groups
        .lines()
        .find_map(|l| {
            let mut f = l.split(':');
            (f.next() == Some(name)).then(|| f.nth(1).and_then(|g| g.parse().ok()))?
        })
        .unwrap_or_else(|| panic!("no group `{name}` in /etc/group: this test needs it"))
}

/// The reader, copied where `nobody` may run it.
fn reader_for_nobody(dir: &std::path::Path) -> PathBuf {
    let exe = dir.join("board-reader");
    std::fs::copy(env!("CARGO_BIN_EXE_pmtemp-test-board-reader"), &exe).unwrap();
    std::fs::set_permissions(dir, std::fs::Permissions::from_mode(0o755)).unwrap();
    std::fs::set_permissions(&exe, std::fs::Permissions::from_mode(0o755)).unwrap();
    exe
}

#[test]
fn a_group_member_reads_the_board_and_a_stranger_is_told_to_join_the_group() {
    // SAFETY: geteuid has no preconditions.
    if unsafe { libc::geteuid() } != 0 {
        println!("SKIPPED: needs root to run readers as another user; CI runs as root");
        return;
    }
    let gid = gid_of(GROUP);
    let bin = tempfile::tempdir().unwrap();
    let exe = reader_for_nobody(bin.path());
    let c_exe = compile_c_consumer("c/board.c", bin.path());
    const COUNT: usize = 30;
    let mut refused = String::new();
    let run = run_foreign_consumer(
        "group-board",
        &format!("[consumer_group]\ngroup = \"{GROUP}\""),
        Duration::from_secs(40),
        |ns| {
            let path = board_path(ns);
            let meta = std::fs::metadata(&path).expect("the daemon made its board");
            assert_eq!(meta.mode() & 0o777, 0o640, "{path}");
            assert_eq!(meta.gid(), gid, "{path} belongs to group {GROUP}");
            // Not in the group: refused, and told why.
            let out = Command::new(&exe)
                .args([ns, "1"])
                .uid(NOBODY)
                .gid(NOGROUP)
                .output()
                .unwrap();
            assert_eq!(out.status.code(), Some(2), "{out:?}");
            refused = String::from_utf8_lossy(&out.stdout).into_owned();
            let out = Command::new(&c_exe)
                .args([ns, "1"])
                .uid(NOBODY)
                .gid(NOGROUP)
                .output()
                .unwrap();
            let c_refused = String::from_utf8_lossy(&out.stdout);
            assert_eq!(out.status.code(), Some(2), "{out:?}");
            assert!(
                c_refused.starts_with("ERROR -5 no permission to read"),
                "C: {c_refused}"
            );
            // In the group: the Rust reader, then the C one, in one process tree.
            let mut member = Command::new("/bin/sh");
            member
                .arg("-c")
                .arg(format!(
                    "{} {ns} {COUNT} && {} {ns} {COUNT}",
                    exe.display(),
                    c_exe.display()
                ))
                .uid(NOBODY)
                .gid(gid);
            member
        },
    );
    assert!(
        refused.contains("no permission to read")
            && refused.contains(&format!("not a member of group `{GROUP}`"))
            && refused.contains("usermod -aG"),
        "{refused}"
    );
    println!("not in the group: {}", refused.trim());

    let by_seq: HashMap<u64, &TemperatureEstimate> =
        run.published.iter().map(|e| (e.sequence, e)).collect();
    let lines: Vec<&str> = run
        .stdout
        .lines()
        .filter(|l| l.starts_with("EST "))
        .collect();
    assert_eq!(lines.len(), 2 * COUNT, "{}", run.stdout);
    for line in &lines {
        let e = assert_published(line, &by_seq);
        assert_eq!(line_field(line, "flags").parse::<u32>().unwrap(), e.flags);
    }
    assert_eq!(
        run.stdout.matches("STATUS state=1 ").count(),
        2,
        "a Running status from the board, in Rust and in C: {}",
        run.stdout
    );
    println!(
        "{} estimates read from the board (Rust, then C) as nobody in group {GROUP}, all \
         equal to the daemon's; last: {}",
        lines.len(),
        lines.last().unwrap()
    );
}
