//! The C ABI: called through its `extern "C"` functions from Rust, and from a C program
//! compiled against `include/pmtemp_client.h` and linked with the cdylib.

mod common;

use common::{FakeDaemon, unique_namespace};
use pmtemp_client::ffi::*;
use std::ffi::{CStr, CString, c_char};
use std::path::PathBuf;
use std::process::Command;
use std::time::{Duration, Instant};

const MAX_AGE_NS: u64 = 200_000_000;

fn connect(ns: &str) -> *mut PmtempClient {
    let ns = CString::new(ns).unwrap();
    let mut handle = std::ptr::null_mut();
    let mut err = [0 as c_char; 256];
    // SAFETY: valid string, out pointer and buffer.
    let rc = unsafe {
        pmtemp_client_connect(
            0,
            ns.as_ptr(),
            MAX_AGE_NS,
            &mut handle,
            err.as_mut_ptr(),
            err.len(),
        )
    };
    assert_eq!(rc, PMTEMP_OK, "{:?}", unsafe {
        CStr::from_ptr(err.as_ptr())
    });
    assert!(!handle.is_null());
    handle
}

#[test]
fn readings_cross_the_c_abi() {
    let ns = unique_namespace("ffi");
    let client = connect(&ns);
    let mut r = PmtempReading::default();
    // SAFETY: live handle, valid out pointer.
    assert_eq!(
        unsafe { pmtemp_client_latest(client, &mut r) },
        PMTEMP_NO_ESTIMATOR
    );
    assert_eq!(r.has_estimate, 0);
    assert_eq!(r.age_ns, PMTEMP_AGE_UNKNOWN);

    let mut daemon = FakeDaemon::start(&ns, 0);
    let start = Instant::now();
    let mut kind = PMTEMP_NO_ESTIMATOR;
    while kind != PMTEMP_FRESH && start.elapsed() < Duration::from_secs(3) {
        daemon.publish_valid(88.5);
        // SAFETY: as above.
        kind = unsafe { pmtemp_client_wait_next(client, 5_000_000, &mut r) };
    }
    assert_eq!(kind, PMTEMP_FRESH);
    assert_eq!(r.kind, PMTEMP_FRESH);
    assert_eq!(r.has_estimate, 1);
    assert_eq!(r.estimate.t_magnet_filtered_c, 88.5);
    assert!(r.age_ns < MAX_AGE_NS);

    drop(daemon);
    std::thread::sleep(Duration::from_nanos(MAX_AGE_NS + 20_000_000));
    // SAFETY: as above.
    assert_eq!(
        unsafe { pmtemp_client_latest(client, &mut r) },
        PMTEMP_STALE
    );
    assert_eq!(r.has_estimate, 1);
    assert!(r.age_ns > MAX_AGE_NS && r.age_ns != PMTEMP_AGE_UNKNOWN);
    // SAFETY: handle from connect, freed once.
    unsafe { pmtemp_client_free(client) };
}

#[test]
fn bad_arguments_return_codes_and_messages() {
    let mut handle = std::ptr::null_mut();
    let mut err = [0 as c_char; 1024];
    let bad = CString::new("x".repeat(300)).unwrap(); // longer than a service name may be
    // SAFETY: valid pointers throughout; NULLs where the contract allows them.
    unsafe {
        let rc = pmtemp_client_connect(
            0,
            bad.as_ptr(),
            MAX_AGE_NS,
            &mut handle,
            err.as_mut_ptr(),
            err.len(),
        );
        assert_eq!(rc, PMTEMP_ERR_ARGUMENT);
        assert!(handle.is_null());
        let msg = CStr::from_ptr(err.as_ptr()).to_str().unwrap();
        assert!(msg.contains("service name"), "{msg}");

        let rc = pmtemp_client_connect(
            0,
            std::ptr::null(),
            0,
            &mut handle,
            err.as_mut_ptr(),
            err.len(),
        );
        assert_eq!(rc, PMTEMP_ERR_ARGUMENT);
        assert!(
            CStr::from_ptr(err.as_ptr())
                .to_str()
                .unwrap()
                .contains("max_age")
        );

        // A tiny buffer gets a cut, still NUL-terminated message.
        let mut small = [1 as c_char; 4];
        let rc = pmtemp_client_connect(
            0,
            std::ptr::null(),
            0,
            &mut handle,
            small.as_mut_ptr(),
            small.len(),
        );
        assert_eq!(rc, PMTEMP_ERR_ARGUMENT);
        assert_eq!(small[3], 0);

        let rc = pmtemp_client_connect(
            0,
            std::ptr::null(),
            MAX_AGE_NS,
            std::ptr::null_mut(),
            std::ptr::null_mut(),
            0,
        );
        assert_eq!(rc, PMTEMP_ERR_NULL);

        let mut r = PmtempReading::default();
        assert_eq!(
            pmtemp_client_latest(std::ptr::null_mut(), &mut r),
            PMTEMP_ERR_NULL
        );
        assert_eq!(
            pmtemp_client_wait_next(std::ptr::null_mut(), 1, &mut r),
            PMTEMP_ERR_NULL
        );
        pmtemp_client_free(std::ptr::null_mut());

        assert_eq!(
            pmtemp_client_layout_version(),
            pmtemp_shared::LAYOUT_VERSION
        );
        assert_eq!(
            pmtemp_client_reading_size(),
            std::mem::size_of::<PmtempReading>()
        );
    }
}

/// Compiles `tests/c/<name>.c` against the header and the cdylib cargo built for this
/// test run; returns the executable.
fn compile_c(name: &str) -> PathBuf {
    let manifest = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    // Integration tests live next to the cdylib cargo built for this test run.
    let deps = std::env::current_exe()
        .unwrap()
        .parent()
        .unwrap()
        .to_path_buf();
    assert!(
        deps.join("libpmtemp_client.so").exists(),
        "no libpmtemp_client.so in {}",
        deps.display()
    );
    let exe =
        PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join(format!("{name}-{}", std::process::id()));
    // The program records the library's SONAME (`libpmtemp_client.so.0`) and the loader
    // looks for that name: give it one next to the library cargo built.
    let lib_dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR"))
        .join(format!("clib-{name}-{}", std::process::id()));
    std::fs::create_dir_all(&lib_dir).unwrap();
    let soname = common::elf_soname(&deps.join("libpmtemp_client.so"))
        .unwrap()
        .expect("libpmtemp_client.so has no SONAME");
    let link = lib_dir.join(&soname);
    let _ = std::fs::remove_file(&link);
    std::os::unix::fs::symlink(deps.join("libpmtemp_client.so"), &link).unwrap();
    let out = Command::new("cc")
        .args(["-std=c11", "-Wall", "-Wextra", "-Werror", "-I"])
        .arg(manifest.join("include"))
        .arg(manifest.join(format!("tests/c/{name}.c")))
        .arg("-L")
        .arg(&deps)
        // DT_RPATH (not RUNPATH) and no LD_LIBRARY_PATH below: cargo's LD_LIBRARY_PATH
        // also lists target/<profile>, which may hold an older copy of the library.
        .arg(format!(
            "-Wl,--disable-new-dtags,-rpath,{}",
            lib_dir.display()
        ))
        .args(["-lpmtemp_client", "-lm", "-o"])
        .arg(&exe)
        .output()
        .expect("run cc (a C compiler is needed to test the C header)");
    assert!(
        out.status.success(),
        "cc failed:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    exe
}

/// An iceoryx2 config file whose registry root lies in a fresh temporary directory, so
/// that the C program only finds the publisher when it really loads the file.
fn private_iceoryx2_config(tag: &str) -> (PathBuf, PathBuf) {
    let base = std::env::temp_dir().join(format!("pmtemp-ffi-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&base);
    std::fs::create_dir_all(&base).unwrap();
    let file = base.join("iceoryx2.toml");
    std::fs::write(
        &file,
        format!("[global]\nroot-path = \"{}/iox2/\"\n", base.display()),
    )
    .unwrap();
    (base, file)
}

#[test]
fn a_c_program_reads_estimates_and_status_through_the_header() {
    use iceoryx2::prelude::*;
    let exe = compile_c("smoke");
    let (base, config_file) = private_iceoryx2_config("smoke");
    let iox_config =
        Config::from_file(&FilePath::new(config_file.to_str().unwrap().as_bytes()).unwrap())
            .unwrap();

    let ns = unique_namespace("cabi");
    let mut child = Command::new(&exe)
        .arg(&ns)
        .arg(&config_file)
        .env_remove("LD_LIBRARY_PATH")
        .env_remove("IOX2_LOG_LEVEL")
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    // Started after the client: the client finds it by retrying.
    std::thread::sleep(Duration::from_millis(100));
    let mut daemon = FakeDaemon::start_in(&ns, 0, Some(&iox_config));
    let mut status = pmtemp_shared::DriveStatus {
        state: pmtemp_shared::DriveState::Running as u8,
        samples_in: 4321,
        ..Default::default()
    };
    status.set_last_error("all good");
    let start = Instant::now();
    let exit = loop {
        daemon.publish_valid(77.0);
        daemon.publish_status(status);
        if let Some(exit) = child.try_wait().unwrap() {
            break exit;
        }
        if start.elapsed() > Duration::from_secs(10) {
            let _ = child.kill();
            panic!("C program did not finish");
        }
        std::thread::sleep(Duration::from_millis(5));
    };
    let output = child.wait_with_output().unwrap();
    let stdout = String::from_utf8_lossy(&output.stdout);
    let stderr = String::from_utf8_lossy(&output.stderr);
    drop(daemon);
    let _ = std::fs::remove_file(&exe);
    let _ = std::fs::remove_dir_all(&base);
    assert!(
        exit.success(),
        "C program failed ({exit}): {stdout}\n{stderr}"
    );
    assert!(
        stdout.contains("REFUSED client config: `retry_interval`"),
        "{stdout}"
    );
    assert!(
        stdout.contains("FRESH t_c=77.00 flags=1 age_ns_known=1"),
        "{stdout}"
    );
    assert!(
        stdout.contains("STATUS drive=0 state=1 samples_in=4321 last_error=all good"),
        "{stdout}"
    );
    // The protection helper through the header: 77 °C (uncertainty 0) reaches warn 75.
    assert!(
        stdout.contains(
            "PROTECTION level=1 from=4 transition=1 factor=1.000 t_upper_c=77.00 reason=Recovered"
        ),
        "{stdout}"
    );
    // Quiet by default: not even iceoryx2's "No config file was loaded" warning.
    assert!(
        stderr.is_empty(),
        "the C client printed on stderr:\n{stderr}"
    );
}

#[test]
fn the_c_protection_helper_passes_the_rust_cases() {
    let exe = compile_c("protection");
    let output = Command::new(&exe)
        .env_remove("LD_LIBRARY_PATH")
        .output()
        .unwrap();
    let _ = std::fs::remove_file(&exe);
    let stdout = String::from_utf8_lossy(&output.stdout);
    assert!(output.status.success(), "{stdout}");
    let summary = stdout
        .lines()
        .find(|l| l.starts_with("protection: "))
        .unwrap_or_else(|| panic!("no summary line: {stdout}"));
    println!("C {summary}");
    let passed: u32 = summary.split_whitespace().nth(1).unwrap().parse().unwrap();
    assert!(passed >= 80 && summary.ends_with(" 0 failed"), "{summary}");
}

#[test]
fn connect_with_takes_every_setting_and_names_a_bad_one() {
    let ns = CString::new(unique_namespace("ffi-with")).unwrap();
    let mut cfg = std::mem::MaybeUninit::<PmtempClientConfig>::uninit();
    // SAFETY: valid out pointer; filled on PMTEMP_OK.
    assert_eq!(
        unsafe { pmtemp_client_config_default(cfg.as_mut_ptr()) },
        PMTEMP_OK
    );
    // SAFETY: initialised by pmtemp_client_config_default.
    let mut cfg = unsafe { cfg.assume_init() };
    cfg.namespace_ = ns.as_ptr();
    let mut err = [0 as c_char; 1024];
    let mut handle = std::ptr::null_mut();
    let msg = |err: &[c_char]| {
        // SAFETY: NUL-terminated by the library.
        unsafe { CStr::from_ptr(err.as_ptr()) }
            .to_string_lossy()
            .into_owned()
    };
    // A config file that does not exist is named.
    let missing = CString::new("/nonexistent/pmtemp/iceoryx2.toml").unwrap();
    let mut c = cfg;
    c.iceoryx2_config_file = missing.as_ptr();
    // SAFETY: valid pointers.
    let rc = unsafe { pmtemp_client_connect_with(0, &c, &mut handle, err.as_mut_ptr(), err.len()) };
    assert_eq!(rc, PMTEMP_ERR_CONNECT, "{}", msg(&err));
    assert!(
        msg(&err).contains("/nonexistent/pmtemp/iceoryx2.toml"),
        "{}",
        msg(&err)
    );
    let mut c = cfg;
    c.iceoryx2_log_level = 9;
    // SAFETY: valid pointers.
    let rc = unsafe { pmtemp_client_connect_with(0, &c, &mut handle, err.as_mut_ptr(), err.len()) };
    assert_eq!(rc, PMTEMP_ERR_ARGUMENT);
    assert!(msg(&err).contains("iceoryx2_log_level"), "{}", msg(&err));
    // SAFETY: NULL config is checked.
    let rc = unsafe {
        pmtemp_client_connect_with(
            0,
            std::ptr::null(),
            &mut handle,
            err.as_mut_ptr(),
            err.len(),
        )
    };
    assert_eq!(rc, PMTEMP_ERR_NULL);

    // A status arrives through pmtemp_client_status; none before.
    let mut c = cfg;
    c.iceoryx2_log_level = PMTEMP_LOG_UNCHANGED;
    c.retry_interval_ns = 10_000_000;
    // SAFETY: valid pointers.
    let rc = unsafe { pmtemp_client_connect_with(0, &c, &mut handle, err.as_mut_ptr(), err.len()) };
    assert_eq!(rc, PMTEMP_OK, "{}", msg(&err));
    let mut st = pmtemp_shared::DriveStatus::default();
    // SAFETY: live handle, valid out pointer.
    assert_eq!(unsafe { pmtemp_client_status(handle, &mut st) }, 0);
    let mut daemon = FakeDaemon::start(ns.to_str().unwrap(), 0);
    let start = Instant::now();
    let mut got = 0;
    while got != 1 && start.elapsed() < Duration::from_secs(3) {
        daemon.publish_status(pmtemp_shared::DriveStatus {
            samples_in: 99,
            ..Default::default()
        });
        std::thread::sleep(Duration::from_millis(5));
        // SAFETY: as above.
        got = unsafe { pmtemp_client_status(handle, &mut st) };
    }
    assert_eq!(got, 1);
    assert_eq!(st.samples_in, 99);
    // SAFETY: live handle; NULL buffer allowed.
    assert_eq!(
        unsafe { pmtemp_client_last_error(handle, std::ptr::null_mut(), 0) },
        PMTEMP_OK
    );
    // SAFETY: handle from connect, freed once; NULL checks.
    unsafe {
        pmtemp_client_free(handle);
        assert_eq!(
            pmtemp_client_status(std::ptr::null_mut(), &mut st),
            PMTEMP_ERR_NULL
        );
        assert_eq!(
            pmtemp_client_last_error(std::ptr::null(), std::ptr::null_mut(), 0),
            PMTEMP_ERR_NULL
        );
        assert_eq!(
            pmtemp_client_config_size(),
            std::mem::size_of::<PmtempClientConfig>()
        );
    }
}

/// The header's status codes are the library's.
#[test]
fn header_status_codes_match_the_library() {
    let header = std::fs::read_to_string(
        PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("include/pmtemp_client.h"),
    )
    .unwrap();
    let define = |name: &str| -> i32 {
        let line = header
            .lines()
            .find(|l| l.split_whitespace().nth(1) == Some(name))
            .unwrap_or_else(|| panic!("{name} not in the header"));
        let value = line.split_whitespace().nth(2).unwrap();
        value
            .trim_matches(|c| c == '(' || c == ')')
            .parse()
            .unwrap()
    };
    for (name, code) in [
        ("PMTEMP_OK", PMTEMP_OK),
        ("PMTEMP_ERR_NULL", PMTEMP_ERR_NULL),
        ("PMTEMP_ERR_ARGUMENT", PMTEMP_ERR_ARGUMENT),
        ("PMTEMP_ERR_CONNECT", PMTEMP_ERR_CONNECT),
        ("PMTEMP_ERR_INCOMPATIBLE", PMTEMP_ERR_INCOMPATIBLE),
        ("PMTEMP_ERR_PERMISSION", PMTEMP_ERR_PERMISSION),
        ("PMTEMP_ERR_UNSAFE_REGISTRY", PMTEMP_ERR_UNSAFE_REGISTRY),
        ("PMTEMP_ERR_LAYOUT", PMTEMP_ERR_LAYOUT),
        ("PMTEMP_ERR_PORT_LIMIT", PMTEMP_ERR_PORT_LIMIT),
        ("PMTEMP_ERR_PANIC", PMTEMP_ERR_PANIC),
        ("PMTEMP_LOG_TRACE", PMTEMP_LOG_TRACE),
        ("PMTEMP_LOG_DEBUG", PMTEMP_LOG_DEBUG),
        ("PMTEMP_LOG_INFO", PMTEMP_LOG_INFO),
        ("PMTEMP_LOG_WARN", PMTEMP_LOG_WARN),
        ("PMTEMP_LOG_ERROR", PMTEMP_LOG_ERROR),
        ("PMTEMP_LOG_FATAL", PMTEMP_LOG_FATAL),
        ("PMTEMP_LOG_UNCHANGED", PMTEMP_LOG_UNCHANGED),
    ] {
        assert_eq!(define(name), code, "{name}");
    }
}

/// The C codes tell another layout (`PMTEMP_ERR_LAYOUT`) from a service with other
/// settings (`PMTEMP_ERR_INCOMPATIBLE`, e.g. created by a careless consumer).
#[test]
fn c_error_codes_name_layout_and_settings_apart() {
    use iceoryx2::prelude::*;
    let node = NodeBuilder::new()
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
        .unwrap();
    let try_connect = |ns: &str| {
        let ns = CString::new(ns).unwrap();
        let mut handle = std::ptr::null_mut();
        let mut err = [0 as c_char; 1024];
        // SAFETY: valid string, out pointer and buffer.
        let rc = unsafe {
            pmtemp_client_connect(
                0,
                ns.as_ptr(),
                MAX_AGE_NS,
                &mut handle,
                err.as_mut_ptr(),
                err.len(),
            )
        };
        assert!(handle.is_null());
        // SAFETY: NUL-terminated by the library.
        let msg = unsafe { CStr::from_ptr(err.as_ptr()) }
            .to_string_lossy()
            .into_owned();
        (rc, msg)
    };
    let layout_ns = unique_namespace("c-layout");
    let names = pmtemp_shared::ServiceNames::new(&layout_ns, 0);
    let _other_layout = node
        .service_builder(&ServiceName::new(&names.estimates).unwrap())
        .publish_subscribe::<[u64; 13]>()
        .open_or_create()
        .unwrap();
    let (rc, msg) = try_connect(&layout_ns);
    assert_eq!(rc, PMTEMP_ERR_LAYOUT, "{msg}");
    assert!(msg.contains("LAYOUT_VERSION"), "{msg}");

    let settings_ns = unique_namespace("c-settings");
    let names = pmtemp_shared::ServiceNames::new(&settings_ns, 0);
    let _defaults = node
        .service_builder(&ServiceName::new(&names.estimates).unwrap())
        .publish_subscribe::<[pmtemp_shared::TemperatureEstimate]>()
        .open_or_create()
        .unwrap();
    let (rc, msg) = try_connect(&settings_ns);
    assert_eq!(rc, PMTEMP_ERR_INCOMPATIBLE, "{msg}");
    assert!(msg.contains("settings this client cannot use"), "{msg}");
}

/// A C client beyond the subscriber limit gets `PMTEMP_ERR_PORT_LIMIT` at once,
/// with a message naming the limit and the holders; never `PMTEMP_ERR_CONNECT`, never a
/// handle that reads `NO_ESTIMATOR` silently.
#[test]
fn a_c_client_beyond_the_subscriber_limit_gets_port_limit() {
    let ns_text = unique_namespace("ffi-limit");
    let _daemon = FakeDaemon::start(&ns_text, 0);
    let cfg = pmtemp_client::ClientConfig {
        namespace: ns_text.clone(),
        ..Default::default()
    };
    let _clients: Vec<pmtemp_client::Client> = (0..pmtemp_shared::qos::ESTIMATE_MAX_SUBSCRIBERS)
        .map(|k| {
            pmtemp_client::Client::connect(0, &cfg).unwrap_or_else(|e| panic!("client {k}: {e}"))
        })
        .collect();
    let ns = CString::new(ns_text).unwrap();
    let mut c = std::mem::MaybeUninit::<PmtempClientConfig>::uninit();
    // SAFETY: valid out pointer; filled on PMTEMP_OK.
    assert_eq!(
        unsafe { pmtemp_client_config_default(c.as_mut_ptr()) },
        PMTEMP_OK
    );
    // SAFETY: initialised by pmtemp_client_config_default.
    let mut c = unsafe { c.assume_init() };
    c.namespace_ = ns.as_ptr();
    let mut err = [0 as c_char; 2048];
    let mut handle = std::ptr::null_mut();
    let started = Instant::now();
    // SAFETY: valid pointers.
    let rc = unsafe { pmtemp_client_connect_with(0, &c, &mut handle, err.as_mut_ptr(), err.len()) };
    let took = started.elapsed();
    // SAFETY: NUL-terminated by the library.
    let text = unsafe { CStr::from_ptr(err.as_ptr()) }
        .to_string_lossy()
        .into_owned();
    println!("C connect refused after {took:?} with {rc}: {text}");
    assert_eq!(rc, PMTEMP_ERR_PORT_LIMIT, "{text}");
    assert!(handle.is_null());
    assert!(text.contains("maximum of 16 subscribers"), "{text}");
    assert!(text.contains("`pmtemp-client` pid"), "{text}");
}
