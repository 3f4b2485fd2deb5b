//! A harness for tests that run the real processes: build them, start them in their own iceoryx2
//! namespace, record what travels, signal them, and check what they leave behind.
//!
//! Tests that use it must hold [`serial`] for their whole run: on two cores, two systems at once
//! would measure each other.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard, OnceLock};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use iceoryx2::prelude::*;
use ipc_types::clock::monotonic_ns;
use ipc_types::messages::{ActuatorFeedback, DaemonStatus, Message, MocapPose, PlantState, TorqueCommand};
use ipc_types::services::{self, Ipc, NAMESPACE_ENV, PAIRING_ENV};
use system_sim::bounds::Bounds;
use system_sim::check;
use system_sim::config::SimConfig;
use system_sim::recorded::{self, Messages};

/// One system test at a time, across the test binary.
pub fn serial() -> MutexGuard<'static, ()> {
    static LOCK: Mutex<()> = Mutex::new(());
    LOCK.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
}

/// The workspace root.
pub fn workspace() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).parent().expect("tests/ is inside the workspace").to_path_buf()
}

/// The default scenario (the paper's experiment): its path and what it says.
pub fn experiment() -> (PathBuf, scenario::Scenario) {
    let path = workspace().join("scenarios/paper-experiment.toml");
    let s = scenario::Scenario::load(&path).expect("the default scenario loads");
    (path, s)
}

/// The release binaries, built once per test run (`cargo test` builds only test targets). With
/// `--tests`, so the dev-dependencies' features are the ones `cargo test` built with: without
/// it the whole workspace builds a second time (criterion's features change half the graph).
pub fn bins() -> &'static Path {
    static BINS: OnceLock<PathBuf> = OnceLock::new();
    BINS.get_or_init(|| {
        let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
        let status = Command::new(cargo)
            .args(["build", "--release", "--workspace", "--bins", "--tests", "--quiet"])
            .current_dir(workspace())
            .status()
            .expect("running cargo build");
        assert!(status.success(), "building the binaries failed");
        workspace().join("target/release")
    })
}

/// `./supervise.sh` on the binaries [`bins`] built (it does not build them again: its own build
/// of a subset has other features, and a test's wait for readiness must not include compiling).
pub fn supervisor() -> Command {
    bins();
    let mut c = Command::new(workspace().join("supervise.sh"));
    c.env("ROBOT_PREBUILT", "1");
    c
}

impl Harness {
    /// `./supervise.sh --scenario SCENARIO --duration SECONDS` in this harness's namespace, into
    /// `dir/run` (the supervisor wants an empty run directory: a scenario written to `dir` stays
    /// beside it). Its output is printed; it must succeed. Returns the run directory and its
    /// `summary.json`.
    pub fn supervise(&self, scenario: &Path, seconds: u32) -> (PathBuf, serde_json::Value) {
        let run = self.dir.join("run");
        let out = supervisor()
            .args(["--scenario", scenario.to_str().unwrap(), "--duration", &seconds.to_string()])
            .args(["--run-dir", run.to_str().unwrap()])
            .env(NAMESPACE_ENV, &self.namespace)
            .output()
            .expect("running supervise.sh");
        println!("{}\n{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
        assert!(out.status.success(), "supervise.sh failed");
        let summary = report(&run, "summary.json");
        (run, summary)
    }
}

/// A running process of the system.
pub struct Proc {
    pub name: String,
    child: Option<Child>,
    status: Option<ExitStatus>,
}

impl Proc {
    /// The process id while it runs (never 0: `kill(0, ..)` would signal the test itself).
    pub fn pid(&self) -> Option<i32> {
        self.child.as_ref().map(|c| c.id() as i32)
    }

    /// Sends `sig`; nothing if the process has been waited for already.
    pub fn signal(&self, sig: i32) {
        if let Some(pid) = self.pid() {
            // SAFETY: plain kill(2) on our own, not yet reaped, child.
            unsafe { libc::kill(pid, sig) };
        }
    }

    pub fn is_running(&mut self) -> bool {
        self.child.as_mut().is_some_and(|c| c.try_wait().ok().flatten().is_none())
    }

    /// Waits for the exit; SIGKILL after `timeout`. Waiting again returns the same status.
    pub fn wait(&mut self, timeout: Duration) -> ExitStatus {
        if let Some(status) = self.status {
            return status;
        }
        let child = self.child.as_mut().expect("a process that was never started");
        let start = Instant::now();
        loop {
            if let Some(status) = child.try_wait().expect("try_wait") {
                self.child = None;
                self.status = Some(status);
                return status;
            }
            if start.elapsed() > timeout {
                let _ = child.kill();
            }
            std::thread::sleep(Duration::from_millis(10));
        }
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        if let Some(mut c) = self.child.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// A namespace and a run directory of one test.
pub struct Harness {
    pub namespace: String,
    pub dir: PathBuf,
    /// The pairing token of the processes this harness starts.
    pub token: String,
}

impl Harness {
    pub fn new(test: &str) -> Self {
        let safe: String = test.chars().map(|c| if c.is_ascii_alphanumeric() { c } else { '-' }).collect();
        let namespace = format!("t{}-{safe}", std::process::id()).chars().take(32).collect::<String>();
        let dir = std::env::temp_dir().join(format!("robot-tests-{namespace}"));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).expect("creating the run directory");
        let token = format!("{:016x}", rand::random::<u64>());
        Self { namespace, dir, token }
    }

    /// Starts a binary of the workspace in the namespace, stderr and stdout to `dir/name.log`.
    pub fn spawn(&self, name: &str, bin: &str, args: &[&str]) -> Proc {
        let log = std::fs::File::create(self.dir.join(format!("{name}.log"))).expect("log file");
        let child = Command::new(bins().join(bin))
            .args(args)
            .env(NAMESPACE_ENV, &self.namespace)
            .env(PAIRING_ENV, &self.token)
            .env(ipc_types::process::STOP_WITH_PARENT_ENV, "1")
            .current_dir(workspace())
            .stdout(log.try_clone().expect("log"))
            .stderr(log)
            .stdin(Stdio::null())
            .spawn()
            .unwrap_or_else(|e| panic!("starting {bin}: {e}"));
        Proc { name: name.to_string(), child: Some(child), status: None }
    }

    /// Waits until process `name`'s log ([`Harness::spawn`]) contains `text`.
    pub fn wait_for_log(&self, name: &str, text: &str) {
        let start = Instant::now();
        while !self.log(name).contains(text) {
            assert!(
                start.elapsed() < Duration::from_secs(20),
                "{name} never logged {text:?}: {}",
                self.log(name)
            );
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    /// Waits until topic `T` has its publisher: the process that writes it is up.
    pub fn wait_ready<T: Message>(&self) {
        let ipc = Ipc::in_namespace("test-ready", &self.namespace).unwrap();
        let start = Instant::now();
        // A service being created cannot be opened yet: that is "not ready", not a failure.
        while ipc.publishers::<T>().unwrap_or(0) == 0 {
            assert!(start.elapsed() < Duration::from_secs(20), "{} never got its publisher", T::TOPIC);
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    /// plant-sim, daemon and mocap-bridge in that order, each once the previous one is ready.
    pub fn start_system(&self, scenario: &Path) -> System {
        self.start_system_with(scenario, &[], &[], &[])
    }

    /// [`Harness::start_system`] with extra arguments for the plant, the daemon and the bridge.
    pub fn start_system_with(
        &self,
        scenario: &Path,
        plant_args: &[&str],
        daemon_args: &[&str],
        bridge_args: &[&str],
    ) -> System {
        let scenario = scenario.to_str().unwrap();
        let dir = self.dir.to_str().unwrap();
        let args = |base: &[&'static str], extra: &[&str]| -> Vec<String> {
            base.iter()
                .map(|s| s.to_string())
                .chain([scenario, "--run-dir", dir].map(String::from))
                .chain(extra.iter().map(|s| s.to_string()))
                .collect()
        };
        let spawn = |name: &str, bin: &str, args: Vec<String>| {
            let args: Vec<&str> = args.iter().map(String::as_str).collect();
            self.spawn(name, bin, &args)
        };
        let plant = spawn("plant-sim", "plant-sim", args(&["run", "--scenario"], plant_args));
        self.wait_ready::<PlantState>();
        let daemon = spawn("daemon", "daemon", args(&["--scenario"], daemon_args));
        self.wait_ready::<TorqueCommand>();
        let bridge = spawn("mocap-bridge", "mocap-bridge", args(&["--scenario"], bridge_args));
        self.wait_ready::<MocapPose>();
        System { plant, daemon, bridge }
    }

    /// The experiment scenario with `extra` TOML appended (a fault schedule), written to the
    /// run directory.
    pub fn scenario_with(&self, extra: &str) -> PathBuf {
        let base = std::fs::read_to_string(workspace().join("scenarios/paper-experiment.toml")).unwrap();
        let path = self.dir.join("scenario.toml");
        std::fs::write(&path, format!("{base}\n{extra}\n")).unwrap();
        path
    }

    /// Waits, at least `after`, until the robot is being driven: the daemon's last command is a
    /// TRACK and the plant moves faster than `min_speed` [m/s]. A fault injected then proves
    /// what it should even when a machine stall had just stopped the robot (a fixed sleep
    /// would have hit the STOP).
    pub fn wait_until_driving(&self, after: Duration, min_speed: f64) {
        assert!(self.driven_within(after, min_speed), "the robot was never driven");
    }

    /// [`Harness::wait_until_driving`], false if the robot was not driven within 60 s after
    /// `after` (long enough that no pause of the machine decides it).
    #[must_use]
    pub fn driven_within(&self, after: Duration, min_speed: f64) -> bool {
        let ipc = Ipc::in_namespace("test-driving", &self.namespace).unwrap();
        let (commands, truth) =
            (ipc.receiver::<TorqueCommand>().unwrap(), ipc.receiver::<PlantState>().unwrap());
        let start = Instant::now();
        // The last TRACK, while the daemon still sends TRACKs (a dead daemon's last one ages).
        let (mut tracking, mut speed) = (None::<Instant>, 0.0_f64);
        loop {
            while let Some(c) = commands.receive().unwrap() {
                let track = c.mode == ipc_types::messages::CommandMode::Track as u8;
                tracking = track.then(Instant::now);
            }
            while let Some(t) = truth.receive().unwrap() {
                speed = t.v.abs();
            }
            let fresh = tracking.is_some_and(|t| t.elapsed() < Duration::from_millis(20));
            if start.elapsed() >= after && fresh && speed > min_speed {
                return true;
            }
            if start.elapsed() >= after + Duration::from_secs(60) {
                return false;
            }
            std::thread::sleep(Duration::from_millis(1));
        }
    }

    pub fn record(&self) -> Recorder {
        Recorder::start(&self.namespace)
    }

    /// Nodes and services left in the namespace.
    pub fn leftovers(&self) -> Vec<String> {
        let config = services::config_for(&self.namespace).unwrap();
        let mut left = Vec::new();
        Node::<ipc::Service>::list(&config, |state| {
            left.push(format!("node {state:?}"));
            CallbackProgression::Continue
        })
        .unwrap();
        ipc::Service::list(&config, |svc| {
            left.push(format!("service {}", svc.static_details.name()));
            CallbackProgression::Continue
        })
        .unwrap();
        left
    }

    /// Removes what SIGKILLed processes left, through iceoryx2's dead-node API.
    pub fn clean_dead_nodes(&self) {
        let config = services::config_for(&self.namespace).unwrap();
        Node::<ipc::Service>::list(&config, |state| {
            if let NodeState::Dead(view) = state {
                let _ = view.try_remove_stale_resources();
            }
            CallbackProgression::Continue
        })
        .unwrap();
    }

    pub fn log(&self, name: &str) -> String {
        std::fs::read_to_string(self.dir.join(format!("{name}.log"))).unwrap_or_default()
    }
}

impl Drop for Harness {
    /// Leaves nothing behind: dead nodes' resources, and the run directory unless the test
    /// failed (then it is kept for a look, and named).
    fn drop(&mut self) {
        self.clean_dead_nodes();
        if let Ok(config) = services::config_for(&self.namespace) {
            let _ = services::remove_namespace_if_empty(&config);
        }
        if std::thread::panicking() {
            eprintln!("run directory kept: {}", self.dir.display());
        } else {
            let _ = std::fs::remove_dir_all(&self.dir);
        }
    }
}

/// The three processes.
pub struct System {
    pub plant: Proc,
    pub daemon: Proc,
    pub bridge: Proc,
}

impl System {
    /// SIGTERM in reverse order; returns the exit statuses (bridge, daemon, plant).
    pub fn stop(mut self) -> [ExitStatus; 3] {
        let mut out = Vec::new();
        for p in [&mut self.bridge, &mut self.daemon, &mut self.plant] {
            p.signal(libc::SIGTERM);
            out.push(p.wait(Duration::from_secs(10)));
        }
        [out[0], out[1], out[2]]
    }
}

/// Everything that travelled, each with the time the recorder took it.
#[derive(Debug, Clone)]
pub struct Recording {
    pub poses: Vec<(u64, MocapPose)>,
    pub commands: Vec<(u64, TorqueCommand)>,
    pub truth: Vec<(u64, PlantState)>,
    pub feedback: Vec<(u64, ActuatorFeedback)>,
    pub status: Vec<(u64, DaemonStatus)>,
}

impl Recording {
    /// The messages, as the invariants and the replay take them.
    pub fn messages(&self) -> Messages {
        Messages {
            poses: all(&self.poses),
            commands: all(&self.commands),
            feedback: all(&self.feedback),
            truth: all(&self.truth),
            bodies: Vec::new(),
        }
    }

    /// Commands in publish order.
    pub fn commands(&self) -> Vec<TorqueCommand> {
        let mut v: Vec<TorqueCommand> = self.commands.iter().map(|(_, c)| *c).collect();
        v.sort_by_key(|c| c.publish_time_ns);
        v
    }

    /// Every invariant that holds whatever the machine did (`system_sim::check::stall_proof`) on
    /// what this run recorded and the daemon's files in `dir`.
    pub fn assert_invariants(&self, dir: &Path, s: &scenario::Scenario) {
        assert_invariants_of_lives(self.messages(), &[dir], s);
    }
}

/// The messages of a recording's `(receipt, message)` pairs.
fn all<T: Copy>(v: &[(u64, T)]) -> Vec<T> {
    v.iter().map(|(_, m)| *m).collect()
}

/// [`Recording::assert_invariants`] on messages from anywhere (a run's `run.mcap`).
pub fn assert_invariants(messages: Messages, dir: &Path, s: &scenario::Scenario) {
    assert_invariants_of_lives(messages, &[dir], s);
}

/// [`assert_invariants`] on a run whose daemon ran several times, each life with its own run
/// directory.
pub fn assert_invariants_of_lives(messages: Messages, daemon_dirs: &[&Path], s: &scenario::Scenario) {
    let trace = recorded::trace(messages, daemon_dirs).expect("the run's trace");
    let b = Bounds::of(s, &SimConfig::default());
    let v = check::stall_proof(s, &b, &trace);
    let shown: Vec<String> = v.iter().take(10).map(|v| v.to_string()).collect();
    assert!(v.is_empty(), "{} invariants broken, the first: {shown:#?}", v.len());
}

/// Records every topic from a thread of the test process.
pub struct Recorder {
    stop: Arc<AtomicBool>,
    handle: JoinHandle<Recording>,
}

impl Recorder {
    pub fn start(namespace: &str) -> Self {
        let stop = Arc::new(AtomicBool::new(false));
        let flag = stop.clone();
        let namespace = namespace.to_string();
        let (ready_tx, ready_rx) = std::sync::mpsc::channel();
        let handle = std::thread::spawn(move || {
            let ipc = Ipc::in_namespace("test-recorder", &namespace).unwrap();
            // Deep buffers: this thread runs below every real-time process, and a pause of it
            // must not lose a sample a test counts (a topic's own depth is 4 ms to 24 ms).
            let poses = ipc.recording_receiver::<MocapPose>().unwrap();
            let commands = ipc.recording_receiver::<TorqueCommand>().unwrap();
            let truth = ipc.recording_receiver::<PlantState>().unwrap();
            let feedback = ipc.recording_receiver::<ActuatorFeedback>().unwrap();
            let status = ipc.recording_receiver::<DaemonStatus>().unwrap();
            ready_tx.send(()).unwrap();
            let mut rec = Recording {
                poses: Vec::new(),
                commands: Vec::new(),
                truth: Vec::new(),
                feedback: Vec::new(),
                status: Vec::new(),
            };
            // Until stopped, and one pass after: what was published before the stop is kept.
            let mut last_pass = false;
            while !last_pass {
                last_pass = flag.load(Ordering::Relaxed);
                // Wake on commands, at least every millisecond for the 1 kHz plant topics.
                if !last_pass {
                    commands.wait_until(monotonic_ns() + 1_000_000).unwrap();
                }
                let now = monotonic_ns();
                while let Some(m) = poses.receive().unwrap() {
                    rec.poses.push((now, m));
                }
                while let Some(m) = commands.receive().unwrap() {
                    rec.commands.push((now, m));
                }
                while let Some(m) = truth.receive().unwrap() {
                    rec.truth.push((now, m));
                }
                while let Some(m) = feedback.receive().unwrap() {
                    rec.feedback.push((now, m));
                }
                while let Some(m) = status.receive().unwrap() {
                    rec.status.push((now, m));
                }
            }
            rec
        });
        ready_rx.recv().expect("the recorder did not start");
        Self { stop, handle }
    }

    pub fn finish(self) -> Recording {
        self.stop.store(true, Ordering::Relaxed);
        self.handle.join().expect("the recorder panicked")
    }
}

/// Waits until `done` holds, polling: what a pause of the machine can delay but not prevent.
/// Fails after a minute, far beyond any pause.
pub fn eventually(what: &str, mut done: impl FnMut() -> bool) {
    let start = Instant::now();
    while !done() {
        assert!(start.elapsed() < Duration::from_secs(60), "never: {what}");
        std::thread::sleep(Duration::from_millis(5));
    }
}

/// Reads a JSON report a process wrote into the run directory.
pub fn report(dir: &Path, name: &str) -> serde_json::Value {
    let text = std::fs::read_to_string(dir.join(name)).unwrap_or_else(|e| panic!("reading {name}: {e}"));
    serde_json::from_str(&text).unwrap()
}
