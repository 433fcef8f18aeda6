//! Calibration throughput: steady-segment detection over a 10 kHz recording (the part
//! whose cost grows with the recording), and the fixed-cost stages and tables.
//!
//! `cargo bench -p pmtemp-tables --bench calibration` reports rows/s for detection on
//! one million rows of 16 channels (a simulator recording's layout). The full-size
//! check, one hour at 10 kHz (36 M rows) in the binary format through `pmtemp
//! calibrate`, is `scripts/bench-calibration-hour.sh`.

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use pmtemp_tables::calibration::segments::{SegmentDetector, SteadyOptions};
use pmtemp_tables::recording::{AuxChannel, Recording};
use std::hint::black_box;

/// Holds of 0.5 s at 10 kHz stepping through currents and speeds, with sensor noise
/// and a 6·fe ripple on vq, in the channel layout of a simulator recording.
fn recording(rows: usize) -> Recording {
    let rate = 10_000.0;
    let mut r = Recording::default();
    let mut seed: u64 = 0x2545_f491_4f6c_dd1d;
    let mut noise = move || {
        seed ^= seed << 13;
        seed ^= seed >> 7;
        seed ^= seed << 17;
        (seed >> 11) as f64 / (1u64 << 53) as f64 - 0.5
    };
    let (mut id, mut iq) = (0.0, 0.0);
    let opt = |n: usize| Some(Vec::with_capacity(n));
    let (mut idr, mut iqr, mut th, mut vdc, mut tm, mut tw, mut tc) = (
        opt(rows),
        opt(rows),
        opt(rows),
        opt(rows),
        opt(rows),
        opt(rows),
        opt(rows),
    );
    let mut aux: Vec<Vec<f64>> = (0..4).map(|_| Vec::with_capacity(rows)).collect();
    for k in 0..rows {
        let t = k as f64 / rate;
        let step = (t / 0.5) as usize;
        let id_ref = -25.0 * (step % 7) as f64;
        let iq_ref = 30.0 * ((step / 7) % 9) as f64 - 120.0;
        let w = [502.7, 754.0, 1005.3, 1508.0][(step / 63) % 4];
        id += (id_ref - id) * 0.1;
        iq += (iq_ref - iq) * 0.1;
        let theta = (w * t) % std::f64::consts::TAU;
        r.t_s.push(t);
        r.id_a.push(id + 0.2 * noise());
        r.iq_a.push(iq + 0.2 * noise());
        r.vd_ref_v.push(-w * 3e-4 * iq + 0.03 * noise());
        r.vq_ref_v.push(
            w * (0.068 + 1.3e-4 * id) + 0.008 * iq + 0.5 * (6.0 * theta).sin() + 0.03 * noise(),
        );
        r.omega_e_rad_s.push(w + 0.1 * noise());
        for (v, x) in [
            (&mut idr, id_ref),
            (&mut iqr, iq_ref),
            (&mut th, theta),
            (&mut vdc, 350.0 + noise()),
            (&mut tm, 30.0 + t * 1e-3),
            (&mut tw, 35.0),
            (&mut tc, 30.0),
        ] {
            if let Some(v) = v.as_mut() {
                v.push(x);
            }
        }
        for a in aux.iter_mut() {
            a.push(noise());
        }
    }
    r.id_ref_a = idr;
    r.iq_ref_a = iqr;
    r.theta_e_rad = th;
    r.vdc_v = vdc;
    r.t_magnet_c = tm;
    r.t_winding_c = tw;
    r.t_coolant_c = tc;
    r.aux = aux
        .into_iter()
        .enumerate()
        .map(|(k, values)| AuxChannel {
            name: format!("aux{k}"),
            values,
        })
        .collect();
    r
}

fn detection(c: &mut Criterion) {
    const ROWS: usize = 1_000_000;
    let rec = recording(ROWS);
    let mut g = c.benchmark_group("calibration");
    g.throughput(Throughput::Elements(ROWS as u64));
    g.sample_size(20);
    g.bench_function("steady_segments_1M_rows_16_channels", |b| {
        b.iter(|| {
            let mut d = SegmentDetector::new(&rec, SteadyOptions::default(), 4);
            d.push(black_box(&rec));
            black_box(d.finish().segments.len())
        })
    });
    g.finish();
}

criterion_group!(benches, detection);
criterion_main!(benches);
