//! The system in virtual time: every fault of the suite held to its exact bound, a seed
//! replayed bit for bit, the fault table of `docs/faults.md` as the suite gives it, and the
//! random schedules.

use system_sim::suite::{assert_case, odrive_scenario, scenario};
use system_sim::{config::SimConfig, kernel, schedule, suite, vopr};

/// The scenario files the cases and the schedules are drawn on, as a replay names them.
const SCENARIO: &str = "scenarios/paper-experiment.toml";
const ODRIVE_SCENARIO: &str = "scenarios/odrive-emulated.toml";

macro_rules! fault_tests {
    ($($name:ident)*) => {$(
        #[test]
        fn $name() {
            assert_case(stringify!($name));
        }
    )*};
}

fault_tests! {
    pose_dropout pose_stream_frozen pose_capture_time_in_the_future pose_capture_time_going_backwards
    pose_frame_number_repeated pose_nan pose_inf pose_position_jump pose_yaw_jump pose_not_tracked
    pose_burst pose_frames_reordered pose_frame_numbers_reset pose_just_inside_the_deadline
    pose_just_past_the_deadline wheel_feedback_stops wheel_feedback_goes_stale lying_commands
    daemon_compute_overrun mocap_bridge_sigkill mocap_bridge_sigkill_restarted mocap_bridge_sigstop_sigcont
    mocap_bridge_sigterm daemon_sigkill daemon_sigkill_restarted daemon_sigstop_sigcont daemon_sigterm
    plant_sigkill plant_sigkill_restarted plant_sigstop_sigcont plant_sigterm
    actuator_sigkill actuator_sigkill_restarted actuator_sigstop_sigcont
}

#[test]
fn every_case_of_the_suite_has_its_test() {
    let source = include_str!("virtual_time.rs");
    for c in suite::CASES {
        assert!(source.contains(&format!(" {}", c.name)), "case {} has no test", c.name);
    }
}

#[test]
fn a_seed_replays_bit_for_bit() {
    let s = scenario();
    let faults = schedule::parse(
        "pause:daemon@1.5+120,dropout@2+40,kill:mocap-bridge@2.5+150,link-delay:command@3+200=2",
    )
    .unwrap();
    let cfg = SimConfig { duration_ns: 5_000_000_000, seed: 7, ..SimConfig::default() };
    let a = kernel::run(&s, &cfg, &faults);
    let b = kernel::run(&s, &cfg, &faults);
    // Every message that travelled, field by field to the bit, and when.
    assert_eq!(a.digest, b.digest);
    assert_eq!(a.commands.len(), b.commands.len());
    // Another seed draws other stream ids: another digest.
    let c = kernel::run(&s, &SimConfig { seed: 8, ..cfg }, &faults);
    assert_ne!(a.digest, c.digest);
}

#[test]
fn the_fault_table_of_the_docs_is_the_suites() {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../docs/faults.md");
    let doc = std::fs::read_to_string(path).unwrap();
    let table = suite::table().unwrap_or_else(|e| panic!("{e}"));
    let want = suite::with_table(&doc, &table).unwrap();
    assert!(
        doc == want,
        "docs/faults.md's fault table is stale: run `system-sim fault-table --write docs/faults.md`"
    );
}

/// The commit's seed (so a failure in CI replays from the hash), or `VOPR_SEED`.
fn commit_seed() -> u64 {
    if let Ok(s) = std::env::var("VOPR_SEED") {
        return s.parse().unwrap_or_else(|_| panic!("VOPR_SEED={s} is not a number"));
    }
    let head = std::process::Command::new("git")
        .args(["rev-parse", "HEAD"])
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .ok()
        .filter(|o| o.status.success())
        .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string());
    head.and_then(|h| u64::from_str_radix(&h[..16.min(h.len())], 16).ok()).unwrap_or_else(|| {
        eprintln!("no git commit to seed from: VOPR seeds from 1 (set VOPR_SEED to choose)");
        1
    })
}

/// One in this many of the schedules runs with an ODrive behind the actuator.
const ODRIVE_ONE_IN: u64 = 5;

#[test]
fn ten_thousand_random_schedules_break_no_invariant() {
    let count: u64 = std::env::var("VOPR_COUNT").map_or(10_000, |c| c.parse().expect("VOPR_COUNT"));
    let seed = commit_seed();
    let started = std::time::Instant::now();
    let with_odrive = count / ODRIVE_ONE_IN;
    let mut failures = vopr::run_many(&scenario(), SCENARIO, seed, count - with_odrive);
    // The seeds after the plant's, so that no schedule is drawn twice on the two systems.
    let after = seed.wrapping_add(count - with_odrive);
    failures.extend(vopr::run_many(&odrive_scenario(), ODRIVE_SCENARIO, after, with_odrive));
    println!(
        "VOPR: {count} schedules of {} s from seed {seed} ({with_odrive} with an ODrive) in {:.1} s",
        vopr::DURATION_NS as f64 * 1e-9,
        started.elapsed().as_secs_f64()
    );
    for f in &failures {
        println!("VOPR FAILURE seed {}: {}\n  replay: {}", f.seed, f.faults, f.command);
        for v in &f.violations {
            println!("  {v}");
        }
    }
    assert!(
        failures.is_empty(),
        "{} of {count} schedules failed (above, each with its replay)",
        failures.len()
    );
}

/// What the generator draws is a schedule the kernel takes: the processes of the system, the
/// faults something carries out.
#[test]
fn every_drawn_schedule_is_one_the_kernel_takes() {
    for base in [scenario(), odrive_scenario()] {
        for seed in 0..2_000 {
            let s = vopr::Schedule::draw(&base, seed, None);
            if let Err(e) = schedule::check(&s.faults, base.hardware.interface) {
                panic!("seed {seed}: {e}");
            }
        }
    }
}

/// The schedules that found real bugs, shrunk: seed, the faults kept, the faults they are (so a
/// change of the generator that would make the seed test something else fails here), and the
/// bug. Each failed with its fix undone (`docs/simulation.md`, "What VOPR and the suite found").
const REGRESSIONS: &[(u64, &[usize], &str, &str)] = &[
    (
        4984,
        &[1],
        "term:mocap-bridge@0.9911790260000001+69",
        "a pose taken with its stream's end counted towards the next stream's recovery",
    ),
    (5034, &[2], "term:mocap-bridge@0.312494207+60", "the same, the bridge terminated earlier"),
    (
        6622,
        &[1, 3],
        "repeat-frame@0.404767449+117,term:mocap-bridge@0.533504227+153",
        "the same, after repeated frames",
    ),
    (
        14554,
        &[1, 4, 5],
        "repeat-frame@1.344878964+73,kill:plant-sim@0.8742300110000001+476,lie@1.148174241+22",
        "a repeated frame number taken as a jump ahead refused every true frame after it",
    ),
    (
        19421,
        &[0, 2, 3],
        "kill:plant-sim@0.8799198720000001+490,lie@0.9944514760000001+80,repeat-frame@1.314598747+69",
        "the same, in another order",
    ),
    (
        1273154565207650756,
        &[0],
        "term:plant-sim@1.019532891+249",
        "the check: a robot a coast left inside the margin set off 1e-12 m deeper (the filter's rounding)",
    ),
    (
        5777163693465283663,
        &[2, 3],
        "reorder@1.517421646+157,compute@1.366737861+369=1248.0817860122306/39",
        "the check: a late frame refused after the acting pose was taken counted inside its recovery run",
    ),
];

#[test]
fn the_schedules_that_found_bugs_break_no_invariant() {
    let base = scenario();
    for &(seed, keep, faults, bug) in REGRESSIONS {
        let s = vopr::Schedule::draw(&base, seed, Some(keep));
        assert_eq!(
            schedule::to_text(&s.faults),
            faults,
            "seed {seed}: the generator changed; find the seeds again"
        );
        let v = vopr::judge(&s);
        assert!(v.is_empty(), "seed {seed} ({bug}) fails again: {v:#?}");
    }
}

/// The core modules: the processes' logic the simulation runs (and the controller they call).
const CORES: &[&str] = &[
    "daemon/src/core.rs",
    "daemon/src/bodies.rs",
    "daemon/src/safety.rs",
    "daemon/src/validation.rs",
    "daemon/src/events.rs",
    "plant-sim/src/core.rs",
    "plant-sim/src/dynamics.rs",
    "plant-sim/src/emulator/device.rs",
    "plant-sim/src/emulator/robot.rs",
    "actuator/src/core.rs",
    "actuator/src/gate.rs",
    "actuator/src/command.rs",
    "mocap-bridge/src/core.rs",
    "mocap-bridge/src/pacing.rs",
    "mocap-bridge/src/outlet.rs",
    "mocap-bridge/src/faults.rs",
    "mocap-bridge/src/source.rs",
    "controller/src",
];

/// What no core may name: a clock, a sleep, a thread, the operating system's randomness, a map
/// whose iteration order is random, a log, the file system, the network, the environment.
const FORBIDDEN: &[&str] = &[
    "monotonic_ns",
    "realtime_ns",
    "Instant",
    "SystemTime",
    "sleep",
    "std::thread",
    "rand::random",
    "rand::rng()",
    "thread_rng",
    "OsRng",
    "from_entropy",
    "HashMap",
    "HashSet",
    "tracing",
    "println!",
    "eprintln!",
    "std::fs",
    "std::net",
    "std::io",
    "std::env",
    "libc",
];

/// The cores read no clock but the one they are given, sleep never, draw no randomness of the
/// operating system, iterate no randomly ordered map and log nothing: what a simulation needs of
/// them to be exact and deterministic. (Clippy's `disallowed_methods` and `disallowed_types`,
/// configured in `clippy.toml` and denied in each core module, tell a developer the same; this
/// check runs with the tests.) Code under `#[cfg(test)]` and comments are not the core's.
#[test]
fn no_core_reads_a_clock_sleeps_draws_os_randomness_or_logs() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let mut files = Vec::new();
    for c in CORES {
        let path = root.join(c);
        if path.is_dir() {
            let mut stack = vec![path];
            while let Some(dir) = stack.pop() {
                for e in std::fs::read_dir(&dir).unwrap() {
                    let p = e.unwrap().path();
                    if p.is_dir() {
                        stack.push(p);
                    } else if p.extension().is_some_and(|x| x == "rs") {
                        files.push(p);
                    }
                }
            }
        } else {
            files.push(path);
        }
    }
    let mut found = Vec::new();
    for f in &files {
        let text = std::fs::read_to_string(f).unwrap_or_else(|e| panic!("{}: {e}", f.display()));
        let code = text.split("#[cfg(test)]").next().unwrap();
        for (n, line) in code.lines().enumerate() {
            let line = line.split("//").next().unwrap();
            for word in FORBIDDEN.iter().filter(|w| line.contains(*w)) {
                found.push(format!("{}:{}: `{word}`: {}", f.display(), n + 1, line.trim()));
            }
        }
    }
    assert!(files.len() > CORES.len(), "the core files were not found");
    assert!(found.is_empty(), "a core names what it must not:\n{}", found.join("\n"));
}
