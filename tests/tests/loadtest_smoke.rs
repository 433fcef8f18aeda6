//! `pmtemp loadtest` works end to end: at a low rate, for a few seconds, every wait
//! strategy on both transports runs as three processes, loses nothing and reports
//! sensible histograms, the ratio table and the figures. Not a performance test: no
//! latency bound is asserted (this machine is shared), only consistency.

use std::time::Duration;

use pmtemp_tests::Proc;
use serde_json::Value;

const RATE_HZ: f64 = 1000.0;
const DURATION_S: f64 = 2.0;

fn loadtest(dir: &std::path::Path, name: &str, extra: &[&str]) -> (Proc, Value) {
    let report = dir.join(name);
    let mut args: Vec<String> = [
        "loadtest",
        "--rate",
        &RATE_HZ.to_string(),
        "--duration",
        &DURATION_S.to_string(),
        "--json",
        "--require-zero-loss",
        "--report",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    args.push(report.display().to_string());
    args.extend(extra.iter().map(|s| s.to_string()));
    let mut p = Proc::pmtemp(name, dir, &args);
    let status = p.wait_exit(Duration::from_secs(240));
    assert!(
        status.success(),
        "loadtest {extra:?} failed\n{}",
        p.output()
    );
    let json: Value = serde_json::from_str(&p.stdout())
        .unwrap_or_else(|e| panic!("--json output does not parse: {e}\n{}", p.output()));
    (p, json)
}

fn f(v: &Value, key: &str) -> f64 {
    v[key]
        .as_f64()
        .unwrap_or_else(|| panic!("no number `{key}` in {v}"))
}

/// Checks one run's numbers for consistency (not for speed).
fn check_run(run: &Value, cyclic: bool) {
    let label = run["label"].as_str().unwrap_or("?");
    assert_eq!(run["zero_loss"], true, "{label} lost samples: {run}");
    let samples = f(&run["producer"], "samples");
    let expected = RATE_HZ * DURATION_S;
    assert!(
        (samples - expected).abs() <= 0.01 * expected,
        "{label}: {samples} samples, expected {expected}"
    );
    assert_eq!(f(run, "lost_samples"), 0.0, "{label}");
    let sub = &run["subscriber"];
    assert_eq!(f(&sub["daemon"], "samples_in"), samples, "{label}");
    let lat = &sub["sample_to_estimate"];
    let count = f(lat, "count");
    if cyclic {
        // The cyclic task reads the newest estimate each tick; it still sees most.
        assert!(count > 0.5 * samples, "{label}: {count} of {samples}");
        let age = &sub["age_at_read"];
        assert!(
            f(age, "count") > 0.5 * DURATION_S * 1000.0,
            "{label}: {age}"
        );
    } else {
        assert_eq!(count, samples, "{label}: an estimate per sample");
        assert_eq!(f(run, "missing_at_subscriber"), 0.0, "{label}");
        let delivery = &sub["sample_to_subscriber"];
        assert_eq!(f(delivery, "count"), samples, "{label}");
        // Arrival comes after the estimate's publish, which comes after the sample's.
        assert!(f(delivery, "p50_us") >= f(lat, "p50_us"), "{label}: {sub}");
    }
    let (p50, p99, max) = (f(lat, "p50_us"), f(lat, "p99_us"), f(lat, "max_us"));
    assert!(
        0.0 < p50 && p50 <= p99 && p99 <= max,
        "{label}: p50 {p50} p99 {p99} max {max}"
    );
    let cpu = &run["cpu"];
    for k in ["producer_pct", "daemon_pct", "subscriber_pct"] {
        let v = f(cpu, k);
        assert!(
            (0.0..=205.0).contains(&v),
            "{label}: {k} = {v} (2 cores at most)"
        );
    }
    assert!(f(cpu, "window_s") >= DURATION_S, "{label}: {cpu}");
}

#[test]
fn every_wait_strategy_on_both_transports_loses_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let (_p, json) = loadtest(dir.path(), "all", &["--transport", "both", "--wait", "all"]);
    let runs = json["runs"].as_array().expect("runs");
    assert_eq!(runs.len(), 6, "3 wait strategies × 2 transports: {json}");
    for run in runs {
        check_run(run, false);
    }
    let ratios = json["ratios"].as_array().expect("ratios");
    assert_eq!(ratios.len(), 3, "one uds ÷ iceoryx2 ratio per strategy");
    for q in ratios {
        assert!(f(q, "sample_to_estimate_p99") > 0.0, "{q}");
    }
    let report = dir.path().join("all");
    let md = std::fs::read_to_string(report.join("loadtest.md")).unwrap();
    assert!(md.contains("uds ÷ iceoryx2"), "{md}");
    assert!(md.contains("| iceoryx2 adaptive/adaptive 1 kHz |"), "{md}");
    let svg = std::fs::read_to_string(report.join("latency-cdf.svg")).unwrap();
    assert!(svg.contains("<svg"));
    let full: Value =
        serde_json::from_str(&std::fs::read_to_string(report.join("loadtest.json")).unwrap())
            .unwrap();
    assert!(
        !full["runs"][0]["subscriber"]["sample_to_estimate"]["cdf"]
            .as_array()
            .expect("the report keeps the CDF points")
            .is_empty()
    );
}

#[test]
fn cyclic_subscriber_reports_the_age_it_reads() {
    let dir = tempfile::tempdir().unwrap();
    let (_p, json) = loadtest(dir.path(), "cyclic", &["--subscriber", "cyclic"]);
    let runs = json["runs"].as_array().expect("runs");
    assert_eq!(runs.len(), 1, "{json}");
    check_run(&runs[0], true);
}
