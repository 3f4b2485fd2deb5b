//! Signals to each real process, as a lab's operator or a crash sends them: SIGSTOP and SIGCONT,
//! SIGKILL and a restart, SIGTERM. Each step asserts what a pause of the machine cannot change
//! (the reason the daemon stopped for, that it acts again, exit codes, what is left behind, the
//! invariants on everything recorded); how fast is the virtual-time suite's to bound and the
//! fault benchmark's to measure.

use std::time::Duration;

use ipc_types::clock::monotonic_ns;
use ipc_types::messages::{CommandMode, PlantMode, StopReason, TorqueCommand, quality};
use scenario::Scenario;
use system_sim::check::is_acting;
use tests::system::{Harness, Proc, Recorder, System, bins, eventually, experiment, serial};

const PAUSE: Duration = Duration::from_millis(300);

/// A run with its recorder, the robot driven before anything happens to it.
struct Run {
    s: Scenario,
    path: std::path::PathBuf,
    sys: System,
    rec: Option<Recorder>,
    ipc: ipc_types::services::Ipc,
    commands: ipc_types::services::Receiver<TorqueCommand>,
    seen: Vec<TorqueCommand>,
    /// The run directory of each of the daemon's lives.
    daemon_dirs: Vec<std::path::PathBuf>,
    /// Last: dropped (its namespace cleaned) after the processes and ports above, also when a
    /// test fails half-way.
    h: Harness,
}

impl Run {
    fn start(name: &str) -> Self {
        bins();
        let (path, s) = experiment();
        let h = Harness::new(name);
        let rec = Some(h.record());
        let sys = h.start_system(&path);
        let ipc = ipc_types::services::Ipc::in_namespace("test-signals", &h.namespace).unwrap();
        let commands = ipc.recording_receiver::<TorqueCommand>().unwrap();
        h.wait_until_driving(Duration::from_millis(500), 0.05);
        let daemon_dirs = vec![h.dir.clone()];
        Self { h, s, path, sys, rec, ipc, commands, seen: Vec::new(), daemon_dirs }
    }

    /// The commands published since the last call.
    fn drain(&mut self) -> &[TorqueCommand] {
        let from = self.seen.len();
        while let Some(c) = self.commands.receive().unwrap() {
            self.seen.push(c);
        }
        &self.seen[from..]
    }

    /// Waits until a command published after `t_ns` passes `test`.
    fn wait_for(&mut self, what: &str, t_ns: u64, test: impl Fn(&TorqueCommand) -> bool) -> TorqueCommand {
        let mut found = None;
        let mut checked = 0;
        eventually(what, || {
            self.drain();
            found = self.seen[checked..].iter().find(|c| c.publish_time_ns > t_ns && test(c)).copied();
            checked = self.seen.len();
            found.is_some()
        });
        found.unwrap()
    }

    fn acting_again_after(&mut self, t_ns: u64) {
        self.wait_for("the daemon acts again", t_ns, is_acting);
    }

    /// Waits for a STOP (`what`) published after `from_ns` that passes `why`, then for the daemon
    /// to act after both that STOP and `back_ns` (when the fault ended): the commands between
    /// the fault and its STOP may still be acting ones, on poses and feedback from before it.
    fn stops_then_acts(
        &mut self,
        what: &str,
        from_ns: u64,
        why: impl Fn(&TorqueCommand) -> bool,
        back_ns: u64,
    ) {
        let stop = self.wait_for(what, from_ns, |c| c.mode == CommandMode::Stop as u8 && why(c));
        self.acting_again_after(stop.publish_time_ns.max(back_ns));
    }

    fn process(&mut self, name: &str) -> &mut Proc {
        match name {
            "mocap-bridge" => &mut self.sys.bridge,
            "daemon" => &mut self.sys.daemon,
            _ => &mut self.sys.plant,
        }
    }

    /// SIGSTOP, a pause, SIGCONT; the instants of the two signals.
    fn pause(&mut self, name: &str) -> (u64, u64) {
        let stopped = monotonic_ns();
        self.process(name).signal(libc::SIGSTOP);
        std::thread::sleep(PAUSE);
        let continued = monotonic_ns();
        self.process(name).signal(libc::SIGCONT);
        (stopped, continued)
    }

    /// SIGKILL, `meanwhile` while it is dead, then the same process started again in its place
    /// (without cleaning anything up by hand). The instants of the kill and the restart.
    fn kill_and_restart(&mut self, name: &str, meanwhile: impl FnOnce()) -> (u64, u64) {
        let killed = monotonic_ns();
        let p = self.process(name);
        p.signal(libc::SIGKILL);
        assert!(!p.wait(Duration::from_secs(20)).success(), "{name} survived SIGKILL");
        meanwhile();
        let restarted = monotonic_ns();
        let dir = self.new_run_dir(name);
        let (scenario, dir) = (self.path.to_str().unwrap().to_string(), dir.to_str().unwrap().to_string());
        let mut args = vec!["--scenario", &scenario, "--run-dir", &dir];
        if name == "plant-sim" {
            args.insert(0, "run");
        }
        let again = self.h.spawn(&format!("{name}-2"), name, &args);
        *self.process(name) = again;
        (killed, restarted)
    }

    /// A run directory for a new life of `name` (a daemon's journal is its life's own).
    fn new_run_dir(&mut self, name: &str) -> std::path::PathBuf {
        if name != "daemon" {
            return self.h.dir.clone();
        }
        let dir = self.h.dir.join(format!("daemon-{}", self.daemon_dirs.len() + 1));
        std::fs::create_dir_all(&dir).unwrap();
        self.daemon_dirs.push(dir.clone());
        dir
    }

    /// SIGTERM to every process in reverse order (each must exit 0), nothing left in iceoryx2, the
    /// invariants on everything recorded.
    fn finish(mut self) {
        let rec = self.rec.take().unwrap().finish();
        drop((self.commands, self.ipc));
        for (name, status) in ["mocap-bridge", "daemon", "plant-sim"].iter().zip(self.sys.stop()) {
            assert!(status.success(), "{name}: {status}");
        }
        self.h.clean_dead_nodes();
        assert_eq!(self.h.leftovers(), Vec::<String>::new(), "iceoryx2 resources left");
        let dirs: Vec<&std::path::Path> = self.daemon_dirs.iter().map(|d| d.as_path()).collect();
        tests::system::assert_invariants_of_lives(rec.messages(), &dirs, &self.s);
    }
}

/// A STOP for a silent process: the poses timed out or the wheel feedback went stale. Which
/// comes first is the machine's: a stall of the whole machine lets both deadlines pass at once,
/// and the first fault's reason stays while the outage lasts (`enter_stop`).
fn outage(c: &TorqueCommand) -> bool {
    c.stop_reason == StopReason::PoseTimeout as u8 || c.stop_reason == StopReason::FeedbackStale as u8
}

/// The pose source stopped, killed and restarted, stopped for good: the daemon stops for the
/// missing poses and acts again on the next stream (a new id), and the clean end of a stream is
/// announced and taken as the source's end.
#[test]
fn the_mocap_bridge_stopped_killed_restarted_and_terminated() {
    let _serial = serial();
    let mut r = Run::start("sig-bridge");
    let (stopped, continued) = r.pause("mocap-bridge");
    r.stops_then_acts("a STOP for the missing poses", stopped, outage, continued);

    let old_stream = r.rec_stream();
    let (killed, restarted) = r.kill_and_restart("mocap-bridge", || {});
    r.stops_then_acts("a STOP for the missing poses", killed, outage, restarted);
    assert_ne!(r.rec_stream(), old_stream, "a restarted bridge starts a new stream");

    let terminated = monotonic_ns();
    r.sys.bridge.signal(libc::SIGTERM);
    assert!(r.sys.bridge.wait(Duration::from_secs(20)).success(), "the bridge's exit on SIGTERM");
    // A held machine may let the poses time out before the end of the stream arrives; the
    // end replaces that reason (`enter_stop`), so it is waited for, not taken first.
    r.wait_for("the STOP for the source's end", terminated, |c| {
        c.mode == CommandMode::Stop as u8 && c.stop_reason == StopReason::SourceEnded as u8
    });
    // Started again so the run can end like any other.
    r.sys.bridge = r.h.spawn("mocap-bridge-3", "mocap-bridge", &["--scenario", r.path.to_str().unwrap()]);
    r.h.wait_ready::<ipc_types::messages::MocapPose>();
    r.finish();
}

impl Run {
    /// The stream id of the newest pose.
    fn rec_stream(&self) -> u64 {
        let ipc = ipc_types::services::Ipc::in_namespace("test-stream", &self.h.namespace).unwrap();
        let poses = ipc.receiver::<ipc_types::messages::MocapPose>().unwrap();
        let mut id = None;
        eventually("a pose", || {
            while let Some(p) = poses.receive().unwrap() {
                if p.quality & quality::VALID != 0 {
                    id = Some(p.stream_id);
                }
            }
            id.is_some()
        });
        id.unwrap()
    }
}

/// The safety controller stopped, killed and restarted, and terminated: after SIGCONT its first
/// command is a STOP (it missed its own deadline, whatever its queue holds); killed, the plant's
/// watchdog trips, never before its timeout by the plant's own stamps; restarted, it takes the
/// command publisher the dead one held and acts again; terminated, its last command is STOP.
#[test]
fn the_daemon_stopped_killed_restarted_and_terminated() {
    let _serial = serial();
    let mut r = Run::start("sig-daemon");
    let (_, continued) = r.pause("daemon");
    let first = r.wait_for("a command after SIGCONT", continued, |_| true);
    assert_eq!(first.mode, CommandMode::Stop as u8, "acted at once after SIGCONT: {first:?}");
    r.acting_again_after(first.publish_time_ns);

    let ipc = ipc_types::services::Ipc::in_namespace("test-watchdog", &r.h.namespace).unwrap();
    let feedback = ipc.recording_receiver::<ipc_types::messages::ActuatorFeedback>().unwrap();
    let (_, restarted) = r.kill_and_restart("daemon", || {
        let mut trip = None;
        eventually("the plant's watchdog trips", || {
            while let Some(f) = feedback.receive().unwrap() {
                if f.plant_mode == PlantMode::Watchdog as u8 && trip.is_none() {
                    trip = Some(f);
                }
            }
            trip.is_some()
        });
        let f = trip.unwrap();
        let silent = f.time_ns - f.last_command_receive_ns;
        let timeout = (experiment().1.plant.watchdog_timeout_ms * 1e6) as u64;
        println!(
            "the watchdog tripped {:.3} ms after the last command (timeout {:.3} ms)",
            silent as f64 * 1e-6,
            timeout as f64 * 1e-6
        );
        assert!(silent > timeout, "tripped early: {f:?}");
    });
    r.acting_again_after(restarted);

    let terminated = monotonic_ns();
    r.sys.daemon.signal(libc::SIGTERM);
    assert!(r.sys.daemon.wait(Duration::from_secs(20)).success(), "the daemon's exit on SIGTERM");
    r.drain();
    let last = *r.seen.last().unwrap();
    assert!(last.publish_time_ns > terminated && last.mode == CommandMode::Stop as u8, "{last:?}");
    assert_eq!(last.stop_reason, StopReason::Shutdown as u8);
    let dir = r.new_run_dir("daemon");
    r.sys.daemon = r.h.spawn(
        "daemon-3",
        "daemon",
        &["--scenario", r.path.to_str().unwrap(), "--run-dir", dir.to_str().unwrap()],
    );
    r.h.wait_ready::<TorqueCommand>();
    drop((feedback, ipc));
    r.finish();
}

/// The plant stopped, killed and restarted: the daemon stops ([`outage`]), never acts on stale feedback (the
/// invariants), and acts again once the plant is back.
#[test]
fn the_plant_stopped_killed_and_restarted() {
    let _serial = serial();
    let mut r = Run::start("sig-plant");
    let (stopped, continued) = r.pause("plant-sim");
    r.stops_then_acts("a STOP for the plant's silence", stopped, outage, continued);
    let (killed, restarted) = r.kill_and_restart("plant-sim", || {});
    r.stops_then_acts("a STOP for the plant's silence", killed, outage, restarted);
    r.finish();
}
