//! Helpers shared by the integration tests (each test file includes this module with
//! `mod common;`, so not every file uses every helper).
#![allow(dead_code)]

use std::time::Duration;

use executor_rs::limits::scaled_robot_limits;
use executor_rs::msgs::{self, Arm};
use executor_rs::stream::{StreamParams, SPIN_MARGIN};
use executor_rs::supervisor::{Decision, Motion};

/// Stream parameters at `period` with the node's defaults otherwise (full-limit stops, the
/// default spin margin, or all but a quarter of the period when that is shorter).
pub fn params(period: Duration) -> StreamParams {
    StreamParams {
        period,
        stop_limits: scaled_robot_limits(1.0),
        spin_margin: SPIN_MARGIN.min(period / 4),
    }
}

/// Whether a setpoint commands the left arm to rest (every joint velocity zero).
pub fn left_at_rest(setpoint: &msgs::JointSetpoint) -> bool {
    setpoint
        .left_velocity
        .as_ref()
        .is_some_and(|v| v.values.iter().all(|v| *v == 0.0))
}

/// The motion of a `Decision::Start`; panics (failing the test) on any other decision.
pub fn started(decision: Decision) -> Motion {
    match decision {
        Decision::Start { motion, .. } => motion,
        other => panic!("expected the motion to start, got {other:?}"),
    }
}

/// A valid left-arm pinch grasp at (0.4, 0.2, 0.02) m in the base frame, gripper pointing down
/// (rotated by pi about x).
pub fn pinch_grasp_left() -> msgs::PinchGrasp {
    msgs::PinchGrasp {
        target: Some(msgs::GraspTarget {
            arm: Arm::Left as i32,
            pose: Some(msgs::Pose {
                position: Some(msgs::Vector3 {
                    x: 0.4,
                    y: 0.2,
                    z: 0.02,
                }),
                orientation: Some(msgs::Quaternion {
                    x: 1.0,
                    y: 0.0,
                    z: 0.0,
                    w: 0.0,
                }),
            }),
        }),
    }
}
