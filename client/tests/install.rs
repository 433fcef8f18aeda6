//! The installable C library: `libpmtemp_client.so` carries a SONAME, and
//! `scripts/install-client.sh` installs it (stripped, with its SONAME links), the header
//! and a pkg-config file with which a C program compiles, links and runs.

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;

fn built_library() -> PathBuf {
    let deps = std::env::current_exe()
        .unwrap()
        .parent()
        .unwrap()
        .to_path_buf();
    let lib = deps.join("libpmtemp_client.so");
    assert!(lib.exists(), "no {}", lib.display());
    lib
}

#[test]
fn the_library_has_a_soname() {
    let soname = common::elf_soname(&built_library()).unwrap();
    assert_eq!(soname.as_deref(), Some("libpmtemp_client.so.0"));
}

/// `Cflags`/`Libs` of an installed `.pc` file with its variables expanded, as pkg-config
/// would print them (the file format is simple enough to read here, so the check does
/// not depend on pkg-config being installed; where it is, it is run too).
fn pc_flags(pc: &Path) -> (String, String) {
    let text = std::fs::read_to_string(pc).unwrap();
    let mut vars: Vec<(String, String)> = Vec::new();
    let expand = |v: &str, vars: &[(String, String)]| {
        let mut v = v.to_string();
        for (k, val) in vars {
            v = v.replace(&format!("${{{k}}}"), val);
        }
        v
    };
    let (mut cflags, mut libs) = (String::new(), String::new());
    for line in text.lines() {
        if let Some((k, v)) = line.split_once('=') {
            let v = expand(v.trim(), &vars);
            vars.push((k.trim().to_string(), v));
        } else if let Some(v) = line.strip_prefix("Cflags:") {
            cflags = expand(v.trim(), &vars);
        } else if let Some(v) = line.strip_prefix("Libs:") {
            libs = expand(v.trim(), &vars);
        }
    }
    (cflags, libs)
}

#[test]
fn install_script_installs_a_library_pkg_config_can_find() {
    let manifest = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let prefix = PathBuf::from(env!("CARGO_TARGET_TMPDIR"))
        .join(format!("install-prefix-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&prefix);
    let out = Command::new("bash")
        .arg(manifest.join("../scripts/install-client.sh"))
        .arg(&prefix)
        .env("PMTEMP_CLIENT_LIB", built_library())
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "install failed:\n{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    let libdir = prefix.join("lib");
    let version = env!("CARGO_PKG_VERSION");
    let real = libdir.join(format!("libpmtemp_client.so.{version}"));
    assert_eq!(
        std::fs::read_link(libdir.join("libpmtemp_client.so.0")).unwrap(),
        PathBuf::from(format!("libpmtemp_client.so.{version}"))
    );
    assert_eq!(
        std::fs::read_link(libdir.join("libpmtemp_client.so")).unwrap(),
        PathBuf::from("libpmtemp_client.so.0")
    );
    assert_eq!(
        common::elf_soname(&real).unwrap().as_deref(),
        Some("libpmtemp_client.so.0")
    );
    let installed = std::fs::metadata(&real).unwrap().len();
    let built = std::fs::metadata(built_library()).unwrap().len();
    println!("library: built {built} bytes, installed (stripped) {installed} bytes");
    assert!(installed < built, "the installed library was not stripped");
    assert!(prefix.join("include/pmtemp_client.h").exists());

    let pc = libdir.join("pkgconfig/pmtemp_client.pc");
    let (cflags, libs) = pc_flags(&pc);
    assert_eq!(cflags, format!("-I{}", prefix.join("include").display()));
    assert_eq!(libs, format!("-L{} -lpmtemp_client", libdir.display()));
    match Command::new("pkg-config")
        .args(["--cflags", "--libs", "pmtemp_client"])
        .env("PKG_CONFIG_PATH", libdir.join("pkgconfig"))
        .output()
    {
        Ok(o) => {
            let printed = String::from_utf8_lossy(&o.stdout);
            assert!(o.status.success(), "pkg-config: {o:?}");
            assert!(
                printed.contains(&cflags) && printed.contains("-lpmtemp_client"),
                "{printed}"
            );
        }
        Err(e) => println!("pkg-config not runnable ({e}): the .pc file was checked by reading it"),
    }

    // A C program built with those flags runs against the installed library.
    let exe = prefix.join("protection-test");
    let mut cc = Command::new("cc");
    cc.args(["-std=c11", "-Wall", "-Werror"])
        .arg(manifest.join("tests/c/protection.c"))
        .args(cflags.split_whitespace())
        .args(libs.split_whitespace())
        .arg("-lm")
        .arg(format!("-Wl,-rpath,{}", libdir.display()))
        .arg("-o")
        .arg(&exe);
    let o = cc.output().expect("run cc");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let run = Command::new(&exe)
        .env_remove("LD_LIBRARY_PATH")
        .output()
        .unwrap();
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stdout)
    );
    let _ = std::fs::remove_dir_all(&prefix);
}
