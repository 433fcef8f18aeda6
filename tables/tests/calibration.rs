//! Calibration on analytic data: recordings generated from eq. (1) with known
//! parameters and the inverter model of eq. (7)(8) must be calibrated back, bounds must
//! hold and be reported, tables must reproduce eq. (10), and every bad input must stop
//! with a message that says what is missing.

use pmtemp_tables::calibration::lsq::BoundState;
use pmtemp_tables::calibration::options::{
    BoundedValue, Bounds, CalibrationOptions, DesignParameters, MotorFile, Representation,
};
use pmtemp_tables::calibration::points::{PointClass, SteadyPoint};
use pmtemp_tables::calibration::stages::{self, Fixed, Stage, StageError};
use pmtemp_tables::calibration::{self, CalibrationError, NoProgress, Variant, evaluate, segments};
use pmtemp_tables::recording::{AuxChannel, Recording};
use pmtemp_tables::{CurrentRegion, Estimator, EstimatorConfig, InverterModel, MotorParameters};

const TRUTH: MotorParameters = MotorParameters {
    pole_pairs: 4,
    t0_c: 20.0,
    flux_wb: 0.0686,
    beta_per_k: -1.04e-3,
    ld_h: 0.127e-3,
    lq_h: 0.31e-3,
    ra_ohm: 8.3e-3,
};

const INVERTER: InverterModel = InverterModel {
    v_sat_v: 4.5,
    i_knee_a: 5.0,
    r_device_ohm: 2.0e-3,
};

fn rad_s(rpm: f64) -> f64 {
    rpm * 4.0 * std::f64::consts::TAU / 60.0
}

/// One held operating point: speed, currents, magnet temperature at start and end.
#[derive(Clone, Copy)]
struct Hold {
    rpm: f64,
    id_a: f64,
    iq_a: f64,
    t_start_c: f64,
    t_end_c: f64,
    hold_s: f64,
}

fn hold(rpm: f64, id_a: f64, iq_a: f64, t_c: f64) -> Hold {
    Hold {
        rpm,
        id_a,
        iq_a,
        t_start_c: t_c,
        t_end_c: t_c,
        hold_s: 0.4,
    }
}

/// A recording of eq. (1) with the truth parameters and inverter model: references
/// step, currents follow with a 2 ms lag, the voltage carries Lq di/dt while they move.
fn record(holds: &[Hold], rate_hz: f64) -> Recording {
    let dt = 1.0 / rate_hz;
    let tau = 2e-3;
    let mut r = Recording::default();
    let (mut id_ref, mut iq_ref, mut t_mag) = (Vec::new(), Vec::new(), Vec::new());
    let (mut id, mut iq) = (holds[0].id_a, holds[0].iq_a);
    let mut t = 0.0;
    for h in holds {
        let n = (h.hold_s * rate_hz).round() as usize;
        let w = rad_s(h.rpm);
        for k in 0..n {
            let a = dt / tau;
            let did = (h.id_a - id) * a.min(1.0);
            let diq = (h.iq_a - iq) * a.min(1.0);
            id += did;
            iq += diq;
            let temp = h.t_start_c + (h.t_end_c - h.t_start_c) * k as f64 / n as f64;
            let (dvd, dvq) = INVERTER.dvdq_v(id, iq);
            r.t_s.push(t);
            r.id_a.push(id);
            r.iq_a.push(iq);
            r.vd_ref_v
                .push(TRUTH.vd_steady_v(w, id, iq, dvd) + TRUTH.ld_h * did / dt);
            r.vq_ref_v
                .push(TRUTH.vq_steady_v(w, id, iq, temp, dvq) + TRUTH.lq_h * diq / dt);
            r.omega_e_rad_s.push(w);
            id_ref.push(h.id_a);
            iq_ref.push(h.iq_a);
            t_mag.push(temp);
            t += dt;
        }
    }
    r.id_ref_a = Some(id_ref);
    r.iq_ref_a = Some(iq_ref);
    r.t_magnet_c = Some(t_mag);
    r
}

const SPEEDS: [f64; 3] = [1200.0, 2400.0, 3600.0];

fn backemf() -> Recording {
    let mut holds = Vec::new();
    for k in 0..24 {
        let t = 20.0 + 70.0 * k as f64 / 23.0;
        holds.push(hold(SPEEDS[k % 3], 0.0, 0.0, t));
    }
    record(&holds, 1000.0)
}

fn staircase(t_c: f64) -> Recording {
    let levels = [10.0, 20.0, 30.0, 45.0, 75.0, 100.0, 150.0, 200.0];
    let mut holds = Vec::new();
    for &s in &SPEEDS {
        for &l in &levels {
            holds.push(hold(s, -l, 0.0, t_c));
        }
        for &l in &levels {
            holds.push(hold(s, 0.0, l, t_c));
        }
        for &l in &levels {
            holds.push(hold(s, 0.0, -l, t_c));
        }
    }
    record(&holds, 1000.0)
}

fn grid(t_c: f64) -> Recording {
    let mut holds = Vec::new();
    for &s in &SPEEDS {
        for id in [0.0, -50.0, -100.0, -150.0] {
            for iq in [-150.0, -75.0, -25.0, 0.0, 25.0, 75.0, 150.0] {
                holds.push(Hold {
                    hold_s: 0.3,
                    ..hold(s, id, iq, t_c)
                });
            }
        }
    }
    record(&holds, 1000.0)
}

fn motor() -> MotorFile {
    let b = |value: f64, min: f64, max: f64| BoundedValue { value, min, max };
    MotorFile {
        motor_id: "analytic".into(),
        pole_pairs: 4,
        t0_c: 20.0,
        design: DesignParameters {
            flux_wb: b(0.068, 0.06, 0.075),
            beta_per_k: b(-1.0e-3, -1.5e-3, -0.5e-3),
            ld_h: b(0.13e-3, 0.05e-3, 0.2e-3),
            lq_h: 0.3e-3,
            ra_ohm: b(8e-3, 1e-3, 30e-3),
            dvq_v: Bounds {
                min: -10.0,
                max: 10.0,
            },
        },
        calibration: CalibrationOptions::default(),
    }
}

fn calibration_set() -> Vec<(&'static str, Recording)> {
    vec![
        ("backemf", backemf()),
        ("staircase-30", staircase(30.0)),
        ("staircase-70", staircase(70.0)),
        ("grid-30", grid(30.0)),
        ("grid-70", grid(70.0)),
    ]
}

/// The error of a calibration that must fail (without printing the whole result).
fn fails(motor: &MotorFile, set: &[(&str, Recording)]) -> CalibrationError {
    match run(motor, set) {
        Ok(_) => panic!("calibration should have failed"),
        Err(e) => e,
    }
}

fn run(
    motor: &MotorFile,
    set: &[(&str, Recording)],
) -> Result<calibration::Calibration, CalibrationError> {
    let refs: Vec<(&str, &Recording)> = set.iter().map(|(n, r)| (*n, r)).collect();
    calibration::calibrate_recordings(motor, &refs, &mut NoProgress)
}

#[test]
fn analytic_recordings_calibrate_back_and_estimate_exactly() {
    let set = calibration_set();
    let cal = run(&motor(), &set).unwrap();
    assert!(
        (cal.flux.flux_wb / TRUTH.flux_wb - 1.0).abs() < 1e-6,
        "{:?}",
        cal.flux
    );
    assert!(
        (cal.flux.beta_per_k / TRUTH.beta_per_k - 1.0).abs() < 1e-5,
        "{:?}",
        cal.flux
    );
    // With iq = 0 the inverter error has no q component: stage 2 sees Ld alone.
    for f in cal.linear.iter().filter(|f| f.stage == Stage::Inductance) {
        assert!((f.coefficient / TRUTH.ld_h - 1.0).abs() < 1e-4, "{f:?}");
        assert!(f.dvq_v.abs() < 1e-4, "{f:?}");
        assert!(!f.on_bound());
    }
    // Stage 3 lumps the device slope into Ra and the saturating part into ΔVq.
    for f in cal
        .linear
        .iter()
        .filter(|f| f.stage == Stage::Resistance && f.region == CurrentRegion::Large)
    {
        let sign = if f.class == PointClass::ZeroIdPositiveIq {
            1.0
        } else {
            -1.0
        };
        assert!(f.dvq_v * sign > 5.0, "{f:?}");
    }
    for t in &cal.tables {
        assert_eq!(t.chosen, Representation::ModelResidual, "{t:?}");
        let fit = t.inverter_fit.as_ref().unwrap();
        assert!(
            (fit.model_v_sat_v - INVERTER.v_sat_v).abs() < 0.01,
            "{fit:?}"
        );
        assert!(
            (fit.model_i_knee_a - INVERTER.i_knee_a).abs() < 0.05,
            "{fit:?}"
        );
        let s = t.score_model_residual.unwrap();
        assert!(s.rms_k < 0.05 && s.max_abs_k < 0.3, "{s:?}");
        assert!(
            s.rms_k < t.score_table.rms_k,
            "the model must beat the plain table here"
        );
    }
    // Validation off the calibration grid, magnet heating 30 -> 90 °C, at the
    // calibrated speeds and one that was not.
    let mut holds = Vec::new();
    let currents = [
        (-30.0, 60.0),
        (-120.0, 110.0),
        (-80.0, -60.0),
        (0.0, 90.0),
        (-60.0, 20.0),
    ];
    let mut k = 0;
    for &rpm in &[1200.0, 1800.0, 3000.0, 3600.0] {
        for &(id, iq) in &currents {
            let t0 = 30.0 + 60.0 * k as f64 / 20.0;
            holds.push(Hold {
                hold_s: 2.0,
                t_end_c: t0 + 3.0,
                ..hold(rpm, id, iq, t0)
            });
            k += 1;
        }
    }
    let validation = record(&holds, 2000.0);
    let model = cal.variant(Variant::TwoTables).unwrap();
    let config = EstimatorConfig {
        filter_time_constant_s: 0.05,
        settle_time_s: 0.2,
        ..EstimatorConfig::default()
    };
    let mut est = Estimator::new(model, config).unwrap();
    let e = evaluate::run_estimator(&mut est, &validation, &[None; 4]);
    let segs = segments::detect_segments(
        &validation,
        segments::SteadyOptions {
            settle_s: 0.3,
            ..Default::default()
        },
        4,
    );
    let stats = evaluate::error_stats(&validation, &e, &segs, 4, 50.0).unwrap();
    assert!(stats.all.coverage > 0.9, "{stats:?}");
    assert!(stats.all.max_abs_c < 0.5, "{stats:?}");
    assert_eq!(stats.per_speed.len(), 4);
    // The design variant with ΔVq = 0 is far off, as in the paper's Fig. 2.
    let mut design = Estimator::new(
        cal.variant(Variant::Design).unwrap(),
        EstimatorConfig::default(),
    )
    .unwrap();
    let e = evaluate::run_estimator(&mut design, &validation, &[None; 4]);
    let bad = evaluate::error_stats(&validation, &e, &segs, 4, 50.0).unwrap();
    assert!(bad.all.rms_c > 10.0, "{bad:?}");
}

fn point(
    class: PointClass,
    region: CurrentRegion,
    rpm: f64,
    id: f64,
    iq: f64,
    t: f64,
    vq: f64,
) -> SteadyPoint {
    SteadyPoint {
        recording: 0,
        segment: 0,
        t_start_s: 0.0,
        t_end_s: 1.0,
        rows: 100,
        omega_e_rad_s: rad_s(rpm),
        id_a: id,
        iq_a: iq,
        vd_ref_v: 0.0,
        vq_ref_v: vq,
        t_magnet_c: t,
        t_magnet_spread_k: 0.0,
        vdc_v: None,
        t_winding_c: None,
        class,
        region,
        table: None,
    }
}

fn fixed() -> Fixed {
    Fixed {
        t0_c: TRUTH.t0_c,
        flux_wb: TRUTH.flux_wb,
        beta_per_k: TRUTH.beta_per_k,
        ld_h: TRUTH.ld_h,
        ra_ohm: TRUTH.ra_ohm,
    }
}

fn wide(value: f64) -> BoundedValue {
    BoundedValue {
        value,
        min: value * 0.1,
        max: value * 10.0,
    }
}

const DVQ: Bounds = Bounds {
    min: -10.0,
    max: 10.0,
};

#[test]
fn stage_fits_recover_known_parameters_and_constant_error() {
    let mut stage2 = Vec::new();
    let mut stage3 = Vec::new();
    for &rpm in &SPEEDS {
        for k in 0..6 {
            let t = 25.0 + 10.0 * k as f64;
            let i = 60.0 + 25.0 * k as f64;
            stage2.push(point(
                PointClass::NegativeIdZeroIq,
                CurrentRegion::Large,
                rpm,
                -i,
                0.0,
                t,
                TRUTH.vq_steady_v(rad_s(rpm), -i, 0.0, t, 0.37),
            ));
            stage3.push(point(
                PointClass::ZeroIdPositiveIq,
                CurrentRegion::Large,
                rpm,
                0.0,
                i,
                t,
                TRUTH.vq_steady_v(rad_s(rpm), 0.0, i, t, 6.1),
            ));
        }
    }
    let refs: Vec<&SteadyPoint> = stage2.iter().collect();
    let f = stages::fit_linear(
        Stage::Inductance,
        PointClass::NegativeIdZeroIq,
        CurrentRegion::Large,
        &refs,
        fixed(),
        wide(TRUTH.ld_h),
        DVQ,
    )
    .unwrap();
    assert!((f.coefficient / TRUTH.ld_h - 1.0).abs() < 1e-9, "{f:?}");
    assert!(
        (f.dvq_v - 0.37).abs() < 1e-9 && f.rms_k < 1e-6 && !f.on_bound(),
        "{f:?}"
    );
    let refs: Vec<&SteadyPoint> = stage3.iter().collect();
    let f = stages::fit_linear(
        Stage::Resistance,
        PointClass::ZeroIdPositiveIq,
        CurrentRegion::Large,
        &refs,
        fixed(),
        wide(TRUTH.ra_ohm),
        DVQ,
    )
    .unwrap();
    assert!((f.coefficient / TRUTH.ra_ohm - 1.0).abs() < 1e-7, "{f:?}");
    assert!((f.dvq_v - 6.1).abs() < 1e-7, "{f:?}");

    let flux: Vec<SteadyPoint> = (0..12)
        .map(|k| {
            let t = 20.0 + 6.0 * k as f64;
            let rpm = SPEEDS[k % 3];
            point(
                PointClass::ZeroCurrent,
                CurrentRegion::Small,
                rpm,
                0.0,
                0.0,
                t,
                rad_s(rpm) * TRUTH.flux_at_wb(t),
            )
        })
        .collect();
    let refs: Vec<&SteadyPoint> = flux.iter().collect();
    let f = stages::fit_flux(
        &refs,
        20.0,
        wide(0.068),
        BoundedValue {
            value: -1e-3,
            min: -2e-3,
            max: -1e-4,
        },
    )
    .unwrap();
    assert!(
        (f.flux_wb / TRUTH.flux_wb - 1.0).abs() < 1e-9
            && (f.beta_per_k / TRUTH.beta_per_k - 1.0).abs() < 1e-7,
        "{f:?}"
    );
    assert_eq!(
        (f.flux_state, f.beta_state),
        (BoundState::Free, BoundState::Free)
    );
}

#[test]
fn bounds_are_respected_and_reported() {
    let pts: Vec<SteadyPoint> = SPEEDS
        .iter()
        .flat_map(|&rpm| {
            (0..5).map(move |k| {
                let i = 60.0 + 30.0 * k as f64;
                point(
                    PointClass::ZeroIdNegativeIq,
                    CurrentRegion::Large,
                    rpm,
                    0.0,
                    -i,
                    40.0,
                    TRUTH.vq_steady_v(rad_s(rpm), 0.0, -i, 40.0, -6.0),
                )
            })
        })
        .collect();
    let refs: Vec<&SteadyPoint> = pts.iter().collect();
    // The truth (8.3 mΩ) lies above the allowed range: the fit must stop at 6 mΩ.
    let ra = BoundedValue {
        value: 5e-3,
        min: 4e-3,
        max: 6e-3,
    };
    let f = stages::fit_linear(
        Stage::Resistance,
        PointClass::ZeroIdNegativeIq,
        CurrentRegion::Large,
        &refs,
        fixed(),
        ra,
        DVQ,
    )
    .unwrap();
    assert_eq!(f.coefficient, 6e-3);
    assert_eq!(f.coefficient_state, BoundState::AtUpper);
    assert!(f.on_bound());
    // ΔVq bound too tight as well: both on bounds, both inside them.
    let f = stages::fit_linear(
        Stage::Resistance,
        PointClass::ZeroIdNegativeIq,
        CurrentRegion::Large,
        &refs,
        fixed(),
        ra,
        Bounds {
            min: -2.0,
            max: 2.0,
        },
    )
    .unwrap();
    assert_eq!(f.dvq_state, BoundState::AtLower);
    assert_eq!(f.dvq_v, -2.0);
    // β bound in stage 1.
    let flux: Vec<SteadyPoint> = (0..8)
        .map(|k| {
            let t = 20.0 + 10.0 * k as f64;
            point(
                PointClass::ZeroCurrent,
                CurrentRegion::Small,
                1800.0,
                0.0,
                0.0,
                t,
                rad_s(1800.0) * TRUTH.flux_at_wb(t),
            )
        })
        .collect();
    let refs: Vec<&SteadyPoint> = flux.iter().collect();
    let f = stages::fit_flux(
        &refs,
        20.0,
        wide(0.068),
        BoundedValue {
            value: -8e-4,
            min: -9e-4,
            max: -5e-4,
        },
    )
    .unwrap();
    assert_eq!(f.beta_state, BoundState::AtLower);
    assert_eq!(f.beta_per_k, -9e-4);
}

#[test]
fn tables_reproduce_eq10_points() {
    let set = calibration_set();
    let mut m = motor();
    m.calibration.inverter.representation = Representation::Table;
    // Nodes at every measured level and data fidelity only (the smoothness term is
    // there for the cells without data): the table must return eq. (10) at each point.
    m.calibration.grid.smoothing = vec![1e-7];
    m.calibration.grid.id_a = vec![
        -200.0, -150.0, -100.0, -75.0, -50.0, -45.0, -30.0, -20.0, -10.0, 0.0,
    ];
    m.calibration.grid.iq_a = vec![
        -200.0, -150.0, -100.0, -75.0, -45.0, -30.0, -25.0, -20.0, -10.0, 0.0, 10.0, 20.0, 25.0,
        30.0, 45.0, 75.0, 100.0, 150.0, 200.0,
    ];
    let cal = run(&m, &set).unwrap();
    // Every calibration point: the table's ΔVq is the one eq. (10) computes from it.
    let r = cal.reference;
    for (p, u) in cal.points.iter().zip(&cal.point_use) {
        let Some(k) = u.table else { continue };
        let table = &cal.model.tables[k];
        let want =
            r.dvq_for_temperature_v(p.vq_ref_v, p.omega_e_rad_s, p.id_a, p.iq_a, p.t_magnet_c);
        let got = table.lookup(p.omega_e_rad_s, p.id_a, p.iq_a).dvq_v;
        assert!(
            (got - want).abs() < 0.02,
            "({}, {}, {}): {got} vs {want}",
            p.omega_e_rad_s,
            p.id_a,
            p.iq_a
        );
    }
    for t in &cal.tables {
        assert_eq!(t.chosen, Representation::Table);
        assert!(t.table.inverter.is_zero());
        assert!(t.table.support.iter().any(|s| *s > 0));
        assert_eq!(
            t.extrapolated_nodes,
            t.table.extrapolated.iter().filter(|e| **e).count()
        );
        assert!(
            t.table
                .extrapolated
                .iter()
                .zip(&t.table.support)
                .all(|(e, s)| *e == (*s == 0))
        );
    }
}

#[test]
fn calibration_needs_a_thermocouple() {
    let mut set = calibration_set();
    set[2].1.t_magnet_c = None;
    let e = fails(&motor(), &set);
    assert!(
        matches!(&e, CalibrationError::NoThermocouple { recording } if recording == "staircase-70"),
        "{e}"
    );
    assert!(e.to_string().contains("t_magnet_c"), "{e}");
}

#[test]
fn a_missing_sign_condition_names_what_to_record() {
    let set: Vec<(&str, Recording)> = calibration_set()
        .into_iter()
        .filter(|(n, _)| !n.starts_with("staircase") && !n.starts_with("grid"))
        .collect();
    let e = fails(&motor(), &set);
    let text = e.to_string();
    assert!(
        matches!(
            e,
            CalibrationError::Stage(StageError::NoPoints {
                stage: Stage::Inductance,
                ..
            })
        ),
        "{text}"
    );
    assert!(
        text.contains("id<0,iq=0") && text.contains("staircase"),
        "{text}"
    );
}

#[test]
fn stage_1_needs_a_temperature_range() {
    let mut set = calibration_set();
    set[0].1 = record(
        &[
            hold(1200.0, 0.0, 0.0, 40.0),
            hold(2400.0, 0.0, 0.0, 40.0),
            hold(3600.0, 0.0, 0.0, 40.5),
        ],
        1000.0,
    );
    // Without the grids' zero-current holds (at 30 and 70 °C), stage 1 sees 40 °C only.
    set.truncate(3);
    let e = fails(&motor(), &set);
    let text = e.to_string();
    assert!(
        matches!(
            e,
            CalibrationError::Stage(StageError::Unsolvable {
                stage: Stage::Flux,
                ..
            })
        ),
        "{text}"
    );
    assert!(text.contains("spans only"), "{text}");
}

#[test]
fn a_table_temperature_without_data_is_refused() {
    let mut m = motor();
    m.calibration.table_temperatures_c = vec![30.0, 110.0];
    let e = fails(&m, &calibration_set());
    let text = e.to_string();
    assert!(
        text.contains("110 °C table") && text.contains("table_temperatures_c"),
        "{text}"
    );
}

#[test]
fn no_steady_segment_says_so() {
    // Currents change every 50 ms: never steady for settle + min_steady.
    let holds: Vec<Hold> = (0..40)
        .map(|k| Hold {
            hold_s: 0.05,
            ..hold(1800.0, -(k as f64), k as f64, 30.0)
        })
        .collect();
    let set = vec![("ramps", record(&holds, 1000.0))];
    let e = fails(&motor(), &set);
    let text = e.to_string();
    assert!(
        matches!(e, CalibrationError::NoSteadySegments { .. }),
        "{text}"
    );
    assert!(text.contains("shorter than settle_s"), "{text}");
}

#[test]
fn invalid_motor_file_values_name_the_key() {
    let mut m = motor();
    m.design.beta_per_k = BoundedValue {
        value: -0.1,
        min: -0.2,
        max: -0.05,
    };
    assert!(
        m.validate()
            .unwrap_err()
            .key
            .starts_with("design.beta_per_k")
    );
    let mut m = motor();
    m.design.ld_h.min = 1.0;
    assert_eq!(m.validate().unwrap_err().key, "design.ld_h");
    let mut m = motor();
    m.calibration.table_temperatures_c = vec![70.0, 30.0];
    assert_eq!(
        m.validate().unwrap_err().key,
        "calibration.table_temperatures_c[1]"
    );
    let mut m = motor();
    m.calibration.steady.block_s = 0.0;
    assert_eq!(m.validate().unwrap_err().key, "calibration.steady.block_s");
    let mut m = motor();
    m.calibration.region_boundary_a = 1.0;
    assert_eq!(
        m.validate().unwrap_err().key,
        "calibration.region_boundary_a"
    );
    let mut m = motor();
    m.calibration.inverter.holdout_folds = 1;
    assert_eq!(
        m.validate().unwrap_err().key,
        "calibration.inverter.holdout_folds"
    );
    assert!(matches!(
        run(&m, &calibration_set()),
        Err(CalibrationError::Options(_))
    ));
}

#[test]
fn a_table_from_zero_current_segments_alone_is_refused() {
    // No staircase or grid near 70 °C: only the back-EMF run passes through 70 °C.
    let set: Vec<(&str, Recording)> = calibration_set()
        .into_iter()
        .filter(|(n, _)| !n.ends_with("-70"))
        .collect();
    let e = fails(&motor(), &set);
    let text = e.to_string();
    assert!(
        text.contains("70 °C table") && text.contains("with current") && text.contains("grid-70"),
        "{text}"
    );
}

/// Adds auxiliary channels that depend only on the magnet temperature: heatsink 40 °C
/// and 8 kHz below 50 °C, 55 °C and 10 kHz above.
fn with_conditions(mut r: Recording) -> Recording {
    let t_mag = r.t_magnet_c.clone().unwrap();
    let by_temperature = |name: &str, cold: f64, hot: f64| AuxChannel {
        name: name.into(),
        values: t_mag
            .iter()
            .map(|&t| if t >= 50.0 { hot } else { cold })
            .collect(),
    };
    r.aux.push(by_temperature("t_heatsink_c", 40.0, 55.0));
    r.aux.push(by_temperature("f_sw_hz", 8_000.0, 10_000.0));
    r
}

#[test]
fn calibration_records_the_conditions_of_each_table() {
    let mut set: Vec<(&str, Recording)> = calibration_set()
        .into_iter()
        .map(|(n, r)| (n, with_conditions(r)))
        .collect();
    // In one recording only, and a name too long for a table file: neither has a
    // reference, and neither stops calibration.
    let n = set[1].1.len();
    set[1].1.aux.push(AuxChannel {
        name: "t_coolant_loop_c".into(),
        values: vec![25.0; n],
    });
    set[1].1.aux.push(AuxChannel {
        name: "x".repeat(65),
        values: vec![1.0; n],
    });
    let cal = run(&motor(), &set).unwrap();
    let refs = &cal.model.channel_references;
    let of = |name: &str| {
        refs.iter()
            .find(|r| r.channel == name)
            .map(|r| r.per_table.clone())
    };
    assert_eq!(of("t_heatsink_c"), Some(vec![40.0, 55.0]), "{refs:?}");
    assert_eq!(of("f_sw_hz"), Some(vec![8_000.0, 10_000.0]), "{refs:?}");
    assert_eq!(of("t_coolant_loop_c"), None);
    assert!(refs.iter().all(|r| r.channel.len() <= 64));
    for name in ["t_magnet_c", "id_a", "iq_a", "omega_e_rad_s", "t_s"] {
        assert_eq!(
            of(name),
            None,
            "{name} is the operating point, not a condition"
        );
    }
    // Kept by the table file, so an extension added later finds them.
    let back = pmtemp_tables::CalibratedModel::from_bytes(&cal.model.to_bytes()).unwrap();
    assert_eq!(&back.channel_references, refs);
}
