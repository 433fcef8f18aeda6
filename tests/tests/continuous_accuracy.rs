//! The continuous-operation figures, measured the way a user gets them: the real `pmtemp` binary
//! simulates the calibration set, calibrates with a thermal model, diagnoses the
//! thermal-identification run and a heat run of the inverter (which adds the heatsink
//! effect the bench never varied), and `estimate --json` scores the duty-cycle
//! recordings with the diagnosed tables. The same flow as
//! `scripts/continuous-accuracy.sh`, whose table is in the README; the figures are
//! printed (`--nocapture`) so that the README can be checked against them.

use pmtemp_tests::pmtemp_bin;
use serde_json::Value;
use std::path::Path;
use std::process::Command;

fn run(dir: &Path, args: &[&str]) -> String {
    let out = Command::new(pmtemp_bin())
        .current_dir(dir)
        .args(args)
        .output()
        .expect("run pmtemp");
    assert!(
        out.status.success(),
        "pmtemp {}: {}",
        args.join(" "),
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).expect("utf-8 output")
}

fn simulate(dir: &Path, scenario: &str) {
    let out = format!("{scenario}.pmrec");
    run(dir, &["simulate", "--scenario", scenario, "--out", &out]);
}

/// The `continuous` block of `estimate --json` with the given tables.
fn continuous(dir: &Path, tables: &str, recording: &str) -> Value {
    let data = format!("{recording}.pmrec");
    let out = run(
        dir,
        &[
            "estimate", "--tables", tables, "--data", &data, "--out", "est.csv", "--json",
        ],
    );
    let json: Value = serde_json::from_str(&out).expect("estimate --json prints JSON");
    let c = json["continuous"].clone();
    let f = |v: &Value| v.as_f64().unwrap_or(f64::NAN);
    println!(
        "{recording:>18}: moving coverage {:.1} %, RMS {:.2} / max {:.2} °C, \
         ±1σ {:.1} % / ±2σ {:.1} %, first second after start max {:.2} °C",
        100.0 * f(&c["moving"]["coverage"]),
        f(&c["valid_error"]["rms_c"]),
        f(&c["valid_error"]["max_abs_c"]),
        100.0 * f(&c["uncertainty"]["within_1_sigma"]),
        100.0 * f(&c["uncertainty"]["within_2_sigma"]),
        f(&c["after_restart"]["max_abs_c"]),
    );
    println!(
        "{:>18}  every sample: estimate with error bar {:.1} %, ±2σ {:.1} %, max {:.2} °C",
        "",
        100.0 * f(&c["every_estimate"]["share"]),
        100.0 * f(&c["every_estimate"]["within_2_sigma"]),
        f(&c["every_estimate"]["max_abs_c"]),
    );
    c
}

#[test]
#[cfg_attr(debug_assertions, ignore = "slow in debug: run with --release")]
fn diagnosed_tables_estimate_through_drive_cycles_and_standstill() {
    let dir = tempfile::tempdir().expect("temp dir");
    let dir = dir.path();
    for s in [
        "backemf",
        "staircase-30",
        "staircase-70",
        "grid-30",
        "grid-70",
        "thermal-id",
        "heat-run",
        "drive-cycle-2k",
        "drive-cycle-10k",
        "drive-cycle-gaps",
        "standstill",
        "steps-2k",
    ] {
        simulate(dir, s);
    }
    let motor = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../service/assets/default-motor.toml"
    );
    run(
        dir,
        &[
            "calibrate",
            "--motor",
            motor,
            "--data",
            "backemf.pmrec",
            "staircase-30.pmrec",
            "staircase-70.pmrec",
            "grid-30.pmrec",
            "grid-70.pmrec",
            "--thermal-data",
            "thermal-id.pmrec",
            "--out",
            "thermal.pmtt",
        ],
    );
    run(
        dir,
        &[
            "diagnose",
            "--tables",
            "thermal.pmtt",
            "--data",
            "thermal-id.pmrec",
            "heat-run.pmrec",
            "--out",
            "diagnosed.pmtt",
            "--quiet",
        ],
    );
    let num = |c: &Value, a: &str, b: &str| c[a][b].as_f64().unwrap_or(f64::NAN);

    // Drive cycle at both sample rates, and with the logger dropping out for 0.3..10 s
    // eight times: valid for ≥ 95 % of the samples above the minimum speed, max ≤ 3 °C
    // and RMS ≤ 1 °C over them, and no VALID sample more than 3 °C off in the first
    // second after the start or after a gap.
    for rec in ["drive-cycle-2k", "drive-cycle-10k", "drive-cycle-gaps"] {
        let c = continuous(dir, "diagnosed.pmtt", rec);
        let restarts = c["after_restart"]["events"].as_u64().unwrap_or(0);
        assert!(
            restarts >= if rec == "drive-cycle-gaps" { 8 } else { 1 },
            "{rec}: {restarts} restarts scored: {c}"
        );
        // A number with an honest error bar for every sample from the end of the first
        // 20 ms fusion block on, standstill at the start included (PREDICTED from the
        // winding sensor there).
        assert!(num(&c, "every_estimate", "share") >= 0.999, "{rec}: {c}");
        assert!(
            num(&c, "every_estimate", "within_2_sigma") >= 0.95,
            "{rec}: {c}"
        );
        // After a logger gap an estimate is VALID again only once a measurement agrees
        // with the prediction across it (a gap may join two runs whose magnets differ):
        // the gaps at low speed and in transients cost drive-cycle-gaps 3 % of its
        // moving samples.
        let min_coverage = if rec == "drive-cycle-gaps" { 0.9 } else { 0.95 };
        assert!(num(&c, "moving", "coverage") >= min_coverage, "{rec}: {c}");
        assert!(num(&c, "valid_error", "max_abs_c") <= 3.0, "{rec}: {c}");
        assert!(num(&c, "valid_error", "rms_c") <= 1.0, "{rec}: {c}");
        assert!(num(&c, "after_restart", "max_abs_c") <= 3.0, "{rec}: {c}");
        // An honest error bar: the truth within ±2σ nearly always.
        assert!(
            num(&c, "uncertainty", "within_2_sigma") >= 0.95,
            "{rec}: {c}"
        );
    }

    // Standstill and low speed: the thermal model carries the estimate.
    let c = continuous(dir, "diagnosed.pmtt", "standstill");
    assert!(
        num(&c, "valid_error", "max_abs_c") <= 5.0,
        "standstill: {c}"
    );
    assert!(
        num(&c, "uncertainty", "within_2_sigma") >= 0.95,
        "standstill: {c}"
    );
    assert!(num(&c, "low_speed", "coverage") >= 0.5, "standstill: {c}");

    // Steps every 0.5 s at 2 kHz: through the steps, not only between them.
    let c = continuous(dir, "diagnosed.pmtt", "steps-2k");
    assert!(num(&c, "moving", "coverage") >= 0.9, "steps-2k: {c}");
    assert!(num(&c, "valid_error", "max_abs_c") <= 3.0, "steps-2k: {c}");
}

/// The same flow on a second motor nobody tuned the estimator for (3 pole pairs, more
/// flux and inductance, another magnet grade): its own calibration set, thermal
/// identification and heat run, scored on its steps at 10 kHz and on its drive cycle.
/// The bounds are what it reaches today (docs/RESULTS.md), not the default motor's.
#[test]
#[cfg_attr(debug_assertions, ignore = "slow in debug: run with --release")]
fn a_second_motor_goes_through_the_same_flow() {
    let dir = tempfile::tempdir().expect("temp dir");
    let dir = dir.path();
    let cal = [
        "backemf",
        "staircase-30",
        "staircase-70",
        "grid-30",
        "grid-70",
        "thermal-id",
        "heat-run",
    ];
    for s in cal.iter().map(|s| format!("second-motor-{s}")) {
        simulate(dir, &s);
    }
    simulate(dir, "second-motor");
    simulate(dir, "second-motor-cycle");
    let motor = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../sim/motors/second-motor.toml"
    );
    let data: Vec<String> = cal[..5]
        .iter()
        .map(|s| format!("second-motor-{s}.pmrec"))
        .collect();
    let mut args = vec!["calibrate", "--motor", motor, "--data"];
    args.extend(data.iter().map(String::as_str));
    args.extend([
        "--thermal-data",
        "second-motor-thermal-id.pmrec",
        "--out",
        "thermal.pmtt",
    ]);
    run(dir, &args);
    run(
        dir,
        &[
            "diagnose",
            "--tables",
            "thermal.pmtt",
            "--data",
            "second-motor-thermal-id.pmrec",
            "second-motor-heat-run.pmrec",
            "--out",
            "diagnosed.pmtt",
            "--quiet",
        ],
    );
    let num = |c: &Value, a: &str, b: &str| c[a][b].as_f64().unwrap_or(f64::NAN);
    let c = continuous(dir, "diagnosed.pmtt", "second-motor");
    assert!(num(&c, "moving", "coverage") >= 0.8, "second-motor: {c}");
    assert!(
        num(&c, "valid_error", "max_abs_c") <= 2.0,
        "second-motor: {c}"
    );
    assert!(
        num(&c, "uncertainty", "within_2_sigma") >= 0.95,
        "second-motor: {c}"
    );
    let c = continuous(dir, "diagnosed.pmtt", "second-motor-cycle");
    assert!(
        num(&c, "moving", "coverage") >= 0.8,
        "second-motor-cycle: {c}"
    );
    assert!(
        num(&c, "valid_error", "max_abs_c") <= 4.0,
        "second-motor-cycle: {c}"
    );
    assert!(
        num(&c, "valid_error", "rms_c") <= 1.6,
        "second-motor-cycle: {c}"
    );
    // The error bar doubles between table nodes that calibration filled without a
    // measured point nearby: 87.3 % → 97.9 %. Before, its regenerative
    // braking (iq −110 A at 450-600 rad/s) read 2 °C high with a sigma of 0.8 °C.
    assert!(
        num(&c, "uncertainty", "within_2_sigma") >= 0.95,
        "second-motor-cycle: {c}"
    );
    assert!(
        num(&c, "every_estimate", "share") >= 0.999,
        "second-motor-cycle: {c}"
    );
}
