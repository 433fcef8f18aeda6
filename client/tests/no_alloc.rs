//! The hot path does not allocate: `latest()` and `wait_next()` while estimates flow,
//! counted by a global allocator that tallies allocations made inside those calls.

mod common;

use common::{FakeDaemon, unique_namespace};
use pmtemp_client::{Client, ClientConfig};
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;

struct Counting;

static ALLOCATIONS: AtomicU64 = AtomicU64::new(0);
thread_local! {
    static COUNTING: Cell<bool> = const { Cell::new(false) };
}

// SAFETY: forwards to the system allocator; only counts.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if COUNTING.with(Cell::get) {
            ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        }
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: same contract as the caller's.
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        if COUNTING.with(Cell::get) {
            ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        }
        // SAFETY: same contract as the caller's.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

fn counted<T>(f: impl FnOnce() -> T) -> T {
    COUNTING.with(|c| c.set(true));
    let r = f();
    COUNTING.with(|c| c.set(false));
    r
}

#[test]
fn latest_and_wait_next_do_not_allocate_while_estimates_flow() {
    let ns = unique_namespace("noalloc");
    let mut daemon = FakeDaemon::start(&ns, 0);
    let config = ClientConfig {
        namespace: ns.clone(),
        max_age: Duration::from_secs(60),
        ..ClientConfig::default()
    };
    let mut client = Client::connect(0, &config).unwrap();
    daemon.publish_valid(70.0);
    assert!(client.latest().is_fresh());

    let before = ALLOCATIONS.load(Ordering::Relaxed);
    for i in 0..2000 {
        daemon.publish_valid(70.0 + f64::from(i) * 0.01);
        let r = if i % 2 == 0 {
            counted(|| client.latest())
        } else {
            counted(|| client.wait_next(Duration::from_millis(100)))
        };
        assert!(r.is_fresh(), "{r:?}");
        // Spread the loop over more than one retry interval, so that the periodic
        // maintenance check runs too.
        if i % 100 == 0 {
            std::thread::sleep(Duration::from_millis(15));
        }
    }
    let allocations = ALLOCATIONS.load(Ordering::Relaxed) - before;
    assert_eq!(allocations, 0, "hot path allocated {allocations} times");
    assert_eq!(client.stats().received, 2001);
}

#[test]
fn protection_updates_do_not_allocate_in_rust_or_through_the_c_abi() {
    use pmtemp_client::Reading;
    use pmtemp_client::TemperatureEstimate;
    use pmtemp_client::ffi::*;
    use pmtemp_client::protection::{FailSafeAction, Protection, ProtectionConfig};
    use pmtemp_shared::flags;

    let cfg = ProtectionConfig {
        warn_c: 80.0,
        derate_c: 90.0,
        trip_c: 100.0,
        hysteresis_c: 2.0,
        min_derate_factor: 0.2,
        fail_safe: FailSafeAction::HoldLast {
            max_hold: Duration::from_millis(5),
        },
        ..ProtectionConfig::default()
    };
    let mut rust = Protection::new(cfg).unwrap();
    let c_cfg = PmtempProtectionConfig::from(&cfg);
    let mut handle = std::ptr::null_mut();
    // SAFETY: valid pointers; NULL error buffer is allowed.
    let rc = unsafe { pmtemp_protection_new(&c_cfg, &mut handle, std::ptr::null_mut(), 0) };
    assert_eq!(rc, PMTEMP_OK);

    let before = ALLOCATIONS.load(Ordering::Relaxed);
    let mut transitions = 0;
    for i in 0..4000u32 {
        // Up and down through every level, with the uncertainty sometimes above the limit
        // and the flags of a fused estimate: many transitions, every reason's text.
        let x = f64::from(i);
        let estimate = TemperatureEstimate {
            flags: flags::VALID | if i % 7 == 0 { flags::PREDICTED } else { 0 },
            t_magnet_filtered_c: 85.0 + 20.0 * (x * 0.01).sin(),
            uncertainty_c: 3.0 + 2.5 * (x * 0.03).cos(),
            ..Default::default()
        };
        let reading = if i % 500 == 499 {
            Reading::Stale {
                last: Some(estimate),
                age: Some(Duration::from_millis(200)),
            }
        } else {
            Reading::Fresh(estimate)
        };
        let c_reading = PmtempReading {
            kind: if reading.is_fresh() {
                PMTEMP_FRESH
            } else {
                PMTEMP_STALE
            },
            has_estimate: 1,
            age_ns: 200_000_000,
            estimate,
        };
        let now = u64::from(i) * 1_000_000;
        let d = counted(|| rust.update_at(&reading, now));
        let mut cd = PmtempDecision::default();
        // SAFETY: live handle, valid pointers.
        let level =
            counted(|| unsafe { pmtemp_protection_update_at(handle, &c_reading, now, &mut cd) });
        assert!(level >= 0);
        assert_eq!(cd.has_transition, u32::from(d.transition.is_some()));
        transitions += cd.has_transition;
    }
    let allocations = ALLOCATIONS.load(Ordering::Relaxed) - before;
    assert!(transitions > 20, "only {transitions} transitions");
    assert_eq!(allocations, 0, "protection allocated {allocations} times");
    // SAFETY: handle from pmtemp_protection_new.
    unsafe { pmtemp_protection_free(handle) };
}
