//! Bad table and configuration files: refused at start (`serve` and `serve --check`) with
//! a message naming the key and the file and saying what is wrong; a `SIGHUP` with a bad
//! table file keeps the running tables (estimates stay VALID) and reports the error in
//! the status; a good file afterwards is taken. (`daemon.rs` covers a bad TOML reload
//! and three config keys.)

mod faults_support;

use std::path::Path;
use std::time::Duration;

use faults_support::{
    Feeder, builtin_table_bytes, serial, serve, steady_sample, write_daemon_config,
};
use pmtemp_tests::{Observer, Proc, SIGHUP, unique_namespace};

/// Every file fault with the words its error must contain.
fn bad_table_files() -> Vec<(&'static str, Vec<u8>, &'static [&'static str])> {
    let good = builtin_table_bytes();
    let mut corrupted = good.clone();
    let mid = corrupted.len() / 2;
    corrupted[mid] ^= 0x5a;
    let mut wrong_version = good.clone();
    wrong_version[8..12].copy_from_slice(&99u32.to_le_bytes());
    let mut trailing = good.clone();
    trailing.extend_from_slice(b"extra");
    vec![
        (
            "truncated",
            good[..good.len() / 2].to_vec(),
            &["truncated table file", "expected"],
        ),
        (
            "truncated-header",
            good[..10].to_vec(),
            &["truncated table file"],
        ),
        ("empty", Vec::new(), &["truncated table file"]),
        (
            "corrupted",
            corrupted,
            &["corrupted table file", "checksum"],
        ),
        (
            "wrong-version",
            wrong_version,
            &["format version 99 is not supported", "recalibrate"],
        ),
        (
            "trailing-data",
            trailing,
            &["unexpected data after the checksum"],
        ),
        (
            "not-a-table",
            b"namespace = \"pmtemp\"\n".to_vec(),
            &["not a pmtemp table file"],
        ),
    ]
}

fn expect_refused(p: &mut Proc, words: &[&str], what: &str) {
    let status = p.wait_exit(Duration::from_secs(30));
    assert!(!status.success(), "{what}: accepted\n{}", p.output());
    let err = p.stderr();
    for w in words {
        assert!(
            err.contains(w),
            "{what}: stderr lacks `{w}`\n{}",
            p.output()
        );
    }
    assert!(!err.contains("panicked"), "{what}: panic\n{}", p.output());
}

#[test]
fn bad_table_files_are_refused_at_start_with_a_clear_message() {
    let dir = tempfile::tempdir().unwrap();
    let ns = unique_namespace("badtab");
    let mut runs = Vec::new();
    for (name, bytes, words) in bad_table_files() {
        let sub = dir.path().join(name);
        std::fs::create_dir(&sub).unwrap();
        let file = format!("{name}.pmtt");
        std::fs::write(sub.join(&file), bytes).unwrap();
        let config = write_daemon_config(&sub, &ns, &file, "", "");
        for check in [true, false] {
            let p = serve(&sub, &format!("serve-{check}"), &config, check);
            runs.push((format!("{name} (check {check})"), p, words, file.clone()));
        }
    }
    // A missing file, and an intact file for another motor.
    let sub = dir.path().join("missing");
    std::fs::create_dir(&sub).unwrap();
    let config = write_daemon_config(&sub, &ns, "nowhere.pmtt", "", "");
    runs.push((
        "missing".into(),
        serve(&sub, "serve", &config, false),
        &["cannot read table file", "nowhere.pmtt", "No such file"][..],
        "nowhere.pmtt".into(),
    ));
    let sub = dir.path().join("motor");
    std::fs::create_dir(&sub).unwrap();
    std::fs::write(sub.join("good.pmtt"), builtin_table_bytes()).unwrap();
    let config = write_daemon_config(&sub, &ns, "good.pmtt", "", "motor_id = \"other-motor\"");
    runs.push((
        "wrong motor".into(),
        serve(&sub, "serve", &config, false),
        &[
            "motor_id",
            "calibrated for motor `pmtemp-sim-75kw`",
            "other-motor",
        ][..],
        "good.pmtt".into(),
    ));

    for (what, mut p, words, file) in runs {
        expect_refused(&mut p, words, &what);
        // Every message names the drive entry and the file.
        let err = p.stderr();
        assert!(
            err.contains("drives[0]") && err.contains(&file),
            "{what}\n{err}"
        );
    }
}

#[test]
fn config_errors_name_the_key() {
    let dir = tempfile::tempdir().unwrap();
    let ns = unique_namespace("badkey");
    let cases: &[(&str, &str, &[&str])] = &[
        (
            "",
            "[drives.estimator]\nsettle_time_s = -1",
            &["drives[0]", "estimator.settle_time_s = -1"],
        ),
        (
            "",
            "[drives.estimator]\nsetle_time_s = 1",
            &["setle_time_s"],
        ),
        (
            "",
            "publish_decimation = 0",
            &["drives[0].publish_decimation"],
        ),
        (
            "",
            "staleness_timeout_ms = -5.0",
            &["drives[0].staleness_timeout_ms"],
        ),
        (
            "",
            "aux_channels = [\"a\", \"b\", \"c\", \"d\", \"e\"]",
            &["drives[0].aux_channels"],
        ),
        ("status_period_ms = 0.0", "", &["status_period_ms"]),
        ("namespace = \"bad name\"", "", &["namespace"]),
        ("log_level = \"pmtemp=loud\"", "", &["log_level"]),
        (
            "[rt]\nsched_fifo_priority = 120",
            "",
            &["rt.sched_fifo_priority"],
        ),
        (
            "publish_decimation = \"ten\"",
            "",
            &["publish_decimation", "line"],
        ),
    ];
    let mut runs = Vec::new();
    for (i, (top, drive, words)) in cases.iter().enumerate() {
        let sub = dir.path().join(format!("case-{i}"));
        std::fs::create_dir(&sub).unwrap();
        // `namespace` twice would be a TOML error of its own: replace it instead.
        let config = if top.starts_with("namespace") {
            let path = sub.join("pmtemp.toml");
            std::fs::write(
                &path,
                format!("{top}\n[[drives]]\nid = 0\ntables = \"builtin\"\n"),
            )
            .unwrap();
            path
        } else {
            write_daemon_config(&sub, &ns, "builtin", top, drive)
        };
        let p = serve(&sub, "check", &config, true);
        runs.push((format!("`{top}{drive}`"), p, *words));
    }
    for (what, mut p, words) in runs {
        expect_refused(&mut p, words, &what);
        assert!(
            p.stderr().contains("pmtemp.toml"),
            "{what}: no file name\n{}",
            p.output()
        );
    }
}

fn write_tables(path: &Path, bytes: &[u8]) {
    // Atomically, as an operator's `install` would: the daemon never reads half a file.
    let tmp = path.with_extension("tmp");
    std::fs::write(&tmp, bytes).unwrap();
    std::fs::rename(&tmp, path).unwrap();
}

#[test]
fn sighup_with_a_bad_table_file_keeps_the_running_tables() {
    let _turn = serial();
    let dir = tempfile::tempdir().unwrap();
    let good_sample = steady_sample(dir.path());
    let ns = unique_namespace("huptab");
    let tables = dir.path().join("tables.pmtt");
    let good = builtin_table_bytes();
    write_tables(&tables, &good);
    let config = write_daemon_config(
        dir.path(),
        &ns,
        "tables.pmtt",
        "staleness_timeout_ms = 10000.0\nstatus_period_ms = 20.0",
        "",
    );
    let mut d = serve(dir.path(), "daemon", &config, false);
    let mut obs = Observer::new(&ns, 0, false);
    obs.wait_daemon(&mut d, Duration::from_secs(20));
    let mut f = Feeder::new(&ns, obs, good_sample);
    f.feed_until_valid(&mut d, 5000, "first tables");

    for (name, bytes, words) in bad_table_files() {
        write_tables(&tables, &bytes);
        d.signal(SIGHUP);
        // Keep estimating while the daemon reloads: every estimate stays VALID.
        let mut status = None;
        for _ in 0..100 {
            let got = f.feed_good(&mut d, 20);
            assert!(
                got.iter().all(|e| e.is_valid()),
                "{name}: estimates lost VALID during a refused reload\n{}",
                d.output()
            );
            status = f.observer.wait_status(Duration::from_millis(50), |s| {
                s.last_error().starts_with("reload failed")
            });
            if status.is_some() {
                break;
            }
        }
        let status = status.unwrap_or_else(|| panic!("{name}: no reload error\n{}", d.output()));
        let text = status.last_error();
        println!("{name}: status last_error `{text}`");
        // The status carries key and reason (cut to 96 bytes); the log has it in full.
        let reason = text
            .split_once("drives[0].tables: ")
            .map(|(_, r)| r)
            .unwrap_or_else(|| panic!("{name}: status does not name the key: `{text}`"));
        assert!(reason.len() >= 10, "{name}: `{text}`");
        assert!(
            d.stderr().contains(reason),
            "{name}: `{reason}` not in the log"
        );
        for w in words {
            assert!(
                d.stderr().contains(w),
                "{name}: log lacks `{w}`\n{}",
                d.output()
            );
        }
        assert!(
            d.try_status().is_none(),
            "{name}: daemon died\n{}",
            d.output()
        );
        // Clear the error with the good file again, so that the next case is seen anew.
        write_tables(&tables, &good);
        d.signal(SIGHUP);
        f.observer
            .wait_status(Duration::from_secs(10), |s| s.last_error().is_empty())
            .unwrap_or_else(|| panic!("{name}: good reload did not clear\n{}", d.output()));
        // A reload installs a new estimator, which settles again.
        f.feed_until_valid(&mut d, 5000, "after a good reload");
    }
    assert!(
        d.terminate(Duration::from_secs(10)).success(),
        "{}",
        d.output()
    );
}
