//! The robot's measured state: where the arms really are, as the robot (or the simulator) says.
//!
//! The executor plans every motion from its commanded state ([`crate::supervisor`]). That state
//! used to start at home whatever the robot did, so an executor restarted while the arms were
//! elsewhere (killed mid-primitive, say) planned its first motion from home and its first
//! setpoint asked the arms to jump there in one control period. Now:
//!
//! - the node subscribes to [`crate::registry::KEY_ROBOT_STATE`] (`ltodo/sim/robot_state`: the
//!   simulator publishes it after every physics step and while idle; on a real robot the driver
//!   publishes the same key) and keeps the latest valid message in a [`MeasuredStore`];
//! - at start it waits a bounded time ([`crate::config::NodeConfig::initial_state_wait`]) for a
//!   first one and starts from it ([`crate::supervisor::Supervisor::start_at`]); only when no
//!   robot answers does it start at home, and it says so in its log;
//! - before any motion streams, its first setpoint is compared with the latest measured position
//!   ([`check_start`]): further than the tolerance on any joint and the command is rejected with
//!   `STATE_MISMATCH`, nothing moves.
//!
//! Everything here is plain data and a condition variable: no Zenoh, so it is unit-tested.

use std::sync::{Condvar, Mutex};
use std::time::{Duration, Instant};

use crate::limits::{ARM_DOFS, ROBOT_DOFS};
use crate::msgs::{self, ErrorCode, GraspKindState, GripperAction};
use crate::validate::Rejection;

/// Default largest distance, radians on any joint, between the measured position and the first
/// setpoint of a motion. A position-controlled arm at rest tracks its setpoint to a few
/// milliradians (the simulator's to about 1e-3 rad between motions); a first setpoint from home
/// while the arms are at a grasp is tenths of a radian to radians away.
pub const DEFAULT_STATE_TOLERANCE: f64 = 0.05;

/// Largest change of any joint between two measured states, radians, for the robot to count as
/// still (encoder noise is far below it; an arm moving at 0.01 rad/s exceeds it within 10 ms).
pub const SETTLE_EPS: f64 = 1e-4;

/// How long the measured position must stay within [`SETTLE_EPS`] for the robot to be at rest
/// at start: two of the simulator's idle heartbeats (0.2 s apart), many of a driver's samples.
pub const SETTLE_WINDOW: Duration = Duration::from_millis(300);

/// One valid measured robot state.
#[derive(Debug, Clone, PartialEq)]
pub struct MeasuredState {
    /// Joint positions, left arm then right arm, radians.
    pub position: [f64; ROBOT_DOFS],
    /// Largest joint speed measured, rad/s (0 when the message carries no velocities).
    pub max_speed: f64,
    /// What each gripper (left, right) holds, as the gripper action that leads there.
    pub grippers: [GripperAction; 2],
}

fn arm(name: &str, vector: Option<&msgs::JointVector>) -> Result<Vec<f64>, String> {
    let values = vector.map(|v| v.values.as_slice()).unwrap_or_default();
    if values.len() != ARM_DOFS {
        return Err(format!(
            "{name} has {} values, {ARM_DOFS} expected",
            values.len()
        ));
    }
    if let Some((i, v)) = values.iter().enumerate().find(|(_, v)| !v.is_finite()) {
        return Err(format!("{name}[{i}] is {v}"));
    }
    Ok(values.to_vec())
}

fn gripper(state: Option<&msgs::GripperState>) -> GripperAction {
    match state.and_then(|g| GraspKindState::try_from(g.grasp).ok()) {
        Some(GraspKindState::Pinch) => GripperAction::Pinch,
        Some(GraspKindState::Cage) => GripperAction::Cage,
        _ => GripperAction::Open,
    }
}

impl MeasuredState {
    /// The measured state of a `RobotState` message; an error names what is missing or not
    /// finite (such a message is dropped, never planned from).
    pub fn from_message(state: &msgs::RobotState) -> Result<Self, String> {
        let left = arm("left_position", state.left_position.as_ref())?;
        let right = arm("right_position", state.right_position.as_ref())?;
        let mut position = [0.0; ROBOT_DOFS];
        position[..ARM_DOFS].copy_from_slice(&left);
        position[ARM_DOFS..].copy_from_slice(&right);
        let speeds = [state.left_velocity.as_ref(), state.right_velocity.as_ref()];
        let max_speed = speeds
            .iter()
            .flatten()
            .flat_map(|v| v.values.iter())
            .filter(|v| v.is_finite())
            .fold(0.0_f64, |m, v| m.max(v.abs()));
        Ok(Self {
            position,
            max_speed,
            grippers: [
                gripper(state.left_gripper.as_ref()),
                gripper(state.right_gripper.as_ref()),
            ],
        })
    }
}

/// The joint (index, left then right) farthest between `a` and `b`, and that distance, radians;
/// a joint that is not finite on either side is infinitely far.
pub fn largest_difference(a: &[f64], b: &[f64]) -> (usize, f64) {
    a.iter()
        .zip(b)
        .map(|(x, y)| {
            let d = (x - y).abs();
            if d.is_nan() {
                f64::INFINITY
            } else {
                d
            }
        })
        .enumerate()
        .fold(
            (0, 0.0),
            |best, (i, d)| if d > best.1 { (i, d) } else { best },
        )
}

/// A joint's name in messages: `left[3]`, `right[0]`, ...
pub fn joint_name(index: usize) -> String {
    if index < ARM_DOFS {
        format!("left[{index}]")
    } else {
        format!("right[{}]", index - ARM_DOFS)
    }
}

/// `STATE_MISMATCH` when the first setpoint `first` of a motion is more than `tolerance` radians
/// from the `measured` position on any joint: streaming it would make the arm jump.
pub fn check_start(
    first: &[f64],
    measured: &[f64; ROBOT_DOFS],
    tolerance: f64,
) -> Result<(), Rejection> {
    if first.len() != ROBOT_DOFS {
        return Err(Rejection::new(
            ErrorCode::Internal,
            format!(
                "the first setpoint has {} joints, {ROBOT_DOFS} expected",
                first.len()
            ),
        ));
    }
    let (joint, distance) = largest_difference(first, measured);
    if distance > tolerance {
        return Err(Rejection::new(
            ErrorCode::StateMismatch,
            format!(
                "the first setpoint is {distance:.4} rad from the measured robot state on joint {} \
                 (setpoint {:.4}, measured {:.4}; tolerance {tolerance} rad): the motion was planned \
                 from where the robot is not",
                joint_name(joint),
                first[joint],
                measured[joint],
            ),
        ));
    }
    Ok(())
}

/// The latest measured state, shared between the subscriber callback that fills it and the
/// command thread that reads it; the start waits on it for a first one.
#[derive(Debug, Default)]
pub struct MeasuredStore {
    latest: Mutex<Option<(MeasuredState, Instant)>>,
    /// When the position last moved by more than [`SETTLE_EPS`] between two messages.
    moved: Mutex<Option<Instant>>,
    arrived: Condvar,
    /// Messages dropped as invalid, and the last reason.
    invalid: Mutex<(u64, String)>,
}

impl MeasuredStore {
    /// Keeps `state`, received now; wakes whoever waits for a first one.
    pub fn update(&self, state: MeasuredState) {
        let now = Instant::now();
        let mut latest = self.latest.lock().unwrap_or_else(|p| p.into_inner());
        let still = latest.as_ref().is_some_and(|(prev, _)| {
            largest_difference(&prev.position, &state.position).1 <= SETTLE_EPS
        });
        if !still {
            *self.moved.lock().unwrap_or_else(|p| p.into_inner()) = Some(now);
        }
        *latest = Some((state, now));
        self.arrived.notify_all();
    }

    /// Waits up to `timeout` for the robot to be at rest: a message arrived at least `window`
    /// after the position last moved (by more than [`SETTLE_EPS`]). Returns the latest state and
    /// whether it is at rest; `None` when no state came at all. An executor restarted right after
    /// another was killed must not start from a state the arm (or a simulator still taking the
    /// last setpoints in flight) is about to leave.
    pub fn wait_settled(
        &self,
        timeout: Duration,
        window: Duration,
    ) -> Option<(MeasuredState, bool)> {
        let deadline = Instant::now() + timeout;
        let mut latest = self.latest.lock().unwrap_or_else(|p| p.into_inner());
        loop {
            let moved = *self.moved.lock().unwrap_or_else(|p| p.into_inner());
            if let (Some((state, at)), Some(moved)) = (latest.as_ref(), moved) {
                if at.saturating_duration_since(moved) >= window {
                    return Some((state.clone(), true));
                }
            }
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                return latest.as_ref().map(|(s, _)| (s.clone(), false));
            }
            latest = self
                .arrived
                .wait_timeout(latest, left)
                .unwrap_or_else(|p| p.into_inner())
                .0;
        }
    }

    /// Decodes and keeps one `RobotState` message; an invalid one is counted and returned as an
    /// error, and the state kept before it stays.
    pub fn offer(&self, message: &msgs::RobotState) -> Result<(), String> {
        match MeasuredState::from_message(message) {
            Ok(state) => {
                self.update(state);
                Ok(())
            }
            Err(why) => {
                let mut invalid = self.invalid.lock().unwrap_or_else(|p| p.into_inner());
                invalid.0 += 1;
                invalid.1.clone_from(&why);
                Err(why)
            }
        }
    }

    /// The latest measured state and how long ago it arrived.
    pub fn latest(&self) -> Option<(MeasuredState, Duration)> {
        let latest = self.latest.lock().unwrap_or_else(|p| p.into_inner());
        latest.as_ref().map(|(s, at)| (s.clone(), at.elapsed()))
    }

    /// Waits up to `timeout` for a first measured state; `None` when none came.
    pub fn wait_first(&self, timeout: Duration) -> Option<MeasuredState> {
        let deadline = Instant::now() + timeout;
        let mut latest = self.latest.lock().unwrap_or_else(|p| p.into_inner());
        loop {
            if let Some((state, _)) = latest.as_ref() {
                return Some(state.clone());
            }
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                return None;
            }
            latest = self
                .arrived
                .wait_timeout(latest, left)
                .unwrap_or_else(|p| p.into_inner())
                .0;
        }
    }

    /// Invalid messages dropped so far and the last reason.
    pub fn invalid(&self) -> (u64, String) {
        self.invalid
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .clone()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::limits::robot_home;
    use std::sync::Arc;

    fn message(position: &[f64; ROBOT_DOFS]) -> msgs::RobotState {
        let (left, right) = position.split_at(ARM_DOFS);
        msgs::RobotState {
            left_position: Some(msgs::JointVector {
                values: left.to_vec(),
            }),
            right_position: Some(msgs::JointVector {
                values: right.to_vec(),
            }),
            left_velocity: Some(msgs::JointVector {
                values: vec![0.0, -0.25, 0.0, 0.0, 0.0, 0.0, 0.0],
            }),
            right_gripper: Some(msgs::GripperState {
                opening: 0.0,
                grasp: GraspKindState::Pinch as i32,
            }),
            ..Default::default()
        }
    }

    #[test]
    fn a_robot_state_message_gives_positions_speed_and_grippers() {
        let mut q = robot_home();
        q[3] += 0.4;
        let state = MeasuredState::from_message(&message(&q)).unwrap();
        assert_eq!(state.position, q);
        assert_eq!(state.max_speed, 0.25);
        assert_eq!(state.grippers, [GripperAction::Open, GripperAction::Pinch]);
    }

    #[test]
    fn a_short_or_non_finite_state_is_refused_with_its_reason() {
        let mut m = message(&robot_home());
        m.right_position.as_mut().unwrap().values.pop();
        let err = MeasuredState::from_message(&m).unwrap_err();
        assert!(err.contains("right_position has 6 values"), "{err}");
        let mut m = message(&robot_home());
        m.left_position.as_mut().unwrap().values[2] = f64::NAN;
        let err = MeasuredState::from_message(&m).unwrap_err();
        assert!(err.contains("left_position[2] is NaN"), "{err}");
        let m = msgs::RobotState::default();
        assert!(MeasuredState::from_message(&m).is_err());
    }

    #[test]
    fn the_store_keeps_the_last_valid_state_and_counts_invalid_ones() {
        let store = MeasuredStore::default();
        assert!(store.latest().is_none());
        let home = robot_home();
        store.offer(&message(&home)).unwrap();
        let mut bad = message(&home);
        bad.left_position = None;
        assert!(store.offer(&bad).is_err());
        let (kept, _age) = store.latest().unwrap();
        assert_eq!(kept.position, home);
        let (count, why) = store.invalid();
        assert_eq!(count, 1);
        assert!(why.contains("left_position"), "{why}");
    }

    #[test]
    fn waiting_for_a_first_state_is_bounded_and_wakes_when_one_arrives() {
        let store = Arc::new(MeasuredStore::default());
        let started = Instant::now();
        assert!(store.wait_first(Duration::from_millis(50)).is_none());
        assert!(started.elapsed() >= Duration::from_millis(50));
        let publisher = {
            let store = store.clone();
            std::thread::spawn(move || {
                std::thread::sleep(Duration::from_millis(20));
                store.offer(&message(&robot_home())).unwrap();
            })
        };
        // Generous bound: only a hang fails; the state comes after about 20 ms.
        let got = store.wait_first(Duration::from_secs(60)).expect("a state");
        assert_eq!(got.position, robot_home());
        publisher.join().unwrap();
    }

    #[test]
    fn the_start_waits_for_the_robot_to_stop_moving() {
        let store = Arc::new(MeasuredStore::default());
        assert!(store
            .wait_settled(Duration::from_millis(20), Duration::from_millis(30))
            .is_none());
        // Moving: every state differs; the wait runs out and says it is not at rest.
        let mut q = robot_home();
        for _ in 0..5 {
            q[0] += 0.01;
            store.offer(&message(&q)).unwrap();
            std::thread::sleep(Duration::from_millis(5));
        }
        let (state, still) = store
            .wait_settled(Duration::from_millis(20), Duration::from_millis(200))
            .unwrap();
        assert!(!still);
        assert_eq!(state.position, q);
        // Then the same position again, long enough after the last move: at rest, there.
        let feeder = {
            let store = store.clone();
            std::thread::spawn(move || {
                for _ in 0..50 {
                    std::thread::sleep(Duration::from_millis(10));
                    store.offer(&message(&q)).unwrap();
                }
            })
        };
        let (state, still) = store
            .wait_settled(Duration::from_secs(60), Duration::from_millis(100))
            .unwrap();
        assert!(still);
        assert_eq!(state.position, q);
        feeder.join().unwrap();
    }

    #[test]
    fn a_first_setpoint_away_from_the_measured_state_is_a_state_mismatch() {
        let measured = robot_home();
        let mut first = measured;
        first[9] += 0.01;
        check_start(&first, &measured, 0.05).unwrap();
        first[9] += 0.1;
        let err = check_start(&first, &measured, 0.05).unwrap_err();
        assert_eq!(err.code, ErrorCode::StateMismatch);
        assert!(err.message.contains("joint right[2]"), "{}", err.message);
        first[9] = f64::NAN;
        assert_eq!(
            check_start(&first, &measured, 0.05).unwrap_err().code,
            ErrorCode::StateMismatch
        );
        assert_eq!(
            check_start(&first[..13], &measured, 0.05).unwrap_err().code,
            ErrorCode::Internal
        );
    }
}
