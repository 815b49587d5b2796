//! A global allocator that counts the allocations a thread makes while it is inside
//! [`count_allocations`]: the edge binary installs it so the run summary can report
//! how many allocations the control step made (it should be none), and the
//! allocation tests of the hot-path code use it the same way. The count is the
//! thread's own, so tests running side by side never see each other's.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

thread_local! {
    static COUNTING: Cell<bool> = const { Cell::new(false) };
    static COUNT: Cell<u64> = const { Cell::new(0) };
}

/// The system allocator plus a per-thread counter; install with `#[global_allocator]`.
pub struct CountingAllocator;

fn note() {
    // `try_with`: the allocator also runs while thread-locals are torn down.
    if COUNTING.try_with(Cell::get).unwrap_or(false) {
        let _ = COUNT.try_with(|c| c.set(c.get() + 1));
    }
}

// SAFETY: forwards every call to `System` unchanged; counting touches no memory
// that the allocator hands out.
unsafe impl GlobalAlloc for CountingAllocator {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        note();
        unsafe { System.alloc(layout) }
    }

    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        note();
        unsafe { System.alloc_zeroed(layout) }
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        note();
        unsafe { System.realloc(ptr, layout, new_size) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
}

/// Runs `f` and returns its result with the number of allocations this thread
/// made inside it (always 0 when [`CountingAllocator`] is not installed).
pub fn count_allocations<R>(f: impl FnOnce() -> R) -> (R, u64) {
    let before = COUNT.with(Cell::get);
    let outer = COUNTING.with(|c| c.replace(true));
    let result = f();
    COUNTING.with(|c| c.set(outer));
    (result, COUNT.with(Cell::get) - before)
}

/// Whether [`CountingAllocator`] is the global allocator: a probe allocation
/// inside [`count_allocations`] must be counted.
pub fn counter_installed() -> bool {
    let ((), probed) = count_allocations(|| drop(std::hint::black_box(Box::new(0u64))));
    probed > 0
}
