//! The journal of what the real process gave its core ([`Input`]), and its replay: the core fed
//! the journal's clock readings with the poses, feedback and bodies frames a run recorded publishes the
//! commands that run published, bit for bit. That is what shows the simulation's daemon (the
//! same core, fed by the kernel) to be the real one.
//!
//! The file (`inputs.bin`): one record per input, a tag byte and its little-endian `u64`s
//! (a clock reading: 1; a sample taken: 3, its number, stamp and when it was taken; none left,
//! and the wake-up marks: none).

use std::collections::BTreeMap;
use std::io::Write;
use std::path::Path;

use anyhow::{Context, bail};
use ipc_types::messages::{ActuatorFeedback, BodiesFrame, MocapPose, TorqueCommand};
use scenario::Scenario;

use crate::core::{DaemonCore, DaemonIo, TransportCounts};
use crate::events::{Input, SampleId, Taken, Telemetry};
use controller::ControllerKind;

/// The journal's name in a run directory.
pub const FILE: &str = "inputs.bin";

const WAKE: u8 = 0;
const SHUTDOWN: u8 = 1;
const CLOCK: u8 = 2;
const POSE: u8 = 3;
const NO_POSE: u8 = 4;
const FEEDBACK: u8 = 5;
const NO_FEEDBACK: u8 = 6;
const BODIES: u8 = 7;
const NO_BODIES: u8 = 8;

/// Appends one record.
pub fn write(w: &mut impl Write, input: &Input) -> std::io::Result<()> {
    let taken = |w: &mut dyn Write, tag: u8, t: &Taken| {
        w.write_all(&[tag])?;
        for x in [t.id.number, t.id.stamp_ns, t.at_ns] {
            w.write_all(&x.to_le_bytes())?;
        }
        Ok::<(), std::io::Error>(())
    };
    match input {
        Input::Wake => w.write_all(&[WAKE]),
        Input::Shutdown => w.write_all(&[SHUTDOWN]),
        Input::Clock(t) => {
            w.write_all(&[CLOCK])?;
            w.write_all(&t.to_le_bytes())
        }
        Input::Pose(Some(t)) => taken(w, POSE, t),
        Input::Pose(None) => w.write_all(&[NO_POSE]),
        Input::Feedback(Some(t)) => taken(w, FEEDBACK, t),
        Input::Feedback(None) => w.write_all(&[NO_FEEDBACK]),
        Input::Bodies(Some(t)) => taken(w, BODIES, t),
        Input::Bodies(None) => w.write_all(&[NO_BODIES]),
    }
}

/// Reads a journal whole; a record cut short (a process killed mid-write) ends it.
pub fn read(path: &Path) -> anyhow::Result<Vec<Input>> {
    let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
    let mut out = Vec::new();
    let mut at = 0;
    let mut word = |at: &mut usize| -> Option<u64> {
        let w = bytes.get(*at..*at + 8)?;
        *at += 8;
        Some(u64::from_le_bytes(w.try_into().expect("8 bytes")))
    };
    let taken = |at: &mut usize, word: &mut dyn FnMut(&mut usize) -> Option<u64>| {
        Some(Taken { id: SampleId { number: word(at)?, stamp_ns: word(at)? }, at_ns: word(at)? })
    };
    while let Some(&tag) = bytes.get(at) {
        at += 1;
        let input = match tag {
            WAKE => Some(Input::Wake),
            SHUTDOWN => Some(Input::Shutdown),
            CLOCK => word(&mut at).map(Input::Clock),
            POSE => taken(&mut at, &mut word).map(|t| Input::Pose(Some(t))),
            NO_POSE => Some(Input::Pose(None)),
            FEEDBACK => taken(&mut at, &mut word).map(|t| Input::Feedback(Some(t))),
            NO_FEEDBACK => Some(Input::Feedback(None)),
            BODIES => taken(&mut at, &mut word).map(|t| Input::Bodies(Some(t))),
            NO_BODIES => Some(Input::Bodies(None)),
            other => bail!("{}: unknown record {other} at byte {}", path.display(), at - 1),
        };
        match input {
            Some(i) => out.push(i),
            None => break,
        }
    }
    Ok(out)
}

/// The messages a run recorded, by the names the journal gives them.
#[derive(Debug, Default)]
pub struct Recorded {
    pub poses: BTreeMap<SampleId, MocapPose>,
    pub feedback: BTreeMap<SampleId, ActuatorFeedback>,
    pub bodies: BTreeMap<SampleId, BodiesFrame>,
}

/// Feeds `inputs` back to a new core of `kind` on `scenario`, with the messages of `recorded`;
/// returns the commands it published. Fails where the core asks for something other than what
/// the journal holds next (it would not be the same core), or for a sample the recording lacks.
pub fn replay(
    scenario: &Scenario,
    kind: ControllerKind,
    inputs: &[Input],
    recorded: &Recorded,
) -> anyhow::Result<Vec<TorqueCommand>> {
    let mut core = DaemonCore::new(scenario, kind);
    let mut io = Replay { inputs: inputs.iter(), recorded, published: Vec::new(), error: None, at: 0 };
    while let Some(mark) = io.inputs.next() {
        io.at += 1;
        match mark {
            Input::Wake => core.wake(&mut io),
            Input::Shutdown => {
                core.shutdown(&mut io);
            }
            other => bail!("input {}: {other:?} where a wake-up begins", io.at),
        }
        if let Some(e) = io.error.take() {
            bail!("input {}: {e}", io.at);
        }
    }
    Ok(io.published)
}

struct Replay<'a> {
    inputs: std::slice::Iter<'a, Input>,
    recorded: &'a Recorded,
    published: Vec<TorqueCommand>,
    /// The first mismatch.
    error: Option<String>,
    /// Inputs consumed.
    at: usize,
}

impl Replay<'_> {
    fn next(&mut self, what: &str) -> Option<Input> {
        let next = self.inputs.next().copied();
        self.at += 1;
        if next.is_none() && self.error.is_none() {
            self.error = Some(format!("the core asked for {what} after the journal's end"));
        }
        next
    }

    fn mismatch(&mut self, asked: &str, got: Option<Input>) {
        if self.error.is_none() {
            self.error = Some(format!("the core asked for {asked}, the journal holds {got:?}"));
        }
    }

    /// The sample the journal says the core took next (`Some(None)` from `pick`: none was
    /// left), looked up in the recording.
    fn sample<T: Copy>(
        &mut self,
        what: &str,
        pick: fn(Input) -> Option<Option<Taken>>,
        from: fn(&Recorded) -> &BTreeMap<SampleId, T>,
    ) -> Option<(T, u64)> {
        let next = self.next(what);
        let taken = match next.and_then(pick) {
            Some(taken) => taken?,
            None => {
                self.mismatch(what, next);
                return None;
            }
        };
        match from(self.recorded).get(&taken.id) {
            Some(s) => Some((*s, taken.at_ns)),
            None => {
                if self.error.is_none() {
                    self.error = Some(format!("{what} {:?} is not in the recording", taken.id));
                }
                None
            }
        }
    }
}

impl DaemonIo for Replay<'_> {
    fn now_ns(&mut self) -> u64 {
        match self.next("a clock reading") {
            Some(Input::Clock(t)) => t,
            other => {
                self.mismatch("a clock reading", other);
                0
            }
        }
    }

    fn next_pose(&mut self) -> Option<(MocapPose, u64)> {
        self.sample("a pose", |i| if let Input::Pose(t) = i { Some(t) } else { None }, |r| &r.poses)
    }

    fn next_feedback(&mut self) -> Option<(ActuatorFeedback, u64)> {
        self.sample(
            "a feedback",
            |i| if let Input::Feedback(t) = i { Some(t) } else { None },
            |r| &r.feedback,
        )
    }

    fn next_bodies(&mut self) -> Option<(BodiesFrame, u64)> {
        self.sample(
            "a bodies frame",
            |i| if let Input::Bodies(t) = i { Some(t) } else { None },
            |r| &r.bodies,
        )
    }

    fn publish(&mut self, cmd: &TorqueCommand) {
        self.published.push(*cmd);
    }

    fn telemetry(&mut self, _event: Telemetry) {}

    fn after_step(&mut self, _step: u64) {}

    fn transport_counts(&self) -> TransportCounts {
        TransportCounts::default()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_record_reads_back_and_a_cut_record_ends_the_journal() {
        let t = Taken { id: SampleId { number: 7, stamp_ns: 11 }, at_ns: 13 };
        let inputs = [
            Input::Wake,
            Input::Clock(5),
            Input::Pose(Some(t)),
            Input::Pose(None),
            Input::Feedback(Some(t)),
            Input::Feedback(None),
            Input::Bodies(Some(t)),
            Input::Bodies(None),
            Input::Shutdown,
        ];
        let mut bytes = Vec::new();
        for i in &inputs {
            write(&mut bytes, i).unwrap();
        }
        let path = std::env::temp_dir().join(format!("journal-test-{}.bin", std::process::id()));
        std::fs::write(&path, &bytes).unwrap();
        assert_eq!(read(&path).unwrap(), inputs);
        // The feedback record cut short: what came before it reads.
        let feedback_at = 1 + 9 + 25 + 1;
        std::fs::write(&path, &bytes[..feedback_at + 20]).unwrap();
        assert_eq!(read(&path).unwrap(), inputs[..4]);
        std::fs::remove_file(&path).unwrap();
    }
}
