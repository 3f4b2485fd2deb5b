//! The bridge's shell: the wall clock and iceoryx2 around its cores. It sleeps until what the
//! core says is due (spinning the last stretch, `mocap.spin_before_due_us`), and moves the
//! plant's truth in and the poses out.

use std::sync::atomic::{AtomicBool, Ordering};

use ipc_types::clock::{monotonic_ns, sleep_then_spin_until_ns, sleep_until_ns};
use ipc_types::messages::{MocapPose, PlantState};
use ipc_types::services::{IpcError, Receiver, Sender};

use crate::core::{BridgeCore, BridgeIo};
use crate::outlet::Outlet;

/// Runs the simulated source's core until `shutdown`, then ends its stream.
pub fn run(
    core: &mut BridgeCore,
    poses: &Sender<MocapPose>,
    truth: &Receiver<PlantState>,
    shutdown: &AtomicBool,
) -> anyhow::Result<()> {
    let spin_ns = core.pacing().spin_ns;
    let mut shell = Shell { poses, truth, error: None };
    while !shutdown.load(Ordering::Relaxed) {
        sleep_then_spin_until_ns(core.next_wakeup_ns(), spin_ns);
        core.wake(&mut shell);
        if let Some(e) = shell.error.take() {
            return Err(e.into());
        }
    }
    core.end(&mut shell);
    if let Some(e) = shell.error.take() {
        tracing::warn!(%e, "end-of-stream frame not sent");
    }
    Ok(())
}

/// The core's [`BridgeIo`] in the real process; a transport error is kept and ends the loop.
struct Shell<'a> {
    poses: &'a Sender<MocapPose>,
    truth: &'a Receiver<PlantState>,
    error: Option<IpcError>,
}

impl BridgeIo for Shell<'_> {
    fn now_ns(&mut self) -> u64 {
        monotonic_ns()
    }

    fn next_truth(&mut self) -> Option<PlantState> {
        self.truth.receive().unwrap_or_else(|e| {
            self.error.get_or_insert(e);
            None
        })
    }

    fn publish(&mut self, pose: &MocapPose) {
        if let Err(e) = self.poses.send(pose) {
            self.error.get_or_insert(e);
        }
    }
}

/// Sends every frame the outlet holds, each once it is due: a frame a fault holds back is
/// waited for here, as one thread that sleeps would (the live and replay sources publish this
/// way). Returns the publish stamp of the last frame sent (now, if none was).
pub fn send_pending(outlet: &mut Outlet, poses: &Sender<MocapPose>) -> Result<u64, IpcError> {
    let mut stamp = monotonic_ns();
    while let Some(due) = outlet.next_release_ns() {
        sleep_until_ns(due);
        stamp = monotonic_ns();
        let mut error = None;
        outlet.release(stamp, &mut |p| {
            if let Err(e) = poses.send(p) {
                error.get_or_insert(e);
            }
        });
        if let Some(e) = error {
            return Err(e);
        }
    }
    Ok(stamp)
}

/// Ends the outlet's stream (what it still holds goes out first): the daemon is told the
/// silence that follows is not a fault.
pub fn end_stream(outlet: &mut Outlet, poses: &Sender<MocapPose>) {
    let sent = send_pending(outlet, poses).map(|_| ());
    let end = outlet.end(monotonic_ns()).map(|end| poses.send(&end).map(|_| ()));
    if let Err(e) = sent.and(end.unwrap_or(Ok(()))) {
        tracing::warn!(%e, "end-of-stream frame not sent");
    }
}

/// A new stream id from the operating system's entropy (frame numbers restart with it); a
/// simulation draws its own.
pub fn new_stream_id() -> u64 {
    rand::random()
}

/// `faults.csv` of a run directory: the frames a fault touched.
pub fn write_fault_log(path: &std::path::Path, touched: &[crate::faults::Record]) -> std::io::Result<()> {
    let mut csv = String::from("frame,kind,capture_ns,scheduled_ns,published\n");
    for r in touched {
        csv.push_str(&format!(
            "{},{},{},{},{}\n",
            r.frame,
            r.kind.name(),
            r.capture_ns,
            r.scheduled_ns,
            r.published
        ));
    }
    std::fs::write(path, csv)
}
