//! Sample generation speed: the budget is 1 million samples in at most 1 s.
//!
//! `cargo bench -p pmtemp-sim`. The scenario is `demo-heatup` (20 kHz, thermal model,
//! shuffled steps) repeated until one run yields at least one million samples; `next_sample x 1M`
//! takes exactly one million, `simulate into Recording` runs the whole (slightly
//! longer) scenario into a `Recording`.

use criterion::{Criterion, criterion_group, criterion_main};
use pmtemp_sim::{Scenario, Simulator, simulate};
use std::hint::black_box;

const SAMPLES: u64 = 1_000_000;

fn million_sample_scenario() -> Scenario {
    let mut s = Scenario::builtin("demo-heatup").expect("built-in demo-heatup");
    let need_s = SAMPLES as f64 / s.sample_rate_hz();
    s.steps[0].repeat = (need_s / s.duration_s()).ceil() as u32;
    s
}

fn bench(c: &mut Criterion) {
    let s = million_sample_scenario();
    assert!(Simulator::new(&s).unwrap().len() >= SAMPLES);
    let mut g = c.benchmark_group("generate");
    g.sample_size(10);
    g.bench_function("next_sample x 1M", |b| {
        b.iter(|| {
            let mut sim = Simulator::new(&s).unwrap();
            let mut acc = 0.0;
            for _ in 0..SAMPLES {
                let x = sim.next_sample().unwrap();
                acc += x.sample.vq_ref_v;
            }
            black_box(acc)
        })
    });
    g.bench_function("simulate into Recording", |b| {
        b.iter(|| black_box(simulate(&s).unwrap().len()))
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
