//! The daemon on its own: configuration errors, SIGHUP reloads, SIGTERM, and restarts
//! after `kill -9` (no sample stream needed, so these are quick).

use std::time::Duration;

use pmtemp_shared::DriveState;
use pmtemp_tests::{Observer, Proc, SIGHUP, unique_namespace, write_config};

fn serve(dir: &std::path::Path, name: &str, config: &std::path::Path, check: bool) -> Proc {
    let mut args = vec![
        "serve".to_string(),
        "--config".into(),
        config.display().to_string(),
    ];
    if check {
        args.push("--check".into());
    }
    Proc::pmtemp(name, dir, &args)
}

#[test]
fn config_errors_name_the_key_and_stop_the_start() {
    let dir = tempfile::tempdir().unwrap();
    let ns = unique_namespace("cfg");
    let cases = [
        ("publish_decimaton = 2\n", "publish_decimaton"),
        ("staleness_timeout_ms = 0\n", "staleness_timeout_ms"),
        (
            "wait = { strategy = \"adaptive\", period_us = 50 }\n",
            "wake_ahead_us",
        ),
    ];
    for (i, (extra, key)) in cases.iter().enumerate() {
        let config = write_config(dir.path(), &ns, 0, extra);
        for check in [true, false] {
            let mut p = serve(dir.path(), &format!("bad-{i}-{check}"), &config, check);
            let status = p.wait_exit(Duration::from_secs(20));
            assert!(!status.success(), "`{extra}` accepted\n{}", p.output());
            assert!(
                p.stderr().contains(key),
                "`{extra}`: error does not name `{key}`\n{}",
                p.output()
            );
        }
    }
    // Tables for another motor are refused at start.
    let text = format!(
        "namespace = \"{ns}\"\n[[drives]]\nid = 0\ntables = \"builtin\"\nmotor_id = \"other-motor\"\n"
    );
    let config = dir.path().join("motor.toml");
    std::fs::write(&config, text).unwrap();
    let mut p = serve(dir.path(), "wrong-motor", &config, false);
    assert!(!p.wait_exit(Duration::from_secs(20)).success());
    assert!(p.stderr().contains("other-motor"), "{}", p.output());
}

#[test]
fn sighup_with_a_bad_file_keeps_running_and_reports_it_then_a_good_one_clears_it() {
    let dir = tempfile::tempdir().unwrap();
    let ns = unique_namespace("hup");
    let config = write_config(dir.path(), &ns, 0, "");
    let mut d = serve(dir.path(), "daemon", &config, false);
    let mut obs = Observer::new(&ns, 0, false);
    let first = obs.wait_daemon(&mut d, Duration::from_secs(20));
    assert_eq!(first.drive_state(), DriveState::Waiting);
    assert_eq!(first.last_error(), "");

    std::fs::write(&config, "namespace = \"x\"\nthis is not toml\n").unwrap();
    d.signal(SIGHUP);
    let st = obs
        .wait_status(Duration::from_secs(10), |s| {
            s.last_error().starts_with("reload failed")
        })
        .unwrap_or_else(|| panic!("no reload error in the status\n{}", d.output()));
    assert!(
        st.last_error().contains("pmtemp.toml"),
        "{}",
        st.last_error()
    );
    assert!(
        d.try_status().is_none(),
        "daemon died on a bad reload\n{}",
        d.output()
    );

    write_config(dir.path(), &ns, 0, "publish_decimation = 5\n");
    d.signal(SIGHUP);
    obs.wait_status(Duration::from_secs(10), |s| s.last_error().is_empty())
        .unwrap_or_else(|| panic!("good reload did not clear the error\n{}", d.output()));
    assert!(d.stderr().contains("reload done"), "{}", d.output());

    let exit = d.terminate(Duration::from_secs(10));
    assert!(exit.success(), "{}", d.output());
    assert!(
        d.stderr().contains("iceoryx2 resources released"),
        "{}",
        d.output()
    );
}

#[test]
fn a_daemon_killed_with_sigkill_can_be_restarted_at_once() {
    let dir = tempfile::tempdir().unwrap();
    let ns = unique_namespace("restart");
    let config = write_config(dir.path(), &ns, 0, "");
    let mut d1 = serve(dir.path(), "daemon-1", &config, false);
    let mut obs = Observer::new(&ns, 0, false);
    let before = obs.wait_daemon(&mut d1, Duration::from_secs(20));
    assert_eq!(before.drive_state(), DriveState::Waiting);
    d1.kill9();

    // Its ports are left behind (a dead publisher on each service); the new daemon must
    // still open every service and serve the drive. (Which process removes the dead
    // node's resources first is a race with any other iceoryx2 process on the machine.)
    let restarted_ns = pmtemp_service::ipc::now_ns();
    let mut d2 = serve(dir.path(), "daemon-2", &config, false);
    let after = obs
        .wait_status(Duration::from_secs(20), |s| {
            s.publish_timestamp_ns > restarted_ns
        })
        .unwrap_or_else(|| panic!("restarted daemon publishes no status\n{}", d2.output()));
    assert_eq!(after.drive_state(), DriveState::Waiting);
    assert!(
        d2.terminate(Duration::from_secs(10)).success(),
        "{}",
        d2.output()
    );
}
