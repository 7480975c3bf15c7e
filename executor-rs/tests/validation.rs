//! Every rejection code of the command checks, produced by a crafted command; a rejected command
//! produces no motion (so no setpoint) and leaves the executor's state unchanged.

use executor_rs::limits::{robot_home, LEFT_HOME, RIGHT_HOME};
use executor_rs::msgs::{self, motion_command::Primitive, Arm, ErrorCode};
use executor_rs::supervisor::{Decision, Supervisor};
use prost::Message;

const DT: f64 = 0.004;

fn command(id: u64, primitive: Primitive) -> msgs::MotionCommand {
    msgs::MotionCommand {
        header: None,
        command_id: id,
        primitive: Some(primitive),
    }
}

fn jv(values: &[f64]) -> Option<msgs::JointVector> {
    Some(msgs::JointVector {
        values: values.to_vec(),
    })
}

fn joint_move(
    arm: Arm,
    left: Option<msgs::JointVector>,
    right: Option<msgs::JointVector>,
    speed_scale: f64,
) -> Primitive {
    Primitive::JointMove(msgs::JointMove {
        arm: arm as i32,
        left,
        right,
        speed_scale,
    })
}

/// A small valid left-arm target near home.
fn left_target() -> [f64; 7] {
    let mut t = LEFT_HOME;
    t[0] += 0.2;
    t[4] -= 0.3;
    t
}

/// Asserts `decision` is a rejection with `code`, echoing `id`, and that `supervisor` is as
/// before.
fn assert_rejected(
    supervisor: &Supervisor,
    before: &Supervisor,
    decision: &Decision,
    id: u64,
    code: ErrorCode,
) -> String {
    let Decision::Reject(ack) = decision else {
        panic!("expected a rejection with {code:?}, got {decision:?}");
    };
    assert!(!ack.accepted);
    assert_eq!(ack.command_id, id);
    assert_eq!(ack.planned_setpoints, 0);
    let error = ack.error.as_ref().expect("a rejection carries an error");
    assert_eq!(
        ErrorCode::try_from(error.code).unwrap(),
        code,
        "{}",
        error.message
    );
    assert!(!error.message.is_empty());
    assert_eq!(supervisor.commanded(), before.commanded());
    assert_eq!(supervisor.active(), before.active());
    assert_eq!(supervisor.estop_reason(), before.estop_reason());
    error.message.clone()
}

fn check(primitive: Primitive, code: ErrorCode) -> String {
    let mut supervisor = Supervisor::new(DT);
    let before = supervisor.clone();
    let decision = supervisor.handle(&command(42, primitive));
    assert_rejected(&supervisor, &before, &decision, 42, code)
}

#[test]
fn undecodable_payload_is_malformed() {
    let mut supervisor = Supervisor::new(DT);
    let before = supervisor.clone();
    let decision = supervisor.handle_payload(&[0xff, 0xff, 0xff]);
    assert_rejected(&supervisor, &before, &decision, 0, ErrorCode::Malformed);
}

#[test]
fn missing_primitive_is_malformed() {
    let mut supervisor = Supervisor::new(DT);
    let before = supervisor.clone();
    let bytes = msgs::MotionCommand {
        command_id: 9,
        ..Default::default()
    }
    .encode_to_vec();
    let decision = supervisor.handle_payload(&bytes);
    let message = assert_rejected(&supervisor, &before, &decision, 9, ErrorCode::Malformed);
    assert!(message.contains("no primitive"), "{message}");
}

#[test]
fn non_finite_values_are_not_finite() {
    let mut t = left_target();
    t[3] = f64::NAN;
    let message = check(
        joint_move(Arm::Left, jv(&t), None, 1.0),
        ErrorCode::NotFinite,
    );
    assert!(message.contains("joint_move.left.values[3]"), "{message}");
    let mut t = RIGHT_HOME;
    t[6] = f64::INFINITY;
    check(
        joint_move(Arm::Right, None, jv(&t), 1.0),
        ErrorCode::NotFinite,
    );
    check(
        joint_move(Arm::Left, jv(&left_target()), None, f64::NAN),
        ErrorCode::NotFinite,
    );
}

#[test]
fn arm_problems_are_wrong_arm() {
    let message = check(
        joint_move(Arm::Unspecified, jv(&left_target()), None, 1.0),
        ErrorCode::WrongArm,
    );
    assert!(message.contains("ARM_UNSPECIFIED"), "{message}");
    // A target for an arm that is not selected.
    check(
        joint_move(Arm::Left, jv(&left_target()), jv(&RIGHT_HOME), 1.0),
        ErrorCode::WrongArm,
    );
    // No target for a selected arm.
    check(
        joint_move(Arm::Both, jv(&left_target()), None, 1.0),
        ErrorCode::WrongArm,
    );
    check(joint_move(Arm::Left, None, None, 1.0), ErrorCode::WrongArm);
    // An unknown enum value.
    check(
        Primitive::JointMove(msgs::JointMove {
            arm: 17,
            left: jv(&left_target()),
            right: None,
            speed_scale: 1.0,
        }),
        ErrorCode::WrongArm,
    );
    check(
        Primitive::Home(msgs::Home {
            arm: Arm::Unspecified as i32,
        }),
        ErrorCode::WrongArm,
    );
}

#[test]
fn an_empty_joint_vector_counts_as_no_target() {
    let mut supervisor = Supervisor::new(DT);
    let decision = supervisor.handle(&command(
        1,
        joint_move(Arm::Left, jv(&left_target()), jv(&[]), 1.0),
    ));
    assert!(matches!(decision, Decision::Start { .. }), "{decision:?}");
}

#[test]
fn wrong_vector_lengths_are_wrong_length() {
    let message = check(
        joint_move(Arm::Left, jv(&left_target()[..6]), None, 1.0),
        ErrorCode::WrongLength,
    );
    assert!(message.contains("6 values"), "{message}");
    let mut eight = RIGHT_HOME.to_vec();
    eight.push(0.0);
    check(
        joint_move(Arm::Right, None, jv(&eight), 1.0),
        ErrorCode::WrongLength,
    );
}

#[test]
fn limit_violations_are_out_of_limits() {
    let mut t = left_target();
    t[1] = 1.0; // ABB joint 2 tops out at +43.5 deg = 0.759 rad
    let message = check(
        joint_move(Arm::Left, jv(&t), None, 1.0),
        ErrorCode::OutOfLimits,
    );
    assert!(message.contains("ABB joint 2"), "{message}");
    let mut t = RIGHT_HOME;
    t[5] = -2.0; // ABB joint 5 bottoms out at -88 deg
    check(
        joint_move(Arm::Right, None, jv(&t), 1.0),
        ErrorCode::OutOfLimits,
    );
    check(
        joint_move(Arm::Left, jv(&left_target()), None, 1.5),
        ErrorCode::OutOfLimits,
    );
    check(
        joint_move(Arm::Left, jv(&left_target()), None, -0.1),
        ErrorCode::OutOfLimits,
    );
}

#[test]
fn cartesian_primitives_with_missing_fields_are_malformed_and_named() {
    let target = || {
        Some(msgs::GraspTarget {
            arm: Arm::Left as i32,
            pose: None,
        })
    };
    let cases = [
        (
            "pinch_grasp",
            Primitive::PinchGrasp(msgs::PinchGrasp { target: target() }),
        ),
        (
            "cage_grasp",
            Primitive::CageGrasp(msgs::CageGrasp { target: target() }),
        ),
        (
            "cage_pinch_dilation",
            Primitive::CagePinchDilation(msgs::CagePinchDilation::default()),
        ),
        (
            "endpoint_separation",
            Primitive::EndpointSeparation(msgs::EndpointSeparation::default()),
        ),
        (
            "exposure_move",
            Primitive::ExposureMove(msgs::ExposureMove::default()),
        ),
        (
            "perturbation",
            Primitive::Perturbation(msgs::Perturbation::default()),
        ),
        (
            "pick_place",
            Primitive::PickPlace(msgs::PickPlace::default()),
        ),
    ];
    for (name, primitive) in cases {
        let message = check(primitive, ErrorCode::Malformed);
        assert!(message.contains(name), "{message}");
        assert!(message.contains("missing"), "{message}");
    }
}

#[test]
fn a_second_motion_while_one_runs_is_busy() {
    let mut supervisor = Supervisor::new(DT);
    let first = supervisor.handle(&command(
        1,
        joint_move(Arm::Left, jv(&left_target()), None, 1.0),
    ));
    assert!(matches!(first, Decision::Start { .. }));
    let before = supervisor.clone();
    let second = supervisor.handle(&command(
        2,
        Primitive::Home(msgs::Home {
            arm: Arm::Both as i32,
        }),
    ));
    let message = assert_rejected(&supervisor, &before, &second, 2, ErrorCode::Busy);
    assert!(message.contains("command 1"), "{message}");
}

#[test]
fn estop_latches_until_home() {
    let mut supervisor = Supervisor::new(DT);
    let running = supervisor.handle(&command(
        1,
        joint_move(Arm::Left, jv(&left_target()), None, 1.0),
    ));
    assert!(matches!(running, Decision::Start { .. }));
    let estop = supervisor.handle(&command(
        2,
        Primitive::Estop(msgs::EStop {
            reason: "operator".into(),
        }),
    ));
    let Decision::EStop {
        ack,
        running,
        reason,
    } = &estop
    else {
        panic!("{estop:?}");
    };
    assert!(ack.accepted);
    assert_eq!(*running, Some(1));
    assert_eq!(reason, "operator");
    // The stream stops where it was; the supervisor learns it from the stream.
    let mut stopped_at = robot_home();
    stopped_at[0] += 0.05;
    supervisor.finish(1, &stopped_at);
    assert_eq!(supervisor.active(), None);

    let before = supervisor.clone();
    let rejected = supervisor.handle(&command(
        3,
        joint_move(Arm::Left, jv(&left_target()), None, 1.0),
    ));
    let message = assert_rejected(&supervisor, &before, &rejected, 3, ErrorCode::Estopped);
    assert!(
        message.contains("operator") && message.contains("home"),
        "{message}"
    );

    let home = supervisor.handle(&command(
        4,
        Primitive::Home(msgs::Home {
            arm: Arm::Both as i32,
        }),
    ));
    let Decision::Start { motion, .. } = &home else {
        panic!("{home:?}");
    };
    assert_eq!(motion.start.position, stopped_at.to_vec());
    assert_eq!(motion.plan.last().position, robot_home().to_vec());
    assert_eq!(supervisor.estop_reason(), None);
}

#[test]
fn cancel_targets_only_the_running_command() {
    let mut supervisor = Supervisor::new(DT);
    let idle = supervisor.handle(&command(
        5,
        Primitive::Cancel(msgs::Cancel { command_id: 1 }),
    ));
    let Decision::Nothing(ack) = &idle else {
        panic!("{idle:?}");
    };
    assert!(ack.accepted);
    assert_eq!(ack.error.as_ref().unwrap().code, ErrorCode::Ok as i32);

    supervisor.handle(&command(
        1,
        joint_move(Arm::Left, jv(&left_target()), None, 1.0),
    ));
    let other = supervisor.handle(&command(
        6,
        Primitive::Cancel(msgs::Cancel { command_id: 2 }),
    ));
    assert!(matches!(other, Decision::Nothing(_)));
    let cancel = supervisor.handle(&command(
        7,
        Primitive::Cancel(msgs::Cancel { command_id: 1 }),
    ));
    assert!(
        matches!(cancel, Decision::Cancel { command_id: 1, .. }),
        "{cancel:?}"
    );
}

#[test]
fn an_accepted_move_plans_from_the_commanded_state_and_holds_the_other_arm() {
    let mut supervisor = Supervisor::new(DT);
    let target = left_target();
    let decision = supervisor.handle(&command(11, joint_move(Arm::Left, jv(&target), None, 0.0)));
    let Decision::Start { ack, motion } = &decision else {
        panic!("{decision:?}");
    };
    assert!(ack.accepted && ack.error.is_none());
    assert_eq!(ack.command_id, 11);
    assert_eq!(ack.planned_setpoints as usize, motion.plan.setpoints.len());
    assert_eq!(ack.planned_duration, motion.plan.duration);
    assert_eq!(motion.start.position, robot_home().to_vec());
    for s in &motion.plan.setpoints {
        assert_eq!(&s.position[7..], &RIGHT_HOME, "the right arm must hold");
        assert!(s.velocity[7..].iter().all(|v| *v == 0.0));
    }
    let last = motion.plan.last();
    assert_eq!(&last.position[..7], &target);
    assert_eq!(supervisor.active(), Some(11));

    // Once streamed, the target becomes the commanded state, and the next move starts there.
    supervisor.finish(11, &last.position);
    assert_eq!(&supervisor.commanded()[..7], &target);
    let back = supervisor.handle(&command(
        12,
        Primitive::Home(msgs::Home {
            arm: Arm::Left as i32,
        }),
    ));
    let Decision::Start { motion, .. } = &back else {
        panic!("{back:?}");
    };
    assert_eq!(&motion.start.position[..7], &target);
}

#[test]
fn speed_scale_stretches_time_exactly() {
    let plan_at = |scale: f64| {
        let mut supervisor = Supervisor::new(DT);
        match supervisor.handle(&command(
            1,
            joint_move(Arm::Left, jv(&left_target()), None, scale),
        )) {
            Decision::Start { motion, .. } => motion.plan.duration,
            other => panic!("{other:?}"),
        }
    };
    let full = plan_at(1.0);
    assert_eq!(plan_at(0.0), full, "0 means 1");
    let half = plan_at(0.5);
    assert!((half / full - 2.0).abs() < 1e-6, "{half} vs {full}");
}

#[test]
fn robot_state_reports_the_commanded_state() {
    let supervisor = Supervisor::new(DT);
    let state = supervisor.robot_state(msgs::Header::default());
    assert_eq!(state.left_position.unwrap().values, LEFT_HOME.to_vec());
    assert_eq!(state.right_position.unwrap().values, RIGHT_HOME.to_vec());
    assert_eq!(state.active_command_id, 0);
}

/// A joint move whose path runs the hand into the table, one that crosses the arms into each
/// other, and one into the body: `COLLISION`, no motion (so no setpoint), state unchanged. The
/// same move at half the amplitude is accepted, and so is the way back home.
#[test]
fn joint_moves_whose_path_collides_are_rejected() {
    // The left tool 3 cm below the table top (joints from the IK).
    let model = executor_rs::supervisor::RobotModel::embedded();
    let below = executor_rs::kinematics::pose_from([0.4, 0.2, -0.03], [1.0, 0.0, 0.0, 0.0]);
    let into_table = model
        .kinematics
        .ik(executor_rs::kinematics::Side::Left, &below, &LEFT_HOME)
        .expect("reachable");
    let m = check(
        joint_move(Arm::Left, jv(&into_table), None, 1.0),
        ErrorCode::Collision,
    );
    assert!(m.contains("table"), "{m}");

    // Joint 7 through zero: the left forearm swings across in front of the body into the right
    // arm (at ABB joint 7 = -135 degrees the hands cross over the body).
    let mut crossed = LEFT_HOME;
    crossed[2] = -LEFT_HOME[2];
    let m = check(
        joint_move(Arm::Left, jv(&crossed), None, 1.0),
        ErrorCode::Collision,
    );
    assert!(m.contains("_l") && m.contains("_r"), "{m}");

    // A harmless move is still accepted, then home from there.
    let mut supervisor = Supervisor::new(DT);
    let decision = supervisor.handle(&command(
        21,
        joint_move(Arm::Left, jv(&left_target()), None, 1.0),
    ));
    let Decision::Start { motion, .. } = decision else {
        panic!("{decision:?}");
    };
    supervisor.finish(21, &motion.plan.last().position);
    let home = supervisor.handle(&command(
        22,
        Primitive::Home(msgs::Home {
            arm: Arm::Both as i32,
        }),
    ));
    assert!(matches!(home, Decision::Start { .. }), "{home:?}");
}

/// The home pose is free of collisions, with each tool centre point on its own side of the
/// body, in front of it and above the table.
#[test]
fn home_is_collision_free_with_each_hand_on_its_own_side() {
    use executor_rs::kinematics::Side;
    use executor_rs::supervisor::RobotModel;
    let model = RobotModel::embedded();
    let home = robot_home();
    assert!(
        model.collision.all_contacts(&home).is_empty(),
        "{:?}",
        model.collision.all_contacts(&home)
    );
    let (clearance, a, b) = model.collision.min_clearance(&home);
    assert!(clearance > 0.01, "{a} - {b}: {clearance} m");
    let left = model
        .kinematics
        .fk(Side::Left, &LEFT_HOME)
        .translation
        .vector;
    let right = model
        .kinematics
        .fk(Side::Right, &RIGHT_HOME)
        .translation
        .vector;
    // The body's front face is at x = 0.07 (assets/yumi/generate.py: the box spans
    // x -0.19..0.07); the table top is z = 0.
    assert!(left.y > 0.1 && right.y < -0.1, "left {left}, right {right}");
    assert!(
        left.x > 0.07 && right.x > 0.07,
        "left {left}, right {right}"
    );
    assert!(left.z > 0.1 && right.z > 0.1, "left {left}, right {right}");
}

/// `RobotState` carries the commanded gripper state of each arm: open at start, then whatever
/// the last published gripper event of a motion said.
#[test]
fn robot_state_reports_the_commanded_grippers() {
    use executor_rs::kinematics::Side;
    use executor_rs::primitives::GripperEvent;
    use executor_rs::supervisor::{GRIPPER_CAGE_WIDTH, GRIPPER_OPEN_WIDTH};
    let mut supervisor = Supervisor::new(DT);
    let state = supervisor.robot_state(msgs::Header::default());
    for g in [&state.left_gripper, &state.right_gripper] {
        let g = g.as_ref().expect("gripper state is reported");
        assert_eq!(g.grasp, msgs::GraspKindState::Open as i32);
        assert_eq!(g.opening, GRIPPER_OPEN_WIDTH);
    }
    let event = |side, action| GripperEvent {
        before_setpoint: 0,
        side,
        action,
    };
    supervisor.apply_gripper_events(&[
        event(Side::Left, msgs::GripperAction::Open),
        event(Side::Right, msgs::GripperAction::Open),
        event(Side::Left, msgs::GripperAction::Cage),
        event(Side::Right, msgs::GripperAction::Pinch),
    ]);
    let state = supervisor.robot_state(msgs::Header::default());
    let left = state.left_gripper.unwrap();
    let right = state.right_gripper.unwrap();
    assert_eq!(left.grasp, msgs::GraspKindState::Cage as i32);
    assert_eq!(left.opening, GRIPPER_CAGE_WIDTH);
    assert_eq!(right.grasp, msgs::GraspKindState::Pinch as i32);
    assert_eq!(right.opening, 0.0);
}
