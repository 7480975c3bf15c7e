//! Streaming a primitive: gripper commands interleaved with the setpoints in stream order, and
//! what cancel (jerk-limited stop) and e-stop (immediate) do in the middle of a primitive.

use std::cell::RefCell;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use executor_rs::limits::scaled_robot_limits;
use executor_rs::msgs::{self, motion_command::Primitive, Arm, GripperAction};
use executor_rs::stream::{stream, Interrupt, InterruptKind, SetpointSink};
use executor_rs::supervisor::{Motion, Outcome, Supervisor};
use prost::Message;

mod common;

/// Streams spin-wait; running them one at a time keeps their timing honest on 2 cores.
static SERIAL: Mutex<()> = Mutex::new(());

const PERIOD: Duration = Duration::from_millis(4);

#[derive(Debug, Clone)]
enum Item {
    Setpoint(msgs::JointSetpoint),
    Gripper(msgs::GripperCommand),
}

#[derive(Default)]
struct Recorder {
    items: RefCell<Vec<(Instant, Item)>>,
}

impl SetpointSink for Recorder {
    type Payload = Vec<u8>;
    fn prepare(&self, bytes: Vec<u8>) -> Vec<u8> {
        bytes
    }
    fn publish(&self, payload: Vec<u8>) {
        let s = msgs::JointSetpoint::decode(payload.as_slice()).unwrap();
        self.items
            .borrow_mut()
            .push((Instant::now(), Item::Setpoint(s)));
    }
    fn publish_gripper(&self, command: msgs::GripperCommand) {
        self.items
            .borrow_mut()
            .push((Instant::now(), Item::Gripper(command)));
    }
}

fn pinch_grasp() -> Motion {
    let mut supervisor = Supervisor::new(PERIOD.as_secs_f64());
    common::started(supervisor.handle(&msgs::MotionCommand {
        header: None,
        command_id: 9,
        primitive: Some(Primitive::PinchGrasp(common::pinch_grasp_left())),
    }))
}

#[test]
fn gripper_commands_come_in_stream_order_before_their_setpoint() {
    let _serial = SERIAL.lock().unwrap_or_else(|p| p.into_inner());
    let motion = pinch_grasp();
    let sink = Recorder::default();
    let report = stream(
        &motion,
        &sink,
        &Interrupt::default(),
        &common::params(PERIOD),
    );
    assert_eq!(report.outcome, Outcome::Succeeded);
    let items = sink.items.borrow();
    let mut grippers = Vec::new();
    for (n, (_, item)) in items.iter().enumerate() {
        if let Item::Gripper(g) = item {
            // The next item is the setpoint the event was placed before, with the same stamp.
            let Some((_, Item::Setpoint(next))) = items.get(n + 1) else {
                panic!("a gripper command must be followed by a setpoint");
            };
            let expected = motion
                .gripper
                .iter()
                .find(|e| e.before_setpoint == next.index as usize)
                .expect("an event at this index");
            assert_eq!(g.action, expected.action as i32);
            assert_eq!(g.stamp_ns, next.stamp_ns);
            assert_eq!(g.command_id, 9);
            assert_eq!(g.arm, Arm::Left as i32);
            grippers.push(g.action);
        }
    }
    assert_eq!(
        grippers,
        vec![GripperAction::Open as i32, GripperAction::Pinch as i32]
    );
    let setpoints = items
        .iter()
        .filter(|(_, i)| matches!(i, Item::Setpoint(_)))
        .count();
    assert_eq!(setpoints, motion.plan.setpoints.len());
}

fn interrupted(
    kind: InterruptKind,
    after: Duration,
) -> (Motion, Vec<(Instant, Item)>, Outcome, Instant) {
    let motion = pinch_grasp();
    let sink = Recorder::default();
    let interrupt = Arc::new(Interrupt::default());
    let raised = Arc::new(Mutex::new(None));
    let handle = {
        let interrupt = interrupt.clone();
        let raised = raised.clone();
        std::thread::spawn(move || {
            std::thread::sleep(after);
            *raised.lock().unwrap() = Some(Instant::now());
            interrupt.request(kind);
        })
    };
    let report = stream(&motion, &sink, &interrupt, &common::params(PERIOD));
    handle.join().unwrap();
    let at = raised.lock().unwrap().expect("raised");
    (motion, sink.items.into_inner(), report.outcome, at)
}

#[test]
fn cancel_during_a_primitive_stops_within_the_jerk_limited_distance() {
    let _serial = SERIAL.lock().unwrap_or_else(|p| p.into_inner());
    // 0.5 s in: the approach segment (after the first dwell of 0.3 s) is under way.
    let (motion, items, outcome, at) =
        interrupted(InterruptKind::Cancel, Duration::from_millis(500));
    assert_eq!(outcome, Outcome::Cancelled);
    let limits = scaled_robot_limits(1.0);
    let setpoints: Vec<(Instant, msgs::JointSetpoint)> = items
        .iter()
        .filter_map(|(t, i)| match i {
            Item::Setpoint(s) => Some((*t, s.clone())),
            _ => None,
        })
        .collect();
    let last = &setpoints.last().unwrap().1;
    assert!(last.last);
    assert!(common::left_at_rest(last));
    // No gripper command after the cancel.
    assert!(items
        .iter()
        .all(|(t, i)| !matches!(i, Item::Gripper(_)) || *t < at));
    // From the setpoint at the cancel: each joint brakes within v^2 / (2 a) + v a / j (the
    // jerk ramps) of where it was.
    let k = setpoints.iter().position(|(t, _)| *t >= at).unwrap();
    let at_cancel = &setpoints[k.saturating_sub(1)].1;
    let planned = &motion.plan.setpoints[at_cancel.index as usize];
    for j in 0..7 {
        let v = planned.velocity[j].abs();
        let a = limits.acceleration[j];
        let jerk = limits.jerk[j];
        let bound = v * v / (2.0 * a) + v * a / jerk + 2.0 * v * PERIOD.as_secs_f64() + 1e-6;
        let moved = (last.left_position.as_ref().unwrap().values[j]
            - at_cancel.left_position.as_ref().unwrap().values[j])
            .abs();
        assert!(moved <= bound, "joint {j}: moved {moved} > {bound}");
    }
    assert!(setpoints.len() < motion.plan.setpoints.len());
}

#[test]
fn estop_during_a_primitive_stops_at_once() {
    let _serial = SERIAL.lock().unwrap_or_else(|p| p.into_inner());
    let (motion, items, outcome, at) =
        interrupted(InterruptKind::EStop, Duration::from_millis(500));
    assert!(matches!(outcome, Outcome::EStopped { .. }));
    // Nothing is published more than one period after the e-stop was raised.
    for (t, _) in &items {
        assert!(
            *t <= at + PERIOD,
            "published {:?} after the e-stop",
            *t - at
        );
    }
    let setpoints = items
        .iter()
        .filter(|(_, i)| matches!(i, Item::Setpoint(_)))
        .count();
    assert!(setpoints < motion.plan.setpoints.len());
}
