//! The wire layout of every message, pinned: a change to a field that is not matched by a new
//! layout version (and these numbers) fails here.

use std::mem::{align_of, offset_of, size_of};

use ipc_types::messages::*;

macro_rules! assert_layout {
    ($t:ty, size $size:expr, version $v:expr, { $($field:ident @ $off:expr),* $(,)? }) => {{
        assert_eq!(size_of::<$t>(), $size, "size of {}", stringify!($t));
        assert_eq!(align_of::<$t>(), 8, "alignment of {}", stringify!($t));
        assert_eq!(<$t as Message>::LAYOUT_VERSION, $v, "layout version of {}", stringify!($t));
        $(assert_eq!(offset_of!($t, $field), $off, "offset of {}::{}", stringify!($t), stringify!($field));)*
        // Offsets listed cover the whole struct: each field ends where the next starts.
        let listed = [$(offset_of!($t, $field)),*];
        assert!(listed.windows(2).all(|w| w[0] < w[1]), "fields of {} out of order", stringify!($t));
    }};
}

#[test]
fn mocap_pose_layout() {
    assert_layout!(MocapPose, size 80, version 1, {
        layout_version @ 0, body_id @ 4, stream_id @ 8, frame @ 16, capture_time_ns @ 24,
        publish_time_ns @ 32, x @ 40, y @ 48, z @ 56, yaw @ 64, quality @ 72, _reserved @ 76,
    });
}

#[test]
fn bodies_frame_layout() {
    assert_layout!(BodiesFrame, size 544, version 1, {
        layout_version @ 0, count @ 4, stream_id @ 8, frame @ 16, publish_time_ns @ 24, bodies @ 32,
    });
    assert_eq!(std::mem::size_of::<BodySample>(), 32);
    assert_eq!(std::mem::offset_of!(BodySample, body_id), 0);
    assert_eq!(std::mem::offset_of!(BodySample, quality), 4);
    assert_eq!(std::mem::offset_of!(BodySample, capture_time_ns), 8);
    assert_eq!(std::mem::offset_of!(BodySample, x), 16);
    assert_eq!(std::mem::offset_of!(BodySample, y), 24);
}

#[test]
fn torque_command_layout() {
    assert_layout!(TorqueCommand, size 104, version 3, {
        layout_version @ 0, mode @ 4, region @ 5, stop_reason @ 6, _pad @ 7, seq @ 8,
        pose_frame @ 16, pose_capture_time_ns @ 24, pose_publish_time_ns @ 32,
        pose_receive_time_ns @ 40, compute_ns @ 48, publish_time_ns @ 56, valid_until_ns @ 64,
        tau_l @ 72, tau_r @ 80, h @ 88, v_lyap @ 96,
    });
}

#[test]
fn actuator_feedback_layout() {
    assert_layout!(ActuatorFeedback, size 96, version 1, {
        layout_version @ 0, plant_mode @ 4, watchdog_tripped @ 5, _pad @ 6, seq @ 8, time_ns @ 16,
        last_command_seq @ 24, last_command_receive_ns @ 32, commands_rejected @ 40,
        wheel_speed_l @ 48, wheel_speed_r @ 56, v @ 64, omega @ 72, applied_tau_l @ 80,
        applied_tau_r @ 88,
    });
}

#[test]
fn plant_state_layout() {
    assert_layout!(PlantState, size 64, version 1, {
        layout_version @ 0, _pad @ 4, seq @ 8, time_ns @ 16, x @ 24, y @ 32, theta @ 40, v @ 48,
        omega @ 56,
    });
}

#[test]
fn daemon_status_layout() {
    assert_layout!(DaemonStatus, size 240, version 3, {
        layout_version @ 0, mode @ 4, stop_reason @ 5, _pad @ 6, seq @ 8, time_ns @ 16,
        poses_accepted @ 24, poses_rejected @ 32, rejected_by_reason @ 40, deadline_misses @ 128,
        overruns @ 136, stop_events @ 144, commands_published @ 152, telemetry_dropped @ 160,
        compute_p50_ns @ 168, compute_p99_ns @ 176, compute_max_ns @ 184, bodies_accepted @ 192,
        bodies_refused @ 200, body_breaches @ 208, bodies_lost @ 216, bodies_left @ 224,
        bodies_appeared_close @ 232,
    });
}

#[test]
fn enums_round_trip_through_their_wire_values() {
    for m in CommandMode::ALL {
        assert_eq!(CommandMode::from_u8(*m as u8), Some(*m));
    }
    assert_eq!(CommandMode::from_u8(3), None);
    for r in StopReason::ALL {
        assert_eq!(StopReason::from_u8(*r as u8), Some(*r));
    }
    // Counters are indexed by the reason's wire value.
    for (i, r) in RejectReason::ALL.iter().enumerate() {
        assert_eq!(*r as usize, i);
    }
    assert_eq!(REJECT_REASONS, 11);
    assert_eq!(PlantMode::from_u8(PlantMode::Watchdog as u8), Some(PlantMode::Watchdog));
}
