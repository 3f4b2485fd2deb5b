//! A fault schedule in the simulation's own time: the scenario's pose and feedback faults (put
//! at an instant of the run), and what only a simulation can do exactly: pause, kill, stop and
//! restart a process, disturb a link, lengthen the daemon's steps, and put a lying writer in
//! the daemon's place.
//!
//! On the command line (`--faults`), faults are separated by commas, each
//! `KIND[:TARGET]@AT_S[+DURATION_MS][=VALUE][/EVERY]`:
//! - a scenario fault, `dropout@1.2+50`, `future@1.2+50=5` (its `offset_ms`), `jump@1.2+50=1`
//!   (`offset_m`), `yaw-jump@1.2+50=2` (`offset_rad`), `delay@1.2=10.5`;
//! - `pause:daemon@1.2+300` (SIGSTOP, SIGCONT 300 ms later);
//! - `kill:mocap-bridge@1.2` (SIGKILL), `kill:mocap-bridge@1.2+100` (restarted 100 ms later);
//!   `term:...` the same with SIGTERM (the process's own way out);
//! - `link-delay:command@1.2+100=5` (5 ms more on the link to the plant), `link-loss:pose@1.2+100=0.5`;
//! - `compute@1.2+500=2000/50` (every 50th control step 2000 us longer);
//! - `lie@1.2+500` (the daemon killed, a writer in its name sends NaN torques and unknown modes).

use std::fmt;

use scenario::{FaultKind, FaultSite, Interface};

/// The processes of the simulated system, by the names their binaries have.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Process {
    Bridge,
    Daemon,
    /// The simulated robot (`hardware.interface = "sim"`).
    Plant,
    /// The actuator driving an ODrive (`hardware.interface = "odrive"`), the emulator's device
    /// model behind it.
    Actuator,
}

impl Process {
    pub const ALL: [Process; 4] = [Process::Bridge, Process::Daemon, Process::Plant, Process::Actuator];

    /// The process behind the commands and the wheel feedback under `interface`.
    pub fn motors(interface: Interface) -> Self {
        match interface {
            Interface::Sim => Process::Plant,
            Interface::Odrive => Process::Actuator,
        }
    }

    /// The processes of a system under `interface`.
    pub fn of(interface: Interface) -> [Process; 3] {
        [Process::Bridge, Process::Daemon, Process::motors(interface)]
    }

    /// The name of its node (and binary).
    pub fn name(self) -> &'static str {
        match self {
            Process::Bridge => ipc_types::nodes::MOCAP_BRIDGE,
            Process::Daemon => ipc_types::nodes::DAEMON,
            Process::Plant => ipc_types::nodes::PLANT_SIM,
            Process::Actuator => ipc_types::nodes::ACTUATOR,
        }
    }

    fn parse(s: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|p| p.name() == s)
    }
}

/// The links, by the topic they carry.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum LinkName {
    /// mocap-bridge to daemon.
    Pose,
    /// daemon to plant.
    Command,
    /// plant to daemon.
    Feedback,
    /// plant to mocap-bridge.
    Truth,
}

impl LinkName {
    pub const ALL: [LinkName; 4] = [LinkName::Pose, LinkName::Command, LinkName::Feedback, LinkName::Truth];

    pub fn name(self) -> &'static str {
        match self {
            LinkName::Pose => "pose",
            LinkName::Command => "command",
            LinkName::Feedback => "feedback",
            LinkName::Truth => "truth",
        }
    }

    fn parse(s: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|l| l.name() == s)
    }
}

/// What a fault does.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Kind {
    /// A fault of the scenario's kinds, carried out by the process that carries it out for
    /// real (the bridge's injector, the plant).
    Scenario(FaultKind),
    Pause(Process),
    Kill(Process),
    Terminate(Process),
    LinkDelay(LinkName),
    LinkLoss(LinkName),
    Compute,
    Lie,
}

/// One fault of a schedule.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SimFault {
    pub kind: Kind,
    /// When it begins, in ns after the run's start.
    pub at_ns: u64,
    /// How long it lasts; for a kill or a stop, after how long the process is started again
    /// (`None`: never).
    pub for_ns: Option<u64>,
    /// Its size: a scenario fault's offset (ms, m or rad by kind), a link's extra delay [ms]
    /// or share lost, a step's extra compute time [us].
    pub value: f64,
    /// `compute`: every how many steps.
    pub every: u64,
}

impl SimFault {
    pub fn new(kind: Kind, at_ns: u64, for_ns: Option<u64>) -> Self {
        Self { kind, at_ns, for_ns, value: 0.0, every: 1 }
    }

    pub fn with_value(self, value: f64) -> Self {
        Self { value, ..self }
    }

    pub fn end_ns(&self) -> u64 {
        self.at_ns + self.for_ns.unwrap_or(0)
    }

    /// The scenario fault this is, with its window at `at_s` after `start_ns` (the carrying
    /// process's start); none for the simulation's own kinds.
    pub fn scenario_fault(&self, start_ns: u64) -> Option<scenario::Fault> {
        let Kind::Scenario(kind) = self.kind else { return None };
        let abs = self.at_ns;
        let at_s = abs.checked_sub(start_ns)? as f64 * 1e-9;
        let (offset_ms, offset_m, offset_rad) = match kind {
            FaultKind::Jump => (0.0, self.value, 0.0),
            FaultKind::YawJump => (0.0, 0.0, self.value),
            _ => (self.value, 0.0, 0.0),
        };
        Some(scenario::Fault {
            kind,
            at_s,
            duration_ms: self.for_ns.unwrap_or(0) as f64 * 1e-6,
            offset_ms,
            offset_m,
            offset_rad,
            count: 1,
            repeat_every_s: 0.0,
        })
    }
}

/// `--faults`: what was wrong, with the fault and the part of it.
#[derive(Debug, Clone, PartialEq)]
pub struct ParseError(pub String);

impl fmt::Display for ParseError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for ParseError {}

const PAUSE: &str = "pause";
const KILL: &str = "kill";
const TERM: &str = "term";
const LINK_DELAY: &str = "link-delay";
const LINK_LOSS: &str = "link-loss";
const COMPUTE: &str = "compute";
const LIE: &str = "lie";

fn scenario_kind(name: &str) -> Option<FaultKind> {
    FaultKind::ALL.into_iter().find(|k| k.name() == name)
}

/// Refuses a schedule that names a process the scenario's system does not have, or a fault
/// the kernel does not model, naming the fault and the key.
pub fn check(faults: &[SimFault], interface: Interface) -> Result<(), ParseError> {
    for f in faults {
        if let Kind::Scenario(k) = f.kind {
            let carried = match k.site() {
                FaultSite::Plant => interface == Interface::Sim,
                FaultSite::OdriveEmulator => false,
                FaultSite::MocapBridge => true,
            };
            if !carried {
                return Err(ParseError(format!(
                    "--faults: `{f}`: nothing carries out `{}` here (the feedback faults are the \
                     simulated plant's; the `odrive-*` faults run on the real emulator only)",
                    k.name()
                )));
            }
        }
        let (Kind::Pause(p) | Kind::Kill(p) | Kind::Terminate(p)) = f.kind else { continue };
        if !Process::of(interface).contains(&p) {
            let names: Vec<&str> = Process::of(interface).iter().map(|p| p.name()).collect();
            return Err(ParseError(format!(
                "--faults: `{f}`: no process `{}` with hardware.interface = {} (one of {})",
                p.name(),
                serde_json::to_string(&interface).unwrap_or_default(),
                names.join(", ")
            )));
        }
        if f.kind == Kind::Terminate(Process::Actuator) {
            return Err(ParseError(format!(
                "--faults: `{f}`: the actuator's SIGTERM (its brake to rest in its shell) is not modelled"
            )));
        }
    }
    Ok(())
}

/// Parses a `--faults` list. Every error names the fault and what in it is wrong.
pub fn parse(text: &str) -> Result<Vec<SimFault>, ParseError> {
    text.split(',').map(str::trim).filter(|s| !s.is_empty()).map(parse_one).collect()
}

fn parse_one(item: &str) -> Result<SimFault, ParseError> {
    let err = |what: String| ParseError(format!("--faults: `{item}`: {what}"));
    let (head, when) = item.split_once('@').ok_or_else(|| err("no `@AT_S`".into()))?;
    let (name, target) = match head.split_once(':') {
        Some((n, t)) => (n, Some(t)),
        None => (head, None),
    };
    let process = |t: Option<&str>| -> Result<Process, ParseError> {
        let t = t.ok_or_else(|| err(format!("`{name}` needs a process: `{name}:daemon@...`")))?;
        Process::parse(t).ok_or_else(|| {
            let names: Vec<&str> = Process::ALL.iter().map(|p| p.name()).collect();
            err(format!("no process `{t}` (one of {})", names.join(", ")))
        })
    };
    let link = |t: Option<&str>| -> Result<LinkName, ParseError> {
        let t = t.ok_or_else(|| err(format!("`{name}` needs a link: `{name}:pose@...`")))?;
        LinkName::parse(t).ok_or_else(|| {
            let names: Vec<&str> = LinkName::ALL.iter().map(|l| l.name()).collect();
            err(format!("no link `{t}` (one of {})", names.join(", ")))
        })
    };
    let kind = match name {
        PAUSE => Kind::Pause(process(target)?),
        KILL => Kind::Kill(process(target)?),
        TERM => Kind::Terminate(process(target)?),
        LINK_DELAY => Kind::LinkDelay(link(target)?),
        LINK_LOSS => Kind::LinkLoss(link(target)?),
        COMPUTE => Kind::Compute,
        LIE => Kind::Lie,
        other => Kind::Scenario(scenario_kind(other).ok_or_else(|| err(format!("unknown fault `{other}`")))?),
    };
    if target.is_some()
        && !matches!(
            kind,
            Kind::Pause(_) | Kind::Kill(_) | Kind::Terminate(_) | Kind::LinkDelay(_) | Kind::LinkLoss(_)
        )
    {
        return Err(err(format!("`{name}` takes no `:TARGET`")));
    }
    let (when, every) = match when.split_once('/') {
        Some((w, e)) => (w, Some(e)),
        None => (when, None),
    };
    let (when, value) = match when.split_once('=') {
        Some((w, v)) => (w, Some(v)),
        None => (when, None),
    };
    let (at, length) = match when.split_once('+') {
        Some((a, d)) => (a, Some(d)),
        None => (when, None),
    };
    let number = |part: &str, what: &str| -> Result<f64, ParseError> {
        let x: f64 = part.parse().map_err(|_| err(format!("{what} `{part}` is not a number")))?;
        if !(x.is_finite() && x >= 0.0) {
            return Err(err(format!("{what} must be a finite number >= 0, got {part}")));
        }
        Ok(x)
    };
    let at_ns = (number(at, "the start AT_S")? * 1e9).round() as u64;
    let for_ns = length
        .map(|d| number(d, "the duration DURATION_MS"))
        .transpose()?
        .map(|ms| (ms * 1e6).round() as u64);
    let value = value.map(|v| number(v, "the value")).transpose()?.unwrap_or(0.0);
    let every = every.map(|e| number(e, "EVERY")).transpose()?.map_or(1, |e| e as u64);
    let needs_length =
        matches!(kind, Kind::Pause(_) | Kind::LinkDelay(_) | Kind::LinkLoss(_) | Kind::Compute | Kind::Lie);
    if needs_length && for_ns.is_none() {
        return Err(err(format!("`{name}` needs a duration: `@AT_S+DURATION_MS`")));
    }
    if matches!(kind, Kind::LinkLoss(_)) && value > 1.0 {
        return Err(err(format!("a link's share lost must be at most 1, got {value}")));
    }
    if every == 0 {
        return Err(err("EVERY must be at least 1".into()));
    }
    let fault = SimFault { kind, at_ns, for_ns, value, every };
    if let Some(f) = fault.scenario_fault(0) {
        // The scenario's own rules for its faults' values.
        f.check().map_err(|(key, why)| err(format!("`{key}`: {why}")))?;
    }
    Ok(fault)
}

impl fmt::Display for SimFault {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self.kind {
            Kind::Scenario(k) => write!(f, "{}", k.name())?,
            Kind::Pause(p) => write!(f, "{PAUSE}:{}", p.name())?,
            Kind::Kill(p) => write!(f, "{KILL}:{}", p.name())?,
            Kind::Terminate(p) => write!(f, "{TERM}:{}", p.name())?,
            Kind::LinkDelay(l) => write!(f, "{LINK_DELAY}:{}", l.name())?,
            Kind::LinkLoss(l) => write!(f, "{LINK_LOSS}:{}", l.name())?,
            Kind::Compute => write!(f, "{COMPUTE}")?,
            Kind::Lie => write!(f, "{LIE}")?,
        }
        write!(f, "@{}", self.at_ns as f64 * 1e-9)?;
        if let Some(d) = self.for_ns {
            write!(f, "+{}", d as f64 * 1e-6)?;
        }
        if self.value != 0.0 {
            write!(f, "={}", self.value)?;
        }
        if self.every != 1 {
            write!(f, "/{}", self.every)?;
        }
        Ok(())
    }
}

/// A schedule as `--faults` takes it.
pub fn to_text(faults: &[SimFault]) -> String {
    faults.iter().map(|f| f.to_string()).collect::<Vec<_>>().join(",")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_kind_reads_back_as_it_prints() {
        let text = "dropout@1.2+50,future@1.2+50=5,jump@1+50=1,pause:daemon@1.5+300,kill:mocap-bridge@2,\
                    kill:mocap-bridge@2.1+100,term:plant-sim@2.5,link-delay:command@1+100=5,\
                    link-loss:pose@1+100=0.5,compute@1+500=2000/50,lie@2+500";
        let faults = parse(text).unwrap();
        assert_eq!(faults.len(), 11);
        assert_eq!(parse(&to_text(&faults)).unwrap(), faults);
        assert_eq!(faults[3], SimFault::new(Kind::Pause(Process::Daemon), 1_500_000_000, Some(300_000_000)));
        assert_eq!(faults[4].for_ns, None);
    }

    #[test]
    fn bad_faults_are_refused_with_the_key_and_the_value() {
        for (text, want) in [
            ("wobble@1+50", "unknown fault `wobble`"),
            ("pause:plant@1+50", "no process `plant` (one of mocap-bridge, daemon, plant-sim, actuator)"),
            ("pause@1+50", "`pause` needs a process"),
            ("dropout@-1+50", "the start AT_S must be a finite number >= 0, got -1"),
            ("dropout@x", "the start AT_S `x` is not a number"),
            ("pause:daemon@1", "`pause` needs a duration"),
            ("link-loss:pose@1+10=2", "at most 1, got 2"),
            ("link-delay:wire@1+10=2", "no link `wire`"),
            ("future@1+50", "`fault.offset_ms`: must be a finite number > 0, got 0"),
            ("dropout:daemon@1+50", "`dropout` takes no `:TARGET`"),
            ("dropout", "no `@AT_S`"),
            ("compute@1+10=5/0", "EVERY must be at least 1"),
        ] {
            let e = parse(text).unwrap_err().to_string();
            assert!(e.contains(want) && e.contains(text), "{text}: {e}");
        }
    }

    /// A schedule names only the processes of the scenario's system, and no fault the kernel
    /// does not model.
    #[test]
    fn a_process_the_system_does_not_have_is_refused() {
        for (text, interface, want) in [
            (
                "kill:actuator@1",
                Interface::Sim,
                "no process `actuator` with hardware.interface = \"sim\" (one of mocap-bridge, daemon, plant-sim)",
            ),
            (
                "pause:plant-sim@1+50",
                Interface::Odrive,
                "no process `plant-sim` with hardware.interface = \"odrive\" (one of mocap-bridge, daemon, actuator)",
            ),
            (
                "term:actuator@1",
                Interface::Odrive,
                "the actuator's SIGTERM (its brake to rest in its shell) is not modelled",
            ),
            ("feedback-stop@1+50", Interface::Odrive, "nothing carries out `feedback-stop` here"),
            ("odrive-unplug@1+50", Interface::Odrive, "nothing carries out `odrive-unplug` here"),
        ] {
            let e = check(&parse(text).unwrap(), interface).unwrap_err().to_string();
            assert!(e.contains(want) && e.contains(text), "{text}: {e}");
        }
        for (text, interface) in
            [("kill:plant-sim@1", Interface::Sim), ("pause:actuator@1+50,kill:actuator@2", Interface::Odrive)]
        {
            assert!(check(&parse(text).unwrap(), interface).is_ok(), "{text}");
        }
    }
}
