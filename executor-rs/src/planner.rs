//! Jerk-limited state-to-state trajectories with Ruckig, sampled at the control period.
//!
//! This module is pure: no network, no clock, no robot. It takes kinematic states and limits
//! (arrays in, arrays out), checks them, asks Ruckig's offline `calculate` for a time-optimal,
//! time-synchronised trajectory (every DoF starts and finishes together) and samples it at
//! `k * control_period`.
//!
//! Units are whatever the caller uses consistently; the executor uses radians, rad/s, rad/s^2,
//! rad/s^3 and seconds.
//!
//! Each plan is a single segment from a start state to a target state: Ruckig's intermediate
//! waypoints are never used (they are a cloud/Pro feature); a primitive made of several segments
//! plans each one state to state.
//!
//! ```
//! use executor_rs::planner::{plan, KinematicLimits, KinematicState, PlanRequest};
//!
//! let request = PlanRequest {
//!     start: KinematicState::at_rest(vec![0.0, 0.0]),
//!     target: KinematicState::at_rest(vec![1.0, -0.5]),
//!     limits: KinematicLimits {
//!         velocity: vec![1.0, 1.0],
//!         acceleration: vec![4.0, 4.0],
//!         jerk: vec![40.0, 40.0],
//!     },
//!     control_period: 0.004,
//! };
//! let plan = plan(&request).unwrap();
//! let last = plan.setpoints.last().unwrap();
//! assert_eq!(last.t, plan.duration);
//! assert_eq!(last.position, vec![1.0, -0.5]);
//! ```

use ruckig::{ControlInterface, InputParameter, Ruckig, Synchronization, Trajectory};

/// Largest number of degrees of freedom a plan may have (both YuMi arms).
pub const MAX_DOFS: usize = 14;

/// Default control period, seconds: YuMi's externally guided motion (EGM) runs at 250 Hz.
pub const DEFAULT_CONTROL_PERIOD: f64 = 0.004;

/// Longest trajectory the planner samples, seconds. A longer one almost always means a tiny
/// speed scale or limit by mistake, and its setpoints would take a lot of memory.
pub const MAX_DURATION: f64 = 600.0;

/// Most setpoints one plan may hold (guards against tiny control periods).
pub const MAX_SETPOINTS: usize = 1_000_000;

/// Position, velocity and acceleration of every DoF at one instant.
#[derive(Debug, Clone, PartialEq)]
pub struct KinematicState {
    /// Positions (e.g. radians).
    pub position: Vec<f64>,
    /// Velocities (e.g. rad/s); same length as `position`.
    pub velocity: Vec<f64>,
    /// Accelerations (e.g. rad/s^2); same length as `position`.
    pub acceleration: Vec<f64>,
}

impl KinematicState {
    /// A state at rest at `position` (zero velocity and acceleration).
    pub fn at_rest(position: Vec<f64>) -> Self {
        let n = position.len();
        Self {
            position,
            velocity: vec![0.0; n],
            acceleration: vec![0.0; n],
        }
    }
}

/// Per-DoF maximum absolute velocity, acceleration and jerk. Every entry must be finite and
/// strictly positive.
#[derive(Debug, Clone, PartialEq)]
pub struct KinematicLimits {
    /// Maximum velocity per DoF (e.g. rad/s).
    pub velocity: Vec<f64>,
    /// Maximum acceleration per DoF (e.g. rad/s^2).
    pub acceleration: Vec<f64>,
    /// Maximum jerk per DoF (e.g. rad/s^3).
    pub jerk: Vec<f64>,
}

/// Everything needed to plan one state-to-state move.
#[derive(Debug, Clone, PartialEq)]
pub struct PlanRequest {
    /// State the move starts from.
    pub start: KinematicState,
    /// State the move ends in.
    pub target: KinematicState,
    /// Kinematic limits kept during the move.
    pub limits: KinematicLimits,
    /// Sampling period of the setpoints, seconds; in (0, 1].
    pub control_period: f64,
}

/// One sampled setpoint of a trajectory.
#[derive(Debug, Clone, PartialEq)]
pub struct Setpoint {
    /// Time since the start of the move, seconds.
    pub t: f64,
    /// Positions at `t`.
    pub position: Vec<f64>,
    /// Velocities at `t`.
    pub velocity: Vec<f64>,
    /// Accelerations at `t`.
    pub acceleration: Vec<f64>,
}

/// A planned trajectory sampled at the control period.
///
/// Setpoint `k` (0-based) is at `t = (k + 1) * control_period`, except the last one, which is at
/// `t = duration` exactly and equals the target state exactly (no rounding from sampling). The
/// start state itself (t = 0) is not repeated. A move whose duration is zero has one setpoint, the
/// target, at t = 0.
#[derive(Debug, Clone, PartialEq)]
pub struct Plan {
    /// Duration of the trajectory as computed by Ruckig, seconds.
    pub duration: f64,
    /// Sampling period, seconds.
    pub control_period: f64,
    /// Sampled setpoints, at least one.
    pub setpoints: Vec<Setpoint>,
}

impl Plan {
    /// Number of degrees of freedom.
    pub fn dofs(&self) -> usize {
        self.setpoints.first().map_or(0, |s| s.position.len())
    }

    /// The final setpoint (the target state).
    pub fn last(&self) -> &Setpoint {
        self.setpoints
            .last()
            .expect("a plan has at least one setpoint")
    }
}

/// Why a plan could not be made.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PlanError {
    /// The request is malformed; `field` names the offending field (e.g. `limits.jerk[2]`).
    #[error("{field}: {reason}")]
    InvalidInput {
        /// Path of the offending field in the request, e.g. `target.velocity[3]`.
        field: String,
        /// What is wrong with it.
        reason: String,
    },
    /// Ruckig returned an error code for an input that passed our checks.
    #[error("Ruckig could not plan the move: {0}")]
    Ruckig(String),
    /// The trajectory would be longer than [`MAX_DURATION`] or have more than [`MAX_SETPOINTS`].
    #[error("planned duration {duration:.3} s with {setpoints} setpoints exceeds the maximum ({max_duration} s, {max_setpoints} setpoints)")]
    TooLong {
        /// Ruckig's duration, seconds.
        duration: f64,
        /// Number of setpoints it would take.
        setpoints: usize,
        /// [`MAX_DURATION`].
        max_duration: f64,
        /// [`MAX_SETPOINTS`].
        max_setpoints: usize,
    },
}

fn invalid(field: impl Into<String>, reason: impl Into<String>) -> PlanError {
    PlanError::InvalidInput {
        field: field.into(),
        reason: reason.into(),
    }
}

fn check_vector(field: &str, values: &[f64], dofs: usize) -> Result<(), PlanError> {
    if values.len() != dofs {
        return Err(invalid(
            field,
            format!("has {} entries but start.position has {dofs}", values.len()),
        ));
    }
    for (i, v) in values.iter().enumerate() {
        if !v.is_finite() {
            return Err(invalid(
                format!("{field}[{i}]"),
                format!("is not finite ({v})"),
            ));
        }
    }
    Ok(())
}

fn check_limits(
    limits: &KinematicLimits,
    dofs: usize,
    need_velocity: bool,
) -> Result<(), PlanError> {
    let mut named: Vec<(&str, &[f64])> = vec![
        ("limits.acceleration", &limits.acceleration),
        ("limits.jerk", &limits.jerk),
    ];
    if need_velocity {
        named.insert(0, ("limits.velocity", &limits.velocity));
    }
    for (field, values) in named {
        check_vector(field, values, dofs)?;
        for (i, v) in values.iter().enumerate() {
            if *v <= 0.0 {
                return Err(invalid(
                    format!("{field}[{i}]"),
                    format!("must be greater than zero (got {v})"),
                ));
            }
        }
    }
    Ok(())
}

fn check_control_period(control_period: f64) -> Result<(), PlanError> {
    if !control_period.is_finite() || control_period <= 0.0 || control_period > 1.0 {
        return Err(invalid(
            "control_period",
            format!("must be a number of seconds in (0, 1] (got {control_period})"),
        ));
    }
    Ok(())
}

/// Checks a request without planning: DoF count in 1..=[`MAX_DOFS`], equal lengths, finite
/// numbers, strictly positive limits, a sensible control period, and a target velocity and
/// acceleration within the limits (Ruckig requires the target state to be reachable).
pub fn validate_request(request: &PlanRequest) -> Result<(), PlanError> {
    let dofs = request.start.position.len();
    if dofs == 0 || dofs > MAX_DOFS {
        return Err(invalid(
            "start.position",
            format!("must have 1 to {MAX_DOFS} entries (got {dofs})"),
        ));
    }
    check_vector("start.position", &request.start.position, dofs)?;
    check_vector("start.velocity", &request.start.velocity, dofs)?;
    check_vector("start.acceleration", &request.start.acceleration, dofs)?;
    check_vector("target.position", &request.target.position, dofs)?;
    check_vector("target.velocity", &request.target.velocity, dofs)?;
    check_vector("target.acceleration", &request.target.acceleration, dofs)?;
    check_limits(&request.limits, dofs, true)?;
    check_control_period(request.control_period)?;
    for i in 0..dofs {
        let v = request.target.velocity[i];
        if v.abs() > request.limits.velocity[i] {
            return Err(invalid(
                format!("target.velocity[{i}]"),
                format!(
                    "|{v}| exceeds limits.velocity[{i}] = {}",
                    request.limits.velocity[i]
                ),
            ));
        }
        let a = request.target.acceleration[i];
        if a.abs() > request.limits.acceleration[i] {
            return Err(invalid(
                format!("target.acceleration[{i}]"),
                format!(
                    "|{a}| exceeds limits.acceleration[{i}] = {}",
                    request.limits.acceleration[i]
                ),
            ));
        }
    }
    Ok(())
}

fn ruckig_error(result: ruckig::Result) -> Option<PlanError> {
    match result {
        ruckig::Result::Working | ruckig::Result::Finished => None,
        ruckig::Result::ErrorInvalidInput => Some(PlanError::Ruckig(
            "invalid input (ErrorInvalidInput): the target state is not reachable within the limits"
                .into(),
        )),
        other => Some(PlanError::Ruckig(format!("{other:?}"))),
    }
}

/// Samples `trajectory` at `k * dt` and appends the exact final state at `duration`.
fn sample(
    trajectory: &Trajectory,
    final_state: &KinematicState,
    dt: f64,
) -> Result<Plan, PlanError> {
    let duration = trajectory.get_duration();
    if !duration.is_finite() || duration < 0.0 {
        return Err(PlanError::Ruckig(format!("invalid duration {duration}")));
    }
    // A duration that is a whole number of periods up to rounding must not produce an extra
    // setpoint a few femtoseconds after the previous one.
    let steps = ((duration / dt) - 1e-9).ceil().max(1.0);
    if duration > MAX_DURATION || steps > MAX_SETPOINTS as f64 {
        return Err(PlanError::TooLong {
            duration,
            setpoints: steps as usize,
            max_duration: MAX_DURATION,
            max_setpoints: MAX_SETPOINTS,
        });
    }
    let steps = steps as usize;
    let mut setpoints = Vec::with_capacity(steps);
    for k in 1..steps {
        let t = k as f64 * dt;
        let (position, velocity, acceleration) = trajectory.at_time(t);
        setpoints.push(Setpoint {
            t,
            position,
            velocity,
            acceleration,
        });
    }
    setpoints.push(Setpoint {
        t: duration,
        position: final_state.position.clone(),
        velocity: final_state.velocity.clone(),
        acceleration: final_state.acceleration.clone(),
    });
    if let Some(bad) = setpoints.iter().find(|s| {
        s.position
            .iter()
            .chain(&s.velocity)
            .chain(&s.acceleration)
            .any(|v| !v.is_finite())
    }) {
        return Err(PlanError::Ruckig(format!(
            "trajectory is not finite at t = {}",
            bad.t
        )));
    }
    Ok(Plan {
        duration,
        control_period: dt,
        setpoints,
    })
}

/// Plans a time-synchronised, jerk-limited move from `request.start` to `request.target`.
///
/// Uses Ruckig's offline `calculate` with the default (time) synchronisation, so all DoFs finish
/// together in the time of the slowest one. Errors name the offending field.
pub fn plan(request: &PlanRequest) -> Result<Plan, PlanError> {
    validate_request(request)?;
    let dofs = request.start.position.len();
    let mut input = InputParameter::new(dofs);
    input.control_interface = ControlInterface::Position;
    input.synchronization = Synchronization::Time;
    input.current_position = request.start.position.clone();
    input.current_velocity = request.start.velocity.clone();
    input.current_acceleration = request.start.acceleration.clone();
    input.target_position = request.target.position.clone();
    input.target_velocity = request.target.velocity.clone();
    input.target_acceleration = request.target.acceleration.clone();
    input.max_velocity = request.limits.velocity.clone();
    input.max_acceleration = request.limits.acceleration.clone();
    input.max_jerk = request.limits.jerk.clone();

    let mut ruckig = Ruckig::new_direct_and_offline(dofs);
    let mut trajectory = Trajectory::new_direct(dofs);
    if let Some(err) = ruckig_error(ruckig.calculate(&mut input, &mut trajectory)) {
        return Err(err);
    }
    sample(&trajectory, &request.target, request.control_period)
}

/// Plans a jerk-limited stop: from `state` (typically the setpoint being executed, which may be
/// moving and accelerating) to zero velocity and zero acceleration as fast as the acceleration and
/// jerk limits allow.
///
/// Uses Ruckig's velocity control interface, so the stop position is wherever braking ends; the
/// last setpoint is that state with velocity and acceleration exactly zero. `limits.velocity` is
/// not used. A state already at rest gives a single setpoint at t = 0.
pub fn plan_stop(
    state: &KinematicState,
    limits: &KinematicLimits,
    control_period: f64,
) -> Result<Plan, PlanError> {
    let dofs = state.position.len();
    if dofs == 0 || dofs > MAX_DOFS {
        return Err(invalid(
            "state.position",
            format!("must have 1 to {MAX_DOFS} entries (got {dofs})"),
        ));
    }
    check_vector("state.position", &state.position, dofs)?;
    check_vector("state.velocity", &state.velocity, dofs)?;
    check_vector("state.acceleration", &state.acceleration, dofs)?;
    check_limits(limits, dofs, false)?;
    check_control_period(control_period)?;

    let mut input = InputParameter::new(dofs);
    input.control_interface = ControlInterface::Velocity;
    input.synchronization = Synchronization::Time;
    input.current_position = state.position.clone();
    input.current_velocity = state.velocity.clone();
    input.current_acceleration = state.acceleration.clone();
    input.target_position = state.position.clone();
    input.target_velocity = vec![0.0; dofs];
    input.target_acceleration = vec![0.0; dofs];
    input.max_velocity = if limits.velocity.len() == dofs {
        limits.velocity.clone()
    } else {
        vec![f64::MAX; dofs]
    };
    input.max_acceleration = limits.acceleration.clone();
    input.max_jerk = limits.jerk.clone();

    let mut ruckig = Ruckig::new_direct_and_offline(dofs);
    let mut trajectory = Trajectory::new_direct(dofs);
    if let Some(err) = ruckig_error(ruckig.calculate(&mut input, &mut trajectory)) {
        return Err(err);
    }
    let (end_position, _, _) = trajectory.at_time(trajectory.get_duration());
    let rest = KinematicState::at_rest(end_position);
    sample(&trajectory, &rest, control_period)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn simple(dofs: usize) -> PlanRequest {
        PlanRequest {
            start: KinematicState::at_rest(vec![0.0; dofs]),
            target: KinematicState::at_rest((0..dofs).map(|i| 0.1 * (i as f64 + 1.0)).collect()),
            limits: KinematicLimits {
                velocity: vec![1.0; dofs],
                acceleration: vec![4.0; dofs],
                jerk: vec![40.0; dofs],
            },
            control_period: 0.004,
        }
    }

    #[test]
    fn zero_length_move_has_one_setpoint_at_the_target() {
        let mut request = simple(3);
        request.target = request.start.clone();
        let plan = plan(&request).unwrap();
        assert_eq!(plan.duration, 0.0);
        assert_eq!(plan.setpoints.len(), 1);
        assert_eq!(plan.last().position, request.target.position);
    }

    #[test]
    fn errors_name_the_field() {
        let mut request = simple(2);
        request.limits.jerk[1] = 0.0;
        let err = plan(&request).unwrap_err().to_string();
        assert!(err.starts_with("limits.jerk[1]"), "{err}");

        let mut request = simple(2);
        request.target.position.push(1.0);
        let err = plan(&request).unwrap_err().to_string();
        assert!(err.starts_with("target.position"), "{err}");

        let mut request = simple(2);
        request.start.velocity[0] = f64::INFINITY;
        let err = plan(&request).unwrap_err().to_string();
        assert!(err.starts_with("start.velocity[0]"), "{err}");

        let mut request = simple(2);
        request.control_period = 0.0;
        let err = plan(&request).unwrap_err().to_string();
        assert!(err.starts_with("control_period"), "{err}");
    }

    #[test]
    fn stop_from_motion_reaches_rest_within_limits() {
        let state = KinematicState {
            position: vec![0.0, 1.0],
            velocity: vec![0.8, -0.5],
            acceleration: vec![1.0, 0.0],
        };
        let limits = KinematicLimits {
            velocity: vec![1.0, 1.0],
            acceleration: vec![4.0, 4.0],
            jerk: vec![40.0, 40.0],
        };
        let plan = plan_stop(&state, &limits, 0.004).unwrap();
        assert!(plan.duration > 0.0 && plan.duration < 1.0);
        let last = plan.last();
        assert_eq!(last.velocity, vec![0.0, 0.0]);
        for s in &plan.setpoints {
            for i in 0..2 {
                assert!(s.acceleration[i].abs() <= 4.0 + 1e-9);
            }
        }
        // Braking continues in the direction of motion.
        assert!(last.position[0] > 0.0);
        assert!(last.position[1] < 1.0);
    }

    #[test]
    fn too_long_moves_are_refused() {
        let mut request = simple(1);
        request.target.position = vec![10_000.0];
        assert!(matches!(plan(&request), Err(PlanError::TooLong { .. })));
    }
}
