//! One test per rule of the gate, at exact instants.

use super::*;

const START: u64 = 1_000_000_000;
const MS: u64 = 1_000_000;

fn params() -> GateParams {
    GateParams {
        check: CommandCheck { max_age_ns: 20 * MS, future_tolerance_ns: MS },
        watchdog_ns: 50 * MS,
        brake_limit_nm: 0.5,
        command_period_ns: 3 * MS,
    }
}

fn command(mode: CommandMode, seq: u64, publish: u64) -> TorqueCommand {
    TorqueCommand {
        layout_version: TorqueCommand::LAYOUT_VERSION,
        mode: mode as u8,
        seq,
        publish_time_ns: publish,
        valid_until_ns: publish + 5 * MS,
        tau_l: 0.1,
        tau_r: 0.1,
        ..Default::default()
    }
}

fn take(g: &mut CommandGate, c: &TorqueCommand, now: u64) -> (Option<CommandMode>, Vec<GateEvent>) {
    let mut events = Vec::new();
    let mode = g.take(c, now, &mut |e| events.push(e));
    (mode, events)
}

#[test]
fn an_accepted_track_is_in_force_and_named_in_the_feedback() {
    let mut g = CommandGate::new(params(), START);
    let c = command(CommandMode::Track, 7, START + MS);
    let (mode, events) = take(&mut g, &c, START + 2 * MS);
    assert_eq!(mode, Some(CommandMode::Track));
    assert_eq!(events, [GateEvent::Accepted { seq: 7, publish_ns: START + MS, arrival_ns: START + 2 * MS }]);
    assert_eq!(g.drive().mode, PlantMode::Track);
    let fb =
        g.feedback(1, START + 3 * MS, WheelSpeeds { left: 1.0, right: 2.0 }, (0.1, 0.2), Torques::default());
    assert_eq!((fb.plant_mode, fb.last_command_seq, fb.last_command_receive_ns), (1, 7, START + 2 * MS));
}

#[test]
fn a_refused_command_is_counted_reported_and_changes_nothing() {
    let mut g = CommandGate::new(params(), START);
    let mut c = command(CommandMode::Track, 1, START);
    c.tau_l = f64::NAN;
    let (mode, events) = take(&mut g, &c, START);
    assert_eq!(mode, None);
    assert_eq!(events, [GateEvent::Refused { seq: 1, refusal: Refusal::NonFiniteTorque }]);
    assert_eq!((g.counts().commands_rejected, g.drive()), (1, Drive::IDLE));
}

#[test]
fn a_track_expires_one_nanosecond_after_its_validity() {
    let mut g = CommandGate::new(params(), START);
    let c = command(CommandMode::Track, 1, START);
    take(&mut g, &c, START);
    let mut events = Vec::new();
    g.expire(c.valid_until_ns, &mut |e| events.push(e));
    assert_eq!((g.drive().mode, events.len()), (PlantMode::Track, 0));
    g.expire(c.valid_until_ns + 1, &mut |e| events.push(e));
    assert_eq!(g.drive().mode, PlantMode::Expired);
    assert_eq!(events, [GateEvent::Expired { valid_until_ns: c.valid_until_ns }]);
    g.expire(c.valid_until_ns + 2, &mut |e| events.push(e));
    assert_eq!(g.counts().track_expiries, 1, "counted once");
}

#[test]
fn the_watchdog_trips_one_nanosecond_after_its_timeout_and_a_command_releases_it() {
    let mut g = CommandGate::new(params(), START);
    let arrival = START + 10 * MS;
    take(&mut g, &command(CommandMode::Stop, 1, arrival), arrival);
    let mut events = Vec::new();
    g.watchdog(arrival + 50 * MS, &mut |e| events.push(e));
    assert_eq!(g.drive().mode, PlantMode::Brake, "not at the timeout itself");
    g.watchdog(arrival + 50 * MS + 1, &mut |e| events.push(e));
    assert_eq!(g.drive().mode, PlantMode::Watchdog);
    assert_eq!(events, [GateEvent::WatchdogTripped { silent_ns: 50 * MS + 1 }]);
    g.watchdog(arrival + 100 * MS, &mut |e| events.push(e));
    assert_eq!(g.counts().watchdog_trips, 1, "one trip while it lasts");
    let (_, events) = take(&mut g, &command(CommandMode::Stop, 2, arrival + 101 * MS), arrival + 101 * MS);
    assert!(events.contains(&GateEvent::WatchdogReleased));
    assert_eq!(g.drive().mode, PlantMode::Brake);
}

#[test]
fn before_any_command_the_gate_idles_and_its_watchdog_does_not_trip() {
    let mut g = CommandGate::new(params(), START);
    g.watchdog(START + 10_000 * MS, &mut |_| panic!("tripped"));
    assert_eq!(g.drive(), Drive::IDLE);
}

#[test]
fn a_stop_with_an_old_stamp_does_not_make_later_tracks_look_out_of_order() {
    let mut g = CommandGate::new(params(), START);
    take(&mut g, &command(CommandMode::Stop, 1, START + 30 * MS), START + 30 * MS);
    let (mode, _) = take(&mut g, &command(CommandMode::Track, 2, START + 20 * MS), START + 21 * MS);
    assert_eq!(mode, Some(CommandMode::Track));
    let (mode, _) = take(&mut g, &command(CommandMode::Track, 3, START + 20 * MS), START + 22 * MS);
    assert_eq!(mode, None, "a TRACK not newer than the last accepted TRACK");
}

#[test]
fn in_fault_commands_are_counted_but_do_not_drive() {
    let mut g = CommandGate::new(params(), START);
    g.fault();
    let (mode, _) = take(&mut g, &command(CommandMode::Track, 1, START), START);
    assert_eq!(mode, Some(CommandMode::Track));
    assert_eq!((g.drive().mode, g.counts().commands_accepted), (PlantMode::Fault, 1));
    g.recover();
    assert_eq!(g.drive().mode, PlantMode::Brake);
}

#[test]
fn refusals_from_other_publishers_are_reported_at_most_once_a_second() {
    let mut g = CommandGate::new(params(), START);
    let mut events = Vec::new();
    for (refused, t) in [(1, START + 2000 * MS), (5, START + 2500 * MS), (9, START + 3001 * MS)] {
        g.unpaired(refused, t, &mut |e| events.push(e));
    }
    assert_eq!(events, [GateEvent::Unpaired { refused: 1 }, GateEvent::Unpaired { refused: 9 }]);
    g.finish_unpaired(12);
    assert_eq!(g.counts().commands_from_unpaired, 12);
}

#[test]
fn the_next_command_is_expected_a_period_after_the_last_valid_one() {
    let mut g = CommandGate::new(params(), START);
    assert_eq!(g.next_expected_command_ns(), None);
    take(&mut g, &command(CommandMode::Track, 1, START + MS), START + 2 * MS);
    assert_eq!(g.next_expected_command_ns(), Some(START + 5 * MS));
    // A refused command is no sign of the next.
    let mut late = command(CommandMode::Track, 2, START + MS);
    late.tau_l = f64::NAN;
    take(&mut g, &late, START + 4 * MS);
    assert_eq!(g.next_expected_command_ns(), Some(START + 5 * MS));
}
