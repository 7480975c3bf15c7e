//! The lockstep pace against a fake simulator: a thread that takes published setpoints at its own
//! speed and reports them through a [`SimClockReport`], as `ltodo/sim/clock` does for the node.
//! What is checked is flow control, never speed: the window is never exceeded, every setpoint is
//! taken before the stream returns, a stalled simulator fails the motion, and cancel and e-stop
//! still work.

use std::collections::VecDeque;
use std::sync::atomic::{AtomicBool, AtomicU32, AtomicUsize, Ordering};
use std::sync::{Condvar, Mutex};
use std::time::Duration;

use executor_rs::msgs::{self, motion_command::Primitive, ErrorCode};
use executor_rs::stream::{
    stream_lockstep, Interrupt, InterruptKind, LockstepParams, SetpointSink, SimClockReport,
    TakenClock,
};
use executor_rs::supervisor::{Motion, Outcome, Supervisor};
use prost::Message;

mod common;

const PERIOD: Duration = Duration::from_millis(4);
const ID: u64 = 41;

/// A pinch grasp: several hundred setpoints with gripper commands between segments.
fn pinch_grasp() -> Motion {
    let mut supervisor = Supervisor::new(PERIOD.as_secs_f64());
    common::started(supervisor.handle(&msgs::MotionCommand {
        header: None,
        command_id: ID,
        primitive: Some(Primitive::PinchGrasp(common::pinch_grasp_left())),
    }))
}

/// The fake simulator: the executor's sink on one side, a taking thread on the other.
struct FakeSim {
    clock: SimClockReport,
    /// Published, not yet taken.
    inbox: Mutex<VecDeque<msgs::JointSetpoint>>,
    arrived: Condvar,
    /// Every setpoint published, in order.
    published: Mutex<Vec<msgs::JointSetpoint>>,
    /// Most setpoints ever on their way (published, not reported taken) right after a publish.
    max_in_flight: AtomicU32,
    /// Setpoints of [`ID`] taken so far.
    taken: AtomicU32,
    /// The simulator takes no more than this many (then it "hangs").
    take_limit: AtomicUsize,
    /// Setpoints taken when the stream returned (before the taking thread is stopped).
    taken_at_return: AtomicU32,
    done: AtomicBool,
}

impl FakeSim {
    fn new(take_limit: usize) -> Self {
        let sim = Self {
            clock: SimClockReport::default(),
            inbox: Mutex::new(VecDeque::new()),
            arrived: Condvar::new(),
            published: Mutex::new(Vec::new()),
            max_in_flight: AtomicU32::new(0),
            taken: AtomicU32::new(0),
            take_limit: AtomicUsize::new(take_limit),
            taken_at_return: AtomicU32::new(0),
            done: AtomicBool::new(false),
        };
        // The tail of another command is on the clock: it must not count as room for this one.
        sim.clock.update(ID + 1, 5000);
        sim
    }

    /// Takes setpoints until `done`, calling `after_take(count)` after each report.
    fn run(&self, after_take: impl Fn(u32)) {
        let mut taken_total = 0usize;
        while !self.done.load(Ordering::Acquire) {
            let next = {
                let inbox = self.inbox.lock().unwrap();
                let (mut inbox, _) = self
                    .arrived
                    .wait_timeout_while(inbox, Duration::from_millis(5), |q| q.is_empty())
                    .unwrap();
                if taken_total >= self.take_limit.load(Ordering::Acquire) {
                    None
                } else {
                    inbox.pop_front()
                }
            };
            let Some(setpoint) = next else {
                // Hung (or idle): no busy loop over a full inbox.
                std::thread::sleep(Duration::from_millis(1));
                continue;
            };
            // A little physics; the stream must not care how long this takes.
            std::thread::sleep(Duration::from_micros(50));
            taken_total += 1;
            let taken = if setpoint.index == 0 {
                1
            } else {
                self.taken.load(Ordering::Acquire) + 1
            };
            self.taken.store(taken, Ordering::Release);
            self.clock.update(setpoint.command_id, taken);
            after_take(taken);
        }
    }

    fn published(&self) -> Vec<msgs::JointSetpoint> {
        self.published.lock().unwrap().clone()
    }
}

impl SetpointSink for FakeSim {
    type Payload = Vec<u8>;
    fn prepare(&self, bytes: Vec<u8>) -> Vec<u8> {
        bytes
    }
    fn publish(&self, payload: Vec<u8>) {
        let setpoint = msgs::JointSetpoint::decode(payload.as_slice()).unwrap();
        let (id, taken) = self.clock.report();
        let taken = if id == setpoint.command_id { taken } else { 0 };
        self.max_in_flight
            .fetch_max(setpoint.index + 1 - taken, Ordering::AcqRel);
        self.published.lock().unwrap().push(setpoint.clone());
        self.inbox.lock().unwrap().push_back(setpoint);
        self.arrived.notify_all();
    }
}

/// Streams `motion` into `sim` in lockstep while `sim` takes on another thread; `after_take` runs
/// on the simulator's thread after each setpoint taken (to interrupt at a known point).
fn run_lockstep(
    motion: &Motion,
    sim: &FakeSim,
    interrupt: &Interrupt,
    lockstep: LockstepParams,
    after_take: impl Fn(u32) + Send + Sync,
) -> executor_rs::stream::StreamReport {
    std::thread::scope(|scope| {
        let taker = scope.spawn(|| sim.run(&after_take));
        let report = stream_lockstep(
            motion,
            sim,
            interrupt,
            &common::params(PERIOD),
            &sim.clock,
            &lockstep,
        );
        sim.taken_at_return
            .store(sim.taken.load(Ordering::Acquire), Ordering::Release);
        sim.done.store(true, Ordering::Release);
        taker.join().unwrap();
        report
    })
}

fn params(window: u32, stall_timeout: Duration) -> LockstepParams {
    LockstepParams {
        window,
        stall_timeout,
    }
}

#[test]
fn every_setpoint_goes_out_within_the_window_and_is_taken_before_the_stream_returns() {
    let motion = pinch_grasp();
    let n = motion.plan.setpoints.len();
    assert!(n > 100, "a motion of {n} setpoints says little");
    let sim = FakeSim::new(usize::MAX);
    let report = run_lockstep(
        &motion,
        &sim,
        &Interrupt::default(),
        params(8, Duration::from_secs(30)),
        |_| {},
    );
    assert_eq!(report.outcome, Outcome::Succeeded);
    assert_eq!(report.setpoints_sent as usize, n);
    assert_eq!(report.grippers_sent, motion.gripper.len());
    // The stream returned only once the simulator had taken everything: no backlog.
    assert_eq!(sim.taken_at_return.load(Ordering::Acquire) as usize, n);
    let in_flight = sim.max_in_flight.load(Ordering::Acquire);
    assert!(
        (1..=8).contains(&in_flight),
        "{in_flight} setpoints were on their way at once"
    );

    // The same stream as the real-time pace: indices, positions, `last`, gripper commands.
    let published = sim.published();
    assert_eq!(published.len(), n);
    let mut grippers = 0;
    for (k, s) in published.iter().enumerate() {
        assert_eq!((s.command_id, s.index as usize), (ID, k));
        assert_eq!(s.last, k + 1 == n);
        let planned = &motion.plan.setpoints[k].position;
        assert_eq!(s.left_position.as_ref().unwrap().values, planned[..7]);
        assert_eq!(s.right_position.as_ref().unwrap().values, planned[7..]);
        let expected: Vec<i32> = motion
            .gripper
            .iter()
            .filter(|e| e.before_setpoint == k || (k + 1 == n && e.before_setpoint > k))
            .map(|e| e.action as i32)
            .collect();
        let actions: Vec<i32> = s.grippers.iter().map(|g| g.action).collect();
        assert_eq!(actions, expected, "gripper commands ride on setpoint {k}");
        grippers += actions.len();
    }
    assert_eq!(grippers, motion.gripper.len());
    assert!(
        (published.last().unwrap().time_from_start - motion.plan.duration).abs() < 1e-9,
        "the last setpoint is at the planned duration"
    );
}

#[test]
fn a_simulator_that_takes_nothing_gets_one_window_then_the_motion_fails() {
    let motion = pinch_grasp();
    let sim = FakeSim::new(0);
    let report = run_lockstep(
        &motion,
        &sim,
        &Interrupt::default(),
        params(12, Duration::from_millis(200)),
        |_| {},
    );
    // Exactly one window, though the clock reported thousands taken of another command.
    assert_eq!(sim.published().len(), 12);
    assert_eq!(report.setpoints_sent, 12);
    let Outcome::Aborted { code, message } = &report.outcome else {
        panic!("expected a stall, got {:?}", report.outcome);
    };
    assert_eq!(*code, ErrorCode::Timeout);
    assert!(
        message.contains("took no setpoint") && message.contains("taken 0 of 12"),
        "{message}"
    );
}

#[test]
fn a_simulator_that_stops_midway_fails_the_motion_with_what_it_took() {
    let motion = pinch_grasp();
    let sim = FakeSim::new(40);
    let report = run_lockstep(
        &motion,
        &sim,
        &Interrupt::default(),
        params(10, Duration::from_millis(200)),
        |_| {},
    );
    assert_eq!(sim.taken.load(Ordering::Acquire), 40);
    assert_eq!(report.setpoints_sent, 50, "what it took plus one window");
    let Outcome::Aborted { code, message } = &report.outcome else {
        panic!("expected a stall, got {:?}", report.outcome);
    };
    assert_eq!(*code, ErrorCode::Timeout);
    assert!(message.contains("taken 40 of 50"), "{message}");
}

#[test]
fn an_estop_stops_publishing_at_once() {
    let motion = pinch_grasp();
    let sim = FakeSim::new(usize::MAX);
    let interrupt = Interrupt::default();
    let at_estop = AtomicUsize::new(0);
    let report = run_lockstep(
        &motion,
        &sim,
        &interrupt,
        params(8, Duration::from_secs(30)),
        |taken| {
            if taken == 60 {
                at_estop.store(sim.published.lock().unwrap().len(), Ordering::Release);
                interrupt.request(InterruptKind::EStop);
            }
        },
    );
    assert!(matches!(report.outcome, Outcome::EStopped { .. }));
    let at_estop = at_estop.load(Ordering::Acquire);
    let published = sim.published().len();
    // One more at most: the check before a publication may just have passed when it came.
    assert!(
        (at_estop..=at_estop + 1).contains(&published),
        "{published} published, {at_estop} when the e-stop came"
    );
    assert_eq!(report.setpoints_sent as usize, published);
    assert!(published < motion.plan.setpoints.len());
}

#[test]
fn an_estop_ends_the_wait_for_a_simulator_that_has_stopped_taking() {
    let motion = pinch_grasp();
    let sim = FakeSim::new(5);
    let interrupt = Interrupt::default();
    let report = std::thread::scope(|scope| {
        scope.spawn(|| {
            // Once the simulator has taken its 5 and the window after them is out.
            while sim.published.lock().unwrap().len() < 13 {
                std::thread::sleep(Duration::from_millis(1));
            }
            interrupt.request(InterruptKind::EStop);
        });
        // The stall timeout is far away: only the e-stop can end this stream.
        run_lockstep(
            &motion,
            &sim,
            &interrupt,
            params(8, Duration::from_secs(600)),
            |_| {},
        )
    });
    assert!(
        matches!(report.outcome, Outcome::EStopped { .. }),
        "{:?}",
        report.outcome
    );
    assert_eq!(report.setpoints_sent, 13);
}

#[test]
fn a_cancel_streams_the_stop_in_lockstep_and_waits_for_it_to_be_taken() {
    let motion = pinch_grasp();
    let sim = FakeSim::new(usize::MAX);
    let interrupt = Interrupt::default();
    let report = run_lockstep(
        &motion,
        &sim,
        &interrupt,
        params(8, Duration::from_secs(30)),
        |taken| {
            if taken == 150 {
                interrupt.request(InterruptKind::Cancel);
            }
        },
    );
    assert_eq!(report.outcome, Outcome::Cancelled);
    assert!(report.stop_planning.is_some());
    let published = sim.published();
    assert_eq!(report.setpoints_sent as usize, published.len());
    assert!(published.len() < motion.plan.setpoints.len());
    assert_eq!(
        sim.taken_at_return.load(Ordering::Acquire) as usize,
        published.len(),
        "the stop was taken too before the stream returned"
    );
    for (k, s) in published.iter().enumerate() {
        assert_eq!(s.index as usize, k);
    }
    let last = published.last().unwrap();
    assert!(last.last && common::left_at_rest(last));
    assert!(sim.max_in_flight.load(Ordering::Acquire) <= 8);
}
