//! The family of machines (`scripts/family.sh`, `pmtemp family`) on a fixed, varied
//! subset: both magnet materials, 2 to 20 kHz loggers, 2 to 8 pole pairs. Every machine
//! must be calibrated (without and with the thermal model), estimated and scored with
//! finite figures; the targets named in [`ENFORCED_TARGETS`] must hold on every machine.
//! The table is printed (`--nocapture`).

use pmtemp_tests::pmtemp_bin;
use serde_json::Value;
use std::path::Path;
use std::process::Command;

/// Machines run in CI, chosen from the first 24 of the family for their spread:
/// 0 NdFeB 20 kHz 8 pole pairs 433 A; 3 NdFeB 10 kHz, 35 mWb, 24 A; 10 NdFeB 2 kHz;
/// 13 SmCo 2 kHz 2 pole pairs; 18 SmCo 20 kHz; 22 SmCo 5 kHz, 43 mΩ.
const CI_MACHINES: [u32; 6] = [0, 3, 10, 13, 18, 22];

/// Targets (`pmtemp_sim::family::score::TARGETS` names) asserted on every CI machine.
/// A verdict of `na` (SmCo coverage, a flag the estimator lacks) passes. Add a target
/// here once the estimator meets it on the whole family.
const ENFORCED_TARGETS: &[&str] = &["joined.inconsistent"];

/// Evaluations every machine must have (`pmtemp family score`'s `runs`).
const EVALUATIONS: [&str; 4] = ["steady", "cycle", "joined", "joined_plain"];

fn run_family(out: &Path) -> String {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("../scripts/family.sh");
    let ids: Vec<String> = CI_MACHINES.iter().map(u32::to_string).collect();
    let output = Command::new("bash")
        .arg(&script)
        .args(["--ids", &ids.join(","), "--jobs", "2", "--out"])
        .arg(out)
        .env("PMTEMP_BIN", pmtemp_bin())
        .output()
        .expect("run scripts/family.sh");
    let stdout = String::from_utf8_lossy(&output.stdout).into_owned();
    println!("{stdout}");
    assert!(
        output.status.success(),
        "scripts/family.sh failed ({}): {}",
        output.status,
        String::from_utf8_lossy(&output.stderr)
    );
    stdout
}

fn share_in_unit(run: &Value, key: &str) -> f64 {
    let v = run[key]
        .as_f64()
        .unwrap_or_else(|| panic!("{key} missing: {run}"));
    assert!((0.0..=1.0).contains(&v), "{key} = {v}");
    v
}

/// The figures of one evaluation are there and make sense.
fn check_run(machine: u64, name: &str, run: &Value) {
    let count = |k: &str| {
        run[k]
            .as_u64()
            .unwrap_or_else(|| panic!("machine {machine} {name}: no {k}"))
    };
    let (samples, estimated, valid) = (count("samples"), count("estimated"), count("valid"));
    assert!(
        samples > 1000,
        "machine {machine} {name}: {samples} samples"
    );
    // Standstill and the first samples may have no estimate; most rows must have one.
    assert!(
        estimated * 2 > samples,
        "machine {machine} {name}: only {estimated} of {samples} rows estimated"
    );
    share_in_unit(run, "within_1_sigma");
    share_in_unit(run, "within_2_sigma");
    if valid > 0 {
        for k in [
            "max_abs_valid_error_c",
            "rms_valid_error_c",
            "mean_valid_sigma_c",
        ] {
            let v = run[k].as_f64().unwrap_or(f64::NAN);
            assert!(
                v.is_finite() && v >= 0.0,
                "machine {machine} {name}: {k} = {v}"
            );
        }
        // A calibrated estimator is not tens of kelvin off while it calls itself VALID,
        // except across a joined run's jump.
        let rms = run["rms_valid_error_c"].as_f64().unwrap_or(f64::NAN);
        assert!(
            name.starts_with("joined") || rms < 10.0,
            "machine {machine} {name}: RMS of VALID errors {rms} °C"
        );
    }
    let j = &run["join"];
    if name.starts_with("joined") {
        assert!(j["jump_k"].as_f64().unwrap_or(0.0).abs() > 30.0, "{j}");
        assert!(j["valid_beyond_3_sigma"].as_u64().is_some(), "{j}");
    } else {
        assert!(
            j.is_null(),
            "machine {machine} {name}: unexpected join figures"
        );
    }
}

#[test]
#[cfg_attr(debug_assertions, ignore = "slow in debug: run with --release")]
fn every_machine_is_calibrated_estimated_and_scored() {
    let dir = tempfile::tempdir().expect("temp dir");
    let stdout = run_family(dir.path());
    let text = std::fs::read_to_string(dir.path().join("family.json")).expect("family.json");
    let family: Value = serde_json::from_str(&text).expect("family.json is JSON");
    let machines = family["machines"].as_array().expect("machines");
    let indices: Vec<u64> = machines
        .iter()
        .filter_map(|m| m["index"].as_u64())
        .collect();
    let expected: Vec<u64> = CI_MACHINES.iter().map(|&k| u64::from(k)).collect();
    assert_eq!(indices, expected, "one entry per machine run");
    let mut failures = Vec::new();
    for m in machines {
        let k = m["index"].as_u64().unwrap_or(u64::MAX);
        assert!(m["error"].is_null(), "machine {k}: {}", m["error"]);
        let s = &m["scores"];
        for name in EVALUATIONS {
            check_run(k, name, &s["runs"][name]);
        }
        for target in ENFORCED_TARGETS {
            let verdict = s["verdicts"][*target].as_str().unwrap_or("missing");
            if verdict != "pass" && verdict != "na" {
                failures.push(format!("machine {k}: {target} {verdict}"));
            }
        }
        let table_row = format!("{k:>4} {}", s["machine"]["magnet"].as_str().unwrap_or("?"));
        assert!(stdout.contains(&table_row), "no table row `{table_row}`");
    }
    assert!(
        failures.is_empty(),
        "enforced targets missed: {failures:#?}"
    );
}
