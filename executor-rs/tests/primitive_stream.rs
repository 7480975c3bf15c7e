//! Streaming a primitive: gripper commands interleaved with the setpoints in stream order, and
//! what cancel (jerk-limited stop) and e-stop (immediate) do in the middle of a primitive.
//!
//! Interrupts are raised on an event (the sink publishing a given setpoint), and the sink notes
//! for each item whether the interrupt was already raised, so no verdict depends on how busy
//! the machine is.

use std::cell::RefCell;
use std::sync::{mpsc, Arc, Mutex};
use std::time::Duration;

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

/// Records every item with whether the interrupt was raised before it; on publishing setpoint
/// `signal_at`, tells `signal` (a thread that then raises the interrupt).
#[derive(Default)]
struct Recorder {
    items: RefCell<Vec<(bool, Item)>>,
    interrupt: Arc<Interrupt>,
    signal_at: Option<(u32, mpsc::SyncSender<()>)>,
}

impl Recorder {
    fn record(&self, item: Item) {
        let after_interrupt = self.interrupt.get() != InterruptKind::None;
        self.items.borrow_mut().push((after_interrupt, item));
    }
}

impl SetpointSink for Recorder {
    type Payload = Vec<u8>;
    fn prepare(&self, bytes: Vec<u8>) -> Vec<u8> {
        bytes
    }
    fn publish(&self, payload: Vec<u8>) {
        let s = msgs::JointSetpoint::decode(payload.as_slice()).unwrap();
        let index = s.index;
        self.record(Item::Setpoint(s));
        if let Some((at, signal)) = &self.signal_at {
            if *at == index {
                signal.send(()).unwrap();
            }
        }
    }
    fn publish_gripper(&self, command: msgs::GripperCommand) {
        self.record(Item::Gripper(command));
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

/// The pinch grasp streamed with `kind` raised by another thread as soon as setpoint `index` is
/// published (so it lands while the loop waits for the next deadline); returns the motion, the
/// recorded items (each with whether the interrupt was raised before it) and the outcome.
fn interrupted(kind: InterruptKind, index: u32) -> (Motion, Vec<(bool, Item)>, Outcome) {
    let motion = pinch_grasp();
    let (tx, rx) = mpsc::sync_channel(1);
    let sink = Recorder {
        signal_at: Some((index, tx)),
        ..Recorder::default()
    };
    let handle = {
        let interrupt = sink.interrupt.clone();
        std::thread::spawn(move || {
            if rx.recv().is_ok() {
                interrupt.request(kind);
            }
        })
    };
    let report = stream(&motion, &sink, &sink.interrupt, &common::params(PERIOD));
    drop(sink.signal_at);
    handle.join().unwrap();
    (motion, sink.items.into_inner(), report.outcome)
}

/// 0.5 s in: the approach segment (after the first dwell of 0.3 s) is under way.
const INTERRUPT_AT: u32 = (500 / 4) as u32;

#[test]
fn cancel_during_a_primitive_stops_within_the_jerk_limited_distance() {
    let _serial = SERIAL.lock().unwrap_or_else(|p| p.into_inner());
    let (motion, items, outcome) = interrupted(InterruptKind::Cancel, INTERRUPT_AT);
    assert_eq!(outcome, Outcome::Cancelled);
    let limits = scaled_robot_limits(1.0);
    let setpoints: Vec<(bool, msgs::JointSetpoint)> = items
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
        .all(|(after, i)| !matches!(i, Item::Gripper(_)) || !*after));
    // From the setpoint at the cancel (the last one published before it): each joint brakes
    // within v^2 / (2 a) + v a / j (the jerk ramps) of where it was.
    let k = setpoints.iter().position(|(after, _)| *after).unwrap();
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
    let (motion, items, outcome) = interrupted(InterruptKind::EStop, INTERRUPT_AT);
    assert!(matches!(outcome, Outcome::EStopped { .. }));
    // After the e-stop was raised, at most the setpoint already due goes out (with any gripper
    // command placed before it), and nothing after that.
    let after: Vec<&Item> = items
        .iter()
        .filter(|(after, _)| *after)
        .map(|(_, i)| i)
        .collect();
    let setpoints_after = after
        .iter()
        .filter(|i| matches!(i, Item::Setpoint(_)))
        .count();
    assert!(
        setpoints_after <= 1,
        "{setpoints_after} setpoints after the e-stop"
    );
    if setpoints_after == 1 {
        assert!(matches!(after.last(), Some(Item::Setpoint(_))), "{after:?}");
    }
    let setpoints = items
        .iter()
        .filter(|(_, i)| matches!(i, Item::Setpoint(_)))
        .count();
    assert!(setpoints < motion.plan.setpoints.len());
}
