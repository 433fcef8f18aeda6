//! `pmtemp loadtest --drives N` and `--capacity` work end to end: one producer process
//! publishing several drives, one daemon serving them all and the protection subscriber
//! reading every drive, for each wake-up strategy on both transports. Not a performance
//! test: no latency or CPU bound is asserted (the machine is shared), only that every
//! figure is there and consistent. Each run's namespace is unique (`lc<pid>-<index>`) and
//! every process stops cleanly, which removes its iceoryx2 resources.

use std::time::Duration;

use pmtemp_tests::Proc;
use serde_json::Value;

const RATE_HZ: f64 = 1000.0;

fn loadtest(dir: &std::path::Path, name: &str, extra: &[&str]) -> Value {
    let report = dir.join(name);
    let mut args: Vec<String> = ["loadtest", "--rate", "1000", "--json", "--floor-s", "0"]
        .iter()
        .map(|s| s.to_string())
        .collect();
    args.push("--report".into());
    args.push(report.display().to_string());
    args.extend(extra.iter().map(|s| s.to_string()));
    let mut p = Proc::pmtemp(name, dir, &args);
    let status = p.wait_exit(Duration::from_secs(300));
    assert!(
        status.success(),
        "loadtest {extra:?} failed\n{}",
        p.output()
    );
    serde_json::from_str(&p.stdout())
        .unwrap_or_else(|e| panic!("--json output does not parse: {e}\n{}", p.output()))
}

fn f(v: &Value, key: &str) -> f64 {
    v[key]
        .as_f64()
        .unwrap_or_else(|| panic!("no number `{key}` in {v}"))
}

/// One multi-drive run's figures, for consistency.
/// `limits`: the report's criteria (`age_p99_limit_us`, `min_rate_fraction`).
fn check_run(run: &Value, limits: &Value, drives: usize, duration_s: f64) {
    let label = run["label"].as_str().unwrap_or("?");
    assert_eq!(run["zero_loss"], true, "{label} lost samples: {run}");
    let samples = f(&run["producer"], "samples");
    let expected = RATE_HZ * duration_s;
    assert!(
        (samples - expected).abs() <= 0.01 * expected,
        "{label}: {samples} samples per drive, expected {expected}"
    );
    assert_eq!(f(&run["producer"], "drives") as usize, drives, "{label}");
    let sub = &run["subscriber"];
    let seen = sub["drives"].as_array().expect("drives");
    assert_eq!(seen.len(), drives, "{label}: every drive read");
    for d in seen {
        assert_eq!(f(&d["daemon"], "samples_in"), samples, "{label}: {d}");
        assert_eq!(f(d, "unique_samples"), samples, "{label}: {d}");
    }
    let total = samples * drives as f64;
    assert_eq!(f(&sub["sample_to_estimate"], "count"), total, "{label}");
    assert_eq!(f(&sub["delivery_age"], "count"), total, "{label}");
    let age = &sub["age_at_read"];
    assert!(
        f(age, "count") > 0.5 * duration_s * 1000.0,
        "{label}: {age}"
    );
    let (p50, p99, max) = (f(age, "p50_us"), f(age, "p99_us"), f(age, "max_us"));
    assert!(
        0.0 < p50 && p50 <= p99 && p99 <= max,
        "{label}: age p50 {p50} p99 {p99} max {max}"
    );
    let cpu = &run["cpu"];
    for k in ["producer_pct", "daemon_pct", "subscriber_pct", "total_pct"] {
        assert!((0.0..=205.0).contains(&f(cpu, k)), "{label}: {k} in {cpu}");
    }
    let parts = f(cpu, "producer_cpu_us_per_sample")
        + f(cpu, "daemon_cpu_us_per_sample")
        + f(cpu, "subscriber_cpu_us_per_sample");
    let all = f(cpu, "total_cpu_us_per_sample");
    assert!(
        all > 0.0 && (parts - all).abs() <= 1e-6 * all.max(1.0),
        "{label}: {cpu}"
    );
    // The verdict's three rules, with the limits the report names: no loss, young
    // estimates, and the producer kept its rate. A shared CI machine may break the last
    // one; the test only checks that the verdict follows from the figures it reports.
    let rate_hz = f(run, "achieved_rate_hz");
    assert!(
        rate_hz > 0.0 && rate_hz <= 1.01 * RATE_HZ,
        "{label}: {rate_hz} Hz"
    );
    let (age_limit_us, rate_fraction) = (
        f(limits, "age_p99_limit_us"),
        f(limits, "min_rate_fraction"),
    );
    assert!(rate_fraction > 0.0, "{limits}");
    let holds =
        run["zero_loss"] == true && p99 <= age_limit_us && rate_hz >= rate_fraction * RATE_HZ;
    assert_eq!(run["holds"], holds, "{label}: {run}");
}

#[test]
fn several_drives_every_strategy_on_both_transports_lose_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let json = loadtest(
        dir.path(),
        "drives",
        &[
            "--drives",
            "3",
            "--duration",
            "2",
            "--transport",
            "both",
            "--require-zero-loss",
        ],
    );
    let runs = json["runs"].as_array().expect("runs");
    // every-k and interval have no socket counterpart (a socket wakes per datagram).
    assert_eq!(runs.len(), 7, "5 strategies on iceoryx2, 2 on uds: {json}");
    let labels: Vec<&str> = runs.iter().filter_map(|r| r["label"].as_str()).collect();
    for l in [
        "iceoryx2 event 3 drives",
        "uds event 3 drives",
        "iceoryx2 semaphore 3 drives",
        "iceoryx2 every-16 3 drives",
        "iceoryx2 interval-500us 3 drives",
        "iceoryx2 timer-250us 3 drives",
        "uds timer-250us 3 drives",
    ] {
        assert!(labels.contains(&l), "{l} missing from {labels:?}");
    }
    for run in runs {
        check_run(run, &json, 3, 2.0);
    }
    // The notifying strategies notify, the timer does not.
    for run in runs {
        let n = f(&run["producer"], "notifications");
        match run["spec"]["strategy"].as_str() {
            Some("timer") => assert_eq!(n, 0.0, "{run}"),
            _ if run["spec"]["transport"] == "uds" => assert_eq!(n, 0.0, "{run}"),
            Some("every-k") => {
                let samples = 3.0 * f(&run["producer"], "samples");
                assert!(n <= samples / 16.0 + 3.0, "{n} notifications: {run}");
            }
            // One shared wake-up per period for all drives, not one per drive.
            Some("semaphore") => {
                let periods = f(&run["producer"], "samples");
                assert!(n > 0.0 && n <= periods + 3.0, "{n} notifications: {run}");
            }
            _ => assert!(n > 0.0, "{run}"),
        }
    }
    let report = dir.path().join("drives");
    let md = std::fs::read_to_string(report.join("cabinet.md")).unwrap();
    assert!(md.contains("| iceoryx2 timer-250us 3 drives |"), "{md}");
    let svg = std::fs::read_to_string(report.join("cabinet.svg")).unwrap();
    assert!(svg.contains("<svg"));
}

#[test]
fn capacity_search_reports_the_largest_count_that_held() {
    let dir = tempfile::tempdir().unwrap();
    let json = loadtest(
        dir.path(),
        "capacity",
        &[
            "--capacity",
            "--capacity-drives",
            "2,1",
            "--strategy",
            "timer",
            "--duration",
            "1",
            "--transport",
            "both",
        ],
    );
    assert_eq!(f(&json, "age_p99_limit_us"), 1000.0);
    let rows = json["capacity"].as_array().expect("capacity");
    assert_eq!(rows.len(), 2, "timer on iceoryx2 and uds: {json}");
    let runs = json["runs"].as_array().expect("runs");
    for row in rows {
        let t = &row["transport"];
        let mine: Vec<&Value> = runs
            .iter()
            .filter(|r| &r["spec"]["transport"] == t)
            .collect();
        // Counts are tried ascending, up to the first that does not hold.
        let counts: Vec<f64> = mine.iter().map(|r| f(&r["spec"], "drives")).collect();
        assert!(counts == [1.0] || counts == [1.0, 2.0], "{counts:?}");
        match row["max_drives"].as_f64() {
            Some(max) => {
                let at = &row["at_max"];
                assert_eq!(at["holds"], true, "{row}");
                assert_eq!(f(&at["spec"], "drives"), max, "{row}");
                check_run(at, &json, max as usize, 1.0);
            }
            None => assert_eq!(f(row, "first_failing_drives"), 1.0, "{row}"),
        }
    }
    let ratios = json["capacity_ratios"].as_array().expect("ratios");
    assert_eq!(ratios.len(), 1, "{json}");
    assert_eq!(ratios[0]["strategy"], "timer");
}
