//! Data generated from eq. (1)-(3) with known parameters and known ΔVq tables must be
//! estimated back to rounding error, in every operating condition and current region,
//! at several speeds, with both tables.

mod common;

use common::{analytic_sample, residual_v, two_table_model};
use pmtemp_shared::flags;
use pmtemp_tables::{CurrentRegion, Estimator, EstimatorConfig, OperatingCondition};

/// Filter and settling off: the first sample is valid and the output is eq. (3) itself.
fn passthrough() -> EstimatorConfig {
    EstimatorConfig {
        filter_time_constant_s: 0.0,
        settle_time_s: 0.0,
        dynamic_q_axis: false,
        fusion: false,
        ..EstimatorConfig::default()
    }
}

/// One (id, iq) per operating condition and current region (boundary 60 A, zero
/// tolerance 3 A), in `condition * 2 + region` order.
const POINTS: [(OperatingCondition, CurrentRegion, f64, f64); 8] = [
    (
        OperatingCondition::NegativeIdZeroIq,
        CurrentRegion::Small,
        -40.0,
        0.0,
    ),
    (
        OperatingCondition::NegativeIdZeroIq,
        CurrentRegion::Large,
        -200.0,
        1.5,
    ),
    (
        OperatingCondition::ZeroIdPositiveIq,
        CurrentRegion::Small,
        0.0,
        30.0,
    ),
    (
        OperatingCondition::ZeroIdPositiveIq,
        CurrentRegion::Large,
        -2.0,
        250.0,
    ),
    (
        OperatingCondition::ZeroIdNegativeIq,
        CurrentRegion::Small,
        0.0,
        -30.0,
    ),
    (
        OperatingCondition::ZeroIdNegativeIq,
        CurrentRegion::Large,
        1.0,
        -250.0,
    ),
    (
        OperatingCondition::General,
        CurrentRegion::Small,
        -40.0,
        35.0,
    ),
    (
        OperatingCondition::General,
        CurrentRegion::Large,
        -150.0,
        200.0,
    ),
];

/// Speeds: the paper's three (4 pole pairs), a node of the speed axis and a fast one.
const SPEEDS_RAD_S: [f64; 5] = [
    502.654_824_574_366_9,
    753.982_236_861_550_3,
    1_005.309_649_148_733_8,
    1800.0,
    2650.0,
];

#[test]
fn every_condition_region_speed_and_table_is_estimated_back() {
    let model = two_table_model();
    let mut est = Estimator::new(model.clone(), passthrough()).unwrap();
    let mut worst = 0.0f64;
    for (index, &(condition, region, id, iq)) in POINTS.iter().enumerate() {
        assert_eq!(
            model.parameters.classify(id, iq),
            (condition, region),
            "test point {index}"
        );
        for &omega in &SPEEDS_RAD_S {
            for table in 0..2 {
                for t_c in [-20.0, 25.0, 48.0, 90.0, 140.0] {
                    let sample = analytic_sample(&model, table, omega, id, iq, t_c);
                    est.reset();
                    let e = est.step(&sample);
                    assert_eq!(e.parameter_set as usize, index, "{condition:?}/{region:?}");
                    assert_eq!(
                        e.flags,
                        flags::VALID,
                        "flags {:#x} at {condition:?}/{region:?} ω={omega}",
                        e.flags
                    );
                    let error = (e.t_magnet_per_table_c[table] - t_c).abs();
                    worst = worst.max(error);
                    assert!(
                        error < 1e-9,
                        "table {table} {condition:?}/{region:?} ω={omega} T={t_c}: {}",
                        e.t_magnet_per_table_c[table]
                    );
                }
            }
        }
    }
    eprintln!("largest round-trip error: {worst:.3e} °C");
}

#[test]
fn nearest_rule_outputs_the_generating_table_near_its_temperature() {
    let model = two_table_model();
    let mut est = Estimator::new(model.clone(), passthrough()).unwrap();
    for &(_, _, id, iq) in &POINTS {
        for &omega in &SPEEDS_RAD_S {
            for (table, t_c) in [(0, 25.0), (0, 36.0), (1, 64.0), (1, 75.0)] {
                est.reset();
                let e = est.step(&analytic_sample(&model, table, omega, id, iq, t_c));
                assert_eq!(
                    e.table_in_use as usize, table,
                    "ω={omega} ({id},{iq}) T={t_c}: {:?}",
                    e.t_magnet_per_table_c
                );
                assert!((e.t_magnet_raw_c - t_c).abs() < 1e-9);
                assert!((e.t_magnet_filtered_c - t_c).abs() < 1e-9);
            }
        }
    }
}

#[test]
fn table_nodes_hold_inverter_model_plus_residual() {
    let model = two_table_model();
    for (k, table) in model.tables.iter().enumerate() {
        for (is, &w) in table.speed_axis_rad_s.nodes().iter().enumerate() {
            for (id_i, &d) in table.id_axis_a.nodes().iter().enumerate() {
                for (iq_i, &q) in table.iq_axis_a.nodes().iter().enumerate() {
                    let expected = table.inverter.dvq_v(d, q) + residual_v(k, w, d, q);
                    let look = table.lookup(w, d, q);
                    assert!((look.dvq_v - expected).abs() < 1e-12);
                    assert!(!look.out_of_range);
                    assert_eq!(
                        table.residual_v[table.index(is, id_i, iq_i)],
                        residual_v(k, w, d, q)
                    );
                }
            }
        }
    }
}

#[test]
fn design_parameters_with_zero_tables_are_exact_for_ideal_data() {
    // The paper's baseline: no voltage error in the data, none in the model.
    let p = pmtemp_tables::MotorParameters::PAPER_75KW;
    let model = pmtemp_tables::CalibratedModel::from_design("m", p, &[30.0, 70.0]).unwrap();
    let mut est = Estimator::new(model.clone(), passthrough()).unwrap();
    for &(_, _, id, iq) in &POINTS {
        let e = est.step(&analytic_sample(&model, 0, 900.0, id, iq, 55.0));
        est.reset();
        assert!((e.t_magnet_raw_c - 55.0).abs() < 1e-9);
        assert_eq!(e.t_magnet_per_table_c[0], e.t_magnet_per_table_c[1]);
        assert_eq!(e.uncertainty_c, 0.0, "a design model has zero sigmas");
    }
}

#[test]
fn tables_on_different_grids_are_each_looked_up_on_their_own() {
    let mut model = two_table_model();
    let (w, d, _) = common::grid();
    model.tables[1] = pmtemp_tables::VoltageErrorTable::from_fn(
        70.0,
        w,
        d,
        pmtemp_tables::Axis::uniform(-310.0, 310.0, 7).unwrap(),
        model.tables[1].inverter,
        |w, d, q| residual_v(1, w, d, q),
    )
    .unwrap();
    assert!(!model.tables[0].same_grid(&model.tables[1]));
    let mut est = Estimator::new(model.clone(), passthrough()).unwrap();
    for &(_, _, id, iq) in &POINTS {
        for table in 0..2 {
            est.reset();
            let e = est.step(&analytic_sample(&model, table, 1100.0, id, iq, 61.0));
            assert!((e.t_magnet_per_table_c[table] - 61.0).abs() < 1e-9);
        }
    }
}
