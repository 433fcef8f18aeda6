//! Who can talk to the daemon. iceoryx2 0.10 (without its `dev_permissions` feature, as
//! built here) creates every shared-memory segment, registry file and event socket for
//! its owner only; these tests check that on the real files, and that a process of
//! another user can neither publish samples into a running daemon nor read its
//! estimates, whichever iceoryx2 configuration it picks.
//!
//! The other user is `nobody` (65534), reached by running this test executable again as
//! a child with `setuid`/`setgid`; that needs root (CI runs as root). Without root the
//! tests say so and pass without checking anything.

mod faults_support;

use std::collections::BTreeSet;
use std::os::unix::fs::{MetadataExt, PermissionsExt};
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use faults_support::{Feeder, serial, serve, write_daemon_config};
use iceoryx2::prelude::{
    Config, NodeBuilder, SemanticString as _, ServiceName, SignalHandlingMode,
};
use pmtemp_service::ipc;
use pmtemp_shared::{InverterSample, ServiceNames, TemperatureEstimate, qos};
use pmtemp_tests::{Observer, unique_namespace};

const NOBODY: u32 = 65534;
const CHILD_ENV: &str = "PMTEMP_TEST_OTHER_USER_NAMESPACE";
const CHILD_ROOT_ENV: &str = "PMTEMP_TEST_OTHER_USER_ROOT";

fn is_root() -> bool {
    // SAFETY: geteuid has no preconditions.
    unsafe { libc::geteuid() == 0 }
}

fn shm_entries() -> BTreeSet<String> {
    std::fs::read_dir("/dev/shm")
        .map(|d| {
            d.filter_map(|e| e.ok())
                .map(|e| e.file_name().to_string_lossy().into_owned())
                .filter(|n| n.starts_with("iox2_"))
                .collect()
        })
        .unwrap_or_default()
}

fn walk(dir: &Path, out: &mut Vec<PathBuf>) {
    if let Ok(entries) = std::fs::read_dir(dir) {
        for e in entries.flatten() {
            let p = e.path();
            out.push(p.clone());
            if e.file_type().is_ok_and(|t| t.is_dir()) {
                walk(&p, out);
            }
        }
    }
}

#[test]
fn iceoryx2_resources_are_private_to_their_owner() {
    let _turn = serial();
    let dir = tempfile::tempdir().unwrap();
    let ns = unique_namespace("perm");
    let before = shm_entries();
    let config = write_daemon_config(dir.path(), &ns, "builtin", "", "");
    let mut d = serve(dir.path(), "daemon", &config, false);
    let mut obs = Observer::new(&ns, 0, true);
    obs.wait_daemon(&mut d, Duration::from_secs(20));

    // Shared memory: every segment this daemon and observer made is for the owner only.
    // The one exception iceoryx2 makes is its global node counter (`*.global_mgmt`, a
    // 16-byte id counter, 0666 by design): it carries no data.
    let new: Vec<String> = shm_entries().difference(&before).cloned().collect();
    assert!(!new.is_empty(), "no shared-memory segment appeared");
    let mut checked = 0;
    for name in &new {
        if name.ends_with(".global_mgmt") {
            continue;
        }
        let Ok(meta) = std::fs::metadata(Path::new("/dev/shm").join(name)) else {
            continue; // removed meanwhile by whoever made it
        };
        let mode = meta.permissions().mode() & 0o777;
        assert_eq!(mode & 0o077, 0, "/dev/shm/{name} has mode {mode:o}");
        checked += 1;
    }
    assert!(checked > 0);

    // The registry (node and service records, monitor locks, event sockets).
    let root = PathBuf::from(iceoryx2_root());
    let mut files = vec![root.clone()];
    walk(&root, &mut files);
    for f in &files {
        let Ok(meta) = std::fs::symlink_metadata(f) else {
            continue;
        };
        let mode = meta.permissions().mode() & 0o777;
        assert_eq!(
            mode & 0o007,
            0,
            "{} has mode {mode:o}: others have access",
            f.display()
        );
        assert_eq!(
            mode & 0o020,
            0,
            "{} has mode {mode:o}: group may write",
            f.display()
        );
    }
    println!(
        "checked {checked} segments in /dev/shm and {} entries under {}",
        files.len(),
        root.display()
    );
    assert!(
        d.terminate(Duration::from_secs(10)).success(),
        "{}",
        d.output()
    );
}

#[test]
fn another_user_can_neither_publish_samples_nor_read_estimates() {
    if !is_root() {
        println!(
            "SKIPPED: needs root to run a child process as another user (nobody); CI runs \
             as root"
        );
        return;
    }
    let _turn = serial();
    let dir = tempfile::tempdir().unwrap();
    let ns = unique_namespace("otheruser");
    let config = write_daemon_config(
        dir.path(),
        &ns,
        "builtin",
        "staleness_timeout_ms = 10000.0\nstatus_period_ms = 20.0",
        "",
    );
    let mut d = serve(dir.path(), "daemon", &config, false);
    let mut obs = Observer::new(&ns, 0, false);
    obs.wait_daemon(&mut d, Duration::from_secs(20));
    // Our own samples keep the daemon publishing estimates while the other user tries.
    let good = InverterSample {
        vq_ref_v: 75.0,
        vd_ref_v: -60.0,
        id_a: -100.0,
        iq_a: 160.0,
        omega_e_rad_s: 1256.6,
        ..Default::default()
    };
    let mut f = Feeder::new(&ns, obs, good);

    // The child runs from a copy of this executable that `nobody` can read, in a
    // directory `nobody` owns (for the iceoryx2 root of its own that it tries as well).
    let exe_dir = dir.path().join("bin");
    std::fs::create_dir(&exe_dir).unwrap();
    let exe = exe_dir.join("security-child");
    std::fs::copy(std::env::current_exe().unwrap(), &exe).unwrap();
    let own_root = dir.path().join("nobody-iceoryx2");
    std::fs::create_dir(&own_root).unwrap();
    for p in [dir.path(), exe_dir.as_path(), own_root.as_path()] {
        std::fs::set_permissions(p, std::fs::Permissions::from_mode(0o755)).unwrap();
    }
    std::fs::set_permissions(&exe, std::fs::Permissions::from_mode(0o755)).unwrap();
    // SAFETY: chown on a path we created; no memory effects.
    let c = std::ffi::CString::new(own_root.to_str().unwrap()).unwrap();
    assert_eq!(unsafe { libc::chown(c.as_ptr(), NOBODY, NOBODY) }, 0);

    let out_path = dir.path().join("child.out");
    let mut child = Command::new(&exe)
        .args([
            "--ignored",
            "--exact",
            "other_user_child",
            "--nocapture",
            "--test-threads=1",
        ])
        .env(CHILD_ENV, &ns)
        .env(CHILD_ROOT_ENV, format!("{}/", own_root.display()))
        .env_remove("RUST_LOG")
        .current_dir(&own_root)
        .uid(NOBODY)
        .gid(NOBODY)
        .stdin(Stdio::null())
        .stdout(std::fs::File::create(&out_path).unwrap())
        .stderr(Stdio::inherit())
        .spawn()
        .expect("spawn the child as nobody");
    let end = Instant::now() + Duration::from_secs(60);
    let status = loop {
        f.feed_good(&mut d, 20);
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        if Instant::now() > end {
            let _ = child.kill();
            panic!("child as nobody did not finish");
        }
        std::thread::sleep(Duration::from_millis(5));
    };
    let out = std::fs::read_to_string(&out_path).unwrap_or_default();
    println!("{out}");
    assert!(status.success(), "child failed ({status})\n{out}");
    let result = |key: &str| -> String {
        out.lines()
            // The test harness prints `test other_user_child ... ` before the first line.
            .find_map(|l| l.split_once(&format!("RESULT {key}=")).map(|(_, v)| v))
            .unwrap_or_else(|| panic!("child reported no `{key}`\n{out}"))
            .to_string()
    };
    assert_eq!(result("uid"), NOBODY.to_string(), "the child is not nobody");
    // The default configuration points at the daemon's registry: no node at all.
    assert!(result("default_node").starts_with("err"), "{out}");
    // With a registry of its own it sees none of the daemon's services, whatever it does.
    assert_eq!(result("own_open_samples"), "DoesNotExist", "{out}");
    assert_eq!(result("own_open_estimates"), "DoesNotExist", "{out}");
    assert_eq!(result("own_estimates_received"), "0", "{out}");
    // The daemon's segments cannot be opened directly either.
    let total: usize = result("shm_other_owner").parse().unwrap();
    assert!(total > 0, "no segment of another owner to try\n{out}");
    assert_eq!(result("shm_opened"), "0", "{out}");
    assert_eq!(result("registry_readable"), "false", "{out}");

    // Whatever the child published went nowhere near the daemon: it counted exactly our
    // samples.
    let status = f
        .observer
        .wait_status(Duration::from_secs(10), |s| s.samples_in >= f.sent)
        .expect("status");
    assert_eq!(
        status.samples_in, f.sent,
        "samples from elsewhere reached the daemon"
    );
    assert_eq!(status.samples_lost, 0);
    assert!(
        d.terminate(Duration::from_secs(10)).success(),
        "{}",
        d.output()
    );
}

/// Starts `pmtemp serve` in `dir`, where iceoryx2 finds `config/iceoryx2.toml` (its
/// project-local configuration, looked up relative to the working directory) pointing its
/// registry at `root`. Stops it (SIGTERM) once it serves.
fn serve_with_iceoryx2_root(dir: &Path, name: &str, root: &Path) -> std::process::Output {
    std::fs::create_dir_all(dir.join("config")).unwrap();
    std::fs::write(
        dir.join("config/iceoryx2.toml"),
        format!("[global]\nroot-path = \"{}/\"\n", root.display()),
    )
    .unwrap();
    let config = write_daemon_config(dir, &unique_namespace(name), "builtin", "", "");
    let mut child = Command::new(pmtemp_tests::pmtemp_bin())
        .args(["serve", "--config", config.to_str().unwrap()])
        .current_dir(dir)
        .env_remove("RUST_LOG")
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start pmtemp serve");
    let end = Instant::now() + Duration::from_secs(20);
    while child.try_wait().unwrap().is_none() {
        // All five services of the drive registered: the daemon runs.
        let serving = std::fs::read_dir(root.join("services")).is_ok_and(|d| d.count() >= 5);
        if serving || Instant::now() > end {
            // SAFETY: kill() on our own child; no memory effects.
            unsafe { libc::kill(child.id() as libc::pid_t, libc::SIGTERM) };
            break;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    child.wait_with_output().unwrap()
}

#[test]
fn a_registry_another_user_could_write_to_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    // World-writable: anyone could plant services in it.
    let open_root = dir.path().join("open-root");
    std::fs::create_dir(&open_root).unwrap();
    std::fs::set_permissions(&open_root, std::fs::Permissions::from_mode(0o777)).unwrap();
    let run = dir.path().join("run-open");
    std::fs::create_dir(&run).unwrap();
    let out = serve_with_iceoryx2_root(&run, "open-root", &open_root);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success(),
        "daemon used a world-writable registry\n{err}"
    );
    assert!(
        err.contains("has mode 777") && err.contains("fake pmtemp services"),
        "{err}"
    );

    if !is_root() {
        println!("SKIPPED the foreign-owner case: needs root to chown a directory to nobody");
        return;
    }
    // Owned by another user (as when someone else created /tmp/iceoryx2 first).
    let foreign = dir.path().join("foreign-root");
    std::fs::create_dir(&foreign).unwrap();
    let c = std::ffi::CString::new(foreign.to_str().unwrap()).unwrap();
    // SAFETY: chown on a path we created; no memory effects.
    assert_eq!(unsafe { libc::chown(c.as_ptr(), NOBODY, NOBODY) }, 0);
    let run = dir.path().join("run-foreign");
    std::fs::create_dir(&run).unwrap();
    let out = serve_with_iceoryx2_root(&run, "foreign-root", &foreign);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success(),
        "daemon used another user's registry\n{err}"
    );
    assert!(err.contains(&format!("belongs to uid {NOBODY}")), "{err}");

    // The same setup with a directory of our own works: the refusals are about owners.
    let own = dir.path().join("own-root");
    std::fs::create_dir(&own).unwrap();
    std::fs::set_permissions(&own, std::fs::Permissions::from_mode(0o750)).unwrap();
    let run = dir.path().join("run-own");
    std::fs::create_dir(&run).unwrap();
    let out = serve_with_iceoryx2_root(&run, "own-root", &own);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("serving drive(s)"),
        "daemon did not run on its own registry\n{err}"
    );
}

/// The body of the child process run as `nobody`; reports `RESULT key=value` lines.
#[test]
#[ignore = "run as another user by another_user_can_neither_publish_samples_nor_read_estimates"]
fn other_user_child() {
    let (Ok(ns), Ok(own_root)) = (std::env::var(CHILD_ENV), std::env::var(CHILD_ROOT_ENV)) else {
        return;
    };
    ipc::init_iceoryx2_logging();
    // SAFETY: getuid has no preconditions.
    println!("RESULT uid={}", unsafe { libc::getuid() });
    let names = ServiceNames::new(&ns, 0);

    let default_node = NodeBuilder::new()
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Svc>();
    println!(
        "RESULT default_node={}",
        match &default_node {
            Ok(_) => "ok".to_string(),
            Err(e) => format!("err {e:?}"),
        }
    );
    if let Ok(node) = &default_node {
        // Should it ever get a node, record what it could do with it.
        let r = node
            .service_builder(&ServiceName::new(&names.samples).unwrap())
            .publish_subscribe::<InverterSample>()
            .open();
        println!("RESULT default_open_samples={:?}", r.as_ref().err());
    }
    drop(default_node);

    let mut config = Config::default();
    config
        .global
        .set_root_path(&iceoryx2::prelude::Path::new(own_root.as_bytes()).unwrap());
    match NodeBuilder::new()
        .config(&config)
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Svc>()
    {
        Ok(node) => {
            println!("RESULT own_node=ok");
            let samples = ServiceName::new(&names.samples).unwrap();
            let estimates = ServiceName::new(&names.estimates).unwrap();
            let r = node
                .service_builder(&samples)
                .publish_subscribe::<InverterSample>()
                .open();
            println!("RESULT own_open_samples={}", err_name(r.err()));
            let r = node
                .service_builder(&estimates)
                .publish_subscribe::<[TemperatureEstimate]>()
                .open();
            println!("RESULT own_open_estimates={}", err_name(r.err()));
            // Create the services under the daemon's names in its own registry and try
            // both directions there.
            let mut published = 0;
            if let Ok(svc) = node
                .service_builder(&samples)
                .publish_subscribe::<InverterSample>()
                .max_publishers(qos::SAMPLE_MAX_PUBLISHERS)
                .max_subscribers(qos::SAMPLE_MAX_SUBSCRIBERS)
                .open_or_create()
                && let Ok(publisher) = svc.publisher_builder().create()
            {
                for k in 0..100 {
                    let fake = InverterSample {
                        sequence: k,
                        vq_ref_v: f64::NAN,
                        ..Default::default()
                    };
                    if ipc::publish(&publisher, fake).is_ok() {
                        published += 1;
                    }
                }
            }
            println!("RESULT own_published={published}");
            let mut received = 0;
            if let Ok(svc) = node
                .service_builder(&estimates)
                .publish_subscribe::<[TemperatureEstimate]>()
                .history_size(qos::ESTIMATE_HISTORY)
                .open_or_create()
                && let Ok(sub) = svc.subscriber_builder().create()
            {
                let end = Instant::now() + Duration::from_millis(500);
                while Instant::now() < end {
                    while let Ok(Some(_)) = sub.receive() {
                        received += 1;
                    }
                    std::thread::sleep(Duration::from_millis(10));
                }
            }
            println!("RESULT own_estimates_received={received}");
        }
        Err(e) => {
            println!("RESULT own_node=err {e:?}");
            println!("RESULT own_open_samples=DoesNotExist");
            println!("RESULT own_open_estimates=DoesNotExist");
            println!("RESULT own_estimates_received=0");
        }
    }

    // Straight at the segments, bypassing iceoryx2.
    // SAFETY: getuid has no preconditions.
    let me = unsafe { libc::getuid() };
    let mut other = 0;
    let mut opened = 0;
    if let Ok(entries) = std::fs::read_dir("/dev/shm") {
        for e in entries.flatten() {
            let name = e.file_name().to_string_lossy().into_owned();
            if !name.starts_with("iox2_") || name.ends_with(".global_mgmt") {
                continue;
            }
            let Ok(meta) = e.metadata() else { continue };
            if meta.uid() == me {
                continue;
            }
            other += 1;
            let path = e.path();
            if std::fs::File::open(&path).is_ok()
                || std::fs::OpenOptions::new().write(true).open(&path).is_ok()
            {
                opened += 1;
                println!("opened {}", path.display());
            }
        }
    }
    println!("RESULT shm_other_owner={other}");
    println!("RESULT shm_opened={opened}");
    let root = iceoryx2_root();
    println!(
        "RESULT registry_readable={}",
        std::fs::read_dir(Path::new(&root).join("services")).is_ok()
    );
}

/// The registry directory of the default iceoryx2 configuration (`/tmp/iceoryx2/`).
fn iceoryx2_root() -> String {
    String::from_utf8_lossy(Config::global_config().global.root_path().as_bytes()).into_owned()
}

fn err_name<E: std::fmt::Debug>(e: Option<E>) -> String {
    e.map_or_else(|| "opened".to_string(), |e| format!("{e:?}"))
}
