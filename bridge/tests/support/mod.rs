//! What the bridge's real-process tests share (the rest, `Proc` and friends, is in the
//! `pmtemp-tests` crate, shared with the daemon's tests).

#![allow(dead_code)] // each test file uses its own part

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use pmtemp_tests::{Proc, args};

pub fn bridge_bin() -> PathBuf {
    PathBuf::from(env!("CARGO_BIN_EXE_pmtemp-bridge"))
}

/// Starts `pmtemp-bridge router --listen <endpoint> [extra]` and waits until it listens.
pub fn router(dir: &Path, endpoint: &str, round: u32, extra: &[&str]) -> Proc {
    let mut a = args(&["router", "--listen", endpoint]);
    a.extend(args(extra));
    let mut r = Proc::start(&format!("router-{round}"), dir, &bridge_bin(), &a);
    let until = Instant::now() + Duration::from_secs(30);
    while !r.stdout().contains("ROUTER listening") {
        assert!(
            Instant::now() < until && r.try_status().is_none(),
            "router did not start\n{}",
            r.output()
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    r
}

/// `pmtemp-bridge watch --zenoh <endpoint> --plain --interval-ms 300 [extra]`.
pub fn watch(dir: &Path, name: &str, endpoint: &str, extra: &[&str]) -> Proc {
    let mut a = args(&[
        "watch",
        "--zenoh",
        endpoint,
        "--plain",
        "--interval-ms",
        "300",
    ]);
    a.extend(args(extra));
    Proc::start(name, dir, &bridge_bin(), &a)
}

/// One cabinet's `bridge.toml` (thresholds for `fast_heatup`): `top` adds top-level
/// keys, `zenoh` keys of `[zenoh]`.
pub struct BridgeToml<'a> {
    pub cabinet: &'a str,
    pub namespace: &'a str,
    pub drives: &'a [u32],
    pub connect: &'a str,
    pub top: &'a str,
    pub zenoh: &'a str,
}

impl BridgeToml<'_> {
    /// Writes `<dir>/<name>.toml` and returns its path.
    pub fn write(&self, dir: &Path, name: &str) -> PathBuf {
        let path = dir.join(format!("{name}.toml"));
        std::fs::write(
            &path,
            format!(
                "site = \"test-plant\"\ncabinet = \"{}\"\ndrives = {:?}\nnamespace = \"{}\"\n{}\n\
                 [protection]\nwarn_c = 50.0\nderate_c = 60.0\ntrip_c = 70.0\nhysteresis_c = \
                 0.5\nmax_age_ms = 200.0\n[zenoh]\nconnect = [\"{}\"]\n{}\n",
                self.cabinet, self.drives, self.namespace, self.top, self.connect, self.zenoh
            ),
        )
        .unwrap();
        path
    }
}

/// Starts `pmtemp-bridge run --config <config>`.
pub fn bridge(dir: &Path, name: &str, config: &Path) -> Proc {
    Proc::start(
        name,
        dir,
        &bridge_bin(),
        &args(&["run", "--config", config.to_str().unwrap()]),
    )
}

/// Waits until `pred` holds for `p`'s stdout.
pub fn wait_for(p: &Proc, timeout: Duration, what: &str, pred: impl Fn(&str) -> bool) {
    let until = Instant::now() + timeout;
    while Instant::now() < until {
        if pred(&p.stdout()) {
            return;
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    panic!("{what} not seen within {timeout:?}\n{}", p.output());
}

/// The value of `key` (with its `=`) in a line of `key=value` words.
pub fn field<'a>(line: &'a str, key: &str) -> Option<&'a str> {
    line.split_whitespace().find_map(|w| w.strip_prefix(key))
}

/// The `ALARM` lines of a watcher's output.
pub fn alarm_lines(out: &str) -> impl Iterator<Item = &str> {
    out.lines().filter(|l| l.starts_with("ALARM "))
}
