//! A control step runs in the real-time loop: after warm-up it must not touch the heap. A
//! counting global allocator (per thread, so the test harness's own threads do not count)
//! proves it for each controller, with one obstacle (closed form) and several (active set).

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

use daemon::controller::{Controller, ControllerKind, Measurement};

struct Counting;

thread_local! {
    static ALLOCATIONS: Cell<u64> = const { Cell::new(0) };
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCATIONS.with(|a| a.set(a.get() + 1));
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        ALLOCATIONS.with(|a| a.set(a.get() + 1));
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

fn allocations() -> u64 {
    ALLOCATIONS.with(|a| a.get())
}

#[test]
fn control_step_allocates_nothing_after_warm_up() {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../scenarios/paper-experiment.toml");
    let one = scenario::Scenario::load(path).unwrap();
    let mut three = one.clone();
    three.obstacles.push(scenario::Obstacle { x_m: -0.2, y_m: 0.9, radius_m: 0.1, gain: 40.0 });
    three.obstacles.push(scenario::Obstacle { x_m: -1.0, y_m: 0.5, radius_m: 0.15, gain: 40.0 });

    for s in [&one, &three] {
        for kind in ControllerKind::ALL {
            let mut c = Controller::new(kind, s);
            // States along a rough path to the goal, through the hold law at the end.
            let state = |k: u32| {
                let f = 1.0 - k as f64 / 2000.0;
                Measurement { x: -1.08 * f, y: 1.37 * f, theta: 0.78 * f, v: 0.3 * f, omega: -0.2 * f }
            };
            c.step(&state(0));
            let before = allocations();
            let mut sink = 0.0;
            for k in 1..=2000 {
                sink += c.step(&state(k)).torques.left;
            }
            let during = allocations() - before;
            assert!(sink.is_finite());
            assert_eq!(
                during,
                0,
                "{kind} with {} obstacles allocated {during} times in 2000 steps",
                s.obstacles.len()
            );
        }
    }
}
