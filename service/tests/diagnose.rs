//! Closing the loop on the software bench: calibrate on the paper's
//! calibration recordings, where DC-link voltage, switching frequency and heatsink are
//! constant and the winding follows the magnet, then diagnose recordings in which one
//! of them moves. Diagnosis must name the effect and its channel, and on a *separate*
//! recording (another seed, for the winding also another profile) the estimator's max
//! |error| must drop at least 3× and end at or below 3 °C. On a recording without an
//! extra effect nothing is added. One test runs the real `pmtemp diagnose` binary.
//!
//! The validation scenarios compress the thermal run 30-fold, so (as in the
//! calibration end-to-end test) the estimator runs with τ = 0.3 s.
//!
//! Release only (about a minute there):
//! `cargo test -p pmtemp-service --release --test diagnose -- --nocapture`.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use pmtemp_service::workflow::diagnose::{detect, score};
use pmtemp_service::workflow::setup::EstimatorSetup;
use pmtemp_sim::Scenario;
use pmtemp_tables::calibration::{self, NoProgress};
use pmtemp_tables::diagnosis::{self, Diagnosis, DiagnosisInput, DiagnosisOptions};
use pmtemp_tables::recording::Recording;
use pmtemp_tables::{CalibratedModel, EstimatorConfig};

/// The error with and without the effect is compared over the same samples: the
/// validity limit on the error bar is lifted (the model without the effect knows it is
/// unsure far from its calibration conditions, and would hide its worst samples).
fn config() -> EstimatorConfig {
    EstimatorConfig {
        filter_time_constant_s: 0.3,
        max_valid_uncertainty_c: 1000.0,
        ..EstimatorConfig::default()
    }
}

fn setup() -> EstimatorSetup {
    EstimatorSetup {
        config: config(),
        aux_channels: Vec::new(),
        source: "defaults with filter_time_constant_s = 0.3".into(),
    }
}

fn sim(name: &str, overrides: &str) -> Recording {
    let s = Scenario::builtin(name).unwrap();
    let s = if overrides.is_empty() {
        s
    } else {
        s.with_overrides(overrides).unwrap()
    };
    pmtemp_sim::simulate(&s).unwrap()
}

/// The model calibrated from the built-in calibration scenarios (all effects at their
/// physical size; only what those scenarios hold constant is unknown to it).
fn model() -> &'static CalibratedModel {
    static MODEL: OnceLock<CalibratedModel> = OnceLock::new();
    MODEL.get_or_init(|| {
        let text = std::fs::read_to_string(
            Path::new(env!("CARGO_MANIFEST_DIR")).join("assets/default-motor.toml"),
        )
        .unwrap();
        let motor: calibration::options::MotorFile = toml::from_str(&text).unwrap();
        let names = Scenario::CALIBRATION_BENCH;
        let recs: Vec<Recording> = std::thread::scope(|s| {
            let handles: Vec<_> = names.iter().map(|n| s.spawn(|| sim(n, ""))).collect();
            handles.into_iter().map(|h| h.join().unwrap()).collect()
        });
        let inputs: Vec<(&str, &Recording)> = names.iter().copied().zip(recs.iter()).collect();
        calibration::calibrate_recordings(&motor, &inputs, &mut NoProgress)
            .unwrap()
            .model
    })
}

fn diagnose(model: &CalibratedModel, rec: &Recording, name: &str) -> Diagnosis {
    let segs = detect(rec, model);
    let input = DiagnosisInput {
        name,
        recording: rec,
        segments: &segs,
    };
    diagnosis::diagnose_quiet(model, &config(), &[input], &DiagnosisOptions::default()).unwrap()
}

/// (RMS, max |e|) of the estimator with `model` over the steady samples of `rec`.
fn held_out(model: &CalibratedModel, rec: &Recording) -> (f64, f64) {
    let segs = detect(rec, model);
    let s = score(model, &setup(), rec, Path::new("held-out"), &segs)
        .unwrap()
        .unwrap();
    assert!(s.all.coverage > 0.9, "coverage {:.3}", s.all.coverage);
    (s.all.rms_c, s.all.max_abs_c)
}

/// Diagnose `scenario` (seed 42) and check the named effect on a separate recording
/// (seed 43 with `held_out_overrides`).
fn closes_the_loop(scenario: &str, held_out_overrides: &str, effect: &str, channel: &str) {
    let base = model();
    let rec = sim(scenario, "");
    let d = diagnose(base, &rec, scenario);
    let e = d.effect.as_ref().unwrap_or_else(|| {
        panic!(
            "{scenario}: no effect found; best {} ({})",
            d.candidates[0].name, d.candidates[0].verdict
        )
    });
    println!(
        "{scenario}: {} [{}]; {}; plausible {:?}",
        e.name,
        e.terms
            .iter()
            .map(|t| t.describe())
            .collect::<Vec<_>>()
            .join("; "),
        e.plausibility.implied,
        e.plausibility.plausible
    );
    assert_eq!(e.name, effect, "{scenario}");
    assert_eq!(e.channels, vec![channel.to_string()], "{scenario}");
    assert_eq!(
        e.plausibility.plausible,
        Some(true),
        "{}",
        e.plausibility.implied
    );
    assert!(
        d.after.max_abs_c < d.before.max_abs_c,
        "{:?} {:?}",
        d.before,
        d.after
    );

    // The effect on its own: the tables' sigma as calibrated (the diagnosis also
    // raises it to the held-out ΔVq error, which changes the filter's weighting; see
    // `held_out_sigma_makes_the_uncertainty_honest`).
    let mut with_effect = d.model.clone();
    for (t, b) in with_effect.tables.iter_mut().zip(&base.tables) {
        t.sigma_v = b.sigma_v;
    }
    let separate = sim(scenario, &format!("seed = 43\n{held_out_overrides}"));
    let (rms0, max0) = held_out(base, &separate);
    let (rms1, max1) = held_out(&with_effect, &separate);
    println!(
        "{scenario}, separate held-out recording: RMS {rms0:.2} → {rms1:.2} °C, max |e| {max0:.2} → {max1:.2} °C ({:.1}×)",
        max0 / max1
    );
    assert!(
        max1 * 3.0 <= max0,
        "{scenario}: max {max0:.2} → {max1:.2} °C"
    );
    assert!(max1 <= 3.0, "{scenario}: max {max1:.2} °C after");
    assert!(rms1 < rms0);
}

#[test]
#[cfg_attr(debug_assertions, ignore = "slow in debug: run with --release")]
fn dead_time_following_the_dc_link_voltage() {
    closes_the_loop("validate-vdc", "", "dead_time_vdc", "vdc_v");
}

#[test]
#[cfg_attr(debug_assertions, ignore = "slow in debug: run with --release")]
fn resistance_following_the_winding_temperature() {
    // Another winding profile, and a cooler coolant so that the magnet stays within
    // reach of the 70 °C table (beyond it the flux's own curvature dominates).
    closes_the_loop(
        "validate-winding",
        "[thermal]\nwinding_c = { points = [[0, 30], [15, 140], [30, 40], [45, 140], [60, 40], [81, 120]] }\ncoolant_c = { points = [[0, 25], [60, 45]] }",
        "ra_winding",
        "t_winding_c",
    );
}

#[test]
#[cfg_attr(debug_assertions, ignore = "slow in debug: run with --release")]
fn dead_time_following_the_switching_frequency() {
    closes_the_loop("validate-fsw", "", "dead_time_fsw", "f_sw_hz");
}

#[test]
#[cfg_attr(debug_assertions, ignore = "slow in debug: run with --release")]
fn device_drop_following_the_heatsink_temperature() {
    closes_the_loop(
        "validate-heatsink",
        "",
        "device_drop_heatsink",
        "t_heatsink_c",
    );
}

#[test]
#[cfg_attr(debug_assertions, ignore = "slow in debug: run with --release")]
fn nothing_is_added_without_an_extra_effect() {
    // The calibration conditions themselves, recorded again (another seed: other
    // noise, other ripple phase): nothing differs from what the model was fitted on.
    // (`validate-varying` is not such a recording: its winding follows the coolant
    // ramp, and with the flux bend calibrated the winding resistance shows; see
    // `the_winding_resistance_is_what_validate_varying_adds`.)
    let base = model();
    let rec = sim("grid-70", "seed = 43");
    let d = diagnose(base, &rec, "grid-70");
    assert!(
        d.effect.is_none(),
        "invented {:?}",
        d.effect.as_ref().map(|e| &e.name)
    );
    // Nothing added; only each table's sigma may be raised to its held-out error.
    let mut unchanged = d.model.clone();
    for (t, u) in unchanged.tables.iter_mut().zip(&d.sigma_updates) {
        assert_eq!(u.written_v, u.calibrated_v.max(u.held_out_v), "{u:?}");
        assert_eq!(t.sigma_v, u.written_v);
        t.sigma_v = u.calibrated_v;
    }
    assert_eq!(&unchanged, base);
    for c in d.candidates.iter().take(5) {
        println!(
            "grid-70 seed 43: {} {:.1} % — {}",
            c.name,
            100.0 * c.share,
            c.verdict
        );
    }
}

/// `validate-varying` heats the magnet 30 → 90 °C while its coolant ramps 30 → 70 °C,
/// so the winding is at neither table's calibration temperature most of the time:
/// the stator resistance following the winding is an effect the model lacks (the
/// plant has it, `effects.ra_winding = 1`), and it is the one added, at a physically
/// possible size.
#[test]
#[cfg_attr(debug_assertions, ignore = "slow in debug: run with --release")]
fn the_winding_resistance_is_what_validate_varying_adds() {
    let rec = sim("validate-varying", "");
    let d = diagnose(model(), &rec, "validate-varying");
    let e = d.effect.as_ref().expect("the winding resistance");
    assert_eq!(e.name, "ra_winding");
    assert_eq!(e.plausibility.plausible, Some(true), "{:?}", e.plausibility);
    for c in d.candidates.iter().take(3) {
        println!(
            "validate-varying: {} {:.1} % — {}",
            c.name,
            100.0 * c.share,
            c.verdict
        );
    }
}

fn run(args: &[&str]) -> (bool, String, String) {
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_pmtemp"))
        .args(args)
        .output()
        .unwrap();
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
#[cfg_attr(debug_assertions, ignore = "slow in debug: run with --release")]
fn the_command_adds_effects_until_none_is_left() {
    let dir = tempfile::tempdir().unwrap();
    let p = |n: &str| -> PathBuf { dir.path().join(n) };
    let s = |p: &PathBuf| p.display().to_string();
    model().save(&p("tables.pmtt")).unwrap();
    pmtemp_recording::write(&p("vdc.pmrec"), &sim("validate-vdc", "")).unwrap();
    pmtemp_recording::write(&p("vdc-43.pmrec"), &sim("validate-vdc", "seed = 43")).unwrap();
    let (ok, stdout, stderr) = run(&[
        "diagnose",
        "--tables",
        &s(&p("tables.pmtt")),
        "--data",
        &s(&p("vdc.pmrec")),
        "--holdout",
        &s(&p("vdc-43.pmrec")),
        "--out",
        &s(&p("tables2.pmtt")),
        "--report",
        &s(&p("report")),
        "--set",
        "filter_time_constant_s=0.3",
        "--json",
    ]);
    assert!(ok, "{stderr}");
    let j: serde_json::Value = serde_json::from_str(&stdout).unwrap();
    assert_eq!(j["effect"]["name"], "dead_time_vdc", "{stdout}");
    assert_eq!(j["effect"]["channels"], serde_json::json!(["vdc_v"]));
    let c = j["effect"]["coefficients"]["vdc_v*dvq_dead_time"]
        .as_f64()
        .unwrap();
    assert!(c > 0.0, "{c}");
    let (b, a) = (&j["before"], &j["after"]);
    assert!(a["max_abs_c"].as_f64().unwrap() * 3.0 <= b["max_abs_c"].as_f64().unwrap());
    assert!(a["rms_c"].as_f64().unwrap() < b["rms_c"].as_f64().unwrap());
    // Each table's sigma is at least its held-out ΔVq error on these recordings.
    for u in j["sigma_v"].as_array().unwrap() {
        let (c, w) = (
            u["calibrated_v"].as_f64().unwrap(),
            u["written_v"].as_f64().unwrap(),
        );
        assert!(w >= c, "{u}");
        if let Some(h) = u["held_out_v"].as_f64() {
            assert_eq!(w, c.max(h), "{u}");
        }
    }
    let h = &j["holdout"][0];
    let (hb, ha) = (
        h["before"]["max_abs_c"].as_f64().unwrap(),
        h["after"]["max_abs_c"].as_f64().unwrap(),
    );
    assert!(ha * 3.0 <= hb && ha <= 3.0, "holdout max {hb} → {ha}");
    // The table file carries the extension (format 4, the current one): calibration's
    // flux bend, then the diagnosed effect.
    let extended = CalibratedModel::load(&p("tables2.pmtt")).unwrap();
    assert_eq!(
        extended.extension.effects(),
        vec!["flux_curvature", "dead_time_vdc"]
    );
    let bytes = std::fs::read(p("tables2.pmtt")).unwrap();
    assert_eq!(u32::from_le_bytes(bytes[8..12].try_into().unwrap()), 4);
    let md = std::fs::read_to_string(p("report").join("diagnosis.md")).unwrap();
    assert!(md.contains("dead_time_vdc") && md.contains("residual_vs_vdc_v.svg"));
    assert!(p("report").join("residual_vs_vdc_v.svg").exists());

    // `pmtemp estimate` runs the same estimator with the extension.
    let (ok, stdout, stderr) = run(&[
        "estimate",
        "--tables",
        &s(&p("tables2.pmtt")),
        "--data",
        &s(&p("vdc-43.pmrec")),
        "--out",
        &s(&p("est.csv")),
        "--set",
        "filter_time_constant_s=0.3",
        "--json",
    ]);
    assert!(ok, "{stderr}");
    let e: serde_json::Value = serde_json::from_str(&stdout).unwrap();
    let max = e["stats"]["all"]["max_abs_c"].as_f64().unwrap();
    assert!(
        (max - ha).abs() < 1e-6,
        "estimate {max} vs diagnose holdout {ha}"
    );

    // Diagnosing the extended model again: what the DC link's error hid, the winding
    // resistance (validate-vdc is validate-varying, whose winding follows the coolant
    // ramp; see `the_winding_resistance_is_what_validate_varying_adds`), then nothing.
    let rediagnose = |from: &str, to: &str| {
        let (ok, stdout, stderr) = run(&[
            "diagnose",
            "--tables",
            &s(&p(from)),
            "--data",
            &s(&p("vdc.pmrec")),
            "--out",
            &s(&p(to)),
            "--set",
            "filter_time_constant_s=0.3",
            "--json",
            "--quiet",
        ]);
        assert!(ok, "{stderr}");
        serde_json::from_str::<serde_json::Value>(&stdout).unwrap()
    };
    let j = rediagnose("tables2.pmtt", "tables3.pmtt");
    assert_eq!(j["effect"]["name"], "ra_winding", "{}", j["effect"]);
    assert_eq!(j["effect"]["plausible"], true, "{}", j["effect"]);
    let extended = CalibratedModel::load(&p("tables3.pmtt")).unwrap();
    assert_eq!(
        extended.extension.effects(),
        vec!["flux_curvature", "dead_time_vdc", "ra_winding"]
    );
    let j = rediagnose("tables3.pmtt", "tables4.pmtt");
    assert!(j["effect"].is_null(), "{}", j["effect"]);
    assert_eq!(j["before"], j["after"]);
    // What is written differs from the input at most in the tables' sigma, which the
    // residual on these recordings may raise once more (it never lowers it).
    let mut again = CalibratedModel::load(&p("tables4.pmtt")).unwrap();
    for (t, before) in again.tables.iter_mut().zip(&extended.tables) {
        assert!(t.sigma_v >= before.sigma_v);
        t.sigma_v = before.sigma_v;
    }
    again.created = extended.created.clone();
    assert_eq!(again, extended);
}

/// A 2 kHz recording with 0.5 s holds (and 0.4 s) is diagnosed on the same
/// steady segments calibration would take from it; it used to be refused ("only 0
/// usable steady segments") because diagnosis demanded the estimator's hold-off on top
/// of calibration's settling time.
#[test]
#[cfg_attr(debug_assertions, ignore = "slow in debug: run with --release")]
fn short_holds_at_2_khz_are_diagnosed_on_calibrations_segments() {
    let text = std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("assets/default-motor.toml"),
    )
    .unwrap();
    let motor: calibration::options::MotorFile = toml::from_str(&text).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let p = |n: &str| -> PathBuf { dir.path().join(n) };
    let s = |p: &PathBuf| p.display().to_string();
    for (scenario, hold_s) in [("steps-2k", 0.5), ("steps-2k-400ms", 0.4)] {
        let rec = sim(scenario, "");
        let diag = detect(&rec, model());
        let cal = pmtemp_tables::calibration::segments::detect_segments(
            &rec,
            motor.calibration.steady,
            motor.pole_pairs,
        );
        assert_eq!(diag.segments, cal.segments, "{scenario}: one rule");
        let steps = Scenario::builtin(scenario).unwrap().expand_steps().len();
        println!(
            "{scenario}: {} steady segments of {steps} steps ({hold_s} s holds)",
            diag.segments.len()
        );
        assert!(
            diag.segments.len() * 10 >= steps * 9,
            "{scenario}: {} segments of {steps} holds",
            diag.segments.len()
        );
        // The real command accepts it (it may or may not find an effect).
        pmtemp_recording::write(&p("rec.pmrec"), &rec).unwrap();
        let (ok, stdout, stderr) = run(&[
            "diagnose",
            "--tables",
            "builtin",
            "--data",
            &s(&p("rec.pmrec")),
            "--out",
            &s(&p("out.pmtt")),
            "--json",
            "--quiet",
        ]);
        assert!(ok, "{scenario}: {stderr}");
        let j: serde_json::Value = serde_json::from_str(&stdout).unwrap();
        let used = j["segments"]["used"].as_u64().unwrap();
        println!("{scenario}: pmtemp diagnose used {used} segments");
        assert!(used >= 20, "{scenario}: {stdout}");
    }
}

/// Calibration's `sigma_v` is cross-validated between its own points and
/// knows nothing of conditions the bench did not have (the drive cycle's heatsink runs
/// 22 K warmer than the calibration's). Diagnosing one drive-cycle recording raises
/// each table's sigma to the residual left there; on another recording of the cycle
/// (other noise) the truth then lies within ±2σ far more often.
#[test]
#[cfg_attr(debug_assertions, ignore = "slow in debug: run with --release")]
fn held_out_sigma_makes_the_uncertainty_honest() {
    let dir = tempfile::tempdir().unwrap();
    let p = |n: &str| dir.path().join(n).display().to_string();
    for (file, seed) in [("dc.pmrec", "71"), ("dc-43.pmrec", "43")] {
        let (ok, _, stderr) = run(&[
            "simulate",
            "--scenario",
            "drive-cycle-2k",
            "--set",
            &format!("seed={seed}"),
            "--out",
            &p(file),
        ]);
        assert!(ok, "{stderr}");
    }
    let (ok, stdout, stderr) = run(&[
        "diagnose",
        "--tables",
        "builtin",
        "--data",
        &p("dc.pmrec"),
        "--out",
        &p("diagnosed.pmtt"),
        "--json",
        "--quiet",
    ]);
    assert!(ok, "{stderr}");
    let j: serde_json::Value = serde_json::from_str(&stdout).unwrap();
    let raised = j["sigma_v"]
        .as_array()
        .unwrap()
        .iter()
        .any(|u| u["written_v"].as_f64() > u["calibrated_v"].as_f64());
    assert!(raised, "{}", j["sigma_v"]);
    let score = |tables: &str| {
        let (ok, stdout, stderr) = run(&[
            "estimate",
            "--tables",
            tables,
            "--data",
            &p("dc-43.pmrec"),
            "--out",
            &p("est.csv"),
            "--json",
        ]);
        assert!(ok, "{stderr}");
        let e: serde_json::Value = serde_json::from_str(&stdout).unwrap();
        let c = &e["continuous"];
        (
            c["uncertainty"]["within_2_sigma"].as_f64().unwrap(),
            c["valid_error"]["rms_c"].as_f64().unwrap(),
        )
    };
    let (inside0, rms0) = score("builtin");
    let (inside1, rms1) = score(&p("diagnosed.pmtt"));
    println!(
        "drive cycle, other noise: within ±2σ {:.1} % → {:.1} %, RMS {rms0:.2} → {rms1:.2} °C",
        100.0 * inside0,
        100.0 * inside1
    );
    assert!(inside0 < 0.5, "{inside0}");
    assert!(inside1 >= 0.9, "{inside1}");
    assert!(rms1 * 2.0 < rms0, "{rms0} → {rms1}");
}
