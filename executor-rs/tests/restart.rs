//! An executor that starts while the arms are not at home: it starts from the robot's measured
//! state ([`Supervisor::start_at`]) so its first setpoint is where the arms are, and it never
//! streams a motion whose first setpoint is away from the measured position
//! ([`Supervisor::handle_measured`], `STATE_MISMATCH`).

use executor_rs::limits::{robot_home, ARM_DOFS, LEFT_HOME, ROBOT_DOFS};
use executor_rs::measured::{largest_difference, MeasuredState};
use executor_rs::msgs::{self, motion_command::Primitive, Arm, ErrorCode, GripperAction};
use executor_rs::supervisor::{Decision, Supervisor};

mod common;

const PERIOD: f64 = 0.004;

/// Where an executor killed mid-primitive may leave the arms: the left arm well away from home.
fn away_from_home() -> [f64; ROBOT_DOFS] {
    let mut q = robot_home();
    q[0] += 0.35;
    q[3] -= 0.25;
    q[ARM_DOFS + 1] += 0.2;
    q
}

fn measured(position: [f64; ROBOT_DOFS]) -> MeasuredState {
    MeasuredState {
        position,
        max_speed: 0.0,
        grippers: [GripperAction::Pinch, GripperAction::Open],
    }
}

fn left_move(id: u64, target: [f64; ARM_DOFS]) -> msgs::MotionCommand {
    msgs::MotionCommand {
        header: None,
        command_id: id,
        primitive: Some(Primitive::JointMove(msgs::JointMove {
            arm: Arm::Left as i32,
            left: Some(msgs::JointVector {
                values: target.to_vec(),
            }),
            right: None,
            speed_scale: 0.5,
        })),
    }
}

fn home(id: u64) -> msgs::MotionCommand {
    msgs::MotionCommand {
        header: None,
        command_id: id,
        primitive: Some(Primitive::Home(msgs::Home {
            arm: Arm::Both as i32,
        })),
    }
}

fn rejection(decision: &Decision) -> (ErrorCode, String) {
    match decision {
        Decision::Reject(ack) => {
            let e = ack.error.as_ref().expect("a rejection carries its error");
            (ErrorCode::try_from(e.code).unwrap(), e.message.clone())
        }
        other => panic!("expected a rejection, got {other:?}"),
    }
}

#[test]
fn started_from_the_measured_state_the_first_setpoint_is_where_the_arms_are() {
    let q = away_from_home();
    let mut supervisor = Supervisor::new(PERIOD);
    supervisor.start_at(&measured(q)).unwrap();
    assert_eq!(supervisor.commanded(), &q);
    assert_eq!(
        supervisor.grippers(),
        [GripperAction::Pinch, GripperAction::Open]
    );
    let motion = common::started(supervisor.handle_measured(&left_move(1, LEFT_HOME), Some(&q)));
    assert_eq!(motion.start.position, q.to_vec());
    let first = &motion.plan.setpoints[0].position;
    let (_, jump) = largest_difference(first, &q);
    // One control period of a jerk-limited start from rest moves micro-radians.
    assert!(
        jump < 1e-3,
        "first setpoint {jump} rad from the measured state"
    );
    // The robot state the executor publishes is the measured one it started from.
    let state = supervisor.robot_state(msgs::Header::default());
    assert_eq!(state.left_position.unwrap().values, q[..ARM_DOFS].to_vec());
    assert_eq!(
        state.left_gripper.unwrap().grasp,
        msgs::GraspKindState::Pinch as i32
    );
}

#[test]
fn a_motion_planned_from_home_while_the_arms_are_elsewhere_is_refused_and_changes_nothing() {
    // The executor fell back to home (no robot answered at start); the robot then says where
    // it is: far from home. Nothing may stream, home included, and the e-stop latch is kept.
    let q = away_from_home();
    let mut supervisor = Supervisor::new(PERIOD);
    let mut target = LEFT_HOME;
    target[1] += 0.2;
    let (code, message) = rejection(&supervisor.handle_measured(&left_move(2, target), Some(&q)));
    assert_eq!(code, ErrorCode::StateMismatch);
    assert!(
        message.contains("joint left[0]") && message.contains("measured"),
        "{message}"
    );
    assert_eq!(supervisor.active(), None);
    assert_eq!(supervisor.commanded(), &robot_home());

    let estop = msgs::MotionCommand {
        header: None,
        command_id: 3,
        primitive: Some(Primitive::Estop(msgs::EStop {
            reason: "test".into(),
        })),
    };
    assert!(matches!(
        supervisor.handle_measured(&estop, Some(&q)),
        Decision::EStop { .. }
    ));
    let mut off_home = robot_home();
    off_home[2] += 0.3;
    supervisor.start_at(&measured(off_home)).unwrap();
    let (code, _) = rejection(&supervisor.handle_measured(&home(4), Some(&q)));
    assert_eq!(code, ErrorCode::StateMismatch);
    assert_eq!(
        supervisor.estop_reason(),
        Some("test"),
        "a refused home does not clear the latch"
    );
    // The same home, with the robot where the executor thinks it is, runs and clears it.
    let motion = common::started(supervisor.handle_measured(&home(5), Some(&off_home)));
    assert_eq!(motion.command_id, 5);
    assert_eq!(supervisor.estop_reason(), None);
}

#[test]
fn a_primitive_is_checked_against_the_measured_state_too() {
    let mut supervisor = Supervisor::new(PERIOD);
    let command = msgs::MotionCommand {
        header: None,
        command_id: 6,
        primitive: Some(Primitive::PinchGrasp(common::pinch_grasp_left())),
    };
    let q = away_from_home();
    let (code, _) = rejection(&supervisor.handle_measured(&command, Some(&q)));
    assert_eq!(code, ErrorCode::StateMismatch);
    // Within the tolerance (a position-controlled arm's tracking error) it is accepted.
    let mut near = robot_home();
    near[4] += 0.5 * supervisor.state_tolerance();
    common::started(supervisor.handle_measured(&command, Some(&near)));
}

#[test]
fn without_a_measured_state_nothing_more_is_checked_and_the_tolerance_must_be_positive() {
    let mut supervisor = Supervisor::new(PERIOD);
    common::started(supervisor.handle_measured(&left_move(7, LEFT_HOME), None));
    let mut supervisor = Supervisor::new(PERIOD);
    for bad in [0.0, -0.1, f64::NAN, f64::INFINITY] {
        assert!(supervisor.set_state_tolerance(bad).is_err(), "{bad}");
    }
    supervisor.set_state_tolerance(0.5).unwrap();
    common::started(supervisor.handle_measured(&left_move(8, LEFT_HOME), Some(&away_from_home())));
}

#[test]
fn the_start_is_not_moved_under_a_running_command() {
    let mut supervisor = Supervisor::new(PERIOD);
    common::started(supervisor.handle(&left_move(9, LEFT_HOME)));
    let err = supervisor
        .start_at(&measured(away_from_home()))
        .unwrap_err();
    assert!(err.contains("command 9 is running"), "{err}");
    assert_eq!(supervisor.commanded(), &robot_home());
}

#[test]
fn an_arm_resting_at_home_starts_at_home_exactly() {
    // The simulator's arms rest some 1e-5 rad off their home setpoint: an executor that heard
    // them at start must plan from the same home as one that did not, or a lockstep episode
    // depends on which one started. The arm away from home keeps its measured pose.
    let mut near = robot_home();
    for (i, q) in near.iter_mut().enumerate().take(ARM_DOFS) {
        *q += if i % 2 == 0 { 2.4e-5 } else { -2.3e-5 };
    }
    let mut supervisor = Supervisor::new(PERIOD);
    supervisor.start_at(&measured(near)).unwrap();
    assert_eq!(supervisor.commanded(), &robot_home());

    let mut mixed = near;
    mixed[ARM_DOFS + 1] += 0.2;
    supervisor.start_at(&measured(mixed)).unwrap();
    assert_eq!(supervisor.commanded()[..ARM_DOFS], robot_home()[..ARM_DOFS]);
    assert_eq!(supervisor.commanded()[ARM_DOFS..], mixed[ARM_DOFS..]);

    // Just beyond the snap distance the measured pose stands.
    let mut off = robot_home();
    off[3] += 1.5 * executor_rs::supervisor::HOME_SNAP;
    supervisor.start_at(&measured(off)).unwrap();
    assert_eq!(supervisor.commanded(), &off);
}
