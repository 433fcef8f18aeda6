//! `pmtemp calibrate` and `pmtemp estimate` as a user runs them: output format, and
//! every bad input stopping with a message that says what is missing.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn pmtemp(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_pmtemp"))
        .args(args)
        .output()
        .expect("run pmtemp")
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn default_motor() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("assets/default-motor.toml")
}

fn p(path: &Path) -> &str {
    path.to_str().unwrap()
}

/// A short simulated recording.
fn simulate(dir: &Path, scenario: &str, seconds: f64, file: &str) -> PathBuf {
    let out = dir.join(file);
    let o = pmtemp(&[
        "simulate",
        "--scenario",
        scenario,
        "--duration",
        &seconds.to_string(),
        "--out",
        p(&out),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    out
}

#[test]
fn estimate_writes_one_row_per_input_row_and_scores_against_the_thermocouple() {
    let dir = tempfile::tempdir().unwrap();
    let data = simulate(dir.path(), "validate-varying", 6.0, "v.csv");
    let out = dir.path().join("est.csv");
    let o = pmtemp(&[
        "estimate",
        "--tables",
        "builtin",
        "--data",
        p(&data),
        "--out",
        p(&out),
        "--json",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let summary: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let stats = &summary["stats"]["all"];
    assert!(stats["steady_samples"].as_u64().unwrap() > 0, "{summary}");
    assert!(
        stats["rms_c"].is_number() && stats["coverage"].is_number(),
        "{summary}"
    );
    assert!(
        summary["stats"]["per_speed"]
            .as_array()
            .is_some_and(|a| !a.is_empty())
    );
    let text = std::fs::read_to_string(&out).unwrap();
    let mut lines = text.lines();
    let header = lines.next().unwrap();
    assert!(header.starts_with("t_s,t_magnet_est_c,valid,"), "{header}");
    let rows: Vec<&str> = lines.collect();
    let input_rows = std::fs::read_to_string(&data)
        .unwrap()
        .lines()
        .filter(|l| !l.starts_with('#'))
        .count()
        - 1;
    assert_eq!(rows.len(), input_rows);
    assert!(
        rows.iter()
            .all(|r| matches!(r.split(',').nth(2), Some("0") | Some("1")))
    );
    assert!(
        rows.iter().any(|r| r.split(',').nth(2) == Some("1")),
        "no valid estimate at all"
    );
}

#[test]
fn estimate_settings_are_checked() {
    let dir = tempfile::tempdir().unwrap();
    let data = simulate(dir.path(), "validate-varying", 1.0, "v.csv");
    let out = dir.path().join("est.csv");
    let o = pmtemp(&[
        "estimate",
        "--tables",
        "builtin",
        "--data",
        p(&data),
        "--out",
        p(&out),
        "--set",
        "filter_tau=1",
    ]);
    assert!(!o.status.success());
    assert!(
        stderr(&o).contains("`filter_tau` is not an estimator setting"),
        "{}",
        stderr(&o)
    );
    let o = pmtemp(&[
        "estimate",
        "--tables",
        p(&dir.path().join("none.pmtt")),
        "--data",
        p(&data),
        "--out",
        p(&out),
    ]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("none.pmtt"), "{}", stderr(&o));
}

#[test]
fn a_motor_file_with_an_unknown_key_names_it_and_its_line() {
    let dir = tempfile::tempdir().unwrap();
    let text = std::fs::read_to_string(default_motor())
        .unwrap()
        .replace("region_boundary_a = 50.0", "region_boundary = 50.0");
    let motor = dir.path().join("motor.toml");
    std::fs::write(&motor, text).unwrap();
    let data = simulate(dir.path(), "backemf", 1.0, "b.csv");
    let out = dir.path().join("t.pmtt");
    let o = pmtemp(&[
        "calibrate",
        "--motor",
        p(&motor),
        "--data",
        p(&data),
        "--out",
        p(&out),
    ]);
    assert!(!o.status.success());
    let e = stderr(&o);
    assert!(
        e.contains("region_boundary") && e.contains("line") && e.contains("motor.toml"),
        "{e}"
    );
    assert!(!out.exists());
}

#[test]
fn a_motor_file_value_out_of_range_names_the_key() {
    let dir = tempfile::tempdir().unwrap();
    let text = std::fs::read_to_string(default_motor()).unwrap().replace(
        "table_temperatures_c = [30.0, 70.0]",
        "table_temperatures_c = [70.0, 30.0]",
    );
    let motor = dir.path().join("motor.toml");
    std::fs::write(&motor, text).unwrap();
    let data = simulate(dir.path(), "backemf", 1.0, "b.csv");
    let o = pmtemp(&[
        "calibrate",
        "--motor",
        p(&motor),
        "--data",
        p(&data),
        "--out",
        p(&dir.path().join("t.pmtt")),
    ]);
    assert!(!o.status.success());
    assert!(
        stderr(&o).contains("calibration.table_temperatures_c[1]"),
        "{}",
        stderr(&o)
    );
}

#[test]
fn a_recording_without_thermocouple_says_how_to_record_it() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("no-tc.csv");
    let mut csv = String::from("t_s,id_a,iq_a,vd_ref_v,vq_ref_v,omega_e_rad_s\n");
    for k in 0..100 {
        csv.push_str(&format!("{},0,0,0,50,700\n", k as f64 * 0.01));
    }
    std::fs::write(&data, csv).unwrap();
    let o = pmtemp(&[
        "calibrate",
        "--motor",
        p(&default_motor()),
        "--data",
        p(&data),
        "--out",
        p(&dir.path().join("t.pmtt")),
    ]);
    assert!(!o.status.success());
    let e = stderr(&o);
    assert!(
        e.contains("no-tc.csv") && e.contains("t_magnet_c") && e.contains("--columns"),
        "{e}"
    );
}

#[test]
fn a_missing_column_is_reported_by_the_reader() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("short.csv");
    std::fs::write(
        &data,
        "t_s,id_a,iq_a,vd_ref_v,t_magnet_c,omega_e_rad_s\n0,0,0,0,30,700\n",
    )
    .unwrap();
    let o = pmtemp(&[
        "calibrate",
        "--motor",
        p(&default_motor()),
        "--data",
        p(&data),
        "--out",
        p(&dir.path().join("t.pmtt")),
    ]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("vq_ref_v"), "{}", stderr(&o));
}

#[test]
fn data_without_a_stage_condition_says_what_to_record() {
    let dir = tempfile::tempdir().unwrap();
    // The back-EMF run alone: stage 1 only, no id < 0 staircase for stage 2.
    let data = simulate(dir.path(), "backemf", 38.0, "b.pmrec");
    let o = pmtemp(&[
        "calibrate",
        "--motor",
        p(&default_motor()),
        "--data",
        p(&data),
        "--out",
        p(&dir.path().join("t.pmtt")),
        "--quiet",
    ]);
    assert!(!o.status.success());
    let e = stderr(&o);
    assert!(
        e.contains("stage 2") && e.contains("id<0,iq=0") && e.contains("staircase"),
        "{e}"
    );
}

#[test]
fn a_slowly_sampled_log_asks_for_a_longer_gap() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("slow.csv");
    let mut csv = String::from("t_s,id_a,iq_a,vd_ref_v,vq_ref_v,omega_e_rad_s,t_magnet_c\n");
    for k in 0..100 {
        csv.push_str(&format!("{},0,0,0,50,700,40\n", k as f64 * 0.5));
    }
    std::fs::write(&data, csv).unwrap();
    let o = pmtemp(&[
        "calibrate",
        "--motor",
        p(&default_motor()),
        "--data",
        p(&data),
        "--out",
        p(&dir.path().join("t.pmtt")),
    ]);
    assert!(!o.status.success());
    let e = stderr(&o);
    assert!(
        e.contains("calibration.steady.gap_s") && e.contains("0.5 s apart"),
        "{e}"
    );
}
