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

#[test]
fn a_c_program_reads_estimates_through_the_header() {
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
        PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join(format!("smoke-{}", std::process::id()));
    let out = Command::new("cc")
        .args(["-std=c11", "-Wall", "-Wextra", "-Werror", "-I"])
        .arg(manifest.join("include"))
        .arg(manifest.join("tests/c/smoke.c"))
        .arg("-L")
        .arg(&deps)
        // DT_RPATH (not RUNPATH) and no LD_LIBRARY_PATH below: cargo's LD_LIBRARY_PATH
        // also lists target/<profile>, which may hold an older copy of the library.
        .arg(format!("-Wl,--disable-new-dtags,-rpath,{}", deps.display()))
        .args(["-lpmtemp_client", "-o"])
        .arg(&exe)
        .output()
        .expect("run cc (a C compiler is needed to test the C header)");
    assert!(
        out.status.success(),
        "cc failed:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );

    let ns = unique_namespace("cabi");
    let mut child = Command::new(&exe)
        .arg(&ns)
        .env_remove("LD_LIBRARY_PATH")
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let mut daemon = FakeDaemon::start(&ns, 0);
    let start = Instant::now();
    let status = loop {
        daemon.publish_valid(77.0);
        if let Some(status) = child.try_wait().unwrap() {
            break status;
        }
        if start.elapsed() > Duration::from_secs(10) {
            let _ = child.kill();
            panic!("C program did not finish");
        }
        std::thread::sleep(Duration::from_millis(5));
    };
    let output = child.wait_with_output().unwrap();
    let stdout = String::from_utf8_lossy(&output.stdout);
    let _ = std::fs::remove_file(&exe);
    assert!(
        status.success(),
        "C program failed ({status}): {stdout}\n{}",
        String::from_utf8_lossy(&output.stderr)
    );
    assert!(
        stdout.contains("REFUSED client config: `max_age`"),
        "{stdout}"
    );
    assert!(
        stdout.contains("FRESH t_c=77.00 flags=1 age_ns_known=1"),
        "{stdout}"
    ); // The protection helper through the header: 77 °C (uncertainty 0) reaches warn 75.
    assert!(
        stdout.contains(
            "PROTECTION level=1 from=4 transition=1 factor=1.000 t_upper_c=77.00 reason=Recovered"
        ),
        "{stdout}"
    );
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
        ("PMTEMP_ERR_PANIC", PMTEMP_ERR_PANIC),
    ] {
        assert_eq!(define(name), code, "{name}");
    }
}
