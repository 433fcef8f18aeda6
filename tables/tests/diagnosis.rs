//! Diagnosis on analytic recordings: eq. (1) with a model's own tables plus an effect
//! the model does not declare. The search must name the effect and its channel,
//! recover its coefficient and references, leave clean data alone, find a second
//! effect when run again, and the estimator must apply what it found (and refuse
//! samples that lack the channel).

mod common;

use common::{one_table_model, two_table_model};
use pmtemp_shared::{InverterSample, channel, flags};
use pmtemp_tables::calibration::segments::{self, SegmentReport, SteadyOptions};
use pmtemp_tables::diagnosis::{
    self, DiagnosisError, DiagnosisInput, DiagnosisOptions, calibration_references, extend_model,
};
use pmtemp_tables::extension::{
    ExtensionTerm, ModelExtension, Multiplier, ResolvedExtension, dead_time_dvq_v,
};
use pmtemp_tables::recording::{AuxChannel, Recording};
use pmtemp_tables::{CalibratedModel, ConfigError, Estimator, EstimatorConfig};

/// An effect injected into the analytic data, ΔVq in volts.
#[derive(Clone, Copy)]
enum Effect {
    None,
    /// c·(vdc − 350)·dead-time part of the table in use.
    Vdc(f64),
    /// c·(t_winding − r_k)·iq with r = 31 °C for the 30 °C table, 70 °C for the other.
    Winding(f64),
    /// c·(f_sw − 10 kHz)·dead-time part (auxiliary channel `f_sw_hz`).
    Fsw(f64),
}

/// Deterministic pseudo-random numbers in [0, 1).
struct Lcg(u64);

impl Lcg {
    fn next(&mut self) -> f64 {
        self.0 = self
            .0
            .wrapping_mul(6_364_136_223_846_793_005)
            .wrapping_add(1_442_695_040_888_963_407);
        (self.0 >> 11) as f64 / (1u64 << 53) as f64
    }

    fn pick<T: Copy>(&mut self, v: &[T]) -> T {
        v[((self.next() * v.len() as f64) as usize).min(v.len() - 1)]
    }
}

const RATE_HZ: f64 = 1000.0;
const HOLD_S: f64 = 0.6;

/// Holds at shuffled operating points while the magnet heats 25 → 85 °C; DC link,
/// winding and switching frequency wander independently. `model_error_v` is a random
/// per-hold error (what table interpolation leaves), `effects` what the model lacks.
fn record(
    model: &CalibratedModel,
    seed: u64,
    holds: usize,
    effects: &[Effect],
    model_error_v: f64,
) -> Recording {
    let mut rng = Lcg(seed);
    let mut r = Recording::default();
    let (mut id_ref, mut iq_ref, mut vdc, mut t_mag, mut t_win) =
        (Vec::new(), Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let mut f_sw = Vec::new();
    let n = (HOLD_S * RATE_HZ) as usize;
    for h in 0..holds {
        let omega = rng.pick(&[800.0, 1300.0, 1800.0, 2300.0]);
        let id = rng.pick(&[0.0, -40.0, -80.0, -120.0]);
        let iq = rng.pick(&[-100.0, -50.0, 50.0, 100.0, 150.0]);
        let v_dc = 300.0 + 100.0 * rng.next();
        let t_w = 30.0 + 120.0 * rng.next();
        let fsw = rng.pick(&[8000.0, 10000.0, 12000.0]);
        let error_v = model_error_v * (2.0 * rng.next() - 1.0);
        for k in 0..n {
            let t_s = (h * n + k) as f64 / RATE_HZ;
            let t_c = 25.0 + 60.0 * (h * n + k) as f64 / (holds * n) as f64;
            // The physics, written with table 0 (see `two_tables`).
            let t = &model.tables[0];
            let (_, p) = model.parameters.select(id, iq);
            let look = t.lookup(omega, id, iq).dvq_v;
            let dead = dead_time_dvq_v(t, id, iq, look);
            let mut extra = error_v;
            for e in effects {
                extra += match *e {
                    Effect::None => 0.0,
                    Effect::Vdc(c) => c * (v_dc - 350.0) * dead,
                    Effect::Winding(c) => c * (t_w - 31.0) * iq,
                    Effect::Fsw(c) => c * (fsw - 10_000.0) * dead,
                };
            }
            // Sensor noise, averaged away over a hold.
            let noise = 0.05 * (2.0 * rng.next() - 1.0);
            r.t_s.push(t_s);
            r.id_a.push(id);
            r.iq_a.push(iq);
            r.vd_ref_v.push(p.vd_steady_v(omega, id, iq, 0.0));
            r.vq_ref_v
                .push(p.vq_steady_v(omega, id, iq, t_c, look + extra) + noise);
            r.omega_e_rad_s.push(omega);
            id_ref.push(id);
            iq_ref.push(iq);
            vdc.push(v_dc);
            t_mag.push(t_c);
            t_win.push(t_w);
            f_sw.push(fsw);
        }
    }
    r.id_ref_a = Some(id_ref);
    r.iq_ref_a = Some(iq_ref);
    r.vdc_v = Some(vdc);
    r.t_magnet_c = Some(t_mag);
    r.t_winding_c = Some(t_win);
    r.aux = vec![AuxChannel {
        name: "f_sw_hz".into(),
        values: f_sw,
    }];
    r
}

/// Two tables that are both right at their own calibration conditions: the 70 °C
/// table was calibrated with the winding at 70 °C instead of 31 °C, so with Ra
/// following the winding (`winding_c` Ω/K) it holds `winding_c·39 K·iq` more than the
/// 30 °C table; otherwise they agree.
fn two_tables(winding_c: f64) -> CalibratedModel {
    let mut m = two_table_model();
    let t0 = m.tables[0].clone();
    let mut t1 = t0.clone();
    t1.calibration_temp_c = 70.0;
    let iq_nodes = t1.iq_axis_a.nodes().to_vec();
    for i_s in 0..t1.speed_axis_rad_s.len() {
        for i_d in 0..t1.id_axis_a.len() {
            for (i_q, &iq) in iq_nodes.iter().enumerate() {
                let k = t1.index(i_s, i_d, i_q);
                t1.residual_v[k] += winding_c * (70.0 - 31.0) * iq;
            }
        }
    }
    m.tables = vec![t0, t1];
    m.validate().unwrap();
    m
}

fn config() -> EstimatorConfig {
    EstimatorConfig {
        filter_time_constant_s: 0.05,
        settle_time_s: 0.15,
        ..EstimatorConfig::default()
    }
}

fn segments_of(r: &Recording) -> SegmentReport {
    let c = config();
    let options = SteadyOptions {
        settle_s: c.transient_holdoff_s + 0.1,
        min_steady_s: 0.2,
        ..SteadyOptions::default()
    };
    segments::detect_segments(r, options, 4)
}

fn diagnose(model: &CalibratedModel, r: &Recording) -> diagnosis::Diagnosis {
    let s = segments_of(r);
    let input = DiagnosisInput {
        name: "analytic",
        recording: r,
        segments: &s,
    };
    diagnosis::diagnose_quiet(model, &config(), &[input], &DiagnosisOptions::default()).unwrap()
}

#[test]
fn finds_dead_time_scaling_with_the_dc_link_and_recovers_it() {
    let model = one_table_model();
    let c = 0.75 / 350.0;
    let r = record(&model, 1, 140, &[Effect::Vdc(c)], 0.02);
    let d = diagnose(&model, &r);
    let e = d.effect.as_ref().expect("an effect is found");
    assert_eq!(e.name, "dead_time_vdc", "{:?}", d.candidates[0]);
    assert_eq!(e.channels, vec!["vdc_v".to_string()]);
    assert_eq!(e.terms.len(), 1);
    let t = &e.terms[0];
    assert_eq!(t.multiplier, Multiplier::DeadTimeDvq);
    assert!((t.coefficient / c - 1.0).abs() < 0.02, "{}", t.describe());
    // Without channel references in the model the reference is fitted: 350 V.
    assert!((t.reference_for(0) - 350.0).abs() < 2.0, "{}", t.describe());
    assert_eq!(
        e.plausibility.plausible,
        Some(true),
        "{}",
        e.plausibility.implied
    );
    assert!(e.plausibility.implied.contains("proportional to vdc_v"));
    // Held out, the error collapses; the model carries the term.
    assert!(d.segments_before.rms_c > 3.0, "{:?}", d.segments_before);
    assert!(
        d.segments_after.rms_c < 0.3 * d.segments_before.rms_c,
        "{:?}",
        d.segments_after
    );
    assert!(
        d.after.max_abs_c < d.before.max_abs_c / 3.0,
        "{:?} {:?}",
        d.before,
        d.after
    );
    assert_eq!(d.model.extension.terms, e.terms);
    // Every candidate was scored, shares are at most 1, and the verdicts say why.
    assert!(d.candidates.len() > 20);
    assert!(d.candidates.iter().all(|c| !(c.share > 1.0)));
    assert!(d.candidates.iter().any(|c| c.verdict.contains("below")));
}

#[test]
fn finds_resistance_following_the_winding_with_one_reference_per_table() {
    let c = 3.3e-5;
    let model = two_tables(c);
    let r = record(&model, 2, 160, &[Effect::Winding(c)], 0.02);
    let d = diagnose(&model, &r);
    let e = d.effect.as_ref().expect("an effect is found");
    assert_eq!(e.name, "ra_winding", "{:?}", d.candidates[0]);
    let t = &e.terms[0];
    assert_eq!(
        (t.channel.as_deref(), t.multiplier),
        (Some("t_winding_c"), Multiplier::Iq)
    );
    assert!((t.coefficient / c - 1.0).abs() < 0.03, "{}", t.describe());
    assert_eq!(t.reference.len(), 2);
    assert!((t.reference[0] - 31.0).abs() < 3.0, "{}", t.describe());
    assert!((t.reference[1] - 70.0).abs() < 3.0, "{}", t.describe());
    assert!(d.after.rms_c < 0.5 * d.before.rms_c);

    // With the calibration references in the model, they are used as they are.
    let mut known = model.clone();
    known.channel_references = vec![pmtemp_tables::extension::ChannelReference {
        channel: "t_winding_c".into(),
        per_table: vec![31.0, 70.0],
    }];
    let d = diagnose(&known, &r);
    let t = &d.effect.as_ref().unwrap().terms[0];
    assert_eq!(t.reference, vec![31.0, 70.0]);
    assert!((t.coefficient / c - 1.0).abs() < 0.03, "{}", t.describe());
}

#[test]
fn an_auxiliary_channel_effect_runs_in_the_estimator_by_name() {
    let model = one_table_model();
    let c = 0.8 / 10_000.0;
    let r = record(&model, 3, 140, &[Effect::Fsw(c)], 0.02);
    let d = diagnose(&model, &r);
    let e = d.effect.as_ref().expect("an effect is found");
    assert_eq!(e.name, "dead_time_fsw");
    assert_eq!(e.channels, vec!["f_sw_hz".to_string()]);
    assert_eq!(d.model.extension.aux_channels(), vec!["f_sw_hz"]);
    // The daemon maps it by name; without the mapping the estimator refuses the model.
    let err = Estimator::new(d.model.clone(), config()).unwrap_err();
    assert!(matches!(err, ConfigError::Extension(_)), "{err}");
    assert!(err.to_string().contains("f_sw_hz"), "{err}");
    let names = ["t_heatsink_c".to_string(), "f_sw_hz".to_string()];
    assert!(Estimator::with_aux_channels(d.model.clone(), config(), &names).is_ok());
}

#[test]
fn clean_data_adds_nothing() {
    let model = two_tables(0.0);
    let r = record(&model, 4, 140, &[Effect::None], 0.03);
    let d = diagnose(&model, &r);
    assert!(
        d.effect.is_none(),
        "invented {:?}: {}",
        d.effect.as_ref().map(|e| &e.name),
        d.candidates[0].verdict
    );
    assert_eq!(d.model, model);
    assert_eq!(d.after, d.before);
    assert!(d.candidates.iter().all(|c| !c.significant));
}

#[test]
fn diagnosing_again_finds_the_next_effect_then_none() {
    let model = two_tables(3.3e-5);
    let r = record(
        &model,
        5,
        200,
        &[Effect::Vdc(0.7 / 350.0), Effect::Winding(3.3e-5)],
        0.02,
    );
    let first = diagnose(&model, &r);
    let second = diagnose(&first.model, &r);
    let third = diagnose(&second.model, &r);
    let mut names = vec![
        first.effect.as_ref().map(|e| e.name.clone()),
        second.effect.as_ref().map(|e| e.name.clone()),
    ];
    names.sort();
    assert_eq!(
        names,
        vec![Some("dead_time_vdc".into()), Some("ra_winding".into())],
        "third: {:?}",
        third.effect.as_ref().map(|e| &e.name)
    );
    assert_eq!(second.model.extension.terms.len(), 2);
    assert!(
        third.effect.is_none(),
        "{:?}",
        third.effect.as_ref().map(|e| &e.name)
    );
    assert!(
        second.segments_after.rms_c < 0.15 * first.segments_before.rms_c,
        "{:?} {:?} {:?}",
        first.segments_before,
        first.segments_after,
        second.segments_after
    );
}

#[test]
fn extension_enters_eq3_and_a_missing_channel_is_bad_input() {
    let model = one_table_model();
    let c = 0.002;
    let ext = ModelExtension {
        terms: vec![ExtensionTerm {
            effect: "dead_time_vdc".into(),
            channel: Some("vdc_v".into()),
            reference: vec![350.0],
            multiplier: Multiplier::DeadTimeDvq,
            coefficient: c,
        }],
    };
    let extended = extend_model(&model, &ext.terms).unwrap();
    let (omega, id, iq, t_true, vdc) = (1500.0, -60.0, 110.0, 55.0, 390.0);
    let (_, p) = model.parameters.select(id, iq);
    let t = &model.tables[0];
    let look = t.lookup(omega, id, iq).dvq_v;
    let extra = c * (vdc - 350.0) * dead_time_dvq_v(t, id, iq, look);
    let sample = InverterSample {
        valid_mask: channel::CURRENT_REF | channel::VDC,
        timestamp_ns: 1_000_000_000,
        id_a: id,
        iq_a: iq,
        id_ref_a: id,
        iq_ref_a: iq,
        vd_ref_v: p.vd_steady_v(omega, id, iq, 0.0),
        vq_ref_v: p.vq_steady_v(omega, id, iq, t_true, look + extra),
        omega_e_rad_s: omega,
        vdc_v: vdc,
        ..InverterSample::default()
    };
    let mut with = Estimator::new(extended.clone(), config()).unwrap();
    let mut without = Estimator::new(model.clone(), config()).unwrap();
    let a = with.step(&sample);
    let b = without.step(&sample);
    assert!(
        (a.t_magnet_raw_c - t_true).abs() < 1e-9,
        "{}",
        a.t_magnet_raw_c
    );
    let shift = extra / (p.flux_wb * p.beta_per_k * omega);
    assert!((b.t_magnet_raw_c - (t_true + shift)).abs() < 1e-9);
    // Without its DC-link voltage the extended model cannot estimate.
    let mut missing = sample;
    missing.valid_mask &= !channel::VDC;
    missing.timestamp_ns += 1_000_000;
    let m = with.step(&missing);
    assert!(
        m.flags & flags::BAD_INPUT != 0 && !m.is_valid(),
        "{:#x}",
        m.flags
    );
    // The model without the term does not need it.
    let m = without.step(&missing);
    assert_eq!(m.flags & flags::BAD_INPUT, 0);
    // The extension survives the file.
    let back = CalibratedModel::from_bytes(&extended.to_bytes()).unwrap();
    assert_eq!(back.extension, ext);
    assert!(ResolvedExtension::resolve(&back.extension, &[], 1).is_ok());
}

#[test]
fn repeated_terms_merge_into_one() {
    let model = two_tables(0.0);
    let term = |c: f64, r: Vec<f64>| ExtensionTerm {
        effect: "ra_winding".into(),
        channel: Some("t_winding_c".into()),
        reference: r,
        multiplier: Multiplier::Iq,
        coefficient: c,
    };
    let once = extend_model(&model, &[term(2e-5, vec![30.0, 70.0])]).unwrap();
    let twice = extend_model(&once, &[term(1e-5, vec![33.0])]).unwrap();
    assert_eq!(twice.extension.terms.len(), 1);
    let t = &twice.extension.terms[0];
    assert!((t.coefficient - 3e-5).abs() < 1e-15);
    // 2e-5 (x − 30) + 1e-5 (x − 33) = 3e-5 (x − 31).
    assert!(
        (t.reference[0] - 31.0).abs() < 1e-9
            && (t.reference[1] - (140.0 + 33.0) / 3.0).abs() < 1e-9
    );
}

#[test]
fn references_are_the_per_table_means_of_every_channel() {
    let model = two_tables(0.0);
    let r = record(&model, 6, 40, &[Effect::None], 0.0);
    let s = segments_of(&r);
    let items: Vec<_> = s
        .segments
        .iter()
        .map(|seg| {
            let i = s.channel_index("t_magnet_c").unwrap();
            (usize::from(seg.means[i] >= 50.0), &s, seg)
        })
        .collect();
    let refs = calibration_references(&items, 2);
    let names: Vec<&str> = refs.iter().map(|r| r.channel.as_str()).collect();
    assert!(
        names.contains(&"vdc_v") && names.contains(&"t_winding_c") && names.contains(&"f_sw_hz")
    );
    assert!(!names.contains(&"t_magnet_c") && !names.contains(&"iq_a"));
    let vdc = refs.iter().find(|r| r.channel == "vdc_v").unwrap();
    assert!(vdc.per_table.iter().all(|v| (300.0..400.0).contains(v)));
}

#[test]
fn bad_input_says_what_is_missing() {
    let model = one_table_model();
    let mut r = record(&model, 7, 30, &[Effect::None], 0.0);
    let s = segments_of(&r);
    r.t_magnet_c = None;
    let input = DiagnosisInput {
        name: "no-thermocouple.csv",
        recording: &r,
        segments: &s,
    };
    let e = diagnosis::diagnose_quiet(&model, &config(), &[input], &DiagnosisOptions::default())
        .unwrap_err();
    assert!(matches!(e, DiagnosisError::NoThermocouple { .. }));
    assert!(e.to_string().contains("no-thermocouple.csv") && e.to_string().contains("t_magnet_c"));

    let short = record(&model, 8, 8, &[Effect::None], 0.0);
    let s = segments_of(&short);
    let input = DiagnosisInput {
        name: "short",
        recording: &short,
        segments: &s,
    };
    let e = diagnosis::diagnose_quiet(&model, &config(), &[input], &DiagnosisOptions::default())
        .unwrap_err();
    assert!(matches!(e, DiagnosisError::TooFewSegments { .. }), "{e}");
    assert!(e.to_string().contains("record more steady holds"), "{e}");
    let e = diagnosis::diagnose_quiet(&model, &config(), &[], &DiagnosisOptions::default())
        .unwrap_err();
    assert_eq!(e, DiagnosisError::NoInputs);
}
