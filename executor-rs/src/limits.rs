//! ABB YuMi (IRB 14000) joint limits and the home configuration.
//!
//! Joint vectors are in the chain order of the robot description, **ABB joints 1, 2, 7, 3, 4, 5,
//! 6**, in radians, the same order as `ltodo_msgs.JointVector`. So index 2 is ABB joint 7 (the
//! redundant elbow rotation), and index 3 is ABB joint 3.
//!
//! Position limits and maximum speeds are the published YuMi figures (see the kinematics table in
//! the stack notes). ABB does not publish acceleration or jerk limits for YuMi, so those are
//! **conservative choices of ours, not ABB data**: acceleration = 4 x the speed limit per second
//! (full speed after about 0.25 s plus jerk ramps) and jerk = 10 x the acceleration limit per
//! second. Both arms share the same joint limits; the left arm's kinematics are mirrored, not its
//! limits.
//!
//! Every number here comes from `assets/yumi/yumi_limits.json`, the one file the Python library,
//! the URDF generator and the simulator read too: `build.rs` writes it out as constants, which
//! this module turns into typed limits at compile time. Change a limit there, never here.
//!
//! ```
//! use executor_rs::limits::{ARM_LIMITS, LEFT_HOME, ABB_JOINT_NUMBERS};
//! // chain index 3 is ABB joint 3, limited to 80 degrees
//! assert_eq!(ABB_JOINT_NUMBERS[3], 3);
//! assert!((ARM_LIMITS[3].max_position.to_degrees() - 80.0).abs() < 1e-9);
//! assert!(ARM_LIMITS.iter().zip(LEFT_HOME).all(|(l, q)| l.contains(q)));
//! ```

use std::f64::consts::PI;

include!(concat!(env!("OUT_DIR"), "/yumi_limits.rs"));

/// Number of joints of one YuMi arm.
pub const ARM_DOFS: usize = 7;

/// Number of joints of both arms together: left arm first (indices 0..7), then the right arm
/// (indices 7..14). The executor always plans all 14 joints so that the arm that is not commanded
/// holds its position in the same time-synchronised trajectory.
pub const ROBOT_DOFS: usize = 2 * ARM_DOFS;

// The source must describe one arm of this many joints; a mismatch fails the build here.
const _: () = assert!(JOINTS_IN_SOURCE == ARM_DOFS);

/// ABB joint number of each chain index (chain order 1, 2, 7, 3, 4, 5, 6), for error messages.
pub const ABB_JOINT_NUMBERS: [u8; ARM_DOFS] = ABB_JOINTS_IN_SOURCE;

/// Acceleration limit as a multiple of the velocity limit, in 1/s (our choice, not ABB data).
pub const ACCELERATION_PER_VELOCITY: f64 = ACCELERATION_PER_VELOCITY_IN_SOURCE;

/// Jerk limit as a multiple of the acceleration limit, in 1/s (our choice, not ABB data).
pub const JERK_PER_ACCELERATION: f64 = JERK_PER_ACCELERATION_IN_SOURCE;

const fn deg(value: f64) -> f64 {
    value * PI / 180.0
}

const fn deg_all(values: [f64; ARM_DOFS]) -> [f64; ARM_DOFS] {
    let mut out = [0.0; ARM_DOFS];
    let mut i = 0;
    while i < ARM_DOFS {
        out[i] = deg(values[i]);
        i += 1;
    }
    out
}

/// Limits of one joint. Positions in radians, velocity in rad/s, acceleration in rad/s^2, jerk in
/// rad/s^3.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointLimits {
    /// Lowest allowed position, radians.
    pub min_position: f64,
    /// Highest allowed position, radians.
    pub max_position: f64,
    /// Maximum absolute velocity, rad/s.
    pub max_velocity: f64,
    /// Maximum absolute acceleration, rad/s^2 (a conservative choice, see the module docs).
    pub max_acceleration: f64,
    /// Maximum absolute jerk, rad/s^3 (a conservative choice, see the module docs).
    pub max_jerk: f64,
}

impl JointLimits {
    const fn new(min_deg: f64, max_deg: f64, max_speed_deg: f64) -> Self {
        let max_velocity = deg(max_speed_deg);
        let max_acceleration = ACCELERATION_PER_VELOCITY * max_velocity;
        Self {
            min_position: deg(min_deg),
            max_position: deg(max_deg),
            max_velocity,
            max_acceleration,
            max_jerk: JERK_PER_ACCELERATION * max_acceleration,
        }
    }

    /// Whether `position` (radians) lies inside the position limits (inclusive).
    pub fn contains(&self, position: f64) -> bool {
        position >= self.min_position && position <= self.max_position
    }
}

/// Limits of one YuMi arm in chain order (ABB joints 1, 2, 7, 3, 4, 5, 6), from the `joints`
/// table of `assets/yumi/yumi_limits.json` (position range in degrees, maximum speed in deg/s;
/// at the time of writing joint 1 is -168.5 .. 168.5 at 180, joint 4 -290 .. 290 at 400).
pub const ARM_LIMITS: [JointLimits; ARM_DOFS] = {
    let mut out = [JointLimits::new(0.0, 0.0, 0.0); ARM_DOFS];
    let mut i = 0;
    while i < ARM_DOFS {
        let (lower, upper, speed) = LIMITS_DEG[i];
        out[i] = JointLimits::new(lower, upper, speed);
        i += 1;
    }
    out
};

/// Home configuration of the left arm, radians: ABB joints (1, 2, 7, 3, 4, 5, 6) =
/// (0, -130, 135, 30, 0, 40, 0) degrees. This is the usual YuMi "ready" pose (for example
/// `L_HOME_STATE = [0, -130, 30, 0, 40, 0, 135]` in ABB joint order 1-6, 7 in Berkeley AUTOLab's
/// `yumipy`, the interface the paper's lab drives its YuMi with): upper arm back and down, elbow
/// out, the gripper in front of the body on its own side pointing forward and down, well inside
/// every limit. With joint 7 at -135 degrees instead, the hands cross over the body.
pub const LEFT_HOME: [f64; ARM_DOFS] = deg_all(LEFT_HOME_DEG);

/// Home configuration of the right arm, radians: the left home mirrored through the body's
/// sagittal plane, which flips the signs of ABB joints 1 and 7 (chain indices 0 and 2):
/// `R_HOME_STATE = [0, -130, 30, 0, 40, 0, -135]`.
pub const RIGHT_HOME: [f64; ARM_DOFS] = deg_all(RIGHT_HOME_DEG);

/// Both arms' home configuration as one 14-joint vector (left then right), radians.
pub fn robot_home() -> [f64; ROBOT_DOFS] {
    let mut home = [0.0; ROBOT_DOFS];
    home[..ARM_DOFS].copy_from_slice(&LEFT_HOME);
    home[ARM_DOFS..].copy_from_slice(&RIGHT_HOME);
    home
}

/// Per-joint limits of both arms (left then right), 14 entries.
pub fn robot_limits() -> [JointLimits; ROBOT_DOFS] {
    let mut limits = [ARM_LIMITS[0]; ROBOT_DOFS];
    limits[..ARM_DOFS].copy_from_slice(&ARM_LIMITS);
    limits[ARM_DOFS..].copy_from_slice(&ARM_LIMITS);
    limits
}

/// Kinematic limits of all 14 joints scaled by `speed_scale` in (0, 1].
///
/// Scaling a trajectory's time axis by `1/s` multiplies velocities by `s`, accelerations by `s^2`
/// and jerks by `s^3`, so the limits are scaled the same way: a move at `speed_scale = 0.5` has the
/// shape of the full-speed move, played at half speed.
pub fn scaled_robot_limits(speed_scale: f64) -> crate::planner::KinematicLimits {
    let s = speed_scale;
    let limits = robot_limits();
    crate::planner::KinematicLimits {
        velocity: limits.iter().map(|l| l.max_velocity * s).collect(),
        acceleration: limits.iter().map(|l| l.max_acceleration * s * s).collect(),
        jerk: limits.iter().map(|l| l.max_jerk * s * s * s).collect(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn homes_are_inside_the_limits() {
        for (i, limit) in ARM_LIMITS.iter().enumerate() {
            assert!(limit.contains(LEFT_HOME[i]), "left joint index {i}");
            assert!(limit.contains(RIGHT_HOME[i]), "right joint index {i}");
        }
    }

    /// The source read at run time (not through build.rs), so a fault in the generated constants
    /// shows here.
    fn source() -> serde_json::Value {
        serde_json::from_str(include_str!("../../assets/yumi/yumi_limits.json")).unwrap()
    }

    #[test]
    fn limits_and_home_are_the_ones_in_the_source() {
        let data = source();
        for (i, j) in data["joints"].as_array().unwrap().iter().enumerate() {
            let deg = |key: &str| j[key].as_f64().unwrap().to_radians();
            assert_eq!(j["abb"].as_u64().unwrap(), u64::from(ABB_JOINT_NUMBERS[i]));
            assert!((ARM_LIMITS[i].min_position - deg("lower_deg")).abs() < 1e-12);
            assert!((ARM_LIMITS[i].max_position - deg("upper_deg")).abs() < 1e-12);
            assert!((ARM_LIMITS[i].max_velocity - deg("max_speed_deg_s")).abs() < 1e-12);
        }
        for (arm, home) in [("left", LEFT_HOME), ("right", RIGHT_HOME)] {
            let source: Vec<f64> = data["home_deg"][arm]
                .as_array()
                .unwrap()
                .iter()
                .map(|v| v.as_f64().unwrap().to_radians())
                .collect();
            assert_eq!(source.len(), ARM_DOFS);
            for (q, s) in home.iter().zip(&source) {
                assert!((q - s).abs() < 1e-12, "{arm} home");
            }
        }
    }

    /// The embedded URDF (written by assets/yumi/generate.py from the same source) carries the
    /// same limits: a URDF not regenerated after a change fails here.
    #[test]
    fn the_urdf_carries_the_same_limits() {
        let robot = urdf_rs::read_from_string(crate::kinematics::EMBEDDED_URDF).unwrap();
        for side in ["l", "r"] {
            for (i, abb) in ABB_JOINT_NUMBERS.iter().enumerate() {
                let name = format!("yumi_joint_{abb}_{side}");
                let joint = robot.joints.iter().find(|j| j.name == name).unwrap();
                let l = &ARM_LIMITS[i];
                // the URDF prints 6 significant digits
                assert!((joint.limit.lower - l.min_position).abs() < 1e-5, "{name}");
                assert!((joint.limit.upper - l.max_position).abs() < 1e-5, "{name}");
                assert!(
                    (joint.limit.velocity - l.max_velocity).abs() < 1e-5,
                    "{name}"
                );
            }
        }
    }

    #[test]
    fn limits_are_ordered() {
        for limit in ARM_LIMITS {
            assert!(limit.min_position < limit.max_position);
            assert!(limit.max_acceleration > limit.max_velocity);
            assert!(limit.max_jerk > limit.max_acceleration);
        }
    }

    #[test]
    fn right_home_mirrors_joints_1_and_7() {
        assert_eq!(RIGHT_HOME[0], -LEFT_HOME[0]);
        assert_eq!(RIGHT_HOME[2], -LEFT_HOME[2]);
        for i in [1, 3, 4, 5, 6] {
            assert_eq!(RIGHT_HOME[i], LEFT_HOME[i]);
        }
    }
}
