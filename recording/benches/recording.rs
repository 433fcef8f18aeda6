//! Recording read/write throughput, in rows per second, to extrapolate to one hour of
//! 10 kHz capture (36 M rows; the calibration budget for that is 60 s in total).
//!
//! `cargo bench -p pmtemp-recording --bench recording`

use std::hint::black_box;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use pmtemp_recording::{self as recording, ReadOptions};
use pmtemp_tables::recording::Recording;

/// A capture shaped like a bench log: the six required channels plus the seven
/// optional ones (13 columns).
fn capture(rows: usize) -> Recording {
    let f = |a: f64, b: f64, w: f64| -> Vec<f64> {
        (0..rows)
            .map(|k| a + b * (w * k as f64 * 1e-4).sin())
            .collect()
    };
    Recording {
        metadata: vec![("pole_pairs".into(), "4".into())],
        t_s: (0..rows).map(|k| k as f64 * 1e-4).collect(),
        id_a: f(-50.0, 3.0, 7.0),
        iq_a: f(120.0, 2.0, 11.0),
        vd_ref_v: f(-30.0, 1.0, 13.0),
        vq_ref_v: f(80.0, 1.5, 17.0),
        omega_e_rad_s: f(1256.0, 0.5, 0.1),
        id_ref_a: Some(f(-50.0, 0.0, 1.0)),
        iq_ref_a: Some(f(120.0, 0.0, 1.0)),
        theta_e_rad: Some(f(3.0, 3.1, 1256.0)),
        vdc_v: Some(f(600.0, 5.0, 100.0)),
        t_magnet_c: Some(f(50.0, 20.0, 0.001)),
        t_winding_c: Some(f(60.0, 20.0, 0.001)),
        t_coolant_c: Some(f(40.0, 1.0, 0.001)),
        aux: Vec::new(),
    }
}

fn bench(c: &mut Criterion) {
    let dir = tempfile::tempdir().expect("temporary directory");
    let opts = ReadOptions::default();

    let rows = 1_000_000;
    let rec = capture(rows);
    let bin = dir.path().join("capture.pmrec");
    recording::write(&bin, &rec).expect("write binary");
    let mut g = c.benchmark_group("binary");
    g.throughput(Throughput::Elements(rows as u64));
    g.sample_size(10);
    g.bench_function("read_1M_rows_13_columns", |b| {
        b.iter(|| black_box(recording::read(&bin, &opts).expect("read binary")))
    });
    g.bench_function("write_1M_rows_13_columns", |b| {
        b.iter(|| recording::write(&dir.path().join("w.pmrec"), black_box(&rec)).expect("write"))
    });
    g.finish();

    let rows = 200_000;
    let rec = capture(rows);
    let csv = dir.path().join("capture.csv");
    recording::write(&csv, &rec).expect("write csv");
    let mut g = c.benchmark_group("csv");
    g.throughput(Throughput::Elements(rows as u64));
    g.sample_size(10);
    g.bench_function("read_200k_rows_13_columns", |b| {
        b.iter(|| black_box(recording::read(&csv, &opts).expect("read csv")))
    });
    g.bench_function("write_200k_rows_13_columns", |b| {
        b.iter(|| recording::write(&dir.path().join("w.csv"), black_box(&rec)).expect("write"))
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
