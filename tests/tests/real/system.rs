//! The real processes, as a lab runs them: what only real processes can show. Each test asserts
//! what a pause of the machine cannot change (what was sent, refused, counted, left behind, and
//! the invariants judged by the processes' own stamps: `system_sim::check::stall_proof`); the
//! timings it sees are printed as figures. Every bound is the virtual-time suite's
//! (`system-sim/tests/virtual_time.rs`), every reaction time the fault benchmark's.

use std::time::Duration;

use ipc_types::messages::{CommandMode, Message, MocapPose, PlantMode, StopReason, TorqueCommand, quality};
use ipc_types::nodes;
use ipc_types::services::Ipc;
use system_sim::digest::Digest;
use system_sim::recorded::{self, Messages};
use tests::system::{Harness, assert_invariants, bins, eventually, experiment, report, serial, supervisor};

/// Commands equal to the bit (NaN included), field by field.
fn same(a: &TorqueCommand, b: &TorqueCommand) -> bool {
    let of = |c: &TorqueCommand| {
        let mut d = Digest::default();
        d.add(0, 0, c);
        d.value()
    };
    of(a) == of(b)
}

/// The main job: `./supervise.sh` on the experiment scenario. Every process exits 0, nothing is
/// left in iceoryx2, the last command is the daemon's shutdown STOP, the recording passes every
/// invariant that holds whatever the machine did, and the daemon's journal, replayed through a
/// new core with the recorded poses and feedback, publishes every command the run published,
/// bit for bit: the core the simulation runs is the one that ran.
#[test]
fn main_job_passes_the_invariants_and_replays_bit_for_bit() {
    let _serial = serial();
    let (path, s) = experiment();
    let h = Harness::new("mainjob");
    let (run, summary) = h.supervise(&path, 6);
    for name in ["plant-sim", "daemon", "mocap-bridge", "recorder"] {
        assert_eq!(summary["exit_status"][name]["status"], 0, "{name}: {summary}");
    }
    assert_eq!(h.leftovers(), Vec::<String>::new(), "iceoryx2 resources left after a clean stop");
    let messages = Messages::of_recording(&run).unwrap();
    let commands = {
        let mut c = messages.commands.clone();
        c.sort_by_key(|c| c.publish_time_ns);
        c
    };
    let last = commands.last().expect("no commands");
    assert_eq!((last.mode, last.stop_reason), (CommandMode::Stop as u8, StopReason::Shutdown as u8));
    assert_eq!(summary["recording"]["seq_gaps"], 0, "the recording lost commands: {summary}");
    assert_invariants(messages.clone(), &run, &s);

    let replayed = recorded::replay(&messages, &run, &s).unwrap();
    // The shell's own STOP on its way out (numbered 0) goes past the core.
    let published: Vec<&TorqueCommand> = commands.iter().filter(|c| c.seq != 0).collect();
    assert_eq!(replayed.len(), published.len(), "the replay published another number of commands");
    for (r, p) in replayed.iter().zip(&published) {
        assert!(same(r, p), "the replay differs:\n replayed {r:?}\n recorded {p:?}");
    }
    println!(
        "main job: {} commands replayed bit for bit; parked {}, final rho {} m, min clearance {} m, {} deadline misses (figures, not judged)",
        replayed.len(),
        summary["parked"],
        summary["final_rho_m"],
        summary["min_obstacle_clearance_m"],
        summary["deadline_misses"]
    );
}

/// Whether process `pid` is stopped (SIGSTOP has taken effect).
fn stopped(pid: i32) -> bool {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).unwrap_or_default();
    // The state follows the parenthesised command name.
    stat.rsplit(')').next().and_then(|rest| rest.split_whitespace().next()) == Some("T")
}

/// A SIGSTOPped subscriber, against the simulation's link model: while the daemon is stopped, this
/// test, as the run's bridge, publishes 20 poses; after SIGCONT the daemon takes exactly the
/// newest 8 (the topic's depth; iceoryx2's safe overflow drops the oldest), in order, and the
/// simulation's link, given the same 20, hands over the same 8. Nothing here depends on timing:
/// the daemon cannot run while stopped, and the test publishes nothing more until it answered.
#[test]
fn a_stopped_daemon_takes_the_poses_the_link_model_says_it_keeps() {
    use system_sim::link::{Delay, Link};
    let _serial = serial();
    let (path, s) = experiment();
    let h = Harness::new("overflow");
    let (scenario, dir) = (path.to_str().unwrap(), h.dir.to_str().unwrap());
    let mut plant = h.spawn("plant-sim", "plant-sim", &["run", "--scenario", scenario, "--run-dir", dir]);
    h.wait_ready::<ipc_types::messages::PlantState>();
    let mut daemon = h.spawn("daemon", "daemon", &["--scenario", scenario, "--run-dir", dir]);
    h.wait_ready::<TorqueCommand>();
    let bridge = Ipc::paired(nodes::MOCAP_BRIDGE, &h.namespace, &h.token).unwrap();
    let poses = bridge.sender::<MocapPose>().unwrap();
    let ipc = Ipc::in_namespace("test-commands", &h.namespace).unwrap();
    let commands = ipc.recording_receiver::<TorqueCommand>().unwrap();
    let status = ipc.recording_receiver::<ipc_types::messages::DaemonStatus>().unwrap();
    // Poses the daemon took by its newest status (one every 100 ms), and when it was sent.
    let mut took = (0, 0);
    let mut taken_by_status = || {
        while let Some(s) = status.receive().unwrap() {
            took = (s.poses_accepted + s.poses_rejected, s.time_ns);
        }
        took
    };
    let pose = |frame: u64| {
        let now = ipc_types::clock::monotonic_ns();
        MocapPose {
            layout_version: MocapPose::LAYOUT_VERSION,
            body_id: 1,
            stream_id: 9,
            frame,
            capture_time_ns: now,
            publish_time_ns: now,
            x: s.initial.x_m,
            y: s.initial.y_m,
            yaw: s.initial.theta_rad,
            quality: quality::VALID,
            ..Default::default()
        }
    };
    // The daemon is taking poses.
    let mut frame = 0;
    let mut answered_at = None;
    let mut answered = |frame: u64| {
        while let Some(c) = commands.receive().unwrap() {
            if c.pose_frame == frame && c.pose_receive_time_ns != 0 {
                answered_at = Some(c.publish_time_ns);
            }
        }
        answered_at.is_some()
    };
    eventually("the daemon answers a pose", || {
        frame += 1;
        poses.send(&pose(frame)).unwrap();
        std::thread::sleep(Duration::from_millis(3));
        answered(frame)
    });
    let answered_at = answered_at.expect("answered");
    let mut before = 0;
    // A status sent after that answer counts every pose taken: nothing more is sent.
    eventually("a status after the answer", || {
        let (n, at) = taken_by_status();
        before = n;
        at > answered_at
    });
    let pid = daemon.pid().unwrap();
    daemon.signal(libc::SIGSTOP);
    eventually("SIGSTOP takes effect", || stopped(pid));
    let first = frame + 1;
    let sent: Vec<u64> = (first..first + 20).collect();
    for &f in &sent {
        poses.send(&pose(f)).unwrap();
    }
    daemon.signal(libc::SIGCONT);
    // Whatever it decides of each (the newest are accepted, older ones may be too old), it
    // takes what its buffer kept, and nothing more comes.
    let depth = MocapPose::QOS.buffer as u64;
    eventually("the daemon takes what its buffer kept", || taken_by_status().0 >= before + depth);
    daemon.signal(libc::SIGTERM);
    assert!(daemon.wait(Duration::from_secs(10)).success());
    plant.signal(libc::SIGTERM);
    assert!(plant.wait(Duration::from_secs(10)).success());

    // What the daemon took of the 20, in its journal.
    let inputs = daemon::journal::read(&h.dir.join(daemon::journal::FILE)).unwrap();
    let taken: Vec<u64> = inputs
        .iter()
        .filter_map(|i| match i {
            daemon::events::Input::Pose(Some(t)) if t.id.number >= first => Some(t.id.number),
            _ => None,
        })
        .collect();
    let mut link = Link::new(depth as usize, MocapPose::QOS.history, Delay::Fixed(0));
    link.subscribe();
    let mut rng = <rand::rngs::StdRng as rand::SeedableRng>::seed_from_u64(1);
    for &f in &sent {
        link.send(0, f, &mut rng);
    }
    link.arrive(0);
    let model: Vec<u64> = std::iter::from_fn(|| link.take()).collect();
    println!("sent {sent:?} while stopped; the daemon took {taken:?}; the link model keeps {model:?}");
    assert_eq!(model.len() as u64, depth);
    assert_eq!(taken, model, "real iceoryx2 and the link model differ");
}

/// The pids the supervisor reported for its processes ("<name> ready (pid N)").
fn supervised_pids(out: &str) -> Vec<i32> {
    out.lines().filter_map(|l| l.split("(pid ").nth(1)?.trim_end_matches(')').parse().ok()).collect()
}

fn alive(pid: i32) -> bool {
    // SAFETY: signal 0 only checks that the process exists.
    unsafe { libc::kill(pid, 0) == 0 }
}

/// The last command the daemon published, from its `commands.csv`: (mode, stop reason).
fn last_command(dir: &std::path::Path) -> (String, String) {
    let text = std::fs::read_to_string(dir.join("commands.csv")).expect("commands.csv");
    let f: Vec<String> = text.lines().last().unwrap().split(',').map(String::from).collect();
    (f[2].clone(), f[3].clone())
}

/// Ctrl-C in a terminal signals the supervisor's whole process group, once or twice in a row:
/// the processes are still stopped in order (the daemon's last command a STOP on shutdown), the
/// run is summarised, and nothing is left running or in shared memory.
#[test]
fn ctrl_c_to_the_process_group_stops_every_process_with_a_stop() {
    use std::os::unix::process::CommandExt;
    let _serial = serial();
    bins();
    for presses in [1, 2] {
        let h = Harness::new(&format!("ctrlc{presses}"));
        let run_dir = h.dir.join("run");
        let out_path = h.dir.join("supervise.out");
        let out = std::fs::File::create(&out_path).unwrap();
        let mut sup = supervisor();
        // As a terminal's shell starts it: SIGINT at its default (a test runner started in the
        // background may hand it down ignored, and a shell cannot trap a signal ignored at entry).
        // SAFETY: only async-signal-safe calls between fork and exec.
        unsafe {
            sup.pre_exec(|| {
                libc::signal(libc::SIGINT, libc::SIG_DFL);
                Ok(())
            })
        };
        let mut sup = sup
            .args(["--run-dir", run_dir.to_str().unwrap()])
            .env(ipc_types::services::NAMESPACE_ENV, &h.namespace)
            .process_group(0)
            .stdout(out.try_clone().unwrap())
            .stderr(out)
            .spawn()
            .unwrap();
        let pgid = sup.id() as i32;
        // If an assertion below fails, the supervisor still gets its SIGTERM: its EXIT trap
        // stops the processes it started (they run in sessions of their own).
        let _stop_on_failure = StopOnDrop(pgid);
        eventually("the supervisor reports every process ready", || {
            std::fs::read_to_string(&out_path).unwrap().contains("all processes ready")
        });
        std::thread::sleep(Duration::from_millis(500));
        for _ in 0..presses {
            // SAFETY: kill(2) on the process group of our own child, as a terminal's Ctrl-C.
            unsafe { libc::kill(-pgid, libc::SIGINT) };
            std::thread::sleep(Duration::from_millis(30));
        }
        let mut status = None;
        eventually("the supervisor exits", || {
            status = sup.try_wait().unwrap();
            status.is_some()
        });
        let text = std::fs::read_to_string(&out_path).unwrap();
        println!("{text}");
        let pids = supervised_pids(&text);
        assert_eq!(pids.len(), 5, "the recorder, the three processes and the stall probe: {text}");
        assert!(pids.iter().all(|&p| !alive(p)), "{presses} Ctrl-C: processes left running: {pids:?}");
        assert!(status.unwrap().success(), "{presses} Ctrl-C: supervise.sh {status:?}");
        assert_eq!(last_command(&run_dir), ("STOP".into(), "shutdown".into()), "{presses} Ctrl-C");
        let summary = report(&run_dir, "summary.json");
        for name in ["plant-sim", "daemon", "mocap-bridge"] {
            assert_eq!(summary["exit_status"][name]["status"], 0, "{name}: {summary}");
        }
        assert_eq!(h.leftovers(), Vec::<String>::new());
    }
}

/// The daemon's loop dying (a panic) still sends STOP on its way out, and the plant brakes.
#[test]
fn a_panicking_daemon_sends_stop_on_its_way_out() {
    let _serial = serial();
    let (path, s) = experiment();
    let h = Harness::new("panic");
    let rec = h.record();
    let mut sys = h.start_system_with(&path, &[], &["--inject-panic-after-steps", "300"], &[]);
    let status = sys.daemon.wait(Duration::from_secs(60));
    let ipc = Ipc::in_namespace("test-braking", &h.namespace).unwrap();
    let feedback = ipc.receiver::<ipc_types::messages::ActuatorFeedback>().unwrap();
    eventually("the plant brakes", || {
        std::iter::from_fn(|| feedback.receive().unwrap()).any(|f| f.plant_mode != PlantMode::Track as u8)
    });
    let rec = rec.finish();
    let statuses = sys.stop();
    assert_eq!(status.code(), Some(101), "the daemon did not panic by itself: {status:?}");
    assert!(h.log("daemon").contains("FAULT INJECTION: panic"), "{}", h.log("daemon"));
    assert!(statuses[0].success() && statuses[2].success(), "{statuses:?}");
    let cmds = rec.commands();
    let last = cmds.last().expect("no commands");
    assert_eq!(
        (last.mode, last.stop_reason),
        (CommandMode::Stop as u8, StopReason::Shutdown as u8),
        "{last:?}"
    );
    rec.assert_invariants(&h.dir, &s);
}

/// A daemon whose telemetry cannot be written (its command log on a full disk) loses its
/// telemetry thread: it must not drive on unseen, but stop the robot and exit with an error.
#[test]
fn a_daemon_that_loses_its_telemetry_stops_and_exits() {
    let _serial = serial();
    let (path, _) = experiment();
    let h = Harness::new("telemetry-dead");
    std::os::unix::fs::symlink("/dev/full", h.dir.join("commands.csv")).unwrap();
    let rec = h.record();
    let mut sys = h.start_system(&path);
    let status = sys.daemon.wait(Duration::from_secs(60));
    let rec = rec.finish();
    sys.stop();
    assert_eq!(status.code(), Some(1), "the daemon did not exit by itself on an error: {status:?}");
    assert!(h.log("daemon").contains("telemetry"), "{}", h.log("daemon"));
    let last = *rec.commands().last().expect("no commands");
    assert_eq!(last.mode, CommandMode::Stop as u8, "{last:?}");
}

/// Sends SIGTERM to a supervisor and reaps it (waiting up to 15 s) when dropped, unless it is
/// gone already.
struct StopOnDrop(i32);

impl Drop for StopOnDrop {
    fn drop(&mut self) {
        // SAFETY: kill(2) with signal 0 (a probe) and SIGTERM on our own child's pid.
        if unsafe { libc::kill(self.0, 0) } != 0 {
            return;
        }
        unsafe { libc::kill(self.0, libc::SIGTERM) };
        let start = std::time::Instant::now();
        // SAFETY: waitpid(2) on our own child, without blocking.
        while unsafe { libc::waitpid(self.0, std::ptr::null_mut(), libc::WNOHANG) } == 0
            && start.elapsed() < Duration::from_secs(15)
        {
            std::thread::sleep(Duration::from_millis(50));
        }
    }
}
