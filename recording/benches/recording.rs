//! Recording read/write throughput, in rows per second, to extrapolate to one hour of
//! 10 kHz capture (36 M rows; the calibration budget for that is 60 s in total).
//!
//! `cargo bench --workspace --bench recording`
//!
//! Every read is measured twice: wall-clock time (criterion's default) and the bench
//! thread's CPU time (`CLOCK_THREAD_CPUTIME_ID`, groups `.../thread_cpu`), which leaves
//! out the time the thread was descheduled: on a shared machine the second is the cost
//! on one core, the first also holds the neighbours' load. Readers that are compared
//! read the same bytes in the same run.

use std::hint::black_box;

use criterion::measurement::{Measurement, ValueFormatter, WallTime};
use criterion::{Criterion, Throughput, criterion_group, criterion_main};

#[path = "baseline/old_csv.rs"]
mod old_csv;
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
    reads(c, "wall");
    writes(c);
}

fn bench_cpu(c: &mut Criterion<ThreadCpuTime>) {
    reads(c, "thread_cpu");
}

/// Rows of the CSV and the columnar files.
const CSV_ROWS: usize = 200_000;
const BINARY_ROWS: usize = 1_000_000;

fn reads<M: Measurement + 'static>(c: &mut Criterion<M>, clock: &str) {
    let dir = tempfile::tempdir().expect("temporary directory");
    let opts = ReadOptions::default();

    let rec = capture(BINARY_ROWS);
    let bin = dir.path().join("capture.pmrec");
    recording::write(&bin, &rec).expect("write binary");
    let mut g = c.benchmark_group(format!("columnar_read/{clock}"));
    g.throughput(Throughput::Elements(BINARY_ROWS as u64));
    g.sample_size(10);
    g.bench_function("pmrec_1M_rows_13_columns", |b| {
        b.iter(|| black_box(recording::read(&bin, &opts).expect("read binary")))
    });
    let parquet = dir.path().join("capture.parquet");
    recording::write(&parquet, &rec).expect("write parquet");
    g.bench_function("parquet_1M_rows_13_columns", |b| {
        b.iter(|| black_box(recording::read(&parquet, &opts).expect("read parquet")))
    });
    g.finish();

    let mut g = c.benchmark_group(format!("csv_read/{clock}"));
    g.throughput(Throughput::Elements(CSV_ROWS as u64));
    g.sample_size(10);
    // Full precision (the writer's shortest round-trip text, mostly 15-17 significant
    // digits: the costliest to parse), and 7 significant digits, what measurement
    // systems typically export (a float32 channel holds about 7).
    for (suffix, digits) in [("", None), ("_7_digits", Some(7))] {
        let mut rec = capture(CSV_ROWS);
        if let Some(d) = digits {
            round_channels(&mut rec, d);
        }
        let csv = dir.path().join(format!("capture{suffix}.csv"));
        recording::write(&csv, &rec).expect("write csv");
        let text = std::fs::read(&csv).expect("read back");
        // Both readers read the same bytes from memory, so that the file system's cache
        // does not take part in the ratio. The new reader is told the input's size, as
        // `recording::read` tells it the file's length.
        g.bench_function(format!("old_reader_200k_rows_13_columns{suffix}"), |b| {
            b.iter(|| black_box(old_csv::read(&text[..]).expect("old reader")))
        });
        g.bench_function(format!("simd_csv_200k_rows_13_columns{suffix}"), |b| {
            b.iter(|| {
                black_box(
                    pmtemp_recording::csv_io::read_csv_sized(
                        &text[..],
                        Some(text.len() as u64),
                        &csv,
                        &opts,
                    )
                    .expect("read csv"),
                )
            })
        });
    }
    g.finish();
}

/// Rounds every channel to `digits` significant digits.
fn round_channels(rec: &mut Recording, digits: usize) {
    let round = |v: &mut f64| {
        *v = format!("{:.*e}", digits - 1, *v)
            .parse()
            .expect("a formatted number parses");
    };
    for ch in rec.channels_mut() {
        ch.iter_mut().for_each(round);
    }
}

fn writes(c: &mut Criterion) {
    let dir = tempfile::tempdir().expect("temporary directory");
    let rec = capture(BINARY_ROWS);
    let mut g = c.benchmark_group("write");
    g.throughput(Throughput::Elements(BINARY_ROWS as u64));
    g.sample_size(10);
    g.bench_function("pmrec_1M_rows_13_columns", |b| {
        b.iter(|| recording::write(&dir.path().join("w.pmrec"), black_box(&rec)).expect("write"))
    });
    g.bench_function("parquet_1M_rows_13_columns", |b| {
        b.iter(|| recording::write(&dir.path().join("w.parquet"), black_box(&rec)).expect("write"))
    });
    g.finish();
    let rec = capture(CSV_ROWS);
    let mut g = c.benchmark_group("write");
    g.throughput(Throughput::Elements(CSV_ROWS as u64));
    g.sample_size(10);
    g.bench_function("csv_200k_rows_13_columns", |b| {
        b.iter(|| recording::write(&dir.path().join("w.csv"), black_box(&rec)).expect("write"))
    });
    g.finish();
}

criterion_group!(wall, bench_wall);
criterion_group! {
    name = cpu;
    config = Criterion::default().with_measurement(ThreadCpuTime { wall: WallTime });
    targets = bench_cpu
}
criterion_main!(wall, cpu);
