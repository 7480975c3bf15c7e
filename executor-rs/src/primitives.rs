//! Manipulation primitives (appendix 7.3.6 and 7.4), expanded into jerk-limited joint segments
//! and gripper events, planned and checked completely before anything moves.
//!
//! Every primitive is a sequence of named segments. A segment is one Ruckig state-to-state
//! trajectory of all 14 joints (at rest at both ends, no intermediate waypoints); a straight tool
//! path (descend, lift, pull) is cut into pieces of at most [`CARTESIAN_STEP`] metres, each
//! piece's end pose solved by IK seeded with the previous joints and joined by its own segment.
//! Gripper events (`OPEN`, `PINCH`, `CAGE`) sit between segments and are followed by a dwell of
//! [`GRIPPER_DWELL`] seconds of held setpoints, so the fingers close before the arm pulls.
//!
//! Grasps are top-down: the caller's pose is the tool centre point at the grasp (robot base
//! frame) and its orientation is kept along the whole primitive; the approach and retreat poses
//! are [`APPROACH_HEIGHT`] above it (world z). Pulls and drags on the table run
//! [`DRAG_LIFT`] above the grasp height so the fingers do not scrape the table.
//!
//! | primitive | segments (gripper events in capitals) |
//! |---|---|
//! | `pinch_grasp`, `cage_grasp` | OPEN, approach, descend, PINCH/CAGE, lift (holding) |
//! | `cage_pinch_dilation` | OPEN both, approach, descend, CAGE + PINCH, pull (each gripper `distance`/2 away from the other along the line between them; 0.05 m when `partial`), OPEN both, retreat |
//! | `endpoint_separation` | OPEN both, approach, descend, PINCH both, lift-and-separate (`lift` up, each end `separation`/2 outwards), place back, OPEN both, retreat |
//! | `exposure_move` | OPEN, approach, descend, PINCH, drag to `place`, lower, OPEN, retreat |
//! | `perturbation` | OPEN, approach, descend, PINCH, raise, translate by `offset`, lower, OPEN, retreat |
//! | `pick_place` | OPEN, approach, descend, PINCH, lift, transfer (above `place`), descend, OPEN, retreat |
//!
//! Every segment is collision-checked as it is planned, from the joints it starts at, against
//! the table, the other arm and the arm itself ([`crate::collision`], `COLLISION`), so the whole
//! primitive (the concatenation of its segments) is checked before anything moves; after
//! expansion every setpoint is checked against the position, velocity and acceleration limits
//! (`OUT_OF_LIMITS`). A pose no joint configuration reaches is `UNREACHABLE`. So a command
//! either streams completely planned or not at all.

use std::cell::RefCell;
use std::time::{Duration, Instant};

use k::nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};

use crate::collision::CollisionModel;
use crate::kinematics::{pose_from, Kinematics, Side};
use crate::limits::{scaled_robot_limits, ABB_JOINT_NUMBERS, ARM_DOFS, ARM_LIMITS, ROBOT_DOFS};
use crate::msgs::{self, motion_command::Primitive, Arm, ErrorCode, GripperAction};
use crate::planner::{self, KinematicLimits, KinematicState, Plan, PlanRequest, Setpoint};
use crate::validate::Rejection;

/// Height of the approach and retreat poses above a grasp, metres (world z).
pub const APPROACH_HEIGHT: f64 = 0.05;
/// Height above the grasp at which grasped cable is pulled or dragged, metres.
pub const DRAG_LIFT: f64 = 0.01;
/// Longest straight tool-path piece between two IK solutions, metres.
pub const CARTESIAN_STEP: f64 = 0.025;
/// Held time after each gripper event, seconds.
pub const GRIPPER_DWELL: f64 = 0.3;
/// Fraction of the joint limits primitives move at (the full limits are for stops).
pub const PRIMITIVE_SPEED_SCALE: f64 = 0.5;
/// Pull distance of the partial cage-pinch dilation, metres (appendix 7.3.6).
pub const PARTIAL_DILATION: f64 = 0.05;
/// Largest pull, lift, separation or offset a primitive accepts, metres.
pub const MAX_TRAVEL: f64 = 0.5;
/// Default lift of the endpoint separation when the command leaves it 0, metres.
pub const DEFAULT_LIFT: f64 = 0.15;
/// Default separation of the endpoint separation when the command leaves it 0, metres.
pub const DEFAULT_SEPARATION: f64 = 0.2;
/// Longest straight tool-path piece of a move in free space (approach, transfer), metres.
pub const TRANSIT_STEP: f64 = 0.05;
/// Largest tool rotation per piece of a move in free space, radians.
pub const TRANSIT_ANGLE_STEP: f64 = 0.3;
/// IK solutions tried per arm for a free (joint-space) move.
pub const FREE_MOVE_CANDIDATES: usize = 4;
/// Tolerance on a quaternion's norm.
pub const QUATERNION_TOLERANCE: f64 = 1e-3;

/// Gripper command placed in the stream.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct GripperEvent {
    /// Published just before the setpoint with this index (the number of setpoints before it).
    pub before_setpoint: usize,
    /// Which gripper.
    pub side: Side,
    /// What it does.
    pub action: GripperAction,
}

/// One named piece of an expanded primitive, for logs and tests.
#[derive(Debug, Clone, PartialEq)]
pub struct SegmentInfo {
    /// e.g. `approach`, `descend`, `pull`, `dwell`.
    pub name: &'static str,
    /// Index of its first setpoint.
    pub first_setpoint: usize,
    /// Number of setpoints.
    pub setpoints: usize,
}

/// An expanded, checked primitive.
#[derive(Debug, Clone, PartialEq)]
pub struct PrimitivePlan {
    /// All segments and dwells concatenated; setpoint `k` lies at or before `(k + 1) * period`.
    pub plan: Plan,
    /// Gripper events in stream order.
    pub gripper: Vec<GripperEvent>,
    /// The segments, in order.
    pub segments: Vec<SegmentInfo>,
    /// Tool poses the primitive must reach with the grippers closed (grasp and pull targets).
    pub waypoints: Vec<(Side, Isometry3<f64>)>,
}

/// A grasp on one arm: side and tool pose.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Grasp {
    /// Arm.
    pub side: Side,
    /// Tool centre point pose at the grasp, robot base frame.
    pub pose: Isometry3<f64>,
}

/// A validated primitive.
#[derive(Debug, Clone, PartialEq)]
pub enum PrimitiveRequest {
    /// `pinch_grasp` (`GripperAction::Pinch`) or `cage_grasp` (`GripperAction::Cage`).
    Grasp {
        /// Where.
        grasp: Grasp,
        /// Pinch or cage.
        action: GripperAction,
    },
    /// `cage_pinch_dilation`.
    Dilation {
        /// The caging arm.
        cage: Grasp,
        /// The pinching arm.
        pinch: Grasp,
        /// Pull distance, metres.
        distance: f64,
    },
    /// `endpoint_separation`.
    EndpointSeparation {
        /// Left arm's endpoint pose.
        left: Isometry3<f64>,
        /// Right arm's endpoint pose.
        right: Isometry3<f64>,
        /// Lift, metres.
        lift: f64,
        /// Extra distance between the ends, metres.
        separation: f64,
    },
    /// `exposure_move`.
    Exposure {
        /// Grasp at the workspace edge.
        grasp: Grasp,
        /// Release position, metres.
        place: Vector3<f64>,
    },
    /// `perturbation`.
    Perturbation {
        /// Grasp.
        grasp: Grasp,
        /// Translation, metres.
        offset: Vector3<f64>,
    },
    /// `pick_place`.
    PickPlace {
        /// Pick.
        pick: Grasp,
        /// Place pose of the tool.
        place: Isometry3<f64>,
    },
}

impl PrimitiveRequest {
    /// The primitive's proto name.
    pub fn name(&self) -> &'static str {
        match self {
            PrimitiveRequest::Grasp {
                action: GripperAction::Cage,
                ..
            } => "cage_grasp",
            PrimitiveRequest::Grasp { .. } => "pinch_grasp",
            PrimitiveRequest::Dilation { .. } => "cage_pinch_dilation",
            PrimitiveRequest::EndpointSeparation { .. } => "endpoint_separation",
            PrimitiveRequest::Exposure { .. } => "exposure_move",
            PrimitiveRequest::Perturbation { .. } => "perturbation",
            PrimitiveRequest::PickPlace { .. } => "pick_place",
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Validation

fn malformed(message: impl Into<String>) -> Rejection {
    Rejection::new(ErrorCode::Malformed, message)
}

fn check_finite(field: &str, values: &[f64]) -> Result<(), Rejection> {
    for (v, axis) in values.iter().zip(["x", "y", "z", "w"]) {
        if !v.is_finite() {
            return Err(Rejection::new(
                ErrorCode::NotFinite,
                format!("{field}.{axis} is {v}"),
            ));
        }
    }
    Ok(())
}

fn vector(field: &str, v: &Option<msgs::Vector3>) -> Result<Vector3<f64>, Rejection> {
    let v = v
        .as_ref()
        .ok_or_else(|| malformed(format!("{field} is missing")))?;
    check_finite(field, &[v.x, v.y, v.z])?;
    Ok(Vector3::new(v.x, v.y, v.z))
}

fn pose(field: &str, pose: &Option<msgs::Pose>) -> Result<Isometry3<f64>, Rejection> {
    let pose = pose
        .as_ref()
        .ok_or_else(|| malformed(format!("{field} is missing")))?;
    let p = vector(&format!("{field}.position"), &pose.position)?;
    let q = pose
        .orientation
        .as_ref()
        .ok_or_else(|| malformed(format!("{field}.orientation is missing")))?;
    check_finite(&format!("{field}.orientation"), &[q.x, q.y, q.z, q.w])?;
    let norm = (q.x * q.x + q.y * q.y + q.z * q.z + q.w * q.w).sqrt();
    if (norm - 1.0).abs() > QUATERNION_TOLERANCE {
        return Err(malformed(format!(
            "{field}.orientation is not a unit quaternion (norm {norm})"
        )));
    }
    Ok(pose_from([p.x, p.y, p.z], [q.x, q.y, q.z, q.w]))
}

fn side(field: &str, arm: i32) -> Result<Side, Rejection> {
    match Arm::try_from(arm) {
        Ok(Arm::Left) => Ok(Side::Left),
        Ok(Arm::Right) => Ok(Side::Right),
        Ok(other) => Err(Rejection::new(
            ErrorCode::WrongArm,
            format!(
                "{field} is {}; this primitive needs ARM_LEFT or ARM_RIGHT",
                other.as_str_name()
            ),
        )),
        Err(_) => Err(Rejection::new(
            ErrorCode::WrongArm,
            format!("{field} has the unknown value {arm}"),
        )),
    }
}

fn grasp(field: &str, target: &Option<msgs::GraspTarget>) -> Result<Grasp, Rejection> {
    let target = target
        .as_ref()
        .ok_or_else(|| malformed(format!("{field} is missing")))?;
    let side = side(&format!("{field}.arm"), target.arm)?;
    let pose = pose(&format!("{field}.pose"), &target.pose)?;
    Ok(Grasp { side, pose })
}

fn travel(field: &str, value: f64, allow_zero: bool) -> Result<f64, Rejection> {
    if !value.is_finite() {
        return Err(Rejection::new(
            ErrorCode::NotFinite,
            format!("{field} is {value}"),
        ));
    }
    let low_ok = if allow_zero {
        value >= 0.0
    } else {
        value > 0.0
    };
    if !low_ok || value > MAX_TRAVEL {
        return Err(Rejection::new(
            ErrorCode::OutOfLimits,
            format!(
                "{field} = {value} m is outside {}0, {MAX_TRAVEL}] m",
                if allow_zero { "[" } else { "(" }
            ),
        ));
    }
    Ok(value)
}

/// Validates the Cartesian primitives; `None` for the oneof members handled elsewhere
/// (`joint_move`, `home`, `cancel`, `estop`).
pub fn validate_primitive(primitive: &Primitive) -> Option<Result<PrimitiveRequest, Rejection>> {
    let request = match primitive {
        Primitive::PinchGrasp(g) => {
            grasp("pinch_grasp.target", &g.target).map(|grasp| PrimitiveRequest::Grasp {
                grasp,
                action: GripperAction::Pinch,
            })
        }
        Primitive::CageGrasp(g) => {
            grasp("cage_grasp.target", &g.target).map(|grasp| PrimitiveRequest::Grasp {
                grasp,
                action: GripperAction::Cage,
            })
        }
        Primitive::CagePinchDilation(d) => (|| {
            let cage = grasp("cage_pinch_dilation.cage", &d.cage)?;
            let pinch = grasp("cage_pinch_dilation.pinch", &d.pinch)?;
            if cage.side == pinch.side {
                return Err(Rejection::new(
                    ErrorCode::WrongArm,
                    "cage_pinch_dilation.cage.arm and .pinch.arm must be different arms",
                ));
            }
            let distance = if d.partial {
                if d.distance.is_finite() && (d.distance == 0.0 || d.distance == PARTIAL_DILATION) {
                    PARTIAL_DILATION
                } else {
                    travel("cage_pinch_dilation.distance", d.distance, false)?;
                    return Err(Rejection::new(
                        ErrorCode::OutOfLimits,
                        format!(
                            "cage_pinch_dilation.partial pulls {PARTIAL_DILATION} m; distance {} contradicts it (leave it 0)",
                            d.distance
                        ),
                    ));
                }
            } else {
                travel("cage_pinch_dilation.distance", d.distance, false)?
            };
            let apart = horizontal(&pinch.pose, &cage.pose);
            if apart.norm() < 1e-3 {
                return Err(malformed(
                    "cage_pinch_dilation: cage and pinch points coincide; there is no line to pull along",
                ));
            }
            Ok(PrimitiveRequest::Dilation {
                cage,
                pinch,
                distance,
            })
        })(),
        Primitive::EndpointSeparation(e) => (|| {
            let left = pose("endpoint_separation.left", &e.left)?;
            let right = pose("endpoint_separation.right", &e.right)?;
            let lift = travel("endpoint_separation.lift", e.lift, true)?;
            let separation = travel("endpoint_separation.separation", e.separation, true)?;
            if horizontal(&left, &right).norm() < 1e-3 {
                return Err(malformed("endpoint_separation: the endpoints coincide"));
            }
            Ok(PrimitiveRequest::EndpointSeparation {
                left,
                right,
                lift: if lift == 0.0 { DEFAULT_LIFT } else { lift },
                separation: if separation == 0.0 {
                    DEFAULT_SEPARATION
                } else {
                    separation
                },
            })
        })(),
        Primitive::ExposureMove(m) => (|| {
            let grasp = grasp("exposure_move.grasp", &m.grasp)?;
            let place = vector("exposure_move.place", &m.place)?;
            let travel_m = (place - grasp.pose.translation.vector).norm();
            travel(
                "exposure_move: distance from grasp to place",
                travel_m,
                true,
            )?;
            Ok(PrimitiveRequest::Exposure { grasp, place })
        })(),
        Primitive::Perturbation(p) => (|| {
            let grasp = grasp("perturbation.grasp", &p.grasp)?;
            let offset = vector("perturbation.offset", &p.offset)?;
            travel("perturbation.offset (length)", offset.norm(), true)?;
            Ok(PrimitiveRequest::Perturbation { grasp, offset })
        })(),
        Primitive::PickPlace(p) => (|| {
            let pick = grasp("pick_place.pick", &p.pick)?;
            let place = pose("pick_place.place", &p.place)?;
            Ok(PrimitiveRequest::PickPlace { pick, place })
        })(),
        Primitive::JointMove(_)
        | Primitive::Home(_)
        | Primitive::Cancel(_)
        | Primitive::Estop(_) => return None,
    };
    Some(request)
}

/// Horizontal (x, y) vector from `b` to `a`.
fn horizontal(a: &Isometry3<f64>, b: &Isometry3<f64>) -> Vector3<f64> {
    let d = a.translation.vector - b.translation.vector;
    Vector3::new(d.x, d.y, 0.0)
}

fn shifted(pose: &Isometry3<f64>, by: Vector3<f64>) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::from(pose.translation.vector + by),
        pose.rotation,
    )
}

fn up(h: f64) -> Vector3<f64> {
    Vector3::new(0.0, 0.0, h)
}

// ---------------------------------------------------------------------------------------------
// Expansion

/// Everything planning needs besides the request.
pub struct PlanContext<'a> {
    /// Kinematic model.
    pub kinematics: &'a Kinematics,
    /// Collision model.
    pub collision: &'a CollisionModel,
    /// Control period, seconds.
    pub control_period: f64,
    /// When set, the planning time of every motion segment (IK, Ruckig and its collision check)
    /// is appended here, in order (for the benchmark).
    pub timings: Option<&'a RefCell<Vec<SegmentTime>>>,
}

impl<'a> PlanContext<'a> {
    /// A context without timing.
    pub fn new(
        kinematics: &'a Kinematics,
        collision: &'a CollisionModel,
        control_period: f64,
    ) -> Self {
        Self {
            kinematics,
            collision,
            control_period,
            timings: None,
        }
    }
}

/// Planning time of one motion segment.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SegmentTime {
    /// Segment name (`approach`, `descend`, ...).
    pub name: &'static str,
    /// IK, Ruckig and collision check of this segment.
    pub total: Duration,
    /// The collision check alone.
    pub collision: Duration,
}

#[derive(Clone)]
struct Builder<'a> {
    ctx: &'a PlanContext<'a>,
    primitive: &'static str,
    limits: KinematicLimits,
    q: [f64; ROBOT_DOFS],
    setpoints: Vec<Setpoint>,
    gripper: Vec<GripperEvent>,
    segments: Vec<SegmentInfo>,
    waypoints: Vec<(Side, Isometry3<f64>)>,
}

fn arm_of(q: &[f64; ROBOT_DOFS], side: Side) -> [f64; ARM_DOFS] {
    let o = side.offset();
    q[o..o + ARM_DOFS].try_into().expect("7 joints")
}

impl<'a> Builder<'a> {
    fn new(ctx: &'a PlanContext<'a>, primitive: &'static str, start: [f64; ROBOT_DOFS]) -> Self {
        Self {
            ctx,
            primitive,
            limits: scaled_robot_limits(PRIMITIVE_SPEED_SCALE),
            q: start,
            setpoints: Vec::new(),
            gripper: Vec::new(),
            segments: Vec::new(),
            waypoints: Vec::new(),
        }
    }

    /// A `home` plan from `start` at `speed_scale` of the joint limits.
    fn home(ctx: &'a PlanContext<'a>, start: [f64; ROBOT_DOFS], speed_scale: f64) -> Self {
        let mut b = Self::new(ctx, "home", start);
        b.limits = scaled_robot_limits(speed_scale);
        b
    }

    fn offset_time(&self) -> f64 {
        self.setpoints.len() as f64 * self.ctx.control_period
    }

    fn push_segment(&mut self, name: &'static str, setpoints: Vec<Setpoint>) {
        let first = self.setpoints.len();
        let n = setpoints.len();
        self.setpoints.extend(setpoints);
        self.segments.push(SegmentInfo {
            name,
            first_setpoint: first,
            setpoints: n,
        });
    }

    /// One Ruckig segment from the current joints to `target` (both at rest).
    fn plan_segment(
        &self,
        name: &'static str,
        target: &[f64; ROBOT_DOFS],
    ) -> Result<Plan, Rejection> {
        let request = PlanRequest {
            start: KinematicState::at_rest(self.q.to_vec()),
            target: KinematicState::at_rest(target.to_vec()),
            limits: self.limits.clone(),
            control_period: self.ctx.control_period,
        };
        planner::plan(&request).map_err(|e| {
            Rejection::new(ErrorCode::PlanningFailed, format!("segment `{name}`: {e}"))
        })
    }

    /// The collision check of `plan`, which starts at the current joints.
    fn check_segment(&self, name: &'static str, plan: &Plan) -> Result<(), Rejection> {
        self.ctx
            .collision
            .check_path(
                &self.q,
                plan.setpoints.iter().map(|s| s.position.as_slice()),
            )
            .map_err(|hit| {
                Rejection::new(
                    ErrorCode::Collision,
                    format!("{} during `{name}`: {hit}", self.primitive),
                )
            })
    }

    /// Appends a planned and checked segment ending at `target`.
    fn push_plan(&mut self, name: &'static str, target: [f64; ROBOT_DOFS], plan: Plan) {
        self.q = target;
        if plan.duration == 0.0 {
            return;
        }
        let offset = self.offset_time();
        let setpoints = plan
            .setpoints
            .into_iter()
            .map(|mut s| {
                s.t += offset;
                s
            })
            .collect();
        self.push_segment(name, setpoints);
    }

    fn record(&self, name: &'static str, began: Instant, collision: Duration) {
        if let Some(timings) = self.ctx.timings {
            timings.borrow_mut().push(SegmentTime {
                name,
                total: began.elapsed(),
                collision,
            });
        }
    }

    /// One segment to `target`: planned, checked, appended; `began` is when its work (IK
    /// included) started.
    fn joints(
        &mut self,
        name: &'static str,
        target: [f64; ROBOT_DOFS],
        began: Instant,
    ) -> Result<(), Rejection> {
        let plan = self.plan_segment(name, &target)?;
        let check = Instant::now();
        self.check_segment(name, &plan)?;
        let collision = check.elapsed();
        self.push_plan(name, target, plan);
        self.record(name, began, collision);
        Ok(())
    }

    fn tool(&self, side: Side) -> Isometry3<f64> {
        self.ctx.kinematics.fk(side, &arm_of(&self.q, side))
    }

    fn solve(
        &self,
        what: &str,
        side: Side,
        target: &Isometry3<f64>,
        seed: &[f64; ROBOT_DOFS],
    ) -> Result<[f64; ARM_DOFS], Rejection> {
        self.ctx
            .kinematics
            .ik(side, target, &arm_of(seed, side))
            .map_err(|e| {
                let t = target.translation.vector;
                Rejection::new(
                    ErrorCode::Unreachable,
                    format!(
                        "{what}: the {side:?} tool pose at ({:.3}, {:.3}, {:.3}) m: {e}",
                        t.x, t.y, t.z
                    ),
                )
            })
    }

    /// A joint-space move that ends with the tools at `targets`. The IK solution nearest the
    /// current joints is tried first; if that segment collides, up to
    /// [`FREE_MOVE_CANDIDATES`] solutions per arm are tried, nearest first, and the first
    /// combination whose segment is free of collisions is taken (a joint-space move from a far
    /// configuration can sweep an arm through the body).
    fn free(
        &mut self,
        name: &'static str,
        targets: &[(Side, Isometry3<f64>)],
    ) -> Result<(), Rejection> {
        let began = Instant::now();
        let mut collision = Duration::ZERO;
        let mut nearest = self.q;
        for (side, pose) in targets {
            let q = self.solve(name, *side, pose, &self.q)?;
            nearest[side.offset()..side.offset() + ARM_DOFS].copy_from_slice(&q);
        }
        let plan = self.plan_segment(name, &nearest)?;
        let check = Instant::now();
        let first = self.check_segment(name, &plan);
        collision += check.elapsed();
        let mut last_hit = match first {
            Ok(()) => {
                self.push_plan(name, nearest, plan);
                self.record(name, began, collision);
                return Ok(());
            }
            Err(rejection) => rejection.message,
        };
        let mut options: Vec<(Side, Vec<[f64; ARM_DOFS]>)> = Vec::new();
        for (side, pose) in targets {
            let found = self.ctx.kinematics.ik_candidates(
                *side,
                pose,
                &arm_of(&self.q, *side),
                FREE_MOVE_CANDIDATES,
            );
            options.push((*side, found));
        }
        let mut combinations: Vec<[f64; ROBOT_DOFS]> = vec![self.q];
        for (side, found) in &options {
            let mut next = Vec::new();
            for base in &combinations {
                for q in found {
                    let mut c = *base;
                    c[side.offset()..side.offset() + ARM_DOFS].copy_from_slice(q);
                    next.push(c);
                }
            }
            combinations = next;
        }
        for target in combinations {
            if target == nearest {
                continue;
            }
            let Ok(plan) = self.plan_segment(name, &target) else {
                continue;
            };
            let check = Instant::now();
            let result = self.check_segment(name, &plan);
            collision += check.elapsed();
            match result {
                Ok(()) => {
                    self.push_plan(name, target, plan);
                    self.record(name, began, collision);
                    return Ok(());
                }
                Err(rejection) => last_hit = rejection.message,
            }
        }
        Err(Rejection::new(
            ErrorCode::Collision,
            format!("every joint solution collides; last: {last_hit}"),
        ))
    }

    /// Straight tool paths to `targets` (orientation slerped), cut into pieces of at most
    /// [`CARTESIAN_STEP`], every piece one segment.
    fn straight(
        &mut self,
        name: &'static str,
        targets: &[(Side, Isometry3<f64>)],
    ) -> Result<(), Rejection> {
        self.straight_in_steps(name, targets, CARTESIAN_STEP, 0.2)
    }

    /// A move in free space to `targets`: a straight tool path in pieces of at most
    /// [`TRANSIT_STEP`] (the hands move away from the body on the way out from home, where a
    /// joint-space move can swing them down past it), or, when that path is unreachable or
    /// collides, a joint-space move ([`Builder::free`]).
    fn transit(
        &mut self,
        name: &'static str,
        targets: &[(Side, Isometry3<f64>)],
    ) -> Result<(), Rejection> {
        let (q, setpoints, segments) = (self.q, self.setpoints.len(), self.segments.len());
        match self.straight_in_steps(name, targets, TRANSIT_STEP, TRANSIT_ANGLE_STEP) {
            Ok(()) => Ok(()),
            Err(straight) => {
                self.q = q;
                self.setpoints.truncate(setpoints);
                self.segments.truncate(segments);
                self.free(name, targets).map_err(|free| {
                    Rejection::new(
                        free.code,
                        format!(
                            "{}; the straight tool path failed too: {}",
                            free.message, straight.message
                        ),
                    )
                })
            }
        }
    }

    fn straight_in_steps(
        &mut self,
        name: &'static str,
        targets: &[(Side, Isometry3<f64>)],
        step: f64,
        angle_step: f64,
    ) -> Result<(), Rejection> {
        let starts: Vec<Isometry3<f64>> = targets.iter().map(|(s, _)| self.tool(*s)).collect();
        let longest = targets
            .iter()
            .zip(&starts)
            .map(|((_, to), from)| {
                let d = (to.translation.vector - from.translation.vector).norm();
                let a = from.rotation.angle_to(&to.rotation);
                (d / step).max(a / angle_step)
            })
            .fold(0.0, f64::max);
        let pieces = longest.ceil().max(1.0) as usize;
        for piece in 1..=pieces {
            let began = Instant::now();
            let f = piece as f64 / pieces as f64;
            let mut target = self.q;
            for ((side, to), from) in targets.iter().zip(&starts) {
                let position = from.translation.vector.lerp(&to.translation.vector, f);
                let rotation: UnitQuaternion<f64> = from
                    .rotation
                    .try_slerp(&to.rotation, f, 1e-9)
                    .unwrap_or(to.rotation);
                let pose = Isometry3::from_parts(Translation3::from(position), rotation);
                let q = self.solve(name, *side, &pose, &self.q)?;
                target[side.offset()..side.offset() + ARM_DOFS].copy_from_slice(&q);
            }
            self.joints(name, target, began)?;
        }
        Ok(())
    }

    fn grip(&mut self, events: &[(Side, GripperAction)]) {
        for (side, action) in events {
            self.gripper.push(GripperEvent {
                before_setpoint: self.setpoints.len(),
                side: *side,
                action: *action,
            });
        }
        let n = (GRIPPER_DWELL / self.ctx.control_period).ceil() as usize;
        let offset = self.offset_time();
        let dt = self.ctx.control_period;
        let hold: Vec<Setpoint> = (0..n)
            .map(|k| Setpoint {
                t: offset + (k + 1) as f64 * dt,
                position: self.q.to_vec(),
                velocity: vec![0.0; ROBOT_DOFS],
                acceleration: vec![0.0; ROBOT_DOFS],
            })
            .collect();
        self.push_segment("dwell", hold);
    }

    /// Open, approach from above, descend and close on every grasp (simultaneously).
    fn grasp_all(&mut self, grasps: &[(Grasp, GripperAction)]) -> Result<(), Rejection> {
        let open: Vec<_> = grasps
            .iter()
            .map(|(g, _)| (g.side, GripperAction::Open))
            .collect();
        self.grip(&open);
        let above: Vec<_> = grasps
            .iter()
            .map(|(g, _)| (g.side, shifted(&g.pose, up(APPROACH_HEIGHT))))
            .collect();
        self.transit("approach", &above)?;
        let at: Vec<_> = grasps.iter().map(|(g, _)| (g.side, g.pose)).collect();
        self.straight("descend", &at)?;
        self.waypoints.extend(at.iter().copied());
        let close: Vec<_> = grasps.iter().map(|(g, a)| (g.side, *a)).collect();
        self.grip(&close);
        Ok(())
    }

    /// Open every gripper and retreat straight up by [`APPROACH_HEIGHT`].
    fn release_all(&mut self, sides: &[Side]) -> Result<(), Rejection> {
        let open: Vec<_> = sides.iter().map(|s| (*s, GripperAction::Open)).collect();
        self.grip(&open);
        let above: Vec<_> = sides
            .iter()
            .map(|s| (*s, shifted(&self.tool(*s), up(APPROACH_HEIGHT))))
            .collect();
        self.straight("retreat", &above)
    }

    fn finish(self) -> Result<PrimitivePlan, Rejection> {
        if self.setpoints.is_empty() {
            return Err(Rejection::new(
                ErrorCode::PlanningFailed,
                "the primitive expanded to no motion",
            ));
        }
        let duration = self.setpoints.last().map_or(0.0, |s| s.t);
        Ok(PrimitivePlan {
            plan: Plan {
                duration,
                control_period: self.ctx.control_period,
                setpoints: self.setpoints,
            },
            gripper: self.gripper,
            segments: self.segments,
            waypoints: self.waypoints,
        })
    }
}

/// The way home when the joint-space path collides: the tools of the arms that move (those whose
/// `target` joints differ from `start`) follow a straight tool path (pieces of
/// [`TRANSIT_STEP`]) to their poses at `target`, then one joint-space segment lands on the exact
/// `target` joints; if that collides, the way out from home to here travelled backwards; if that
/// collides too, a sampled joint path ([`HOME_SAMPLING_TRIES`] samples, seeded). Every segment is
/// collision-checked. At `speed_scale` of the joint limits.
pub fn plan_home(
    ctx: &PlanContext<'_>,
    start: &[f64; ROBOT_DOFS],
    target: &[f64; ROBOT_DOFS],
    speed_scale: f64,
) -> Result<PrimitivePlan, Rejection> {
    let moving: Vec<Side> = Side::BOTH
        .into_iter()
        .filter(|side| {
            let o = side.offset();
            start[o..o + ARM_DOFS] != target[o..o + ARM_DOFS]
        })
        .collect();
    let tools_of = |q: &[f64; ROBOT_DOFS]| -> Vec<(Side, Isometry3<f64>)> {
        moving
            .iter()
            .map(|&side| (side, ctx.kinematics.fk(side, &arm_of(q, side))))
            .collect()
    };
    // First: straight tool path from here to the home tool poses, then onto the home joints.
    let mut b = Builder::home(ctx, *start, speed_scale);
    let first = b
        .straight_in_steps(
            "retrace",
            &tools_of(target),
            TRANSIT_STEP,
            TRANSIT_ANGLE_STEP,
        )
        .and_then(|()| b.joints("home", *target, Instant::now()));
    let b = match first {
        Ok(()) => b,
        Err(retrace) => match home_backwards(ctx, start, target, speed_scale, &tools_of) {
            Ok(b) => b,
            Err(out) => {
                sampled_home(ctx, start, target, speed_scale, &tools_of).map_err(|sampled| {
                    Rejection::new(
                        out.code,
                        format!(
                            "{}; retracing from here: {}; sampled joint path: {}",
                            out.message, retrace.message, sampled.message
                        ),
                    )
                })?
            }
        },
    };
    let plan = b.finish()?;
    check_limits(&plan.plan)?;
    Ok(plan)
}

/// Tool poses of some arms.
type ToolPoses = Vec<(Side, Isometry3<f64>)>;

/// The way out from home to here (as an approach goes), travelled backwards. Its IK starts on the
/// home joints, so it stays on their branch; a joint-space segment at this end joins it to the
/// current joints, away from the body.
fn home_backwards<'a>(
    ctx: &'a PlanContext<'a>,
    start: &[f64; ROBOT_DOFS],
    target: &[f64; ROBOT_DOFS],
    speed_scale: f64,
    tools_of: &dyn Fn(&[f64; ROBOT_DOFS]) -> ToolPoses,
) -> Result<Builder<'a>, Rejection> {
    let mut out = Builder::home(ctx, *target, speed_scale);
    out.straight_in_steps("out", &tools_of(start), TRANSIT_STEP, TRANSIT_ANGLE_STEP)?;
    let mut waypoints: Vec<[f64; ROBOT_DOFS]> = out
        .segments
        .iter()
        .map(|seg| {
            let last = &out.setpoints[seg.first_setpoint + seg.setpoints - 1].position;
            to_joints(last)
        })
        .collect();
    waypoints.pop(); // the last one is replaced by the current joints
    let mut b = Builder::home(ctx, *start, speed_scale);
    for w in waypoints.iter().rev() {
        b.joints("home", *w, Instant::now())?;
    }
    b.joints("home", *target, Instant::now())?;
    Ok(b)
}

/// Joint-space step between the configurations the sampled home path checks, radians.
pub const HOME_SAMPLING_STEP: f64 = 0.05;
/// How far the sampled home path first lifts the tools straight up, metres.
pub const HOME_SAMPLING_LIFT: f64 = 0.05;
/// Longest joint move (radians, any joint) of one shortened segment of the sampled home path.
pub const HOME_SAMPLING_MAX_JUMP: f64 = 0.4;
/// Samples the home path search draws before it gives up.
pub const HOME_SAMPLING_TRIES: usize = 4000;
/// Seed of the home path search: the same stuck pose always gets the same way home.
const HOME_SAMPLING_SEED: u64 = 7_447;

/// The last way home: a collision-free joint path found by sampling (dual RRT-connect, the
/// `rrt` crate) in the joint space of the arms that move, within the position limits, shortened
/// greedily (each waypoint joined to the furthest later one whose straight joint segment is free),
/// then planned segment by segment and every segment checked like any other. Needed where a
/// primitive left an arm on an IK branch from which both straight ways home sweep it through
/// the body (recorded in an episode: `tests/primitives.rs`).
fn sampled_home<'a>(
    ctx: &'a PlanContext<'a>,
    start: &[f64; ROBOT_DOFS],
    target: &[f64; ROBOT_DOFS],
    speed_scale: f64,
    tools_of: &dyn Fn(&[f64; ROBOT_DOFS]) -> ToolPoses,
) -> Result<Builder<'a>, Rejection> {
    use rand::{Rng, SeedableRng};

    // A primitive ends with the tools just over the table, where a hand may touch the base: lift
    // them straight up first when that is possible (the search then starts clear of the contact
    // the path check would only allow while it separates).
    let base = {
        let mut lift = Builder::home(ctx, *start, speed_scale);
        let above: ToolPoses = tools_of(start)
            .into_iter()
            .map(|(side, pose)| (side, shifted(&pose, up(HOME_SAMPLING_LIFT))))
            .collect();
        match lift.straight("lift", &above) {
            Ok(()) => lift,
            Err(_) => Builder::home(ctx, *start, speed_scale),
        }
    };
    let start = &base.q.clone();
    let moving: Vec<usize> = (0..ROBOT_DOFS).filter(|&i| start[i] != target[i]).collect();
    let full = |x: &[f64]| -> [f64; ROBOT_DOFS] {
        let mut q = *start;
        for (k, &i) in moving.iter().enumerate() {
            q[i] = x[k];
        }
        q
    };
    let free = |x: &[f64]| ctx.collision.check(&full(x)).is_none();
    let rng = RefCell::new(rand::rngs::StdRng::seed_from_u64(HOME_SAMPLING_SEED));
    let sample = || -> Vec<f64> {
        let mut rng = rng.borrow_mut();
        moving
            .iter()
            .map(|&i| {
                let l = &ARM_LIMITS[i % ARM_DOFS];
                rng.gen_range(l.min_position..=l.max_position)
            })
            .collect()
    };
    let from: Vec<f64> = moving.iter().map(|&i| start[i]).collect();
    let to: Vec<f64> = moving.iter().map(|&i| target[i]).collect();
    let path = rrt::dual_rrt_connect(
        &from,
        &to,
        &free,
        sample,
        HOME_SAMPLING_STEP,
        HOME_SAMPLING_TRIES,
    )
    .map_err(|_| {
        Rejection::new(
            ErrorCode::Collision,
            format!("no collision-free joint path in {HOME_SAMPLING_TRIES} samples"),
        )
    })?;
    let jump = |a: &[f64], b: &[f64]| {
        a.iter()
            .zip(b)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0, f64::max)
    };
    let segment_free = |a: &[f64], b: &[f64]| -> bool {
        let n = (jump(a, b) / HOME_SAMPLING_STEP).ceil().max(1.0) as usize;
        (0..=n).all(|k| {
            let t = k as f64 / n as f64;
            let x: Vec<f64> = a.iter().zip(b).map(|(x, y)| x + (y - x) * t).collect();
            free(&x)
        })
    };
    // Ruckig's time-synchronised segments leave the straight joint line between their ends, the
    // more the longer they are: shortcuts are kept short, and if one still collides as planned,
    // the path is planned through every sampled vertex instead.
    let mut kept = vec![0];
    while *kept.last().expect("starts with 0") < path.len() - 1 {
        let i = *kept.last().expect("starts with 0");
        let j = (i + 1..path.len())
            .rev()
            .find(|&j| {
                j == i + 1
                    || (jump(&path[i], &path[j]) <= HOME_SAMPLING_MAX_JUMP
                        && segment_free(&path[i], &path[j]))
            })
            .expect("i + 1 is always taken");
        kept.push(j);
    }
    let through = |ks: &[usize]| -> Result<Builder<'a>, Rejection> {
        let mut b = base.clone();
        for &k in &ks[1..] {
            let q = if k == path.len() - 1 {
                *target
            } else {
                full(&path[k])
            };
            b.joints("home", q, Instant::now())?;
        }
        Ok(b)
    };
    through(&kept).or_else(|_| through(&(0..path.len()).collect::<Vec<_>>()))
}

fn to_joints(q: &[f64]) -> [f64; ROBOT_DOFS] {
    let mut out = [0.0; ROBOT_DOFS];
    out.copy_from_slice(&q[..ROBOT_DOFS]);
    out
}

/// Expands `request` from the robot at rest at `start` (14 joints), then checks limits and
/// collisions (see the module docs). Nothing is streamed on an error.
pub fn plan_primitive(
    ctx: &PlanContext<'_>,
    start: &[f64; ROBOT_DOFS],
    request: &PrimitiveRequest,
) -> Result<PrimitivePlan, Rejection> {
    let mut b = Builder::new(ctx, request.name(), *start);
    match request {
        PrimitiveRequest::Grasp { grasp, action } => {
            b.grasp_all(&[(*grasp, *action)])?;
            b.straight(
                "lift",
                &[(grasp.side, shifted(&grasp.pose, up(APPROACH_HEIGHT)))],
            )?;
        }
        PrimitiveRequest::Dilation {
            cage,
            pinch,
            distance,
        } => {
            b.grasp_all(&[(*cage, GripperAction::Cage), (*pinch, GripperAction::Pinch)])?;
            let u = horizontal(&pinch.pose, &cage.pose).normalize();
            let half = distance / 2.0;
            let targets = [
                (cage.side, shifted(&cage.pose, up(DRAG_LIFT) - u * half)),
                (pinch.side, shifted(&pinch.pose, up(DRAG_LIFT) + u * half)),
            ];
            b.straight("pull", &targets)?;
            b.waypoints.extend(targets);
            b.release_all(&[cage.side, pinch.side])?;
        }
        PrimitiveRequest::EndpointSeparation {
            left,
            right,
            lift,
            separation,
        } => {
            let l = Grasp {
                side: Side::Left,
                pose: *left,
            };
            let r = Grasp {
                side: Side::Right,
                pose: *right,
            };
            b.grasp_all(&[(l, GripperAction::Pinch), (r, GripperAction::Pinch)])?;
            let u = horizontal(left, right).normalize();
            let half = separation / 2.0;
            let targets = [
                (Side::Left, shifted(left, up(*lift) + u * half)),
                (Side::Right, shifted(right, up(*lift) - u * half)),
            ];
            b.straight("lift_and_separate", &targets)?;
            b.waypoints.extend(targets);
            b.straight("place_back", &[(Side::Left, *left), (Side::Right, *right)])?;
            b.release_all(&[Side::Left, Side::Right])?;
        }
        PrimitiveRequest::Exposure { grasp, place } => {
            b.grasp_all(&[(*grasp, GripperAction::Pinch)])?;
            let z = if place.z > 0.0 {
                place.z
            } else {
                grasp.pose.translation.z
            };
            let at =
                Isometry3::from_parts(Translation3::new(place.x, place.y, z), grasp.pose.rotation);
            b.straight(
                "raise",
                &[(grasp.side, shifted(&grasp.pose, up(DRAG_LIFT)))],
            )?;
            b.straight("drag", &[(grasp.side, shifted(&at, up(DRAG_LIFT)))])?;
            b.straight("lower", &[(grasp.side, at)])?;
            b.waypoints.push((grasp.side, at));
            b.release_all(&[grasp.side])?;
        }
        PrimitiveRequest::Perturbation { grasp, offset } => {
            b.grasp_all(&[(*grasp, GripperAction::Pinch)])?;
            let moved = shifted(&grasp.pose, *offset);
            b.straight(
                "raise",
                &[(grasp.side, shifted(&grasp.pose, up(DRAG_LIFT)))],
            )?;
            b.straight("translate", &[(grasp.side, shifted(&moved, up(DRAG_LIFT)))])?;
            b.straight("lower", &[(grasp.side, moved)])?;
            b.waypoints.push((grasp.side, moved));
            b.release_all(&[grasp.side])?;
        }
        PrimitiveRequest::PickPlace { pick, place } => {
            b.grasp_all(&[(*pick, GripperAction::Pinch)])?;
            b.straight(
                "lift",
                &[(pick.side, shifted(&pick.pose, up(APPROACH_HEIGHT)))],
            )?;
            b.transit(
                "transfer",
                &[(pick.side, shifted(place, up(APPROACH_HEIGHT)))],
            )?;
            b.straight("descend", &[(pick.side, *place)])?;
            b.waypoints.push((pick.side, *place));
            b.release_all(&[pick.side])?;
        }
    }
    let plan = b.finish()?;
    check_limits(&plan.plan)?;
    Ok(plan)
}

/// Checks every setpoint against the position limits and the full velocity and acceleration
/// limits (Ruckig keeps the scaled ones; this guards the concatenation).
pub fn check_limits(plan: &Plan) -> Result<(), Rejection> {
    let full = scaled_robot_limits(1.0);
    for (k, s) in plan.setpoints.iter().enumerate() {
        for j in 0..ROBOT_DOFS {
            let limit = ARM_LIMITS[j % ARM_DOFS];
            let bad = if !limit.contains(s.position[j]) {
                Some(("position", s.position[j]))
            } else if s.velocity[j].abs() > full.velocity[j] + 1e-9 {
                Some(("velocity", s.velocity[j]))
            } else if s.acceleration[j].abs() > full.acceleration[j] + 1e-9 {
                Some(("acceleration", s.acceleration[j]))
            } else {
                None
            };
            if let Some((what, value)) = bad {
                let arm = if j < ARM_DOFS { "left" } else { "right" };
                return Err(Rejection::new(
                    ErrorCode::OutOfLimits,
                    format!(
                        "setpoint {k}: {arm} ABB joint {} {what} {value:.4} is outside its limit",
                        ABB_JOINT_NUMBERS[j % ARM_DOFS]
                    ),
                ));
            }
        }
    }
    Ok(())
}
