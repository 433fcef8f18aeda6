//! A global allocator that counts heap calls made by the measuring thread, for the
//! zero-allocation tests. Included (`mod counting_alloc;`) only by those tests: it
//! replaces the test binary's allocator.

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

/// Heap calls (allocations, reallocations, deallocations) this thread made in `f`.
/// Panics if the counter does not see a deliberate allocation afterwards, so that a
/// zero can never come from a counter that is not installed.
pub fn heap_calls_during(f: impl FnOnce()) -> usize {
    COUNTING.with(|c| c.set(true));
    let before = HEAP_CALLS.load(Ordering::Relaxed);
    f();
    let after = HEAP_CALLS.load(Ordering::Relaxed);
    let probe = std::hint::black_box(vec![1u8; 16]);
    let probed = HEAP_CALLS.load(Ordering::Relaxed);
    COUNTING.with(|c| c.set(false));
    drop(probe);
    assert!(probed > after, "the counting allocator saw no allocation");
    after - before
}
