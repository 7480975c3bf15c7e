//! Every primitive planned on randomized reachable inputs keeps all limits, reaches its targets
//! and puts its gripper events in the right order (Ruckig-style invariants); colliding,
//! unreachable and malformed primitives are rejected with the right code and plan nothing.

use executor_rs::kinematics::{pose_error, Side};
use executor_rs::limits::{robot_home, scaled_robot_limits, ARM_DOFS, ARM_LIMITS, ROBOT_DOFS};
use executor_rs::msgs::{self, motion_command::Primitive, Arm, ErrorCode, GripperAction};
use executor_rs::primitives::{
    plan_primitive, validate_primitive, PlanContext, PrimitivePlan, PrimitiveRequest,
    PRIMITIVE_SPEED_SCALE,
};
use executor_rs::supervisor::{Decision, RobotModel, Supervisor};
use k::nalgebra::{UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const DT: f64 = 0.004;

fn top_down(yaw: f64) -> msgs::Quaternion {
    let q = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw)
        * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI);
    let c = q.coords;
    msgs::Quaternion {
        x: c.x,
        y: c.y,
        z: c.z,
        w: c.w,
    }
}

fn pose(x: f64, y: f64, z: f64, yaw: f64) -> msgs::Pose {
    msgs::Pose {
        position: Some(msgs::Vector3 { x, y, z }),
        orientation: Some(top_down(yaw)),
    }
}

fn target(arm: Arm, pose: msgs::Pose) -> Option<msgs::GraspTarget> {
    Some(msgs::GraspTarget {
        arm: arm as i32,
        pose: Some(pose),
    })
}

/// A random top-down table pose in the reachable band in front of `arm`.
fn random_pose(rng: &mut ChaCha8Rng, arm: Arm) -> msgs::Pose {
    let side = if arm == Arm::Left { 1.0 } else { -1.0 };
    pose(
        rng.gen_range(0.32..0.45),
        side * rng.gen_range(0.12..0.3),
        rng.gen_range(0.01..0.03),
        rng.gen_range(-0.6..0.6),
    )
}

fn random_arm(rng: &mut ChaCha8Rng) -> Arm {
    if rng.gen_bool(0.5) {
        Arm::Left
    } else {
        Arm::Right
    }
}

fn random_primitive(rng: &mut ChaCha8Rng, kind: usize) -> Primitive {
    let arm = random_arm(rng);
    match kind {
        0 => Primitive::PinchGrasp(msgs::PinchGrasp {
            target: target(arm, random_pose(rng, arm)),
        }),
        1 => Primitive::CageGrasp(msgs::CageGrasp {
            target: target(arm, random_pose(rng, arm)),
        }),
        2 => {
            let other = if arm == Arm::Left {
                Arm::Right
            } else {
                Arm::Left
            };
            Primitive::CagePinchDilation(msgs::CagePinchDilation {
                cage: target(arm, random_pose(rng, arm)),
                pinch: target(other, random_pose(rng, other)),
                distance: rng.gen_range(0.02..0.1),
                partial: rng.gen_bool(0.3),
            })
        }
        3 => Primitive::EndpointSeparation(msgs::EndpointSeparation {
            left: Some(random_pose(rng, Arm::Left)),
            right: Some(random_pose(rng, Arm::Right)),
            lift: rng.gen_range(0.05..0.15),
            separation: rng.gen_range(0.0..0.1),
        }),
        4 => {
            let p = random_pose(rng, arm);
            let place = p.position.map(|mut v| {
                v.x -= rng.gen_range(0.0..0.08);
                v.y += rng.gen_range(-0.04..0.04);
                v
            });
            Primitive::ExposureMove(msgs::ExposureMove {
                grasp: target(arm, p),
                place,
            })
        }
        5 => Primitive::Perturbation(msgs::Perturbation {
            grasp: target(arm, random_pose(rng, arm)),
            offset: Some(msgs::Vector3 {
                x: rng.gen_range(-0.05..0.05),
                y: rng.gen_range(-0.05..0.05),
                z: 0.0,
            }),
        }),
        _ => Primitive::PickPlace(msgs::PickPlace {
            pick: target(arm, random_pose(rng, arm)),
            place: Some(random_pose(rng, arm)),
        }),
    }
}

fn plan(
    model: &RobotModel,
    primitive: &Primitive,
) -> Result<(PrimitiveRequest, PrimitivePlan), executor_rs::validate::Rejection> {
    let request = validate_primitive(primitive).expect("a Cartesian primitive")?;
    let ctx = PlanContext::new(&model.kinematics, &model.collision, DT);
    plan_primitive(&ctx, &robot_home(), &request).map(|p| (request, p))
}

fn expected_events(request: &PrimitiveRequest) -> Vec<GripperAction> {
    use GripperAction::*;
    match request {
        PrimitiveRequest::Grasp { action, .. } => vec![Open, *action],
        PrimitiveRequest::Dilation { .. } => vec![Open, Open, Cage, Pinch, Open, Open],
        PrimitiveRequest::EndpointSeparation { .. } => {
            vec![Open, Open, Pinch, Pinch, Open, Open]
        }
        _ => vec![Open, Pinch, Open],
    }
}

fn check_invariants(model: &RobotModel, request: &PrimitiveRequest, planned: &PrimitivePlan) {
    let limits = scaled_robot_limits(PRIMITIVE_SPEED_SCALE);
    let setpoints = &planned.plan.setpoints;
    assert!(!setpoints.is_empty());
    let mut previous_t = 0.0;
    let mut previous_q = robot_home().to_vec();
    for (k, s) in setpoints.iter().enumerate() {
        assert!(s.t > previous_t - 1e-12, "time not monotonic at {k}");
        assert!(
            s.t <= (k + 1) as f64 * DT + 1e-9,
            "setpoint {k} late: {}",
            s.t
        );
        for j in 0..ROBOT_DOFS {
            let v = [s.position[j], s.velocity[j], s.acceleration[j]];
            assert!(v.iter().all(|x| x.is_finite()), "NaN at {k}");
            assert!(ARM_LIMITS[j % ARM_DOFS].contains(s.position[j]), "{k} {j}");
            assert!(s.velocity[j].abs() <= limits.velocity[j] + 1e-9, "{k} {j}");
            assert!(s.acceleration[j].abs() <= limits.acceleration[j] + 1e-9);
            // Continuity: no jump larger than one period at the velocity limit.
            assert!(
                (s.position[j] - previous_q[j]).abs() <= limits.velocity[j] * DT * 1.01 + 1e-9,
                "jump at setpoint {k}, joint {j}"
            );
        }
        previous_t = s.t;
        previous_q.clone_from(&s.position);
    }
    let last = setpoints.last().unwrap();
    assert!(last.velocity.iter().all(|v| *v == 0.0));
    assert_eq!(last.t, planned.plan.duration);

    // Every grasp and pull target is reached by some setpoint (1 mm, 1 degree).
    for (side, target) in &planned.waypoints {
        let o = side.offset();
        let best = setpoints
            .iter()
            .map(|s| {
                let q: [f64; ARM_DOFS] = s.position[o..o + ARM_DOFS].try_into().unwrap();
                pose_error(&model.kinematics.fk(*side, &q), target)
            })
            .fold((f64::INFINITY, f64::INFINITY), |a, b| {
                if b.0 < a.0 {
                    b
                } else {
                    a
                }
            });
        assert!(
            best.0 < 1e-3 && best.1 < 1f64.to_radians(),
            "{side:?}: {best:?}"
        );
    }

    // Gripper events: expected actions, in order, each at a moment the arms are at rest.
    let actions: Vec<GripperAction> = planned.gripper.iter().map(|e| e.action).collect();
    assert_eq!(actions, expected_events(request), "{}", request.name());
    let mut previous = 0;
    for e in &planned.gripper {
        assert!(e.before_setpoint >= previous && e.before_setpoint <= setpoints.len());
        previous = e.before_setpoint;
        if e.before_setpoint > 0 {
            let s = &setpoints[e.before_setpoint - 1];
            assert!(
                s.velocity.iter().all(|v| v.abs() < 1e-9),
                "moving at a gripper event"
            );
        }
    }
}

#[test]
fn every_primitive_keeps_its_invariants_on_random_reachable_inputs() {
    let model = RobotModel::embedded();
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    for kind in 0..7 {
        let mut accepted = 0;
        let trials = 8;
        for _ in 0..trials {
            let primitive = random_primitive(&mut rng, kind);
            match plan(&model, &primitive) {
                Ok((request, planned)) => {
                    accepted += 1;
                    check_invariants(&model, &request, &planned);
                }
                Err(r) => assert!(
                    matches!(r.code, ErrorCode::Unreachable | ErrorCode::Collision),
                    "kind {kind}: {r}"
                ),
            }
        }
        assert!(
            accepted * 2 >= trials,
            "kind {kind}: only {accepted} of {trials} planned"
        );
    }
}

#[test]
fn a_dilation_pulls_the_grippers_apart_by_the_distance() {
    let model = RobotModel::embedded();
    for (distance, partial, expected) in [(0.08, false, 0.08), (0.0, true, 0.05)] {
        let cage = pose(0.38, 0.15, 0.02, 0.0);
        let pinch = pose(0.38, -0.15, 0.02, 0.0);
        let primitive = Primitive::CagePinchDilation(msgs::CagePinchDilation {
            cage: target(Arm::Left, cage),
            pinch: target(Arm::Right, pinch),
            distance,
            partial,
        });
        let (_, planned) = plan(&model, &primitive).expect("plans");
        // The tool positions just before the final OPEN events are the pulled positions.
        let open = planned.gripper[4].before_setpoint;
        let s = &planned.plan.setpoints[open - 1];
        let q = |side: Side| -> [f64; ARM_DOFS] {
            s.position[side.offset()..side.offset() + ARM_DOFS]
                .try_into()
                .unwrap()
        };
        let l = model
            .kinematics
            .fk(Side::Left, &q(Side::Left))
            .translation
            .vector;
        let r = model
            .kinematics
            .fk(Side::Right, &q(Side::Right))
            .translation
            .vector;
        let apart = ((l.x - r.x).powi(2) + (l.y - r.y).powi(2)).sqrt();
        assert!((apart - (0.30 + expected)).abs() < 1e-3, "{apart}");
    }
}

fn rejected_with(primitive: Primitive, code: ErrorCode) -> String {
    let mut supervisor = Supervisor::new(DT);
    let decision = supervisor.handle(&msgs::MotionCommand {
        header: None,
        command_id: 5,
        primitive: Some(primitive),
    });
    match decision {
        Decision::Reject(ack) => {
            let e = ack.error.unwrap();
            assert_eq!(e.code, code as i32, "{}", e.message);
            assert_eq!(supervisor.active(), None);
            assert_eq!(supervisor.commanded(), &robot_home());
            e.message
        }
        other => panic!("expected {code:?}, got {other:?}"),
    }
}

#[test]
fn colliding_primitives_are_rejected() {
    // Below the table top.
    let m = rejected_with(
        Primitive::PinchGrasp(msgs::PinchGrasp {
            target: target(Arm::Left, pose(0.4, 0.2, -0.03, 0.0)),
        }),
        ErrorCode::Collision,
    );
    assert!(m.contains("table"), "{m}");
    // Both grippers 2 cm apart.
    rejected_with(
        Primitive::CagePinchDilation(msgs::CagePinchDilation {
            cage: target(Arm::Left, pose(0.4, 0.01, 0.02, 0.0)),
            pinch: target(Arm::Right, pose(0.4, -0.01, 0.02, 0.0)),
            distance: 0.05,
            partial: false,
        }),
        ErrorCode::Collision,
    );
}

#[test]
fn unreachable_primitives_are_rejected() {
    rejected_with(
        Primitive::PinchGrasp(msgs::PinchGrasp {
            target: target(Arm::Right, pose(1.4, -0.2, 0.02, 0.0)),
        }),
        ErrorCode::Unreachable,
    );
    rejected_with(
        Primitive::PickPlace(msgs::PickPlace {
            pick: target(Arm::Left, pose(0.4, 0.2, 0.02, 0.0)),
            place: Some(pose(0.4, 1.5, 0.02, 0.0)),
        }),
        ErrorCode::Unreachable,
    );
}

#[test]
fn malformed_primitives_are_rejected_with_their_code() {
    let good = || pose(0.4, 0.2, 0.02, 0.0);
    let grasp = |t| Primitive::PinchGrasp(msgs::PinchGrasp { target: t });
    rejected_with(grasp(target(Arm::Both, good())), ErrorCode::WrongArm);
    rejected_with(grasp(target(Arm::Unspecified, good())), ErrorCode::WrongArm);
    let mut nan = good();
    nan.position.as_mut().unwrap().y = f64::NAN;
    rejected_with(grasp(target(Arm::Left, nan)), ErrorCode::NotFinite);
    let mut scaled = good();
    scaled.orientation.as_mut().unwrap().w += 0.5;
    let m = rejected_with(grasp(target(Arm::Left, scaled)), ErrorCode::Malformed);
    assert!(m.contains("unit quaternion"), "{m}");
    let mut no_orientation = good();
    no_orientation.orientation = None;
    rejected_with(
        grasp(target(Arm::Left, no_orientation)),
        ErrorCode::Malformed,
    );
    rejected_with(
        Primitive::CagePinchDilation(msgs::CagePinchDilation {
            cage: target(Arm::Left, good()),
            pinch: target(Arm::Left, pose(0.4, 0.1, 0.02, 0.0)),
            distance: 0.05,
            partial: false,
        }),
        ErrorCode::WrongArm,
    );
    rejected_with(
        Primitive::CagePinchDilation(msgs::CagePinchDilation {
            cage: target(Arm::Left, good()),
            pinch: target(Arm::Right, pose(0.4, -0.1, 0.02, 0.0)),
            distance: -0.05,
            partial: false,
        }),
        ErrorCode::OutOfLimits,
    );
    rejected_with(
        Primitive::Perturbation(msgs::Perturbation {
            grasp: target(Arm::Left, good()),
            offset: Some(msgs::Vector3 {
                x: 2.0,
                y: 0.0,
                z: 0.0,
            }),
        }),
        ErrorCode::OutOfLimits,
    );
}

#[test]
fn a_primitive_is_rejected_while_estopped_or_busy() {
    let primitive = || {
        Some(Primitive::PinchGrasp(msgs::PinchGrasp {
            target: target(Arm::Left, pose(0.4, 0.2, 0.02, 0.0)),
        }))
    };
    let mut supervisor = Supervisor::new(DT);
    let first = supervisor.handle(&msgs::MotionCommand {
        header: None,
        command_id: 1,
        primitive: primitive(),
    });
    assert!(matches!(first, Decision::Start { .. }), "{first:?}");
    let second = supervisor.handle(&msgs::MotionCommand {
        header: None,
        command_id: 2,
        primitive: primitive(),
    });
    assert_eq!(
        second.ack().error.as_ref().unwrap().code,
        ErrorCode::Busy as i32
    );
}

/// After a primitive the robot can always go home: where the joint-space path would swing a
/// hand past the body, home retraces a straight tool path first. The home plan is collision-free
/// (it was accepted) and ends exactly at home.
#[test]
fn home_is_reachable_after_every_primitive() {
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    for kind in [0, 2, 3, 4, 5, 6] {
        for _ in 0..3 {
            let mut supervisor = Supervisor::new(DT);
            let primitive = random_primitive(&mut rng, kind);
            let decision = supervisor.handle(&msgs::MotionCommand {
                header: None,
                command_id: 1,
                primitive: Some(primitive),
            });
            let Decision::Start { motion, .. } = decision else {
                continue;
            };
            supervisor.finish(1, &motion.plan.last().position);
            assert_goes_home(&mut supervisor, &format!("kind {kind}"));
        }
    }
}

/// Home is accepted, and its plan ends exactly at home.
fn assert_goes_home(supervisor: &mut Supervisor, what: &str) {
    let home = supervisor.handle(&msgs::MotionCommand {
        header: None,
        command_id: 2,
        primitive: Some(Primitive::Home(msgs::Home {
            arm: Arm::Both as i32,
        })),
    });
    let Decision::Start { motion, .. } = home else {
        panic!("{what}: home rejected: {home:?}");
    };
    assert_eq!(motion.plan.last().position, robot_home().to_vec());
}

/// Home from a 14-joint position the arms were left at (grippers open).
fn assert_home_from(left: [f64; ARM_DOFS], right: [f64; ARM_DOFS]) {
    use executor_rs::measured::MeasuredState;
    let mut position = [0.0; ROBOT_DOFS];
    position[..ARM_DOFS].copy_from_slice(&left);
    position[ARM_DOFS..].copy_from_slice(&right);
    let mut supervisor = Supervisor::new(DT);
    supervisor
        .start_at(&MeasuredState {
            position,
            max_speed: 0.0,
            grippers: [GripperAction::Open, GripperAction::Open],
        })
        .unwrap();
    assert_goes_home(&mut supervisor, "recorded");
}

/// Recorded in an untangling episode (D1, overhand seed 2000): after a partial dilation the right
/// arm stood here, its joint 2 at the limit, and home was refused both ways (the joint-space path
/// swept the fingers through the base, the straight tool path the forearm through the body), so
/// the arm stayed in the camera's view for the rest of the episode. Home must be found from here.
#[test]
fn home_is_found_from_a_recorded_stuck_right_arm() {
    assert_home_from(
        executor_rs::limits::LEFT_HOME,
        [
            1.3731697641342977,
            -2.5045474743400185,
            -1.6106343155019653,
            0.4085707849243946,
            -0.22722791258644756,
            -1.2495480735634636,
            1.4411668642431479,
        ],
    );
}

/// Recorded after an endpoint separation (the same seed, a later run): both arms moved, the right
/// gripper's base next to the robot's base, and even a sampled joint path from there collided
/// as planned (its first segment stayed in that contact); home lifts the tools first.
#[test]
fn home_is_found_after_a_recorded_endpoint_separation() {
    assert_home_from(
        [
            -1.7220888903334257,
            -2.4180347300151532,
            1.2998316224749773,
            0.29495691563567084,
            0.1460453279699534,
            -1.3554338990112784,
            -1.1497155854589007,
        ],
        [
            1.9416878851693244,
            -0.6652645718972167,
            -2.57483545191895,
            0.16050696568158807,
            3.9316402234865224,
            0.4429049447816555,
            -1.94128092043831,
        ],
    );
}
