//! The supervisor's restart policy, as the scenario declares it (`[supervisor]`; by default the
//! mocap-bridge is restarted on failure, the daemon and the plant never). What is asserted is
//! what the supervisor did and reported, what each process's exit was, and the invariants on
//! the run's recording; nothing depends on how fast it happened.

use std::time::Duration;

use ipc_types::clock::monotonic_ns;
use ipc_types::messages::TorqueCommand;
use ipc_types::services::Ipc;
use system_sim::check::is_acting;
use system_sim::recorded::Messages;
use tests::supervised::Supervised;
use tests::system::{Harness, assert_invariants, eventually, experiment, report, serial};

fn kill(pid: i32) {
    // SAFETY: kill(2) on a process the supervisor started for this test.
    assert_eq!(unsafe { libc::kill(pid, libc::SIGKILL) }, 0);
}

/// A killed mocap-bridge is restarted, once, and the daemon drives on its new stream; a killed
/// daemon is not restarted, and the supervisor ends the run, stopping the rest in order and
/// reporting both exits and the restart.
#[test]
fn the_supervisor_restarts_the_bridge_and_ends_the_run_when_the_daemon_dies() {
    let _serial = serial();
    let h = Harness::new("supervisor-restarts");
    let (path, s) = experiment();
    let mut sup = Supervised::start(&h, &path, 120, &[]);
    sup.wait_ready();
    let ipc = Ipc::in_namespace("test-restarts", &h.namespace).unwrap();
    let commands = ipc.recording_receiver::<TorqueCommand>().unwrap();
    h.wait_until_driving(Duration::from_millis(300), 0.02);

    let killed = monotonic_ns();
    kill(sup.pid_of("mocap-bridge"));
    eventually("the supervisor restarts the mocap-bridge", || {
        sup.output().contains("restarting mocap-bridge (restart 1 of")
    });
    // Acting on a pose the restarted bridge captured.
    eventually("the daemon acts on the new stream", || {
        std::iter::from_fn(|| commands.receive().unwrap())
            .any(|c| is_acting(&c) && c.pose_capture_time_ns > killed)
    });
    drop((commands, ipc));

    kill(sup.pid_of("daemon"));
    let status = sup.wait(Duration::from_secs(120));
    assert!(!status.success(), "a daemon that died is a failed run");
    let out = sup.output();
    assert!(out.contains("daemon is not restarted (policy never); stopping the run"), "{out}");
    assert_eq!(out.matches("restarting").count(), 1, "only the bridge is restarted: {out}");

    let summary = report(&sup.run, "summary.json");
    let exits = &summary["exit_status"];
    assert_eq!(exits["daemon"]["status"], 128 + libc::SIGKILL, "{summary}");
    assert_eq!(exits["daemon"]["restarts"], 0, "{summary}");
    assert_eq!(exits["mocap-bridge"]["restarts"], 1, "{summary}");
    for name in ["plant-sim", "mocap-bridge"] {
        assert_eq!(exits[name]["status"], 0, "{name} is stopped cleanly after the daemon: {summary}");
    }
    let plant = report(&sup.run, "plant.json");
    assert!(plant["watchdog_trips"].as_u64().unwrap() >= 1, "the plant's watchdog braked: {plant}");
    drop(sup);
    assert_eq!(h.leftovers(), Vec::<String>::new());
    let run = h.dir.join("run");
    assert_invariants(Messages::of_recording(&run).unwrap(), &run, &s);
}
