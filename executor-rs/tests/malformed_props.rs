//! Property tests: arbitrary bytes and corrupted fields of a valid primitive never panic the
//! supervisor and never start a motion (so never produce a setpoint) unless the command is valid.

use executor_rs::msgs::{self, motion_command::Primitive, Arm, ErrorCode};
use executor_rs::supervisor::{Decision, Supervisor};
use executor_rs::validate;
use proptest::prelude::*;

mod common;

fn supervisor() -> Supervisor {
    Supervisor::new(0.004)
}

fn valid_grasp() -> msgs::PinchGrasp {
    common::pinch_grasp_left()
}

fn command(primitive: Primitive) -> msgs::MotionCommand {
    msgs::MotionCommand {
        header: None,
        command_id: 3,
        primitive: Some(primitive),
    }
}

fn bad_number() -> impl Strategy<Value = f64> {
    prop_oneof![Just(f64::NAN), Just(f64::INFINITY), Just(f64::NEG_INFINITY)]
}

fn code_of(decision: &Decision) -> Option<ErrorCode> {
    match decision {
        Decision::Reject(ack) => ack
            .error
            .as_ref()
            .and_then(|e| ErrorCode::try_from(e.code).ok()),
        _ => None,
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 256, ..ProptestConfig::default() })]

    /// Random bytes: no panic; a motion starts only if the bytes decode to a valid command.
    #[test]
    fn random_bytes_never_panic_or_start_an_invalid_motion(bytes in proptest::collection::vec(any::<u8>(), 0..256)) {
        let mut s = supervisor();
        let decision = s.handle_payload(&bytes);
        if let Decision::Start { .. } = decision {
            let command = validate::decode(&bytes).expect("decoded");
            prop_assert!(validate::validate(&command).is_ok());
        }
    }

    /// A non-finite coordinate anywhere in the pose: NOT_FINITE, nothing planned.
    #[test]
    fn non_finite_pose_fields_are_not_finite(field in 0usize..7, value in bad_number()) {
        let mut g = valid_grasp();
        {
            let pose = g.target.as_mut().unwrap().pose.as_mut().unwrap();
            let p = pose.position.as_mut().unwrap();
            let q = pose.orientation.as_mut().unwrap();
            let slot = [&mut p.x, &mut p.y, &mut p.z, &mut q.x, &mut q.y, &mut q.z, &mut q.w];
            *slot.into_iter().nth(field).unwrap() = value;
        }
        let mut s = supervisor();
        let decision = s.handle(&command(Primitive::PinchGrasp(g)));
        prop_assert_eq!(code_of(&decision), Some(ErrorCode::NotFinite));
        prop_assert_eq!(s.active(), None);
    }

    /// Any arm value other than left or right: WRONG_ARM.
    #[test]
    fn wrong_arms_are_wrong_arm(arm in any::<i32>().prop_filter("not left/right", |a| *a != 1 && *a != 2)) {
        let mut g = valid_grasp();
        g.target.as_mut().unwrap().arm = arm;
        let mut s = supervisor();
        let decision = s.handle(&command(Primitive::CageGrasp(msgs::CageGrasp { target: g.target })));
        prop_assert_eq!(code_of(&decision), Some(ErrorCode::WrongArm));
    }

    /// A quaternion scaled away from unit length: MALFORMED.
    #[test]
    fn non_unit_quaternions_are_malformed(scale in prop_oneof![0.0f64..0.99, 1.01f64..1e6]) {
        let mut g = valid_grasp();
        {
            let q = g.target.as_mut().unwrap().pose.as_mut().unwrap().orientation.as_mut().unwrap();
            q.x *= scale;
        }
        let mut s = supervisor();
        let decision = s.handle(&command(Primitive::PinchGrasp(g)));
        prop_assert_eq!(code_of(&decision), Some(ErrorCode::Malformed));
    }

    /// Joint moves with the wrong number of values: WRONG_LENGTH (or NOT_FINITE first).
    #[test]
    fn joint_vectors_of_the_wrong_length_are_rejected(values in proptest::collection::vec(-1.0f64..1.0, 1..20)
        .prop_filter("not 7", |v| v.len() != 7)) {
        let mut s = supervisor();
        let decision = s.handle(&command(Primitive::JointMove(msgs::JointMove {
            arm: Arm::Left as i32,
            left: Some(msgs::JointVector { values }),
            right: None,
            speed_scale: 1.0,
        })));
        prop_assert_eq!(code_of(&decision), Some(ErrorCode::WrongLength));
    }

    /// Distances of the dilation outside (0, 0.5] m, or non-finite: rejected, never planned.
    #[test]
    fn bad_dilation_distances_are_rejected(distance in prop_oneof![-10.0f64..=0.0, 0.5001f64..100.0, bad_number()]) {
        let g = valid_grasp().target;
        let mut pinch = g;
        {
            let t = pinch.as_mut().unwrap();
            t.arm = Arm::Right as i32;
            t.pose.as_mut().unwrap().position.as_mut().unwrap().y = -0.2;
        }
        let mut s = supervisor();
        let decision = s.handle(&command(Primitive::CagePinchDilation(msgs::CagePinchDilation {
            cage: g,
            pinch,
            distance,
            partial: false,
        })));
        let code = code_of(&decision);
        prop_assert!(matches!(code, Some(ErrorCode::OutOfLimits) | Some(ErrorCode::NotFinite)), "{:?}", code);
    }
}
