//! `Estimator::step` with a model extension (every kind of term: standard and
//! auxiliary channels, per-table references, table, dead-time and temperature
//! multipliers) still never touches the heap, including on samples that lack a
//! channel the extension reads (`BAD_INPUT`).

mod common;
mod counting_alloc;

use common::{analytic_sample, two_table_model};
use pmtemp_shared::{InverterSample, channel};
use pmtemp_tables::extension::{ExtensionTerm, ModelExtension, Multiplier};
use pmtemp_tables::{Estimator, EstimatorConfig};

fn term(channel: Option<&str>, reference: &[f64], multiplier: Multiplier, c: f64) -> ExtensionTerm {
    ExtensionTerm {
        effect: "test".into(),
        channel: channel.map(String::from),
        reference: reference.to_vec(),
        multiplier,
        coefficient: c,
    }
}

#[test]
fn steps_with_an_extension_allocate_nothing() {
    let mut model = two_table_model();
    model.extension = ModelExtension {
        terms: vec![
            term(Some("vdc_v"), &[350.0], Multiplier::DeadTimeDvq, 2e-3),
            term(Some("t_winding_c"), &[31.0, 70.0], Multiplier::Iq, 3e-5),
            term(Some("f_sw_hz"), &[1e4], Multiplier::TableDvq, 1e-5),
            term(None, &[], Multiplier::OmegaTemperatureDeviation, -3e-6),
            term(None, &[], Multiplier::OmegaTemperatureDeviationSq, -7e-8),
            // What calibration's flux bend adds.
            term(None, &[], Multiplier::OmegaFluxCurvature, -6.8e-8),
            term(Some("t_coolant_c"), &[40.0], Multiplier::IdOmegaE, 1e-9),
        ],
    };
    model.validate().unwrap();
    let base = InverterSample {
        valid_mask: channel::CURRENT_REF
            | channel::VDC
            | channel::WINDING
            | channel::COOLANT
            | channel::aux(1),
        vdc_v: 380.0,
        t_winding_c: 90.0,
        t_coolant_c: 45.0,
        aux: [0.0, 9000.0, 0.0, 0.0],
        ..analytic_sample(&model, 0, 900.0, -40.0, 35.0, 50.0)
    };
    let mut samples = Vec::with_capacity(10_000);
    let mut ts = 1_000_000_000u64;
    for k in 0..10_000u64 {
        ts += 100_000;
        let mut s = InverterSample {
            timestamp_ns: ts,
            sequence: k,
            ..base
        };
        match k % 1000 {
            100 => s.valid_mask &= !channel::VDC, // a channel the extension reads is missing
            200 => s.aux[1] = f64::NAN,           // or not finite
            300 => s.omega_e_rad_s = 50.0,        // low speed
            400 => s.iq_ref_a += 80.0,            // transient
            _ => {}
        }
        samples.push(s);
    }
    let config = EstimatorConfig {
        settle_time_s: 0.02,
        transient_holdoff_s: 0.01,
        // This model's sigmas are large on purpose; validity is not what is tested.
        max_valid_uncertainty_c: 50.0,
        ..EstimatorConfig::default()
    };
    let aux = ["t_heatsink_c".to_string(), "f_sw_hz".to_string()];
    let mut est = Estimator::with_aux_channels(model, config, &aux).unwrap();
    let mut valid = 0usize;
    let mut bad = 0usize;

    let heap_calls = counting_alloc::heap_calls_during(|| {
        for s in &samples {
            let e = est.step(s);
            valid += e.is_valid() as usize;
            bad += (e.flags & pmtemp_shared::flags::BAD_INPUT != 0) as usize;
        }
    });

    assert_eq!(heap_calls, 0, "step allocated {heap_calls} times");
    assert!(valid > 7000, "{valid} valid");
    assert_eq!(
        bad, 20,
        "each missing or non-finite channel sample is BAD_INPUT"
    );
}
