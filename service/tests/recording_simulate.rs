//! `pmtemp simulate`: scenarios by file or built-in name, seed, duration and overrides,
//! written in both formats and read back unchanged.

use std::path::Path;

use pmtemp_recording::{self as recording, ReadOptions};
use pmtemp_service::cmd::simulate::{Args, list_text, run};
use pmtemp_sim::Scenario;
use pmtemp_tables::recording::Recording;

const TINY: &str = r#"
name = "tiny"
description = "two current steps at one speed"
seed = 1
sample_rate_hz = 2000

[[steps]]
speed_rpm = 1800
id_a = 0
iq_a = [0, 50]
hold_s = 0.1
"#;

fn args(scenario: &str, out: &Path) -> Args {
    Args {
        scenario: Some(scenario.to_string()),
        out: Some(out.to_path_buf()),
        seed: None,
        duration: None,
        overrides: Vec::new(),
        list: false,
        show: None,
    }
}

fn bits(r: &Recording) -> Vec<(String, Vec<u64>)> {
    r.channels()
        .into_iter()
        .map(|(n, v)| (n.to_string(), v.iter().map(|x| x.to_bits()).collect()))
        .collect()
}

fn tiny_file(dir: &Path) -> String {
    let path = dir.join("tiny.toml");
    std::fs::write(&path, TINY).unwrap();
    path.to_string_lossy().into_owned()
}

#[test]
fn a_scenario_file_simulates_into_both_formats_identically() {
    let dir = tempfile::tempdir().unwrap();
    let scenario = tiny_file(dir.path());
    let (csv, bin) = (dir.path().join("r.csv"), dir.path().join("r.pmrec"));
    for out in [&csv, &bin] {
        let mut a = args(&scenario, out);
        a.seed = Some(5);
        run(a).unwrap();
    }
    let from_csv = recording::read(&csv, &ReadOptions::default()).unwrap();
    let from_bin = recording::read(&bin, &ReadOptions::default()).unwrap();
    assert_eq!(from_csv.len(), 400);
    assert_eq!(from_csv.metadata, from_bin.metadata);
    assert_eq!(bits(&from_csv), bits(&from_bin));
    assert_eq!(from_bin.metadata("seed"), Some("5"));
    assert_eq!(from_bin.metadata("scenario"), Some("tiny"));

    // What was written is exactly what the simulator produced.
    let mut s = Scenario::from_toml_str(TINY).unwrap();
    s.seed = 5;
    let direct = pmtemp_sim::simulate(&s).unwrap();
    assert_eq!(direct.metadata, from_bin.metadata);
    assert_eq!(bits(&direct), bits(&from_bin));
}

#[test]
fn the_seed_decides_the_noise() {
    let dir = tempfile::tempdir().unwrap();
    let scenario = tiny_file(dir.path());
    let write = |name: &str, seed: u64| {
        let out = dir.path().join(name);
        let mut a = args(&scenario, &out);
        a.seed = Some(seed);
        run(a).unwrap();
        std::fs::read(out).unwrap()
    };
    let (a, b, c) = (
        write("a.pmrec", 1),
        write("b.pmrec", 1),
        write("c.pmrec", 2),
    );
    assert_eq!(a, b);
    assert_ne!(a, c);
}

#[test]
fn duration_shortens_the_run_and_says_so() {
    let dir = tempfile::tempdir().unwrap();
    let scenario = tiny_file(dir.path());
    let out = dir.path().join("short.pmrec");
    let mut a = args(&scenario, &out);
    a.duration = Some(0.05);
    run(a).unwrap();
    let r = recording::read(&out, &ReadOptions::default()).unwrap();
    assert_eq!(r.len(), 100);
    assert!(r.t_s.iter().all(|&t| t < 0.05));
    assert_eq!(r.metadata("duration_s"), Some("0.05"));

    for d in [0.0, -1.0, 0.5] {
        let mut a = args(&scenario, &dir.path().join("bad.csv"));
        a.duration = Some(d);
        let e = run(a).unwrap_err().to_string();
        assert!(e.contains("--duration can only shorten it"), "{e}");
    }
}

#[test]
fn overrides_apply_and_bad_keys_are_named() {
    let dir = tempfile::tempdir().unwrap();
    let scenario = tiny_file(dir.path());
    let out = dir.path().join("o.csv");
    let mut a = args(&scenario, &out);
    a.overrides = vec!["sample_rate_hz = 1000".into()];
    run(a).unwrap();
    assert_eq!(
        recording::read(&out, &ReadOptions::default())
            .unwrap()
            .len(),
        200
    );

    let mut a = args(&scenario, &out);
    a.overrides = vec!["effects.no_such_effect = 1".into()];
    let e = format!("{:#}", run(a).unwrap_err());
    assert!(e.contains("no_such_effect"), "{e}");
}

#[test]
fn builtin_names_and_errors() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("b.pmrec");
    let mut a = args("backemf", &out);
    a.duration = Some(0.01);
    run(a).unwrap();
    let r = recording::read(&out, &ReadOptions::default()).unwrap();
    assert_eq!(r.metadata("scenario"), Some("backemf"));
    assert_eq!(
        r.len(),
        (0.01 * Scenario::builtin("backemf").unwrap().sample_rate_hz).round() as usize
    );

    let e = run(args("no-such-scenario", &out)).unwrap_err().to_string();
    assert!(
        e.contains("no built-in scenario `no-such-scenario`") && e.contains("backemf"),
        "{e}"
    );
    let e = run(args("missing.toml", &out)).unwrap_err().to_string();
    assert!(e.contains("missing.toml does not exist"), "{e}");
    let e = run(args("backemf", &dir.path().join("b.txt")))
        .unwrap_err()
        .to_string();
    assert!(e.contains("unknown recording format"), "{e}");

    let bad = dir.path().join("bad.toml");
    std::fs::write(&bad, "sample_rate_hz = \"fast\"\n").unwrap();
    let e = format!("{:#}", run(args(&bad.to_string_lossy(), &out)).unwrap_err());
    assert!(
        e.contains("bad.toml") && e.contains("sample_rate_hz"),
        "{e}"
    );

    let list = list_text();
    for name in Scenario::builtin_names() {
        assert!(
            list.lines().any(|l| l.starts_with(name)),
            "{name} not listed"
        );
    }
}
