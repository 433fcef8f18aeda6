//! Cost of one `Estimator::step` with two voltage-error tables on a realistic grid
//! (6 speeds × 9 id × 13 iq, with inverter models), on the fully evaluated path, with
//! the fusion filter (default settings: one Kalman step per 20 ms block, included in
//! the mean per sample).
//!
//! `cargo bench -p pmtemp-tables --bench estimator_step`
//!
//! Two measurements of the same loop: wall-clock time (criterion's default), and the
//! benchmark thread's CPU time (`CLOCK_THREAD_CPUTIME_ID`), which does not count the
//! time the thread was descheduled. On a shared machine the second is the cost of a
//! step; the first also contains the neighbours' load.

use criterion::measurement::{Measurement, ValueFormatter, WallTime};
use criterion::{Criterion, criterion_group, criterion_main};
use pmtemp_shared::{InverterSample, SelectionMode, channel};
use pmtemp_tables::extension::{ExtensionTerm, ModelExtension, Multiplier};
use pmtemp_tables::model::ParameterSigma;
use pmtemp_tables::{
    Axis, CalibratedModel, CreationInfo, Estimator, EstimatorConfig, InverterModel,
    MotorParameters, ParameterSets, VoltageErrorTable,
};
use std::hint::black_box;

fn model() -> CalibratedModel {
    let speed = Axis::new(vec![300.0, 800.0, 1300.0, 1800.0, 2300.0, 2800.0]).unwrap();
    let id = Axis::uniform(-300.0, 20.0, 9).unwrap();
    let iq = Axis::uniform(-300.0, 300.0, 13).unwrap();
    let tables = [30.0, 70.0]
        .iter()
        .enumerate()
        .map(|(k, &t_c)| {
            VoltageErrorTable::from_fn(
                t_c,
                speed.clone(),
                id.clone(),
                iq.clone(),
                InverterModel {
                    v_sat_v: 5.0 + 0.3 * k as f64,
                    i_knee_a: 8.0,
                    r_device_ohm: 1.5e-3,
                },
                |w, d, q| 0.4 * (q / 90.0).sin() * (1.0 + w / 3000.0) + 0.003 * d + 0.2 * k as f64,
            )
            .unwrap()
        })
        .collect();
    CalibratedModel {
        motor_id: "bench".into(),
        created: CreationInfo {
            tool_version: "bench".into(),
            created_unix_s: 0,
            source: String::new(),
        },
        parameters: ParameterSets::uniform(MotorParameters::PAPER_75KW, 3.0, 60.0),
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
    }
}

/// 4096 steady samples, slowly moving over the grid (under the slew limits at 10 kHz),
/// so that lookups hit different cells.
fn samples(m: &CalibratedModel) -> Vec<InverterSample> {
    (0..4096)
        .map(|k| {
            let phase = k as f64 / 4096.0 * std::f64::consts::TAU;
            let (omega, id, iq) = (
                1200.0 + 5.0 * phase.sin(),
                -60.0 + 0.05 * phase.cos(),
                80.0 + 0.05 * phase.sin(),
            );
            let (_, p) = m.parameters.select(id, iq);
            let dvq = m.tables[0].lookup(omega, id, iq).dvq_v;
            InverterSample {
                valid_mask: channel::CURRENT_REF,
                id_a: id,
                iq_a: iq,
                id_ref_a: id,
                iq_ref_a: iq,
                vd_ref_v: p.vd_steady_v(omega, id, iq, 0.0),
                vq_ref_v: p.vq_steady_v(omega, id, iq, 55.0, dvq),
                omega_e_rad_s: omega,
                ..Default::default()
            }
        })
        .collect()
}

/// CPU time of the calling thread, in nanoseconds.
fn thread_cpu_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec; the clock id is a constant.
    let rc = unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut ts) };
    assert_eq!(rc, 0, "clock_gettime(CLOCK_THREAD_CPUTIME_ID) failed");
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// Criterion measurement: CPU time of the benchmark thread.
struct ThreadCpuTime {
    // Same units and formatting as wall-clock time.
    wall: WallTime,
}

impl Measurement for ThreadCpuTime {
    type Intermediate = u64;
    type Value = u64;
    fn start(&self) -> u64 {
        thread_cpu_ns()
    }
    fn end(&self, start: u64) -> u64 {
        thread_cpu_ns().saturating_sub(start)
    }
    fn add(&self, a: &u64, b: &u64) -> u64 {
        a + b
    }
    fn zero(&self) -> u64 {
        0
    }
    fn to_f64(&self, value: &u64) -> f64 {
        *value as f64
    }
    fn formatter(&self) -> &dyn ValueFormatter {
        self.wall.formatter()
    }
}

fn bench_wall(c: &mut Criterion) {
    bench(c, "wall");
}

fn bench_cpu(c: &mut Criterion<ThreadCpuTime>) {
    bench(c, "thread_cpu");
}

/// `model()` with the extension calibration adds when stage 1 finds the flux's bend in
/// temperature (coefficients of the default motor's calibration): what a
/// calibrated table file costs per step.
fn model_with_flux_bend() -> CalibratedModel {
    let mut m = model();
    m.extension = ModelExtension {
        terms: [
            (Multiplier::OmegaTemperatureDeviation, 4.714e-6),
            (Multiplier::OmegaFluxCurvature, -6.847e-8),
        ]
        .into_iter()
        .map(|(multiplier, coefficient)| ExtensionTerm {
            effect: "flux_curvature".into(),
            channel: None,
            reference: Vec::new(),
            multiplier,
            coefficient,
        })
        .collect(),
    };
    m
}

fn bench<M: Measurement + 'static>(c: &mut Criterion<M>, clock: &str) {
    let plain = model();
    let bent = model_with_flux_bend();
    let samples = samples(&plain);
    for (name, selection, m) in [
        ("two_tables_nearest", SelectionMode::Nearest, &plain),
        ("two_tables_blend", SelectionMode::Blend, &plain),
        (
            "two_tables_nearest_flux_bend",
            SelectionMode::Nearest,
            &bent,
        ),
    ] {
        let config = EstimatorConfig {
            selection,
            settle_time_s: 0.0,
            // This model's parameter sigmas put the error bar above the default 5 °C
            // limit; the cost of a valid step is what is measured.
            max_valid_uncertainty_c: 50.0,
            ..EstimatorConfig::default()
        };
        let mut est = Estimator::new(m.clone(), config).unwrap();
        let mut k = 0usize;
        let mut ts = 1_000_000_000u64;
        // Check outside the timing that the benchmarked path is the valid one: the
        // fusion filter starts with its first 20 ms block of measurements.
        let mut probe = Default::default();
        for sample in samples.iter().take(1000) {
            ts += 100_000;
            probe = est.step(&InverterSample {
                timestamp_ns: ts,
                ..*sample
            });
        }
        assert!(probe.is_valid(), "flags {:#x}", probe.flags);
        c.bench_function(&format!("{name}/{clock}"), |b| {
            b.iter(|| {
                ts += 100_000;
                k = (k + 1) & 4095;
                let sample = InverterSample {
                    timestamp_ns: ts,
                    ..samples[k]
                };
                black_box(est.step(black_box(&sample)))
            })
        });
        let last = est.step(&InverterSample {
            timestamp_ns: ts + 100_000,
            ..samples[(k + 1) & 4095]
        });
        assert!(last.is_valid(), "flags {:#x}", last.flags);
    }
}

criterion_group!(wall, bench_wall);
criterion_group! {
    name = cpu;
    config = Criterion::default().with_measurement(ThreadCpuTime { wall: WallTime });
    targets = bench_cpu
}
criterion_main!(wall, cpu);
