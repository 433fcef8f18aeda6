//! Models and samples shared by the integration tests.
#![allow(dead_code)]

use pmtemp_shared::{InverterSample, channel};
use pmtemp_tables::model::ParameterSigma;
use pmtemp_tables::{
    Axis, CalibratedModel, CreationInfo, InverterModel, MotorParameters, ParameterSets,
    VoltageErrorTable,
};

/// A realistic grid: 6 speeds × 9 id × 13 iq.
pub fn grid() -> (Axis, Axis, Axis) {
    (
        Axis::new(vec![300.0, 800.0, 1300.0, 1800.0, 2300.0, 2800.0]).unwrap(),
        Axis::uniform(-300.0, 20.0, 9).unwrap(),
        Axis::uniform(-300.0, 300.0, 13).unwrap(),
    )
}

/// A smooth, clearly non-multilinear residual that differs per table.
pub fn residual_v(table: usize, omega_e_rad_s: f64, id_a: f64, iq_a: f64) -> f64 {
    0.4 * (iq_a / 90.0).sin() * (1.0 + omega_e_rad_s / 3000.0) + 0.003 * id_a + 0.25 * table as f64
        - 0.1 * (id_a * iq_a / 40_000.0).tanh()
}

/// Eight distinct parameter sets, so that using the wrong one shows.
pub fn parameter_sets() -> ParameterSets {
    let mut sets = ParameterSets::uniform(MotorParameters::PAPER_75KW, 3.0, 60.0);
    for c in 0..4 {
        for r in 0..2 {
            let k = (c * 2 + r) as f64;
            let p = &mut sets.sets[c][r];
            p.flux_wb *= 1.0 + 0.004 * k;
            p.beta_per_k *= 1.0 - 0.01 * k;
            p.ld_h *= 1.0 + 0.05 * k;
            p.ra_ohm *= 1.0 + 0.1 * k;
        }
    }
    sets
}

/// Two tables (30 and 70 °C) on [`grid`] with an inverter model and [`residual_v`].
pub fn two_table_model() -> CalibratedModel {
    let (speed, id, iq) = grid();
    let inverter = [
        InverterModel {
            v_sat_v: 5.0,
            i_knee_a: 8.0,
            r_device_ohm: 1.5e-3,
        },
        InverterModel {
            v_sat_v: 5.4,
            i_knee_a: 9.0,
            r_device_ohm: 1.7e-3,
        },
    ];
    let tables = (0..2)
        .map(|k| {
            let table = VoltageErrorTable::from_fn(
                [30.0, 70.0][k],
                speed.clone(),
                id.clone(),
                iq.clone(),
                inverter[k],
                |w, d, q| residual_v(k, w, d, q),
            )
            .unwrap();
            let n = table.node_count();
            table
                .with_quality(vec![false; n], vec![3; n], 0.05 + 0.05 * k as f64)
                .unwrap()
        })
        .collect();
    let model = CalibratedModel {
        motor_id: "test-motor-75kW".into(),
        created: CreationInfo {
            tool_version: "test".into(),
            created_unix_s: 1_700_000_000,
            source: "analytic".into(),
        },
        parameters: parameter_sets(),
        parameter_sigma_pct: [[ParameterSigma {
            flux_pct: 0.5,
            beta_pct: 3.0,
            ld_pct: 5.0,
            ra_pct: 10.0,
        }; 2]; 4],
        tables,
        extension: Default::default(),
        channel_references: Vec::new(),
        thermal: None,
        heating_rate: None,
    };
    model.validate().unwrap();
    model
}

/// A steady sample whose vq* is what eq. (1) gives for magnet temperature `t_c` and
/// the ΔVq that `model`'s table `table` holds at that point, with the parameter set the
/// model selects there. Currents given as references (CURRENT_REF) and measured alike.
pub fn analytic_sample(
    model: &CalibratedModel,
    table: usize,
    omega_e_rad_s: f64,
    id_a: f64,
    iq_a: f64,
    t_c: f64,
) -> InverterSample {
    let (_, p) = model.parameters.select(id_a, iq_a);
    let dvq = model.tables[table].lookup(omega_e_rad_s, id_a, iq_a).dvq_v;
    InverterSample {
        drive_id: 3,
        valid_mask: channel::CURRENT_REF,
        sequence: 1,
        timestamp_ns: 1_000_000_000,
        id_a,
        iq_a,
        id_ref_a: id_a,
        iq_ref_a: iq_a,
        vd_ref_v: p.vd_steady_v(omega_e_rad_s, id_a, iq_a, 0.0),
        vq_ref_v: p.vq_steady_v(omega_e_rad_s, id_a, iq_a, t_c, dvq),
        omega_e_rad_s,
        ..InverterSample::default()
    }
}

/// [`two_table_model`] with only its 30 °C table: no selection effects.
pub fn one_table_model() -> CalibratedModel {
    let mut model = two_table_model();
    model.tables.truncate(1);
    model
}
