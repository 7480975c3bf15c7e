//! The executor's decision logic: which command runs, what is rejected, and the commanded state.
//!
//! [`Supervisor`] is pure (no network, no threads, no clock): the node hands it each command and
//! acts on the returned [`Decision`] (reply the ack, start a stream, raise an interrupt), and
//! reports back with [`Supervisor::finish`] when a stream ends. So every rule below is unit-tested
//! without Zenoh.
//!
//! Rules:
//! - The commanded state is the 14-joint position (left arm then right arm, radians) the robot was
//!   last told to hold. It starts at home ([`crate::limits::robot_home`]) and is always at rest
//!   between motions.
//! - `joint_move` and `home` plan from the commanded state to a target in which the arms that are
//!   not selected keep their commanded position, so they hold while the others move; start and
//!   target velocities and accelerations are zero. The speed scale `s` scales the velocity limits
//!   by `s`, accelerations by `s^2` and jerks by `s^3`. `home` uses the full limits. The planned
//!   path is collision-checked like a primitive's ([`crate::collision`]); a `joint_move` whose
//!   path collides is rejected with `COLLISION`. When the joint-space path of `home` collides
//!   (from a grasp on the table it often swings a hand down past the body), `home` is planned as
//!   a straight tool path to the home tool poses followed by the joint move onto the exact home
//!   joints ([`crate::primitives::plan_home`]); only if that collides too is it rejected.
//! - A Cartesian primitive (`pinch_grasp` ... `pick_place`) is expanded and checked completely
//!   by [`crate::primitives::plan_primitive`] from the commanded state before it is accepted;
//!   `UNREACHABLE`, `COLLISION`, `OUT_OF_LIMITS` and `PLANNING_FAILED` reject it. Its gripper
//!   events travel with the motion ([`Motion::gripper`]).
//! - A command that fails [`validate`](crate::validate::validate) is rejected with its code. A
//!   valid move is then rejected with `ESTOPPED` while the e-stop is latched (except `home`),
//!   with `BUSY` while another command runs, and with `PLANNING_FAILED` when Ruckig fails or the
//!   move would exceed [`crate::planner::MAX_DURATION`]. A rejected command changes nothing.
//! - `cancel` naming the running command is accepted and asks the stream for a jerk-limited stop
//!   (result `CANCELLED`). A cancel naming anything else is acknowledged as accepted with an
//!   `ERROR_CODE_OK` error whose message says nothing was running, so that a cancel racing the
//!   end of its motion is not reported as a failure.
//! - `estop` is always accepted: streaming stops before the next setpoint (result `ESTOPPED`) and
//!   the e-stop latches. While latched, every motion except `home` is rejected with `ESTOPPED`.
//!   An accepted `home` is the deliberate recovery action and clears the latch; restarting the
//!   executor clears it too.
//! - The commanded state starts at the robot's measured state when the node has one at start
//!   ([`Supervisor::start_at`], see [`crate::measured`]; an arm resting within [`HOME_SNAP`] of
//!   home starts at home exactly), else at home. Given the latest measured
//!   position ([`Supervisor::handle_measured`]), a motion whose first setpoint is further than the
//!   state tolerance from it on any joint is rejected with `STATE_MISMATCH` and changes nothing:
//!   it was planned from where the robot is not, and streaming it would make the arm jump.

use std::sync::{Arc, Mutex};

use crate::collision::CollisionModel;
use crate::kinematics::{IkError, Kinematics};
use crate::limits::{robot_home, scaled_robot_limits, ARM_DOFS, ROBOT_DOFS};
use crate::measured::{self, MeasuredState, DEFAULT_STATE_TOLERANCE};
use crate::msgs::{self, ErrorCode};
use crate::planner::{self, KinematicState, Plan, PlanRequest};
use crate::primitives::{self, GripperEvent, PlanContext, PrimitiveRequest};
use crate::validate::{self, MoveRequest, Rejection, Request};

/// Largest distance, radians on any joint of an arm, between its measured position at start and
/// home for the arm to start at home exactly ([`Supervisor::start_at`]): the simulator's arms rest
/// within about 3e-5 rad of a setpoint, a real arm's tracking error is of the same order, and any
/// pose the policy would plan from differs from home by far more.
pub const HOME_SNAP: f64 = 1e-3;

/// Opening between the fingers of an open gripper, metres (2 x 25 mm of finger travel).
pub const GRIPPER_OPEN_WIDTH: f64 = 0.05;

/// Opening of a caging gripper, metres: a window that lets a 10 mm cable slide but not escape.
pub const GRIPPER_CAGE_WIDTH: f64 = 0.016;

/// The robot's kinematic and collision models, built once from a URDF and shared.
#[derive(Debug)]
pub struct RobotModel {
    /// Kinematics of both arms.
    pub kinematics: Kinematics,
    /// Collision geometry and checked pairs.
    pub collision: CollisionModel,
}

impl RobotModel {
    /// The models of a URDF document.
    pub fn from_urdf_str(urdf: &str) -> Result<Self, IkError> {
        let kinematics = Kinematics::from_urdf_str(urdf)?;
        let collision = CollisionModel::new(&kinematics);
        Ok(Self {
            kinematics,
            collision,
        })
    }

    /// The models of a URDF file.
    pub fn from_urdf_file(path: &std::path::Path) -> Result<Self, IkError> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| IkError::Description(format!("cannot read {}: {e}", path.display())))?;
        Self::from_urdf_str(&text)
    }

    /// The models of the embedded `assets/yumi/yumi.urdf` (a few milliseconds to build).
    pub fn embedded() -> Self {
        Self::from_urdf_str(crate::kinematics::EMBEDDED_URDF).expect("the embedded URDF is valid")
    }
}

/// A motion accepted for streaming.
#[derive(Debug, Clone, PartialEq)]
pub struct Motion {
    /// The caller's command id, echoed in setpoints and the result.
    pub command_id: u64,
    /// `joint_move` or `home`, for logs.
    pub primitive: &'static str,
    /// State the motion starts from (the commanded state, at rest), 14 joints.
    pub start: KinematicState,
    /// The planned 14-joint trajectory.
    pub plan: Plan,
    /// Gripper commands to publish between setpoints, in stream order (empty for joint moves).
    pub gripper: Vec<GripperEvent>,
}

/// What the node must do about one command. Every variant carries the ack to reply first.
#[derive(Debug, Clone, PartialEq)]
pub enum Decision {
    /// Rejected: reply the ack, nothing else.
    Reject(msgs::CommandAck),
    /// Reply the ack, then stream `motion`.
    Start {
        /// Accepted ack with the planned duration and number of setpoints.
        ack: msgs::CommandAck,
        /// The motion to stream.
        motion: Motion,
    },
    /// Reply the ack, then ask the running stream of `command_id` for a jerk-limited stop.
    Cancel {
        /// Accepted ack.
        ack: msgs::CommandAck,
        /// The running command to stop.
        command_id: u64,
    },
    /// Reply the ack after stopping the running stream (if any) at once; the e-stop is latched.
    EStop {
        /// Accepted ack.
        ack: msgs::CommandAck,
        /// The command that was streaming, if any.
        running: Option<u64>,
        /// Caller's reason.
        reason: String,
    },
    /// Accepted but nothing to do (a cancel of a command that is not running).
    Nothing(msgs::CommandAck),
}

impl Decision {
    /// The ack to reply.
    pub fn ack(&self) -> &msgs::CommandAck {
        match self {
            Decision::Reject(ack) | Decision::Nothing(ack) => ack,
            Decision::Start { ack, .. }
            | Decision::Cancel { ack, .. }
            | Decision::EStop { ack, .. } => ack,
        }
    }
}

/// How a stream ended.
#[derive(Debug, Clone, PartialEq)]
pub enum Outcome {
    /// Every setpoint was sent; the robot is at the target.
    Succeeded,
    /// Cancelled; a jerk-limited stop was streamed.
    Cancelled,
    /// E-stopped; streaming stopped at once.
    EStopped {
        /// Caller's reason.
        reason: String,
    },
    /// Stopped at once for another reason (shutdown, a failed stop plan).
    Aborted {
        /// Error code reported in the result.
        code: ErrorCode,
        /// Explanation.
        message: String,
    },
}

impl Outcome {
    /// The `MotionStatus` and error reported in `MotionResult`.
    pub fn to_status(&self, command_id: u64) -> (msgs::MotionStatus, Option<msgs::Error>) {
        match self {
            Outcome::Succeeded => (msgs::MotionStatus::Succeeded, None),
            Outcome::Cancelled => (
                msgs::MotionStatus::Cancelled,
                Some(msgs::Error {
                    code: ErrorCode::Cancelled as i32,
                    message: format!(
                        "command {command_id} was cancelled; stopped with a jerk-limited stop"
                    ),
                }),
            ),
            Outcome::EStopped { reason } => (
                msgs::MotionStatus::Estopped,
                Some(msgs::Error {
                    code: ErrorCode::Estopped as i32,
                    message: format!("e-stop: {reason}"),
                }),
            ),
            Outcome::Aborted { code, message } => (
                msgs::MotionStatus::Failed,
                Some(msgs::Error {
                    code: *code as i32,
                    message: message.clone(),
                }),
            ),
        }
    }
}

/// Decision state of the executor. See the module docs for the rules.
#[derive(Debug, Clone)]
pub struct Supervisor {
    commanded: [f64; ROBOT_DOFS],
    /// Last gripper action published per arm (left, right); `Open` at start.
    grippers: [msgs::GripperAction; 2],
    estop: Option<String>,
    active: Option<u64>,
    control_period: f64,
    /// Largest distance, radians on any joint, from the measured position to a motion's first
    /// setpoint ([`measured::check_start`]).
    state_tolerance: f64,
    /// Shared by clones; locked while a primitive is planned (the kinematic tree holds state).
    model: Arc<Mutex<RobotModel>>,
}

fn ack(command_id: u64) -> msgs::CommandAck {
    msgs::CommandAck {
        command_id,
        accepted: true,
        error: None,
        planned_duration: 0.0,
        planned_setpoints: 0,
    }
}

fn reject(command_id: u64, rejection: &Rejection) -> Decision {
    Decision::Reject(msgs::CommandAck {
        command_id,
        accepted: false,
        error: Some(rejection.to_error()),
        planned_duration: 0.0,
        planned_setpoints: 0,
    })
}

impl Supervisor {
    /// A supervisor at home, idle, not e-stopped, planning at `control_period` seconds.
    pub fn new(control_period: f64) -> Self {
        Self::with_model(control_period, RobotModel::embedded())
    }

    /// A supervisor like [`Supervisor::new`] that plans primitives with `model`.
    pub fn with_model(control_period: f64, model: RobotModel) -> Self {
        Self {
            commanded: robot_home(),
            grippers: [msgs::GripperAction::Open; 2],
            estop: None,
            active: None,
            control_period,
            state_tolerance: DEFAULT_STATE_TOLERANCE,
            model: Arc::new(Mutex::new(model)),
        }
    }

    /// Sets the largest distance (radians, on any joint) a motion's first setpoint may be from
    /// the measured position; must be finite and positive.
    pub fn set_state_tolerance(&mut self, tolerance: f64) -> Result<(), String> {
        if !(tolerance.is_finite() && tolerance > 0.0) {
            return Err(format!(
                "state tolerance must be a positive number of radians, got {tolerance}"
            ));
        }
        self.state_tolerance = tolerance;
        Ok(())
    }

    /// The state tolerance, radians.
    pub fn state_tolerance(&self) -> f64 {
        self.state_tolerance
    }

    /// Starts from the robot's measured state instead of home: the commanded position becomes
    /// the measured one and the grippers what the robot says they hold. Refused while a command
    /// runs (the commanded state is then the stream's).
    ///
    /// An arm measured within [`HOME_SNAP`] of home on every joint starts at home exactly: a
    /// position-controlled arm resting there was commanded home, and what the encoders add is its
    /// tracking error. Without this, an executor that happened to hear the robot at start planned
    /// every motion from a pose some 1e-5 rad off home while one that did not planned from home,
    /// and a lockstep episode's collision checks, and so its outcome, depended on that race.
    pub fn start_at(&mut self, state: &MeasuredState) -> Result<(), String> {
        if let Some(active) = self.active {
            return Err(format!(
                "command {active} is running; the commanded state is its stream's"
            ));
        }
        let home = robot_home();
        self.commanded = state.position;
        for arm in [0, ARM_DOFS] {
            let joints = arm..arm + ARM_DOFS;
            let (_, off) = measured::largest_difference(
                &state.position[joints.clone()],
                &home[joints.clone()],
            );
            if off <= HOME_SNAP {
                self.commanded[joints.clone()].copy_from_slice(&home[joints]);
            }
        }
        self.grippers = state.grippers;
        Ok(())
    }

    /// The commanded 14-joint position (left then right), radians.
    pub fn commanded(&self) -> &[f64; ROBOT_DOFS] {
        &self.commanded
    }

    /// The running command, if any.
    pub fn active(&self) -> Option<u64> {
        self.active
    }

    /// The e-stop reason while the e-stop is latched.
    pub fn estop_reason(&self) -> Option<&str> {
        self.estop.as_deref()
    }

    /// Control period the motions are sampled at, seconds.
    pub fn control_period(&self) -> f64 {
        self.control_period
    }

    /// Decodes and decides a command from raw query bytes (`MALFORMED` when they do not decode).
    pub fn handle_payload(&mut self, payload: &[u8]) -> Decision {
        match validate::decode(payload) {
            Ok(command) => self.handle(&command),
            Err(rejection) => reject(0, &rejection),
        }
    }

    /// Like [`Supervisor::handle_payload`], checking a motion's first setpoint against the
    /// `measured` position as [`Supervisor::handle_measured`] does.
    pub fn handle_payload_measured(
        &mut self,
        payload: &[u8],
        measured: Option<&[f64; ROBOT_DOFS]>,
    ) -> Decision {
        match validate::decode(payload) {
            Ok(command) => self.handle_measured(&command, measured),
            Err(rejection) => reject(0, &rejection),
        }
    }

    /// Decides `command` like [`Supervisor::handle`]; with the robot's `measured` position (14
    /// joints), a motion whose first setpoint is further than the state tolerance from it is
    /// rejected with `STATE_MISMATCH` and changes nothing. `None` (no robot has answered) checks
    /// nothing more than `handle` does.
    pub fn handle_measured(
        &mut self,
        command: &msgs::MotionCommand,
        measured: Option<&[f64; ROBOT_DOFS]>,
    ) -> Decision {
        let estop = self.estop.clone();
        let decision = self.handle(command);
        let (Some(measured), Decision::Start { motion, .. }) = (measured, &decision) else {
            return decision;
        };
        let Some(first) = motion.plan.setpoints.first() else {
            return decision;
        };
        match measured::check_start(&first.position, measured, self.state_tolerance) {
            Ok(()) => decision,
            Err(rejection) => {
                // Rejected: nothing runs, and an accepted `home` would have cleared the latch.
                self.active = None;
                self.estop = estop;
                reject(command.command_id, &rejection)
            }
        }
    }

    /// Decides `command`. Only accepted commands change the state.
    pub fn handle(&mut self, command: &msgs::MotionCommand) -> Decision {
        let id = command.command_id;
        let request = match validate::validate(command) {
            Ok(request) => request,
            Err(rejection) => return reject(id, &rejection),
        };
        match request {
            Request::Move(request) => self.handle_move(id, request),
            Request::Primitive(request) => self.handle_primitive(id, &request),
            Request::Cancel { command_id } => match self.active {
                Some(active) if active == command_id => Decision::Cancel {
                    ack: ack(id),
                    command_id: active,
                },
                _ => Decision::Nothing(msgs::CommandAck {
                    error: Some(msgs::Error {
                        code: ErrorCode::Ok as i32,
                        message: format!("command {command_id} is not running; nothing to cancel"),
                    }),
                    ..ack(id)
                }),
            },
            Request::EStop { reason } => {
                let reason = if reason.is_empty() {
                    "no reason given".to_string()
                } else {
                    reason
                };
                self.estop = Some(reason.clone());
                Decision::EStop {
                    ack: ack(id),
                    running: self.active,
                    reason,
                }
            }
        }
    }

    /// The rejection of a motion while e-stopped (except `home`) or busy, if any.
    fn refusal(&self, id: u64, primitive: &str) -> Option<Decision> {
        if let Some(reason) = &self.estop {
            if primitive != "home" {
                return Some(reject(
                    id,
                    &Rejection::new(
                        ErrorCode::Estopped,
                        format!("the e-stop is latched ({reason}); send `home` to clear it"),
                    ),
                ));
            }
        }
        self.active.map(|active| {
            reject(
                id,
                &Rejection::new(ErrorCode::Busy, format!("command {active} is running")),
            )
        })
    }

    fn handle_primitive(&mut self, id: u64, request: &PrimitiveRequest) -> Decision {
        if let Some(decision) = self.refusal(id, request.name()) {
            return decision;
        }
        let model = self.model.lock().unwrap_or_else(|p| p.into_inner());
        let ctx = PlanContext::new(&model.kinematics, &model.collision, self.control_period);
        let planned = primitives::plan_primitive(&ctx, &self.commanded, request);
        drop(model);
        let planned = match planned {
            Ok(planned) => planned,
            Err(rejection) => return reject(id, &rejection),
        };
        self.active = Some(id);
        Decision::Start {
            ack: msgs::CommandAck {
                planned_duration: planned.plan.duration,
                planned_setpoints: planned.plan.setpoints.len() as u32,
                ..ack(id)
            },
            motion: Motion {
                command_id: id,
                primitive: request.name(),
                start: KinematicState::at_rest(self.commanded.to_vec()),
                plan: planned.plan,
                gripper: planned.gripper,
            },
        }
    }

    fn handle_move(&mut self, id: u64, request: MoveRequest) -> Decision {
        if let Some(decision) = self.refusal(id, request.primitive) {
            return decision;
        }
        let mut target = self.commanded;
        if let Some(left) = request.left {
            target[..ARM_DOFS].copy_from_slice(&left);
        }
        if let Some(right) = request.right {
            target[ARM_DOFS..].copy_from_slice(&right);
        }
        let start = KinematicState::at_rest(self.commanded.to_vec());
        let plan_request = PlanRequest {
            start: start.clone(),
            target: KinematicState::at_rest(target.to_vec()),
            limits: scaled_robot_limits(request.speed_scale),
            control_period: self.control_period,
        };
        let plan = match planner::plan(&plan_request) {
            Ok(plan) => plan,
            Err(err) => {
                return reject(
                    id,
                    &Rejection::new(ErrorCode::PlanningFailed, err.to_string()),
                )
            }
        };
        // Like every primitive, the whole path is checked before anything moves.
        let checked = {
            let model = self.model.lock().unwrap_or_else(|p| p.into_inner());
            model.collision.check_path(
                &self.commanded,
                plan.setpoints.iter().map(|s| s.position.as_slice()),
            )
        };
        let plan = match (checked, request.primitive) {
            (Ok(()), _) => plan,
            // The way home from a grasp: a straight joint-space path would often swing a hand
            // down past the body, so home retraces a straight tool path first.
            (Err(hit), "home") => {
                let model = self.model.lock().unwrap_or_else(|p| p.into_inner());
                let ctx =
                    PlanContext::new(&model.kinematics, &model.collision, self.control_period);
                match primitives::plan_home(&ctx, &self.commanded, &target, request.speed_scale) {
                    Ok(planned) => planned.plan,
                    Err(rejection) => {
                        return reject(
                            id,
                            &Rejection::new(
                                rejection.code,
                                format!(
                                    "home: the joint-space path collides ({hit}), and so does the way through a straight tool path ({})",
                                    rejection.message
                                ),
                            ),
                        )
                    }
                }
            }
            (Err(hit), _) => {
                return reject(
                    id,
                    &Rejection::new(
                        ErrorCode::Collision,
                        format!("{} along its path: {hit}", request.primitive),
                    ),
                )
            }
        };
        if request.primitive == "home" {
            self.estop = None;
        }
        self.active = Some(id);
        Decision::Start {
            ack: msgs::CommandAck {
                planned_duration: plan.duration,
                planned_setpoints: plan.setpoints.len() as u32,
                ..ack(id)
            },
            motion: Motion {
                command_id: id,
                primitive: request.primitive,
                start,
                plan,
                gripper: Vec::new(),
            },
        }
    }

    /// Records the end of the stream of `command_id`: the robot now holds `final_position`
    /// (14 joints, radians). Ignored when `command_id` is not the running command.
    pub fn finish(&mut self, command_id: u64, final_position: &[f64]) {
        if self.active != Some(command_id) {
            return;
        }
        if let Ok(position) = <[f64; ROBOT_DOFS]>::try_from(final_position) {
            self.commanded = position;
        }
        self.active = None;
    }

    /// Records the gripper events a stream published (in order; the last per arm wins).
    pub fn apply_gripper_events(&mut self, events: &[GripperEvent]) {
        for e in events {
            self.grippers[match e.side {
                crate::kinematics::Side::Left => 0,
                crate::kinematics::Side::Right => 1,
            }] = e.action;
        }
    }

    /// The last gripper action published to each arm (left, right).
    pub fn grippers(&self) -> [msgs::GripperAction; 2] {
        self.grippers
    }

    /// The commanded state as an `ltodo_msgs.RobotState` (velocities zero between motions).
    /// The grippers are the commanded ones (the executor does not measure them): after `OPEN`
    /// the full opening [`GRIPPER_OPEN_WIDTH`], after `CAGE` the cage window
    /// [`GRIPPER_CAGE_WIDTH`], after `PINCH` 0 (closed on whatever it holds).
    pub fn robot_state(&self, header: msgs::Header) -> msgs::RobotState {
        let gripper = |action: msgs::GripperAction| {
            let (opening, grasp) = match action {
                msgs::GripperAction::Pinch => (0.0, msgs::GraspKindState::Pinch),
                msgs::GripperAction::Cage => (GRIPPER_CAGE_WIDTH, msgs::GraspKindState::Cage),
                _ => (GRIPPER_OPEN_WIDTH, msgs::GraspKindState::Open),
            };
            Some(msgs::GripperState {
                opening,
                grasp: grasp as i32,
            })
        };
        let (left, right) = self.commanded.split_at(ARM_DOFS);
        msgs::RobotState {
            header: Some(header),
            left_position: Some(msgs::JointVector {
                values: left.to_vec(),
            }),
            right_position: Some(msgs::JointVector {
                values: right.to_vec(),
            }),
            left_velocity: Some(msgs::JointVector {
                values: vec![0.0; ARM_DOFS],
            }),
            right_velocity: Some(msgs::JointVector {
                values: vec![0.0; ARM_DOFS],
            }),
            left_gripper: gripper(self.grippers[0]),
            right_gripper: gripper(self.grippers[1]),
            active_command_id: self.active.unwrap_or(0),
        }
    }
}
