//! The real-time loop against a recording sink: consecutive indices, `last` on the final
//! setpoint, the target reached, absolute-deadline timing, and what cancel and e-stop do.
//!
//! No verdict here depends on how fast the machine is at that moment: interrupts are raised on
//! an event (the sink publishing a given index), the sink notes for each publication whether
//! the interrupt was already raised, and the timing check injects a stall far larger than any
//! scheduling delay and checks that the stream absorbs it.

use std::sync::{mpsc, Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use executor_rs::limits::{scaled_robot_limits, LEFT_HOME};
use executor_rs::msgs::{self, motion_command::Primitive, Arm};
use executor_rs::stream::{
    stream, stream_paired, Interrupt, InterruptKind, SetpointSink, StreamParams, StreamReport,
};
use executor_rs::supervisor::{Motion, Outcome, Supervisor};
use prost::Message;

mod common;

/// Streams spin-wait; running them one at a time keeps their timing honest on 2 cores.
static SERIAL: Mutex<()> = Mutex::new(());

/// Takes the serial lock and gives the test thread the node's real-time setup for its loop
/// thread (`SCHED_FIFO` when permitted; memory locking is left out of the test process).
fn serial() -> std::sync::MutexGuard<'static, ()> {
    let guard = SERIAL.lock().unwrap_or_else(|p| p.into_inner());
    let _ = executor_rs::rt::setup_current_thread(false, executor_rs::rt::FIFO_PRIORITY);
    guard
}

const PERIOD: Duration = Duration::from_millis(2);

/// The stall injected into the timing test: 50 periods.
const STALL: Duration = Duration::from_millis(100);

/// What the recorder does when it publishes a given index (after recording it).
enum OnIndex {
    /// Raise this interrupt (a cancel is then seen right after the publication).
    Raise(InterruptKind),
    /// Tell a waiting thread, which raises an interrupt while the loop waits for the next deadline.
    Signal(mpsc::SyncSender<()>),
    /// Hold the loop this long, as a descheduled thread would be held.
    Stall(Duration),
}

/// One publication: when, the payload, and whether the interrupt was raised before it.
struct Published {
    at: Instant,
    bytes: Vec<u8>,
    after_interrupt: bool,
}

#[derive(Default)]
struct Recorder {
    published: Mutex<Vec<Published>>,
    /// The stream's interrupt, read at each publication.
    interrupt: Arc<Interrupt>,
    on_index: Option<(u32, Mutex<Option<OnIndex>>)>,
}

type StreamFn = fn(&Motion, &Recorder, &Interrupt, &StreamParams) -> StreamReport;

/// Every stream test runs both ways: one thread, and with the helper thread.
const MODES: [(&str, StreamFn); 2] = [
    ("one thread", stream::<Recorder>),
    ("paired", stream_paired::<Recorder>),
];

/// Runs `test` once per mode, each time under the serial lock (see [`serial`]).
fn each_mode(test: impl Fn(&str, StreamFn)) {
    for (mode, stream) in MODES {
        println!("{mode}");
        let _serial = serial();
        test(mode, stream);
    }
}

impl SetpointSink for Recorder {
    type Payload = Vec<u8>;
    fn prepare(&self, bytes: Vec<u8>) -> Vec<u8> {
        bytes
    }
    fn publish(&self, payload: Vec<u8>) {
        let after_interrupt = self.interrupt.get() != InterruptKind::None;
        let index = msgs::JointSetpoint::decode(payload.as_slice())
            .unwrap()
            .index;
        self.log().push(Published {
            at: Instant::now(),
            bytes: payload,
            after_interrupt,
        });
        let action = match &self.on_index {
            Some((at, action)) if *at == index => action.lock().unwrap().take(),
            _ => None,
        };
        match action {
            Some(OnIndex::Raise(kind)) => self.interrupt.request(kind),
            Some(OnIndex::Signal(tx)) => tx.send(()).unwrap(),
            Some(OnIndex::Stall(d)) => std::thread::sleep(d),
            None => {}
        }
    }
}

impl Recorder {
    /// A recorder that does `action` when it publishes setpoint `index`.
    fn on(index: u32, action: OnIndex) -> Self {
        Recorder {
            on_index: Some((index, Mutex::new(Some(action)))),
            ..Recorder::default()
        }
    }

    fn log(&self) -> MutexGuard<'_, Vec<Published>> {
        self.published.lock().unwrap_or_else(|p| p.into_inner())
    }

    fn setpoints(&self) -> Vec<msgs::JointSetpoint> {
        self.log()
            .iter()
            .map(|p| msgs::JointSetpoint::decode(p.bytes.as_slice()).unwrap())
            .collect()
    }

    /// Publications made after the interrupt was raised.
    fn after_interrupt(&self) -> usize {
        self.log().iter().filter(|p| p.after_interrupt).count()
    }

    /// Streams `motion`, with this recorder's interrupt.
    fn stream(&self, stream: StreamFn, motion: &Motion) -> StreamReport {
        stream(motion, self, &self.interrupt, &common::params(PERIOD))
    }
}

/// The index of the setpoint at `fraction` of the motion's plan.
fn index_at(motion: &Motion, fraction: f64) -> u32 {
    (motion.plan.setpoints.len() as f64 * fraction) as u32
}

/// A thread that raises `kind` on `interrupt` once told (by [`OnIndex::Signal`]): the request
/// lands while the loop waits for a deadline, as a command from the network would.
fn raise_when_told(
    interrupt: &Arc<Interrupt>,
    kind: InterruptKind,
) -> (mpsc::SyncSender<()>, std::thread::JoinHandle<()>) {
    let (tx, rx) = mpsc::sync_channel(1);
    let interrupt = interrupt.clone();
    let handle = std::thread::spawn(move || {
        if rx.recv().is_ok() {
            interrupt.request(kind);
        }
    });
    (tx, handle)
}

/// A left-arm move of `delta` rad on ABB joint 6 (the flange: the gripper turns about its own
/// axis) and `0.8 delta` on joint 2 (the upper arm swings up and out), clear of everything,
/// planned at the test period.
fn motion(delta: f64) -> Motion {
    let mut supervisor = Supervisor::new(PERIOD.as_secs_f64());
    let mut target = LEFT_HOME;
    target[6] += delta;
    target[1] += 0.8 * delta;
    let command = msgs::MotionCommand {
        header: None,
        command_id: 77,
        primitive: Some(Primitive::JointMove(msgs::JointMove {
            arm: Arm::Left as i32,
            left: Some(msgs::JointVector {
                values: target.to_vec(),
            }),
            right: None,
            speed_scale: 1.0,
        })),
    };
    common::started(supervisor.handle(&command))
}

fn check_sequence(setpoints: &[msgs::JointSetpoint]) {
    for (k, s) in setpoints.iter().enumerate() {
        assert_eq!(s.index as usize, k, "indices are consecutive from 0");
        assert_eq!(s.command_id, 77);
        assert_eq!(s.left_position.as_ref().unwrap().values.len(), 7);
        assert_eq!(s.right_position.as_ref().unwrap().values.len(), 7);
        if k > 0 {
            let previous = &setpoints[k - 1];
            assert!(
                s.time_from_start > previous.time_from_start,
                "time increases at {k}"
            );
            assert_eq!(s.stamp_ns - previous.stamp_ns, PERIOD.as_nanos() as u64);
        }
        assert_eq!(
            s.last,
            k + 1 == setpoints.len(),
            "only the final setpoint is last"
        );
    }
}

#[test]
fn a_motion_streams_every_setpoint_on_absolute_deadlines() {
    each_mode(|mode, stream| {
        let motion = motion(0.2);
        // A stall of 50 periods a quarter of the way in: far longer than any scheduling delay.
        let recorder = Recorder::on(index_at(&motion, 0.25), OnIndex::Stall(STALL));
        let report = recorder.stream(stream, &motion);
        assert_eq!(report.outcome, Outcome::Succeeded);
        let setpoints = recorder.setpoints();
        assert_eq!(setpoints.len(), motion.plan.setpoints.len());
        assert_eq!(report.setpoints_sent as usize, setpoints.len());
        check_sequence(&setpoints);
        // Paired, the helper takes its share (it is at the deadline first about half the time),
        // and still every index goes out once, in order (check_sequence).
        let cpus = executor_rs::rt::online_cpus();
        if mode == "paired" && cpus >= 2 {
            assert!(report.helper_published > 0, "the helper published nothing");
        } else {
            assert_eq!(report.helper_published, 0);
        }
        let last = setpoints.last().unwrap();
        let target = motion.plan.last();
        assert_eq!(
            last.left_position.as_ref().unwrap().values,
            target.position[..7].to_vec()
        );
        assert_eq!(last.time_from_start, motion.plan.duration);
        assert_eq!(report.final_position, target.position);
        assert_eq!(report.duration, motion.plan.duration);

        // Deadlines are absolute, so the whole stream takes (n - 1) periods and never less, and
        // the stall is absorbed: the setpoints it delayed go out at once, and the stream ends
        // on schedule rather than a stall later (relative deadlines would add the whole stall).
        let published = recorder.log();
        let span = published.last().unwrap().at - published[0].at;
        let nominal = PERIOD * (published.len() as u32 - 1);
        assert!(
            span + Duration::from_micros(200) >= nominal,
            "{span:?} < {nominal:?}"
        );
        assert!(
            span < nominal + STALL,
            "{span:?}: the stall was not absorbed"
        );
        if mode == "one thread" {
            // the stall is seen as lateness (paired, the other thread may publish meanwhile)
            assert!(report.max_lateness >= STALL - PERIOD, "{report:?}");
        }
        println!(
            "{} setpoints, max lateness {:?}, mean {:?}",
            published.len(),
            report.max_lateness,
            report.mean_lateness
        );
    });
}

/// Streams `motion` with `stream`, cancelled when the setpoint at `fraction` of the plan is
/// published; returns the report and the published setpoints.
fn cancelled_at(
    stream: StreamFn,
    motion: &Motion,
    fraction: f64,
) -> (StreamReport, Vec<msgs::JointSetpoint>) {
    let recorder = Recorder::on(
        index_at(motion, fraction),
        OnIndex::Raise(InterruptKind::Cancel),
    );
    let report = recorder.stream(stream, motion);
    (report, recorder.setpoints())
}

#[test]
fn cancel_streams_a_jerk_limited_stop() {
    each_mode(|_, stream| {
        // Long enough to cruise: cancelled at 40 % of the time, the stop ends well before the target
        // (a move too short to cruise is already braking as hard as a stop would).
        let motion = motion(2.5);
        let (report, setpoints) = cancelled_at(stream, &motion, 0.4);
        assert_eq!(report.outcome, Outcome::Cancelled);
        check_sequence(&setpoints);
        assert_eq!(report.setpoints_sent as usize, setpoints.len());
        assert!(report.stop_planning.is_some());

        // The stop ends at rest, short of the target, and never jumps in velocity.
        let last = setpoints.last().unwrap();
        assert!(common::left_at_rest(last));
        let target = &motion.plan.last().position;
        assert!(target[6] - last.left_position.as_ref().unwrap().values[6] > 0.1);
        assert!(last.time_from_start < motion.plan.duration - 0.1);
        let limits = scaled_robot_limits(1.0);
        let dt = PERIOD.as_secs_f64();
        for pair in setpoints.windows(2) {
            let (a, b) = (&pair[0], &pair[1]);
            for i in 0..7 {
                let dv = b.left_velocity.as_ref().unwrap().values[i]
                    - a.left_velocity.as_ref().unwrap().values[i];
                assert!(
                    dv.abs() <= limits.acceleration[i] * dt * 1.0001 + 1e-9,
                    "velocity jump {dv} at {}",
                    b.index
                );
            }
        }
        assert_eq!(
            report.final_position[..7],
            last.left_position.as_ref().unwrap().values[..]
        );
        assert_eq!(report.duration, last.time_from_start);
    });
}

#[test]
fn estop_stops_publishing_at_once() {
    each_mode(|_, stream| {
        let motion = motion(1.0);
        let interrupt = Arc::new(Interrupt::default());
        let (tx, trigger) = raise_when_told(&interrupt, InterruptKind::EStop);
        let recorder = Recorder {
            interrupt,
            ..Recorder::on(index_at(&motion, 0.4), OnIndex::Signal(tx))
        };
        let report = recorder.stream(stream, &motion);
        trigger.join().unwrap();
        assert!(
            matches!(report.outcome, Outcome::EStopped { .. }),
            "{:?}",
            report.outcome
        );
        // At most the setpoint already due when it was raised goes out after it.
        let after = recorder.after_interrupt();
        assert!(after <= 1, "{after} setpoints published after the e-stop");
        let setpoints = recorder.setpoints();
        check_sequence_without_last(&setpoints);
        assert!(
            setpoints.iter().all(|s| !s.last),
            "an e-stopped stream has no final setpoint"
        );
        assert!(setpoints.len() < motion.plan.setpoints.len());
        assert_eq!(
            report.final_position[..7],
            setpoints
                .last()
                .unwrap()
                .left_position
                .as_ref()
                .unwrap()
                .values[..]
        );
    });
}

fn check_sequence_without_last(setpoints: &[msgs::JointSetpoint]) {
    for (k, s) in setpoints.iter().enumerate() {
        assert_eq!(s.index as usize, k);
    }
}

#[test]
fn an_interrupt_raised_before_the_start_is_honoured() {
    each_mode(|_, stream| {
        let motion = motion(0.2);
        let recorder = Recorder::default();
        recorder.interrupt.request(InterruptKind::EStop);
        recorder.interrupt.request(InterruptKind::Cancel); // cannot downgrade the e-stop
        assert_eq!(recorder.interrupt.get(), InterruptKind::EStop);
        let report = recorder.stream(stream, &motion);
        assert!(matches!(report.outcome, Outcome::EStopped { .. }));
        assert_eq!(report.setpoints_sent, 0);
        assert_eq!(report.final_position, motion.start.position);
        assert!(recorder.log().is_empty());
    });
}

#[test]
fn a_shutdown_is_never_cleared() {
    let interrupt = Interrupt::default();
    interrupt.request(InterruptKind::Cancel);
    interrupt.clear();
    assert_eq!(interrupt.get(), InterruptKind::None);
    interrupt.request(InterruptKind::Shutdown);
    interrupt.clear();
    assert_eq!(interrupt.get(), InterruptKind::Shutdown);
}

/// E-stops at several moments of a fast move: from the moment the e-stop is raised, every joint
/// travels no further than a jerk-limited stop at the full limits would take it from the state
/// of the setpoint in force then (streaming stops at once, so at most the setpoint already due
/// goes out).
#[test]
fn estop_during_a_motion_stops_within_the_jerk_limited_distance() {
    use executor_rs::planner::{plan_stop, KinematicState};
    each_mode(|_, stream| {
        let motion = motion(2.0);
        let limits = scaled_robot_limits(1.0);
        for fraction in [0.15, 0.35, 0.5, 0.8] {
            let interrupt = Arc::new(Interrupt::default());
            let (tx, trigger) = raise_when_told(&interrupt, InterruptKind::EStop);
            let recorder = Recorder {
                interrupt,
                ..Recorder::on(index_at(&motion, fraction), OnIndex::Signal(tx))
            };
            let report = recorder.stream(stream, &motion);
            trigger.join().unwrap();
            assert!(matches!(report.outcome, Outcome::EStopped { .. }));
            let published = recorder.log();
            // The setpoint in force when the e-stop was raised: the last one published before it
            // (the start state if none was).
            let before = published.iter().filter(|p| !p.after_interrupt).count();
            let state = if before == 0 {
                motion.start.clone()
            } else {
                let s = &motion.plan.setpoints[before - 1];
                KinematicState {
                    position: s.position.clone(),
                    velocity: s.velocity.clone(),
                    acceleration: s.acceleration.clone(),
                }
            };
            let stop = plan_stop(&state, &limits, PERIOD.as_secs_f64()).unwrap();
            let braking = &stop.last().position;
            for (j, ((end, at), brake)) in report
                .final_position
                .iter()
                .zip(&state.position)
                .zip(braking)
                .enumerate()
            {
                let travel = (end - at).abs();
                let allowed = (brake - at).abs() + 1e-9;
                assert!(
                    travel <= allowed,
                    "e-stop at {fraction}: joint {j} travelled {travel} rad after the e-stop, a jerk-limited stop needs {allowed}"
                );
            }
            assert!(
                published.len() <= before + 1,
                "{} setpoints after the e-stop",
                published.len() - before
            );
        }
    });
}

/// The stop after a cancel is jerk-limited: velocity changes between setpoints stay within the
/// acceleration limit and changes of those changes within the jerk limit (both at the full
/// limits, with the sampling period).
#[test]
fn the_stop_after_a_cancel_keeps_acceleration_and_jerk_limits() {
    each_mode(|_, stream| {
        let motion = motion(2.5);
        let (report, setpoints) = cancelled_at(stream, &motion, 0.3);
        assert_eq!(report.outcome, Outcome::Cancelled);
        let limits = scaled_robot_limits(1.0);
        let dt = PERIOD.as_secs_f64();
        let v = |s: &msgs::JointSetpoint, i: usize| s.left_velocity.as_ref().unwrap().values[i];
        // Velocities from the start at rest, so the first change is checked too.
        let mut previous_dv = [0.0; 7];
        let mut previous_v = [0.0; 7];
        let mut previous_step = 0.0;
        for (k, s) in setpoints.iter().enumerate() {
            let step = if k == 0 {
                s.time_from_start
            } else {
                s.time_from_start - setpoints[k - 1].time_from_start
            };
            for i in 0..7 {
                let dv = v(s, i) - previous_v[i];
                assert!(
                    dv.abs() <= limits.acceleration[i] * step * 1.0001 + 1e-9,
                    "acceleration at {k}"
                );
                // Jerk: the change of the velocity change, scaled to full periods.
                if k > 1 && (step - dt).abs() < 1e-9 && (previous_step - dt).abs() < 1e-9 {
                    assert!(
                        (dv - previous_dv[i]).abs() <= limits.jerk[i] * dt * dt * 1.0001 + 1e-9,
                        "jerk at setpoint {k}, joint {i}: {}",
                        (dv - previous_dv[i]).abs() / (dt * dt)
                    );
                }
                previous_dv[i] = dv;
                previous_v[i] = v(s, i);
            }
            previous_step = step;
        }
        assert!(setpoints
            .last()
            .unwrap()
            .left_velocity
            .as_ref()
            .unwrap()
            .values
            .iter()
            .all(|v| *v == 0.0));
    });
}
