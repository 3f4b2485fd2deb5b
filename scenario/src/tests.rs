//! One test per way a scenario file can be wrong: each must be refused with the file and the key.

use std::path::Path;

use crate::{ConfigError, Scenario};

const GOOD: &str = include_str!("../../scenarios/paper-experiment.toml");

fn parse(text: &str) -> Result<Scenario, ConfigError> {
    Scenario::parse(text, Path::new("bad.toml"))
}

/// Asserts the error names the file and `key`, and that its message contains `needle`.
fn assert_refused(text: &str, key: &str, needle: &str) {
    let err = parse(text).expect_err("a bad scenario was accepted");
    let message = err.to_string();
    assert_eq!(err.key(), key, "wrong key in: {message}");
    assert!(message.contains("bad.toml"), "file not named in: {message}");
    assert!(message.contains(key), "key not named in: {message}");
    assert!(message.contains(needle), "`{needle}` not in: {message}");
}

#[test]
fn both_paper_scenarios_load() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    for name in ["paper-experiment.toml", "paper-sim.toml"] {
        let s = Scenario::load(root.join("scenarios").join(name)).unwrap();
        assert_eq!(s.obstacles.len(), 1);
        assert_eq!(s.timing.control_rate_hz, 330.0);
        assert_eq!(s.controller, crate::Controller::default(), "{name} departs from the paper's gains");
    }
}

#[test]
fn unknown_key_is_an_error() {
    let text = GOOD.replace("k_rho = 2.0", "k_rho = 2.0\nk_roh = 2.0");
    assert_refused(&text, "controller.k_roh", "unknown field");
}

#[test]
fn unknown_section_is_an_error() {
    let text = format!("{GOOD}\n[controler]\nk_rho = 1.0\n");
    assert_refused(&text, "controler", "unknown field");
}

#[test]
fn missing_key_is_an_error() {
    let text = GOOD.replace("mass_kg = 1.0\n", "");
    assert_refused(&text, "robot", "missing field `mass_kg`");
}

#[test]
fn missing_section_is_an_error() {
    let text = GOOD.replace("[goal]", "[unused_goal]");
    let err = parse(&text).unwrap_err();
    assert!(err.to_string().contains("bad.toml"));
}

#[test]
fn negative_mass_is_rejected_with_reason() {
    let text = GOOD.replace("mass_kg = 1.0", "mass_kg = -1.0");
    assert_refused(&text, "robot.mass_kg", "must be a finite number > 0, got -1");
}

#[test]
fn slack_weight_below_one_is_rejected() {
    let text = GOOD.replace("\nm = 1.0", "\nm = 0.5");
    assert_refused(&text, "controller.m", ">= 1");
}

#[test]
fn wrong_type_is_an_error() {
    let text = GOOD.replace("mass_kg = 1.0", "mass_kg = \"heavy\"");
    assert_refused(&text, "robot.mass_kg", "expected f64");
}

#[test]
fn obstacle_errors_name_the_obstacle() {
    let text = GOOD.replace("radius_m = 0.2", "radius_m = 0.0");
    assert_refused(&text, "obstacles[0].radius_m", "> 0");
}

#[test]
fn hysteresis_must_be_ordered() {
    let text = GOOD.replace("hold_exit_radius_m = 0.01", "hold_exit_radius_m = 0.001");
    assert_refused(&text, "controller.hold_exit_radius_m", ">= arrival_radius_m");
}

#[test]
fn syntax_error_names_the_file() {
    let err = parse("[robot\nmass_kg = 1").unwrap_err();
    assert!(err.to_string().starts_with("bad.toml:"), "{err}");
}

#[test]
fn missing_file_names_the_file() {
    let err = Scenario::load("/nonexistent/scenario.toml").unwrap_err();
    assert!(err.to_string().contains("/nonexistent/scenario.toml"), "{err}");
}

#[test]
fn paper_scenarios_state_the_real_time_defaults() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let s = Scenario::load(root.join("scenarios/paper-experiment.toml")).unwrap();
    assert_eq!(s.plant, crate::Plant::default());
    assert_eq!(s.safe, crate::Safe::default());
    assert_eq!(s.daemon, crate::Daemon::default());
    assert_eq!(s.mocap, crate::Mocap::default());
    assert_eq!(s.supervisor, crate::Supervisor::default());
}

#[test]
fn unknown_wait_strategy_is_an_error() {
    let text = GOOD.replace("wait_strategy = \"block\"", "wait_strategy = \"yield\"");
    assert_refused(&text, "daemon.wait_strategy", "unknown variant");
}

#[test]
fn unknown_controller_is_rejected() {
    let text = GOOD.replace("controller = \"safe\"", "controller = \"pid\"");
    assert_refused(&text, "daemon.controller", "expected nominal, clf-qp, clf-cbf-qp or safe");
}

#[test]
fn a_duration_that_rounds_to_zero_ns_is_refused() {
    let text = GOOD.replace("pose_deadline_ms = 10.0", "pose_deadline_ms = 1e-9");
    assert_refused(&text, "daemon.pose_deadline_ms", "between 1 ns and one hour");
    let text = GOOD.replace("compute_budget_us = 1000.0", "compute_budget_us = 1e-4");
    assert_refused(&text, "daemon.compute_budget_us", "between 1 ns and one hour");
}

#[test]
fn a_duration_that_would_overflow_is_refused() {
    let text = GOOD.replace("watchdog_timeout_ms = 50.0", "watchdog_timeout_ms = 1e300");
    assert_refused(&text, "plant.watchdog_timeout_ms", "between 1 ns and one hour");
    let text = GOOD.replace("status_rate_hz = 10.0", "status_rate_hz = 1e-300");
    assert_refused(&text, "daemon.status_rate_hz", "between 1 ns and one hour");
    let text = GOOD.replace("latency_ms = 0.0", "latency_ms = 1e300");
    assert_refused(&text, "mocap.latency_ms", "at most one hour");
}

#[test]
fn a_cpu_number_past_the_kernels_cpu_set_is_refused() {
    let text = GOOD.replace("daemon_cpus = []", "daemon_cpus = [0, 1024]");
    assert_refused(&text, "realtime.daemon_cpus", "< 1024");
}

#[test]
fn epsilon_at_or_above_mu_is_refused() {
    let text = GOOD.replace("epsilon = 0.025", "epsilon = 0.05");
    assert_refused(&text, "controller.epsilon", "must be < mu");
}

#[test]
fn a_start_or_goal_inside_an_obstacle_is_refused() {
    let text = GOOD.replace("x_m = -1.08\ny_m = 1.37", "x_m = -0.6\ny_m = 0.45");
    assert_refused(&text, "initial", "inside obstacles[0]");
    let text = GOOD.replace("[goal]\nx_m = 0.0\ny_m = 0.0", "[goal]\nx_m = -0.6\ny_m = 0.3");
    assert_refused(&text, "goal", "inside obstacles[0]");
}

#[test]
fn deadlines_that_contradict_each_other_are_refused() {
    let text = GOOD.replace("pose_deadline_ms = 10.0", "pose_deadline_ms = 3.0");
    assert_refused(&text, "daemon.pose_deadline_ms", "must exceed a frame");
    let text = GOOD.replace("watchdog_timeout_ms = 50.0", "watchdog_timeout_ms = 12.0");
    assert_refused(&text, "plant.watchdog_timeout_ms", "longest silence of a working daemon");
    let text = GOOD.replace("feedback_max_age_ms = 20.0", "feedback_max_age_ms = 0.5");
    assert_refused(&text, "daemon.feedback_max_age_ms", "plant's tick");
}

#[test]
fn the_default_actuator_has_a_finite_torque_limit() {
    assert!(crate::Actuator::default().torque_limit_nm.is_finite());
}

#[test]
fn safe_speed_the_daemon_would_refuse_is_rejected() {
    let text = GOOD.replace("max_speed_mps = 1.0", "max_speed_mps = 3.5");
    assert_refused(&text, "safe.max_speed_mps", "below daemon.max_speed_mps");
}

#[test]
fn safe_hysteresis_out_of_order_is_rejected() {
    let text = GOOD.replace("block_exit_m = 0.12", "block_exit_m = 0.05");
    assert_refused(&text, "safe.block_exit_m", "must exceed block_entry_m");
}

#[test]
fn safe_hold_past_the_pose_age_is_rejected() {
    let text = GOOD.replace("hold_allowance_ms = 3.0", "hold_allowance_ms = 30.0");
    assert_refused(&text, "safe.hold_allowance_ms", "must end within daemon.pose_max_age_ms");
}

#[test]
fn safe_with_a_weaker_plant_brake_is_rejected() {
    let text = GOOD.replace("brake_torque_nm = 0.5 ", "brake_torque_nm = 0.2 ");
    assert_refused(&text, "plant.brake_torque_nm", "must brake at least as hard");
}

#[test]
fn safe_with_a_dead_zone_is_rejected() {
    let text = GOOD.replace("dead_zone_nm = 0.0", "dead_zone_nm = 0.01");
    assert_refused(&text, "actuator.dead_zone_nm", "needs 0");
}

#[test]
fn safe_with_friction_is_rejected() {
    let text = GOOD.replace("viscous_friction_nms = 0.0", "viscous_friction_nms = 0.001");
    assert_refused(&text, "actuator.viscous_friction_nms", "needs 0");
}

#[test]
fn safe_brake_above_the_motor_limit_is_rejected() {
    let text = GOOD.replace("brake_torque_nm = 0.5 ", "brake_torque_nm = 0.8 ");
    assert_refused(&text, "plant.brake_torque_nm", "within actuator.torque_limit_nm");
}

#[test]
fn safe_start_within_the_margin_is_rejected() {
    // The obstacle at (-0.6, 0.4), radius 0.2: a start 5 mm off its boundary.
    let text = GOOD.replace("x_m = -1.08\ny_m = 1.37", "x_m = -0.395\ny_m = 0.4");
    assert_refused(&text, "initial", "within safe.margin_m");
}

const VRPN: &str = include_str!("../../scenarios/vrpn-sim.toml");

#[test]
fn the_vrpn_example_loads() {
    let s = parse(VRPN).unwrap();
    assert_eq!(s.mocap.source, crate::MocapSource::Vrpn);
    assert_eq!((s.mocap.frame.up_axis, s.mocap.frame.unit_m), (crate::UpAxis::Y, 0.001));
}

#[test]
fn a_bad_vrpn_server_is_refused() {
    let text = VRPN.replace(r#"server = "localhost:3883""#, r#"server = "localhost:70000""#);
    assert_refused(&text, "mocap.vrpn.server", "port");
    let text = VRPN.replace(r#"server = "localhost:3883""#, r#"server = "udp://vicon""#);
    assert_refused(&text, "mocap.vrpn.server", "is not [tcp://]host[:port]");
}

#[test]
fn the_simulated_vrpn_server_must_be_local() {
    let text = VRPN.replace(r#"server = "localhost:3883""#, r#"server = "vicon.lab""#);
    assert_refused(&text, "mocap.vrpn.simulated_server", "must be localhost");
}

#[test]
fn tracked_bodies_need_their_own_ids() {
    let text = format!("{VRPN}\n[[mocap.vrpn.others]]\ntracker = \"Box\"\nbody_id = 1\nclass = \"object\"\n");
    assert_refused(&text, "mocap.vrpn.others[0].body_id", "already used");
    let text = format!("{VRPN}\n[[mocap.vrpn.others]]\ntracker = \"Box\"\nbody_id = 2\nclass = \"object\"\n");
    assert_eq!(parse(&text).unwrap().mocap.vrpn.others[0].body_id, 2);
}

#[test]
fn an_unknown_up_axis_and_a_bad_unit_are_refused() {
    assert_refused(
        &VRPN.replace(r#"up_axis = "y""#, r#"up_axis = "x""#),
        "mocap.frame.up_axis",
        "unknown variant",
    );
    assert_refused(&VRPN.replace("unit_m = 0.001", "unit_m = 0.0"), "mocap.frame.unit_m", "> 0");
}

#[test]
fn a_replay_needs_a_readable_file_and_a_sane_rate() {
    let text = GOOD.replace("source = \"sim\"", "source = \"replay\"");
    let missing = format!("{text}\n[mocap.replay]\nfile = \"no/such/poses.csv\"\n");
    assert_refused(&missing, "mocap.replay.file", "no/such/poses.csv is not a readable file");
    let fast = format!("{text}\n[mocap.replay]\nfile = \"Cargo.toml\"\nrate = 1000.0\n");
    assert_refused(&fast, "mocap.replay.rate", "must be in [0.01, 100]");
}

#[test]
fn a_vrpn_reconnection_faster_than_the_pose_deadline_is_refused() {
    let text = VRPN.replace("[mocap.vrpn]", "[mocap.vrpn]\nreconnect_min_ms = 5.0");
    assert_refused(&text, "mocap.vrpn.reconnect_min_ms", "must exceed daemon.pose_deadline_ms");
}

#[test]
fn recorder_keys_are_validated() {
    for (key, value, needle) in [
        ("live_host", "\"\"", "address"),
        ("live_port", "0", "port"),
        ("flush_interval_ms", "0", "> 0"),
        ("scene_rate_hz", "2000", "at most plant.rate_hz"),
        ("path_window_s", "-1", "> 0"),
    ] {
        assert_refused(&format!("{GOOD}\n[recorder]\n{key} = {value}\n"), &format!("recorder.{key}"), needle);
    }
    let s = parse(&format!("{GOOD}\n[recorder]\nlive = true\nlive_port = 9000\n")).unwrap();
    assert!(s.recorder.live && s.recorder.enabled);
    assert_eq!(s.recorder.live_port, 9000);
}

const PERSON: &str = "\n[[bodies.simulated]]\nclass = \"person\"\nmotion = \"waypoints\"\npoints_m = [[1.0, -2.0], [1.0, 2.0]]\nspeed_mps = 1.2\n";

#[test]
fn a_simulated_body_loads_with_its_class() {
    let s = parse(&format!("{GOOD}{PERSON}")).unwrap();
    let b = &s.bodies.simulated[0];
    assert_eq!(b.class, crate::BodyClass::Person);
    assert_eq!(b.motion.speed_mps(), 1.2);
    assert_eq!(s.bodies.limits(b.class).max_speed_mps, 1.6);
}

#[test]
fn bodies_need_the_safe_controller() {
    let text = format!("{GOOD}{PERSON}").replace("controller = \"safe\"", "controller = \"clf-cbf-qp\"");
    assert_refused(
        &text,
        "daemon.controller",
        "must be \"safe\" where the motion capture reports other bodies",
    );
    // Without bodies, the paper's laws run as before.
    parse(&GOOD.replace("controller = \"safe\"", "controller = \"clf-cbf-qp\"")).unwrap();
}

#[test]
fn a_body_faster_than_its_class_is_refused() {
    let text = format!("{GOOD}{PERSON}").replace("speed_mps = 1.2", "speed_mps = 2.0");
    assert_refused(&text, "bodies.simulated[0].speed_mps", "faster than its class");
    let text = format!(
        "{GOOD}\n[[bodies.simulated]]\nclass = \"object\"\nmotion = \"constant-velocity\"\nstart_m = [0.0, 1.0]\nvelocity_mps = [0.4, 0.4]\n"
    );
    assert_refused(&text, "bodies.simulated[0].velocity_mps", "bodies.object.max_speed_mps");
}

#[test]
fn an_unknown_body_class_or_motion_is_refused() {
    let text = format!("{GOOD}{PERSON}").replace("\"person\"", "\"dog\"");
    assert_refused(&text, "bodies.simulated[0].class", "expected one of person, robot, object");
    let text = format!("{GOOD}{PERSON}").replace("\"waypoints\"", "\"teleport\"");
    let message = parse(&text).unwrap_err().to_string();
    assert!(message.contains("teleport") && message.contains("bad.toml"), "{message}");
    let text = format!("{GOOD}{PERSON}").replace("speed_mps = 1.2", "speed_mps = 1.2\nsped_mps = 1.0");
    let message = parse(&text).unwrap_err().to_string();
    assert!(message.contains("unknown field `sped_mps`"), "{message}");
}

#[test]
fn body_class_limits_are_validated() {
    let text = format!(
        "{GOOD}\n[bodies.person]\nradius_m = 0.45\nmax_speed_mps = 0.0\nmargin_m = 0.3\nlost_after_ms = 500\n"
    );
    assert_refused(&text, "bodies.person.max_speed_mps", "> 0");
    let text = format!("{GOOD}\n[bodies.volume]\nx_min_m = 1.0\nx_max_m = -1.0\n");
    assert_refused(&text, "bodies.volume.x_max_m", "must be > x_min_m");
    let text = format!(
        "{GOOD}\n[[bodies.simulated]]\nclass = \"robot\"\nmotion = \"waypoints\"\npoints_m = []\nspeed_mps = 0.5\n"
    );
    assert_refused(&text, "bodies.simulated[0].points_m", "at least one point");
}

#[test]
fn a_vrpn_body_on_a_tracker_already_tracked_is_refused() {
    let body =
        |id: u32| format!("\n[[mocap.vrpn.others]]\ntracker = \"Box\"\nbody_id = {id}\nclass = \"object\"\n");
    let text = format!("{VRPN}{}{}", body(2), body(3));
    assert_refused(&text, "mocap.vrpn.others[1].tracker", "Box sensor 0 is already tracked");
    let text = format!("{VRPN}{}", body(2).replace("\"Box\"", "\"Robot\""));
    assert_refused(&text, "mocap.vrpn.others[0].tracker", "already tracked");
    // Another sensor of the same tracker is another body.
    parse(&format!("{VRPN}{}{}", body(2), body(3).replace("body_id = 3", "body_id = 3\nsensor = 1")))
        .unwrap();
}

#[test]
fn a_vrpn_body_must_name_its_class() {
    let text = format!("{VRPN}\n[[mocap.vrpn.others]]\ntracker = \"Box\"\nbody_id = 2\n");
    let message = parse(&text).unwrap_err().to_string();
    assert!(message.contains("mocap.vrpn.others[0]") && message.contains("class"), "{message}");
}
