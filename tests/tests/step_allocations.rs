//! A control step runs in the real-time loop: after warm-up it must not touch the heap. A
//! counting global allocator (per thread, so the test harness's own threads do not count)
//! proves it for each controller, with one obstacle (closed form) and several (active set).

use controller::{Controller, ControllerKind, Measurement};
use tests::counting_alloc::{Counting, allocations};

#[global_allocator]
static GLOBAL: Counting = Counting;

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
