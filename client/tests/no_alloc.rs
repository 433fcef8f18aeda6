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
