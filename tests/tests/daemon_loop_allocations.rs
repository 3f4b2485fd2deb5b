//! The daemon's real-time loop, running for real against the real plant and mocap bridge (all
//! three as threads of this test, over iceoryx2), must not allocate once warmed up. A counting
//! global allocator counts per thread; the loop's own thread reads its count after every cycle.
//!
//! Measured: iceoryx2 0.10's `Publisher` allocates once per sample it loans (an `Rc` for the
//! sample's shared state, `SampleMutUninit::new`), so every published command costs exactly
//! that one small allocation; everything else in the loop (receive, notify, listener, `ppoll`,
//! validation, the controller, the telemetry channel) allocates nothing. The test pins both.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use controller::ControllerKind;
use ipc_types::messages::PlantState;
use ipc_types::services::{Ipc, NAMESPACE_ENV};
use mocap_bridge::bridge;
use mocap_bridge::core::BridgeCore;
use scenario::Scenario;
use tests::counting_alloc::{Counting, allocations};

#[global_allocator]
static GLOBAL: Counting = Counting;

/// Allocations of `n` sends on the calling thread, after one warm-up send.
fn allocations_per_send() -> u64 {
    let ipc = Ipc::new("send-probe").unwrap();
    let tx = ipc.sender::<ipc_types::messages::DaemonStatus>().unwrap();
    tx.send(&Default::default()).unwrap();
    let before = allocations();
    for _ in 0..100 {
        tx.send(&Default::default()).unwrap();
    }
    (allocations() - before) / 100
}

#[test]
fn daemon_loop_allocates_only_inside_the_iceoryx2_publisher() {
    // SAFETY: the only test of this binary; set before any thread reads it.
    unsafe { std::env::set_var(NAMESPACE_ENV, format!("alloc-{}", std::process::id())) };
    let per_send = std::thread::spawn(allocations_per_send).join().unwrap();
    let scenario =
        Scenario::load(concat!(env!("CARGO_MANIFEST_DIR"), "/../scenarios/paper-experiment.toml")).unwrap();
    let stop = Arc::new(AtomicBool::new(false));
    let stop_daemon = Arc::new(AtomicBool::new(false));

    let plant = {
        let (s, stop) = (scenario.clone(), stop.clone());
        std::thread::spawn(move || plant_sim::realtime::run(&s, None, None, &stop).unwrap())
    };
    std::thread::sleep(Duration::from_millis(300));
    let daemon = {
        let (s, stop) = (scenario.clone(), stop_daemon.clone());
        std::thread::spawn(move || {
            const WARM_UP: u64 = 300;
            let mut cycles = 0u64;
            let (mut at_warm_up, mut at_last) = ((0, 0), (0, 0));
            let mut observe = |published: u64| {
                cycles += 1;
                let now = (allocations(), published);
                if cycles == WARM_UP {
                    at_warm_up = now;
                }
                at_last = now;
            };
            let snapshot = daemon::runtime::run_observed(
                &s,
                ControllerKind::ClfCbfQp,
                &Default::default(),
                &stop,
                &mut observe,
            )
            .unwrap()
            .last;
            (cycles, at_warm_up, at_last, snapshot)
        })
    };
    std::thread::sleep(Duration::from_millis(300));
    let bridge = {
        let (s, stop) = (scenario.clone(), stop.clone());
        std::thread::spawn(move || {
            let ipc = Ipc::new(ipc_types::nodes::MOCAP_BRIDGE).unwrap();
            // No spinning before each frame: this test counts allocations, not jitter.
            let mut s = s;
            s.mocap.spin_before_due_us = 0.0;
            let mut core = BridgeCore::new(&s, ipc_types::clock::monotonic_ns(), 1);
            let truth = ipc.receiver::<PlantState>().unwrap();
            bridge::run(&mut core, &ipc.sender().unwrap(), &truth, &stop).unwrap()
        })
    };

    std::thread::sleep(Duration::from_secs(4));
    stop_daemon.store(true, Ordering::Relaxed);
    let (cycles, (a0, p0), (a1, p1), snapshot) = daemon.join().unwrap();
    stop.store(true, Ordering::Relaxed);
    bridge.join().unwrap();
    plant.join().unwrap();
    ipc_types::services::remove_namespace_if_empty(&ipc_types::services::config().unwrap()).unwrap();

    let (allocations, published) = (a1 - a0, p1 - p0);
    println!(
        "{cycles} cycles; after warm-up: {allocations} allocations for {published} commands published; \
         a bare iceoryx2 send allocates {per_send} time(s)"
    );
    // About 1000 commands are expected after the warm-up; half of them proves the loop ran,
    // whatever start-up and machine pauses took of the 4 s.
    assert!(
        snapshot.counters.poses_accepted > 500 && published > 500,
        "the loop barely ran: {cycles} cycles"
    );
    assert_eq!(
        allocations,
        published * per_send,
        "the loop allocated beyond what iceoryx2's publisher does ({per_send} per send)"
    );
}
