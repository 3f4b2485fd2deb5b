//! Pose validation: a pose is acted on only if it is well-formed, fresh, in order and physically
//! possible. Every refusal has a reason ([`RejectReason`]).

#![deny(clippy::disallowed_methods, clippy::disallowed_types, clippy::disallowed_macros)]

use ipc_types::messages::{Message, MocapPose, RejectReason, quality};

use controller::math::wrap_to_pi;

/// The limits, in the units the checks use.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Limits {
    pub max_age_ns: u64,
    pub future_tolerance_ns: u64,
    pub max_speed_mps: f64,
    pub max_yaw_rate_radps: f64,
    pub jump_margin_m: f64,
    pub jump_margin_rad: f64,
    /// The stream's nominal frame period: a frame number may run ahead of the capture time by
    /// no more than it allows.
    pub frame_ns: u64,
    /// This many frames in a row that run ahead of the last accepted one, but keep step with each
    /// other, show the last accepted number was the wrong one: the stream is taken afresh.
    pub reanchor_after: u32,
}

impl Limits {
    pub fn new(d: &scenario::Daemon, frame_rate_hz: f64) -> Self {
        Self {
            frame_ns: (1e9 / frame_rate_hz) as u64,
            max_age_ns: ms_to_ns(d.pose_max_age_ms),
            future_tolerance_ns: ms_to_ns(d.future_tolerance_ms),
            max_speed_mps: d.max_speed_mps,
            max_yaw_rate_radps: d.max_yaw_rate_radps,
            jump_margin_m: d.jump_margin_m,
            jump_margin_rad: d.jump_margin_rad,
            reanchor_after: d.max_consecutive_rejections,
        }
    }
}

pub fn ms_to_ns(ms: f64) -> u64 {
    (ms * 1e6).round() as u64
}

/// The last accepted pose: what order and jumps are judged against.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Accepted {
    stream_id: u64,
    frame: u64,
    capture_ns: u64,
    x: f64,
    y: f64,
    yaw: f64,
}

#[derive(Debug, Clone)]
pub struct PoseValidator {
    limits: Limits,
    last: Option<Accepted>,
    /// A stream whose frame numbers went back while its time went on: it restarted without
    /// saying so (a restart brings a new stream id), so none of its frames is trusted again.
    untrusted_stream: Option<u64>,
    /// The last frame refused for running ahead, and how many such frames in a row kept step.
    ahead: Option<(Accepted, u32)>,
}

impl PoseValidator {
    pub fn new(limits: Limits) -> Self {
        Self { limits, last: None, untrusted_stream: None, ahead: None }
    }

    /// Accepts or refuses `pose`, received at `now_ns`. Accepted poses become the reference for
    /// the next. A new `stream_id` (the source restarted) starts order and jump checks afresh.
    pub fn check(&mut self, pose: &MocapPose, now_ns: u64) -> Result<(), RejectReason> {
        let l = self.limits;
        if pose.layout_version != MocapPose::LAYOUT_VERSION {
            return Err(RejectReason::Layout);
        }
        if pose.quality & quality::VALID == 0 {
            return Err(RejectReason::NotTracked);
        }
        if !(pose.x.is_finite() && pose.y.is_finite() && pose.z.is_finite() && pose.yaw.is_finite()) {
            return Err(RejectReason::NonFinite);
        }
        if pose.capture_time_ns > now_ns.saturating_add(l.future_tolerance_ns) {
            return Err(RejectReason::FromTheFuture);
        }
        if now_ns.saturating_sub(pose.capture_time_ns) > l.max_age_ns {
            return Err(RejectReason::TooOld);
        }
        if self.untrusted_stream == Some(pose.stream_id) {
            return Err(RejectReason::UntrustedStream);
        }
        if let Some(last) = self.last.filter(|last| last.stream_id == pose.stream_id) {
            if pose.frame == last.frame {
                return Err(RejectReason::Repeated);
            }
            if pose.frame < last.frame {
                // A late frame is older than the last; a reset numbering comes with new time,
                // and the frame that shows it is already the untrusted stream's (so the daemon
                // stops on it, not a frame later).
                if pose.capture_time_ns > last.capture_ns {
                    self.untrusted_stream = Some(pose.stream_id);
                    return Err(RejectReason::UntrustedStream);
                }
                return Err(RejectReason::OutOfOrder);
            }
            if pose.capture_time_ns <= last.capture_ns {
                return Err(RejectReason::TimeWentBackwards);
            }
            // One frame per period, plus a fifth of slack for the source's clock and one frame
            // of rounding: a number far ahead is corrupt, and accepting it would make every
            // real frame after it look out of order. Unless the frames that run ahead keep step
            // with each other: then the last accepted number was the corrupt one (a repeated
            // number taken by a daemon that had just started), and refusing the true ones
            // would stop the robot for five times the error.
            if !keeps_step(&l, &last, pose) && !self.ahead_keeps_step(pose) {
                return Err(RejectReason::FrameJump);
            }
            let dt = (pose.capture_time_ns - last.capture_ns) as f64 * 1e-9;
            let moved = (pose.x - last.x).hypot(pose.y - last.y);
            let turned = wrap_to_pi(pose.yaw - last.yaw).abs();
            if moved > l.max_speed_mps * dt + l.jump_margin_m
                || turned > l.max_yaw_rate_radps * dt + l.jump_margin_rad
            {
                return Err(RejectReason::Jump);
            }
        }
        self.ahead = None;
        self.last = Some(Accepted {
            stream_id: pose.stream_id,
            frame: pose.frame,
            capture_ns: pose.capture_time_ns,
            x: pose.x,
            y: pose.y,
            yaw: pose.yaw,
        });
        Ok(())
    }
}

/// Whether `pose`'s frame number has advanced from `from`'s no faster than its capture time.
fn keeps_step(l: &Limits, from: &Accepted, pose: &MocapPose) -> bool {
    let periods = pose.capture_time_ns.saturating_sub(from.capture_ns) as f64 / l.frame_ns as f64;
    pose.frame.saturating_sub(from.frame) as f64 <= periods * 1.2 + 1.0
}

impl PoseValidator {
    /// `pose` runs ahead of the last accepted frame: whether it is the `reanchor_after`-th in a
    /// row that keeps step with the one refused before it (it is then taken).
    fn ahead_keeps_step(&mut self, pose: &MocapPose) -> bool {
        let this = Accepted {
            stream_id: pose.stream_id,
            frame: pose.frame,
            capture_ns: pose.capture_time_ns,
            x: pose.x,
            y: pose.y,
            yaw: pose.yaw,
        };
        let run = match self.ahead {
            Some((prev, n))
                if prev.stream_id == pose.stream_id
                    && pose.frame > prev.frame
                    && pose.capture_time_ns > prev.capture_ns
                    && keeps_step(&self.limits, &prev, pose) =>
            {
                n + 1
            }
            _ => 1,
        };
        self.ahead = Some((this, run));
        run >= self.limits.reanchor_after
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const FRAME_NS: u64 = 3_030_303;
    const NOW: u64 = 10_000_000_000;

    fn validator() -> PoseValidator {
        PoseValidator::new(Limits::new(&scenario::Daemon::default(), 1e9 / FRAME_NS as f64))
    }

    fn pose(frame: u64, capture: u64, x: f64) -> MocapPose {
        MocapPose {
            layout_version: MocapPose::LAYOUT_VERSION,
            stream_id: 42,
            frame,
            capture_time_ns: capture,
            x,
            quality: quality::VALID,
            ..Default::default()
        }
    }

    /// A validator that has accepted frame 10 at `NOW - FRAME_NS`, x = 0.
    fn primed() -> PoseValidator {
        let mut v = validator();
        v.check(&pose(10, NOW - FRAME_NS, 0.0), NOW - FRAME_NS).unwrap();
        v
    }

    #[test]
    fn a_stream_of_good_poses_is_accepted() {
        let mut v = validator();
        for k in 0..100u64 {
            let t = NOW + k * FRAME_NS;
            assert_eq!(v.check(&pose(k, t, k as f64 * 0.003), t + 50_000), Ok(()));
        }
    }

    #[test]
    fn wrong_layout() {
        let mut p = pose(11, NOW, 0.0);
        p.layout_version = 99;
        assert_eq!(primed().check(&p, NOW), Err(RejectReason::Layout));
    }

    #[test]
    fn not_tracked() {
        let mut p = pose(11, NOW, 0.0);
        p.quality = 0;
        assert_eq!(primed().check(&p, NOW), Err(RejectReason::NotTracked));
    }

    #[test]
    fn nan_and_inf() {
        for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
            let mut p = pose(11, NOW, bad);
            assert_eq!(primed().check(&p, NOW), Err(RejectReason::NonFinite));
            p.x = 0.0;
            p.yaw = bad;
            assert_eq!(primed().check(&p, NOW), Err(RejectReason::NonFinite));
        }
    }

    #[test]
    fn from_the_future() {
        let tolerance = ms_to_ns(scenario::Daemon::default().future_tolerance_ms);
        assert_eq!(primed().check(&pose(11, NOW + tolerance, 0.0), NOW), Ok(()));
        assert_eq!(
            primed().check(&pose(11, NOW + tolerance + 1, 0.0), NOW),
            Err(RejectReason::FromTheFuture)
        );
    }

    #[test]
    fn too_old_by_a_hair() {
        let max_age = ms_to_ns(scenario::Daemon::default().pose_max_age_ms);
        let mut v = validator();
        assert_eq!(v.check(&pose(1, NOW, 0.0), NOW + max_age), Ok(()));
        assert_eq!(v.check(&pose(2, NOW + 1, 0.0), NOW + max_age + 2), Err(RejectReason::TooOld));
    }

    #[test]
    fn repeated_frame() {
        assert_eq!(primed().check(&pose(10, NOW, 0.0), NOW), Err(RejectReason::Repeated));
    }

    #[test]
    fn out_of_order_frame() {
        // A late frame: captured before the last accepted one (a lower number captured later is
        // a reset numbering: `numbering_reset_within_a_stream_is_never_trusted_again`).
        assert_eq!(primed().check(&pose(9, NOW - 2 * FRAME_NS, 0.0), NOW), Err(RejectReason::OutOfOrder));
    }

    #[test]
    fn capture_time_going_backwards() {
        assert_eq!(
            primed().check(&pose(11, NOW - 2 * FRAME_NS, 0.0), NOW),
            Err(RejectReason::TimeWentBackwards)
        );
    }

    #[test]
    fn position_jump_no_robot_can_make() {
        // 3 m/s over one frame is 9 mm, plus the 10 mm margin.
        assert_eq!(primed().check(&pose(11, NOW, 0.018), NOW), Ok(()));
        assert_eq!(primed().check(&pose(11, NOW, 0.05), NOW), Err(RejectReason::Jump));
    }

    #[test]
    fn yaw_jump_is_judged_across_the_branch_cut() {
        let mut v = validator();
        let mut p = pose(1, NOW, 0.0);
        p.yaw = 3.1;
        v.check(&p, NOW).unwrap();
        p.frame = 2;
        p.capture_time_ns += FRAME_NS;
        p.yaw = -3.1; // 0.083 rad away through pi: fine
        assert_eq!(v.check(&p, p.capture_time_ns), Ok(()));
        p.frame = 3;
        p.capture_time_ns += FRAME_NS;
        p.yaw = 1.0;
        assert_eq!(v.check(&p, p.capture_time_ns), Err(RejectReason::Jump));
    }

    #[test]
    fn numbering_reset_within_a_stream_is_never_trusted_again() {
        let mut v = primed();
        // Frame 0 captured after frame 10: the numbering restarted without a new stream id.
        assert_eq!(v.check(&pose(0, NOW, 0.0), NOW), Err(RejectReason::UntrustedStream));
        // Even once its numbers pass the old ones.
        assert_eq!(
            v.check(&pose(11, NOW + FRAME_NS, 0.0), NOW + FRAME_NS),
            Err(RejectReason::UntrustedStream)
        );
        let mut other = pose(1, NOW + 2 * FRAME_NS, 0.0);
        other.stream_id = 43;
        assert_eq!(v.check(&other, other.capture_time_ns), Ok(()));
    }

    #[test]
    fn a_late_frame_does_not_distrust_the_stream() {
        let mut v = primed();
        assert_eq!(v.check(&pose(9, NOW - 2 * FRAME_NS, 0.0), NOW), Err(RejectReason::OutOfOrder));
        assert_eq!(v.check(&pose(11, NOW, 0.0), NOW), Ok(()));
    }

    #[test]
    fn a_new_stream_restarts_frame_numbering() {
        let mut v = primed();
        let mut p = pose(0, NOW, 0.0);
        p.stream_id = 43;
        assert_eq!(v.check(&p, NOW), Ok(()));
    }

    #[test]
    fn a_frame_number_far_ahead_is_refused_and_does_not_poison_the_stream() {
        let mut v = primed();
        assert_eq!(v.check(&pose(1_000_000_011, NOW, 0.0), NOW), Err(RejectReason::FrameJump));
        // The real frames after it are still in order.
        assert_eq!(v.check(&pose(11, NOW, 0.0), NOW), Ok(()));
        // Frames the source skipped (its numbers follow its time) are fine.
        let later = NOW + 10 * FRAME_NS;
        assert_eq!(v.check(&pose(21, later, 0.0), later), Ok(()));
    }

    /// Found by the random schedules (seed 114545: the plant killed, the daemon restarted while
    /// the source repeated a frame number from before the plant died): the restarted daemon took
    /// the repeated number, 160 behind the true ones, and refused every true frame as a frame jump
    /// for the rest of the run.
    #[test]
    fn frames_that_run_ahead_in_step_show_the_last_accepted_number_was_wrong() {
        let mut v = validator();
        // The first pose a new daemon takes carries a number 160 frames behind the stream's.
        assert_eq!(v.check(&pose(100, NOW, 0.0), NOW), Ok(()));
        let after = scenario::Daemon::default().max_consecutive_rejections as u64;
        for k in 1..after {
            let t = NOW + k * FRAME_NS;
            assert_eq!(v.check(&pose(260 + k, t, 0.0), t), Err(RejectReason::FrameJump), "frame {k}");
        }
        let t = NOW + after * FRAME_NS;
        assert_eq!(v.check(&pose(260 + after, t, 0.0), t), Ok(()), "the stream taken afresh");
        let t = t + FRAME_NS;
        assert_eq!(v.check(&pose(261 + after, t, 0.0), t), Ok(()));
    }

    #[test]
    fn a_run_of_frames_ahead_that_do_not_keep_step_is_refused() {
        let mut v = primed();
        for k in 1..20u64 {
            let t = NOW + k * FRAME_NS;
            // Each far ahead of the one before too: corrupt numbers, not a stream.
            assert_eq!(v.check(&pose(1000 * k * k, t, 0.0), t), Err(RejectReason::FrameJump));
        }
    }

    #[test]
    fn rejected_poses_do_not_move_the_reference() {
        let mut v = primed();
        assert_eq!(v.check(&pose(11, NOW, 5.0), NOW), Err(RejectReason::Jump));
        assert_eq!(v.check(&pose(12, NOW + FRAME_NS, 0.001), NOW + FRAME_NS), Ok(()));
    }
}
