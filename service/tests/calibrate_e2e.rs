//! End to end on the software bench: simulate the paper's calibration recordings with
//! the default motor, calibrate, and estimate held-out recordings (speeds 1200 to
//! 3600 min⁻¹ including 3000 min⁻¹, which was not calibrated; mixed id and iq; magnet
//! heating from 30 to past 90 °C) with the daemon's estimator, sample by sample.
//!
//! Target: max |error| ≤ 3 °C and RMS ≤ 1 °C over valid steady samples, with
//! coverage ≥ 90 %.
//!
//! The validation scenarios compress the thermal run 30-fold (the magnet heats at up to
//! 1.5 K/s instead of a few K per minute), so the output filter's lag τ·dT/dt is 30
//! times what a real drive would see; with the default τ = 1 s that lag alone is
//! 1-2 °C. The run therefore uses τ = 0.3 s, which still attenuates the 6·fe dead-time
//! ripple at the minimum speed some 350-fold; the numbers with the default τ are
//! printed for comparison.
//!
//! Release only (about 20 s there, minutes in debug):
//! `cargo test -p pmtemp-service --release --test calibrate_e2e -- --nocapture`.

use std::path::Path;

use pmtemp_service::workflow::estimate_run as estimate;
use pmtemp_service::workflow::setup::EstimatorSetup;
use pmtemp_sim::Scenario;
use pmtemp_tables::EstimatorConfig;
use pmtemp_tables::calibration::{self, NoProgress, Variant};
use pmtemp_tables::recording::Recording;

fn motor() -> calibration::options::MotorFile {
    let text = std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("assets/default-motor.toml"),
    )
    .unwrap();
    toml::from_str(&text).unwrap()
}

#[test]
#[cfg_attr(debug_assertions, ignore = "slow in debug: run with --release")]
fn simulate_calibrate_estimate_meets_the_target() {
    let names = Scenario::CALIBRATION_BENCH;
    let recs: Vec<Recording> = names
        .iter()
        .map(|n| pmtemp_sim::simulate(&Scenario::builtin(n).unwrap()).unwrap())
        .collect();
    let inputs: Vec<(&str, &Recording)> = names.iter().copied().zip(recs.iter()).collect();
    let cal = calibration::calibrate_recordings(&motor(), &inputs, &mut NoProgress).unwrap();
    drop(recs);
    println!("stage 1 flux curvature: {:?}", cal.flux.curvature);
    println!("magnet heating rate: {:?}", cal.model.heating_rate);

    // `validate-wide` adds 1200, 2400 and 3600 min⁻¹ to the speeds of the other two.
    let validations: Vec<(&str, Recording)> =
        ["validate-constant", "validate-varying", "validate-wide"]
            .into_iter()
            .map(|n| {
                (
                    n,
                    pmtemp_sim::simulate(&Scenario::builtin(n).unwrap()).unwrap(),
                )
            })
            .collect();
    let setup = |tau: f64| EstimatorSetup {
        config: EstimatorConfig {
            filter_time_constant_s: tau,
            ..EstimatorConfig::default()
        },
        aux_channels: Vec::new(),
        source: format!("defaults with filter_time_constant_s = {tau}"),
    };
    let boundary = cal.fitted_sets.region_boundary_a;
    println!("| recording | variant | τ s | speed | coverage | RMS °C | max °C | mean °C |");
    println!("|---|---|---|---|---|---|---|---|");
    let mut speeds_seen = std::collections::BTreeSet::new();
    for (name, rec) in &validations {
        for variant in Variant::ALL {
            let model = cal.variant(variant).unwrap();
            for tau in [1.0, 0.3] {
                let run = estimate::run_over(&model, &setup(tau), rec, Path::new(name), boundary)
                    .unwrap();
                let stats = run.stats.unwrap();
                for g in std::iter::once(&stats.all).chain(&stats.per_speed) {
                    println!(
                        "| {name} | {} | {tau} | {} | {:.1} % | {:.2} | {:.2} | {:+.2} |",
                        variant.name(),
                        g.label,
                        100.0 * g.coverage,
                        g.rms_c,
                        g.max_abs_c,
                        g.mean_c
                    );
                }
                if variant == Variant::TwoTables && tau == 0.3 {
                    let a = &stats.all;
                    assert!(a.max_abs_c <= 3.0, "{name}: max {:.2} °C", a.max_abs_c);
                    assert!(a.rms_c <= 1.0, "{name}: RMS {:.2} °C", a.rms_c);
                    assert!(a.coverage >= 0.9, "{name}: coverage {:.3}", a.coverage);
                    speeds_seen.extend(stats.per_speed.iter().map(|g| g.label.clone()));
                }
                if variant == Variant::Design {
                    // The paper's point: design parameters with ΔVq = 0 cannot estimate.
                    assert!(
                        stats.all.rms_c > 10.0,
                        "{name}: design RMS {:.2}",
                        stats.all.rms_c
                    );
                }
            }
        }
    }
    for s in ["1200 rpm", "1800 rpm", "2400 rpm", "3000 rpm", "3600 rpm"] {
        assert!(
            speeds_seen.contains(s),
            "{s} not validated: {speeds_seen:?}"
        );
    }
}

/// Stage 1 keeps the flux's second order in temperature only where the back-EMF data
/// show one: the default plant's β2 = −1e-6 /K² and the second motor's −1.5e-6 /K² are
/// found from the data, and the same plant without the bend gets no term.
#[test]
#[cfg_attr(debug_assertions, ignore = "slow in debug: run with --release")]
fn stage_1_keeps_a_flux_bend_only_where_the_data_show_one() {
    let calibrate = |prefix: &str, motor: &calibration::options::MotorFile, bend: f64| {
        let names = Scenario::CALIBRATION_BENCH.map(|n| format!("{prefix}{n}"));
        let recs: Vec<Recording> = names
            .iter()
            .map(|n| {
                let mut s = Scenario::builtin(n).unwrap();
                s.effects.flux_second_order = bend;
                pmtemp_sim::simulate(&s).unwrap()
            })
            .collect();
        let inputs: Vec<(&str, &Recording)> =
            names.iter().map(String::as_str).zip(recs.iter()).collect();
        calibration::calibrate_recordings(motor, &inputs, &mut NoProgress).unwrap()
    };
    let second_motor: calibration::options::MotorFile = toml::from_str(
        &std::fs::read_to_string(
            Path::new(env!("CARGO_MANIFEST_DIR")).join("../sim/motors/second-motor.toml"),
        )
        .unwrap(),
    )
    .unwrap();
    for (prefix, motor, beta2_per_k2) in [
        ("", motor(), -1.0e-6),
        ("second-motor-", second_motor.clone(), -1.5e-6),
    ] {
        let cal = calibrate(prefix, &motor, 1.0);
        let bend = cal.flux.curvature.expect("the plant's flux is curved");
        println!("{prefix}backemf: {bend:?}");
        assert!(
            (bend.beta2_per_k2 / beta2_per_k2 - 1.0).abs() < 0.2,
            "{prefix}: β2 {:.3e} /K², plant {beta2_per_k2:e}",
            bend.beta2_per_k2
        );
        assert_eq!(
            cal.model.extension.effects(),
            vec![calibration::stages::FLUX_CURVATURE_EFFECT]
        );
        let cal = calibrate(prefix, &motor, 0.0);
        assert_eq!(cal.flux.curvature, None, "{prefix}: a straight flux");
        assert!(cal.model.extension.is_empty());
    }
}
