//! Checks of incoming motion commands, each failure mapped to one `ltodo_msgs.ErrorCode`.
//!
//! [`validate`] looks only at the command itself (not at what the executor is doing), so its
//! answer is the same whatever the state; busy and e-stop checks come after it, in the
//! [`supervisor`](crate::supervisor). The checks of a joint move run in this order, and the first
//! failure is reported:
//!
//! 1. no primitive set: `MALFORMED`;
//! 2. a Cartesian primitive is checked by [`crate::primitives::validate_primitive`] instead
//!    (missing sub-message `MALFORMED`, arm `WRONG_ARM`, NaN `NOT_FINITE`, non-unit quaternion
//!    `MALFORMED`, distances outside their range `OUT_OF_LIMITS`);
//! 3. arm unspecified or unknown: `WRONG_ARM`;
//! 4. a target for an arm that is not selected, or none for a selected arm: `WRONG_ARM` (a
//!    `JointVector` with no values counts as "no target", so an empty sub-message is fine);
//! 5. NaN or infinite target value or speed scale: `NOT_FINITE`;
//! 6. a target without exactly 7 values: `WRONG_LENGTH`;
//! 7. a target outside the YuMi position limits, or a speed scale outside [0, 1]:
//!    `OUT_OF_LIMITS`.

use prost::Message;

use crate::limits::{ABB_JOINT_NUMBERS, ARM_DOFS, ARM_LIMITS, LEFT_HOME, RIGHT_HOME};
use crate::msgs::{self, motion_command::Primitive, Arm, ErrorCode};
use crate::primitives::{validate_primitive, PrimitiveRequest};

/// Primitives this build executes, as reported in `ServiceStatus.capabilities`.
pub const CAPABILITIES: [&str; 11] = [
    "joint_move",
    "pinch_grasp",
    "cage_grasp",
    "cage_pinch_dilation",
    "endpoint_separation",
    "exposure_move",
    "perturbation",
    "pick_place",
    "home",
    "cancel",
    "estop",
];

/// A command the executor will not carry out, with the reason.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{code:?}: {message}")]
pub struct Rejection {
    /// Error code for the caller to branch on.
    pub code: ErrorCode,
    /// Human explanation naming the offending field.
    pub message: String,
}

impl Rejection {
    /// A rejection with `code` and `message`.
    pub fn new(code: ErrorCode, message: impl Into<String>) -> Self {
        Self {
            code,
            message: message.into(),
        }
    }

    /// The rejection as an `ltodo_msgs.Error`.
    pub fn to_error(&self) -> msgs::Error {
        msgs::Error {
            code: self.code as i32,
            message: self.message.clone(),
        }
    }
}

/// Which arms a move drives.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Arms {
    /// Only the left arm; the right one holds.
    Left,
    /// Only the right arm; the left one holds.
    Right,
    /// Both arms.
    Both,
}

impl Arms {
    fn from_proto(value: i32, field: &str) -> Result<Self, Rejection> {
        match Arm::try_from(value) {
            Ok(Arm::Left) => Ok(Arms::Left),
            Ok(Arm::Right) => Ok(Arms::Right),
            Ok(Arm::Both) => Ok(Arms::Both),
            Ok(Arm::Unspecified) => Err(Rejection::new(
                ErrorCode::WrongArm,
                format!("{field} is ARM_UNSPECIFIED; choose ARM_LEFT, ARM_RIGHT or ARM_BOTH"),
            )),
            Err(_) => Err(Rejection::new(
                ErrorCode::WrongArm,
                format!("{field} has the unknown value {value}"),
            )),
        }
    }

    /// Whether the left arm moves.
    pub fn left(self) -> bool {
        matches!(self, Arms::Left | Arms::Both)
    }

    /// Whether the right arm moves.
    pub fn right(self) -> bool {
        matches!(self, Arms::Right | Arms::Both)
    }
}

/// A validated joint-space move: targets (radians, chain order) for the arms that move.
#[derive(Debug, Clone, PartialEq)]
pub struct MoveRequest {
    /// `joint_move` or `home`, for logs.
    pub primitive: &'static str,
    /// Arms that move.
    pub arms: Arms,
    /// Target of the left arm when it moves.
    pub left: Option<[f64; ARM_DOFS]>,
    /// Target of the right arm when it moves.
    pub right: Option<[f64; ARM_DOFS]>,
    /// Fraction of the joint limits to use, in (0, 1] (a command's 0 has become 1).
    pub speed_scale: f64,
}

/// What a valid command asks for.
#[derive(Debug, Clone, PartialEq)]
pub enum Request {
    /// Move arms to joint targets (`joint_move` and `home`).
    Move(MoveRequest),
    /// A Cartesian manipulation primitive (see [`crate::primitives`]).
    Primitive(PrimitiveRequest),
    /// Stop the running command `command_id` (0: whatever runs) with a jerk-limited stop.
    Cancel {
        /// Command to cancel; 0 means the running one.
        command_id: u64,
    },
    /// Stop streaming at once and latch the e-stop.
    EStop {
        /// Caller's reason, for logs and the result message.
        reason: String,
    },
}

/// Decodes a `MotionCommand` from a query payload; undecodable bytes are `MALFORMED`.
pub fn decode(payload: &[u8]) -> Result<msgs::MotionCommand, Rejection> {
    msgs::MotionCommand::decode(payload).map_err(|e| {
        Rejection::new(
            ErrorCode::Malformed,
            format!("payload is not a ltodo_msgs.MotionCommand: {e}"),
        )
    })
}

/// Name of a primitive as in the proto oneof (`joint_move`, `pinch_grasp`, ...).
pub fn primitive_name(primitive: &Primitive) -> &'static str {
    match primitive {
        Primitive::JointMove(_) => "joint_move",
        Primitive::PinchGrasp(_) => "pinch_grasp",
        Primitive::CageGrasp(_) => "cage_grasp",
        Primitive::CagePinchDilation(_) => "cage_pinch_dilation",
        Primitive::EndpointSeparation(_) => "endpoint_separation",
        Primitive::ExposureMove(_) => "exposure_move",
        Primitive::Perturbation(_) => "perturbation",
        Primitive::PickPlace(_) => "pick_place",
        Primitive::Home(_) => "home",
        Primitive::Cancel(_) => "cancel",
        Primitive::Estop(_) => "estop",
    }
}

/// Checks `command` on its own (see the module docs for the order of checks).
pub fn validate(command: &msgs::MotionCommand) -> Result<Request, Rejection> {
    let Some(primitive) = &command.primitive else {
        return Err(Rejection::new(
            ErrorCode::Malformed,
            "MotionCommand has no primitive set",
        ));
    };
    match primitive {
        Primitive::JointMove(joint_move) => validate_joint_move(joint_move).map(Request::Move),
        Primitive::Home(home) => {
            let arms = Arms::from_proto(home.arm, "home.arm")?;
            Ok(Request::Move(MoveRequest {
                primitive: "home",
                arms,
                left: arms.left().then_some(LEFT_HOME),
                right: arms.right().then_some(RIGHT_HOME),
                speed_scale: 1.0,
            }))
        }
        Primitive::Cancel(cancel) => Ok(Request::Cancel {
            command_id: cancel.command_id,
        }),
        Primitive::Estop(estop) => Ok(Request::EStop {
            reason: estop.reason.clone(),
        }),
        other => match validate_primitive(other) {
            Some(result) => result.map(Request::Primitive),
            None => Err(Rejection::new(
                ErrorCode::Unsupported,
                format!(
                    "primitive `{}` is not supported by this executor (supported: {})",
                    primitive_name(other),
                    CAPABILITIES.join(", ")
                ),
            )),
        },
    }
}

fn target_values(vector: &Option<msgs::JointVector>) -> Option<&[f64]> {
    vector
        .as_ref()
        .map(|v| v.values.as_slice())
        .filter(|v| !v.is_empty())
}

fn check_finite(field: &str, values: &[f64]) -> Result<(), Rejection> {
    match values.iter().enumerate().find(|(_, v)| !v.is_finite()) {
        Some((i, v)) => Err(Rejection::new(
            ErrorCode::NotFinite,
            format!("{field}.values[{i}] is {v}"),
        )),
        None => Ok(()),
    }
}

fn check_length(field: &str, values: &[f64]) -> Result<[f64; ARM_DOFS], Rejection> {
    values.try_into().map_err(|_| {
        Rejection::new(
            ErrorCode::WrongLength,
            format!(
                "{field} has {} values; a YuMi arm has {ARM_DOFS} joints",
                values.len()
            ),
        )
    })
}

fn check_position_limits(field: &str, target: &[f64; ARM_DOFS]) -> Result<(), Rejection> {
    for (i, (value, limit)) in target.iter().zip(ARM_LIMITS.iter()).enumerate() {
        if !limit.contains(*value) {
            return Err(Rejection::new(
                ErrorCode::OutOfLimits,
                format!(
                    "{field}.values[{i}] (ABB joint {}) = {value:.4} rad is outside [{:.4}, {:.4}] rad",
                    ABB_JOINT_NUMBERS[i], limit.min_position, limit.max_position
                ),
            ));
        }
    }
    Ok(())
}

fn validate_joint_move(joint_move: &msgs::JointMove) -> Result<MoveRequest, Rejection> {
    let arms = Arms::from_proto(joint_move.arm, "joint_move.arm")?;
    let left = target_values(&joint_move.left);
    let right = target_values(&joint_move.right);
    for (moves, target, name) in [(arms.left(), left, "left"), (arms.right(), right, "right")] {
        match (moves, target) {
            (true, None) => {
                return Err(Rejection::new(
                    ErrorCode::WrongArm,
                    format!("joint_move.arm selects the {name} arm but joint_move.{name} is empty"),
                ))
            }
            (false, Some(_)) => {
                return Err(Rejection::new(
                    ErrorCode::WrongArm,
                    format!(
                    "joint_move.{name} is given but joint_move.arm does not select the {name} arm"
                ),
                ))
            }
            _ => {}
        }
    }
    let scale = joint_move.speed_scale;
    let given = [("joint_move.left", left), ("joint_move.right", right)];
    for (field, values) in given {
        if let Some(values) = values {
            check_finite(field, values)?;
        }
    }
    if !scale.is_finite() {
        return Err(Rejection::new(
            ErrorCode::NotFinite,
            format!("joint_move.speed_scale is {scale}"),
        ));
    }
    let mut targets: [Option<[f64; ARM_DOFS]>; 2] = [None, None];
    for (slot, (field, values)) in targets.iter_mut().zip(given) {
        if let Some(values) = values {
            *slot = Some(check_length(field, values)?);
        }
    }
    for (target, (field, _)) in targets.iter().zip(given) {
        if let Some(target) = target {
            check_position_limits(field, target)?;
        }
    }
    if !(0.0..=1.0).contains(&scale) {
        return Err(Rejection::new(
            ErrorCode::OutOfLimits,
            format!("joint_move.speed_scale = {scale} is outside [0, 1] (0 means 1)"),
        ));
    }
    let [left, right] = targets;
    Ok(MoveRequest {
        primitive: "joint_move",
        arms,
        left,
        right,
        speed_scale: if scale == 0.0 { 1.0 } else { scale },
    })
}
