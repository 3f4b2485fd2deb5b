//! The shared service setup: one writer per topic, delivery with wake-up, readiness lookup.

use ipc_types::clock::monotonic_ns;
use ipc_types::messages::{Message, TorqueCommand};
use ipc_types::services::{self, Ipc, NAMESPACE_ENV};

#[test]
fn one_writer_per_topic_and_messages_arrive_with_a_wake_up() {
    // SAFETY: the only test in this binary that touches the environment.
    unsafe { std::env::set_var(NAMESPACE_ENV, format!("svc-test-{}", std::process::id())) };
    let first = Ipc::new("first-daemon").unwrap();
    let second = Ipc::new("second-daemon").unwrap();
    // A subscriber creates the service too: the service exists, its writer is not up.
    let early = second.receiver::<TorqueCommand>().unwrap();
    assert!(services::service_exists(first.config(), TorqueCommand::TOPIC).unwrap());
    assert_eq!(first.publishers::<TorqueCommand>().unwrap(), 0, "ready before the writer is up");
    let sender = first.sender::<TorqueCommand>().unwrap();
    assert_eq!(second.publishers::<TorqueCommand>().unwrap(), 1);
    drop(early);

    let err = second.sender::<TorqueCommand>().err().expect("a second command writer was accepted");
    assert!(err.to_string().contains("another writer"), "{err}");

    assert!(services::service_exists(first.config(), TorqueCommand::TOPIC).unwrap());
    let receiver = second.receiver::<TorqueCommand>().unwrap();
    let msg = TorqueCommand {
        layout_version: TorqueCommand::LAYOUT_VERSION,
        seq: 7,
        tau_l: 0.25,
        ..Default::default()
    };
    assert_eq!(sender.send(&msg).unwrap(), 1);
    let deadline = monotonic_ns() + 1_000_000_000;
    assert!(receiver.wait_until(deadline).unwrap(), "no wake-up for a sent message");
    assert!(monotonic_ns() < deadline);
    assert_eq!(receiver.receive().unwrap(), Some(msg));
    assert_eq!(receiver.receive().unwrap(), None);
    // Nothing pending: the wait times out at its deadline, not before.
    let deadline = monotonic_ns() + 2_000_000;
    assert!(!receiver.wait_until(deadline).unwrap());
    assert!(monotonic_ns() >= deadline);

    // Once every node is gone, the namespace itself can go: nothing stays in shared memory.
    let config = first.config().clone();
    assert!(!services::remove_namespace_if_empty(&config).unwrap(), "removed while nodes live");
    drop((sender, receiver, first, second));
    assert!(services::remove_namespace_if_empty(&config).unwrap(), "the namespace's segment was not there");
}

#[test]
fn bad_namespace_is_refused_with_the_variable_named() {
    let err = services::config_for("no spaces/allowed").unwrap_err();
    assert!(err.to_string().contains(NAMESPACE_ENV), "{err}");
}
