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

use std::f64::consts::PI;

/// Number of joints of one YuMi arm.
pub const ARM_DOFS: usize = 7;

/// Number of joints of both arms together: left arm first (indices 0..7), then the right arm
/// (indices 7..14). The executor always plans all 14 joints so that the arm that is not commanded
/// holds its position in the same time-synchronised trajectory.
pub const ROBOT_DOFS: usize = 2 * ARM_DOFS;

/// ABB joint number of each chain index (chain order 1, 2, 7, 3, 4, 5, 6), for error messages.
pub const ABB_JOINT_NUMBERS: [u8; ARM_DOFS] = [1, 2, 7, 3, 4, 5, 6];

/// Acceleration limit as a multiple of the velocity limit, in 1/s (our choice, not ABB data).
pub const ACCELERATION_PER_VELOCITY: f64 = 4.0;

/// Jerk limit as a multiple of the acceleration limit, in 1/s (our choice, not ABB data).
pub const JERK_PER_ACCELERATION: f64 = 10.0;

const fn deg(value: f64) -> f64 {
    value * PI / 180.0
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

/// Limits of one YuMi arm in chain order (ABB joints 1, 2, 7, 3, 4, 5, 6).
///
/// | chain index | ABB joint | position (deg) | max speed (deg/s) |
/// |---|---|---|---|
/// | 0 | 1 | -168.5 .. 168.5 | 180 |
/// | 1 | 2 | -143.5 .. 43.5 | 180 |
/// | 2 | 7 | -168.5 .. 168.5 | 180 |
/// | 3 | 3 | -123.5 .. 80 | 180 |
/// | 4 | 4 | -290 .. 290 | 400 |
/// | 5 | 5 | -88 .. 138 | 400 |
/// | 6 | 6 | -229 .. 229 | 400 |
pub const ARM_LIMITS: [JointLimits; ARM_DOFS] = [
    JointLimits::new(-168.5, 168.5, 180.0),
    JointLimits::new(-143.5, 43.5, 180.0),
    JointLimits::new(-168.5, 168.5, 180.0),
    JointLimits::new(-123.5, 80.0, 180.0),
    JointLimits::new(-290.0, 290.0, 400.0),
    JointLimits::new(-88.0, 138.0, 400.0),
    JointLimits::new(-229.0, 229.0, 400.0),
];

/// Home configuration of the left arm, radians: ABB joints (1, 2, 7, 3, 4, 5, 6) =
/// (0, -130, 135, 30, 0, 40, 0) degrees. This is the usual YuMi "ready" pose (for example
/// `L_HOME_STATE = [0, -130, 30, 0, 40, 0, 135]` in ABB joint order 1-6, 7 in Berkeley AUTOLab's
/// `yumipy`, the interface the paper's lab drives its YuMi with): upper arm back and down, elbow
/// out, the gripper in front of the body on its own side pointing forward and down, well inside
/// every limit. With joint 7 at -135 degrees instead, the hands cross over the body.
pub const LEFT_HOME: [f64; ARM_DOFS] =
    [0.0, deg(-130.0), deg(135.0), deg(30.0), 0.0, deg(40.0), 0.0];

/// Home configuration of the right arm, radians: the left home mirrored through the body's
/// sagittal plane, which flips the signs of ABB joints 1 and 7 (chain indices 0 and 2):
/// `R_HOME_STATE = [0, -130, 30, 0, 40, 0, -135]`.
pub const RIGHT_HOME: [f64; ARM_DOFS] = [
    0.0,
    deg(-130.0),
    deg(-135.0),
    deg(30.0),
    0.0,
    deg(40.0),
    0.0,
];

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

    #[test]
    fn limits_match_the_published_table() {
        assert!((ARM_LIMITS[0].max_position - 168.5f64.to_radians()).abs() < 1e-12);
        assert!((ARM_LIMITS[1].min_position - (-143.5f64).to_radians()).abs() < 1e-12);
        assert!((ARM_LIMITS[3].max_position - 80f64.to_radians()).abs() < 1e-12);
        assert!((ARM_LIMITS[5].min_position - (-88f64).to_radians()).abs() < 1e-12);
        assert!((ARM_LIMITS[3].max_velocity - PI).abs() < 1e-12);
        assert!((ARM_LIMITS[4].max_velocity - 400f64.to_radians()).abs() < 1e-12);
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
