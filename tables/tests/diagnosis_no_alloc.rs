//! `Estimator::step` with a model extension (every kind of term: standard and
//! auxiliary channels, per-table references, table, dead-time and temperature
//! multipliers) still never touches the heap, including on samples that lack a
//! channel the extension reads (`BAD_INPUT`).

mod common;

use common::{analytic_sample, two_table_model};
use pmtemp_shared::{InverterSample, channel};
use pmtemp_tables::extension::{ExtensionTerm, ModelExtension, Multiplier};
use pmtemp_tables::{Estimator, EstimatorConfig};
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicUsize, Ordering};

struct Counting;

static HEAP_CALLS: AtomicUsize = AtomicUsize::new(0);

thread_local! {
    // Only the measuring thread counts, so the test harness cannot interfere.
    static COUNTING: Cell<bool> = const { Cell::new(false) };
}

fn count() {
    if COUNTING.with(|c| c.get()) {
        HEAP_CALLS.fetch_add(1, Ordering::Relaxed);
    }
}

// SAFETY: forwards every call unchanged to the system allocator.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        count();
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        count();
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        count();
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        count();
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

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
        ..EstimatorConfig::default()
    };
    let aux = ["t_heatsink_c".to_string(), "f_sw_hz".to_string()];
    let mut est = Estimator::with_aux_channels(model, config, &aux).unwrap();
    let mut valid = 0usize;
    let mut bad = 0usize;

    COUNTING.with(|c| c.set(true));
    let before = HEAP_CALLS.load(Ordering::Relaxed);
    for s in &samples {
        let e = est.step(s);
        valid += e.is_valid() as usize;
        bad += (e.flags & pmtemp_shared::flags::BAD_INPUT != 0) as usize;
    }
    let after = HEAP_CALLS.load(Ordering::Relaxed);
    COUNTING.with(|c| c.set(false));

    // The counter works: a Vec allocation in this thread is seen.
    COUNTING.with(|c| c.set(true));
    let probe = std::hint::black_box(vec![1u8; 16]);
    let probed = HEAP_CALLS.load(Ordering::Relaxed);
    COUNTING.with(|c| c.set(false));
    drop(probe);

    assert_eq!(after - before, 0, "step allocated {} times", after - before);
    assert!(probed > after, "the counting allocator saw nothing");
    assert!(valid > 7000, "{valid} valid");
    assert_eq!(
        bad, 20,
        "each missing or non-finite channel sample is BAD_INPUT"
    );
}
