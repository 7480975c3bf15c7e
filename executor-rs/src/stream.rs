//! The real-time setpoint loop: publishes a planned motion one setpoint per control period.
//!
//! [`stream`] runs on a dedicated OS thread, never on the async runtime. It is generic over a
//! [`SetpointSink`], so the node plugs in a Zenoh publisher and tests plug in a recorder.
//!
//! Timing: every setpoint is encoded (and turned into the sink's payload type) **before** the
//! loop starts, so the loop itself only waits and publishes. Setpoint `k` (index `k`, 0-based)
//! is published at the absolute deadline `start + k * period`: the thread sleeps until
//! [`StreamParams::spin_margin`] (default [`SPIN_MARGIN`]) before the deadline, then spins, so
//! sleep overshoot does not accumulate and the jitter stays in the microseconds. `stamp_ns` of each setpoint is its scheduled publication time
//! (Unix nanoseconds).
//!
//! [`stream_paired`] (the node's default) adds a helper thread on a second CPU that publishes a
//! setpoint when it is at the deadline first: on a virtual machine a vCPU is taken away now and
//! then, mostly not both at once. The decisions stay on the calling thread.
//!
//! Gripper commands ([`Motion::gripper`]) are published through the same sink right before the
//! setpoint they precede, so they keep stream order with the setpoints; their `stamp_ns` is that
//! setpoint's. Those not yet published when a cancel or e-stop arrives are dropped.
//!
//! Interrupts ([`Interrupt`]), checked before each publication and while waiting:
//! - **e-stop** (and shutdown): no further setpoint is published; the robot is left at the last
//!   published setpoint.
//! - **cancel**: checked right after a publication, so the next deadline is a whole period away:
//!   Ruckig plans a jerk-limited stop from the setpoint just published (its position, velocity and
//!   acceleration) to zero velocity, the stop's setpoints are encoded, and streaming continues
//!   with them (indices and `time_from_start` continue, `last = true` on the final one). This is
//!   the only planning and allocation on the thread, once per cancel; it takes well under a
//!   period (the time is reported).
//!
//! [`stream_lockstep`] is the pace for a simulator in lockstep, where nothing real moves and
//! waiting on the wall clock only wastes time (or, for a simulator slower than real time, builds
//! a backlog in front of it). There are no deadlines: a setpoint goes out as soon as the
//! simulator has room for it, with flow control from its clock ([`TakenClock`], fed by
//! `ltodo/sim/clock`): setpoint `k` is published once the simulator reports more than
//! `k - window` setpoints of the command taken, so at most [`LockstepParams::window`] are ever
//! on their way. The stream ends only when the simulator has taken every published setpoint, so
//! the `MotionResult` that follows means "done in the simulated world", and no backlog is left
//! for the next motion. When the simulator takes nothing for [`LockstepParams::stall_timeout`]
//! the motion fails with `ERROR_CODE_TIMEOUT` and a message saying so. Cancel and e-stop work as
//! above, checked while waiting for room too; after an e-stop nothing more is published, but the
//! simulator still takes the (at most `window`) setpoints already on their way. Indices, times and
//! gripper commands are exactly those of the real-time pace; `stamp_ns` is the nominal schedule
//! (`start + index * period`), not a publication time.

use std::ops::Range;
use std::sync::atomic::{AtomicBool, AtomicU8, Ordering};
use std::sync::{Condvar, Mutex, MutexGuard};
use std::thread::Thread;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use prost::Message;

use crate::limits::ARM_DOFS;
use crate::msgs;
use crate::msgs::ErrorCode;
use crate::planner::{self, KinematicLimits, KinematicState, Plan, Setpoint};
use crate::supervisor::{Motion, Outcome};

/// Default of [`StreamParams::spin_margin`]: the loop sleeps until this long before a deadline,
/// then spins. Large enough to absorb the usual Linux sleep overshoot (tens to a few hundred
/// microseconds), small enough to cost under a tenth of a core at 4 ms. On a virtual machine a
/// halted vCPU can wait for the host for up to a millisecond; raise it there
/// (`--spin-margin-us 1000` costs a quarter of one core, which a simulator on the same 2 cores
/// then lacks).
pub const SPIN_MARGIN: Duration = Duration::from_micros(300);

/// Longest single sleep while waiting, so an e-stop is noticed within about a millisecond even
/// between setpoints of a slow control period.
pub const MAX_SLEEP: Duration = Duration::from_millis(1);

/// Where setpoints go. `prepare` runs before the loop (may allocate), `publish` inside it.
pub trait SetpointSink {
    /// What is handed to `publish`, e.g. Zenoh `ZBytes`.
    type Payload;
    /// Turns encoded bytes into a payload; called before the loop.
    fn prepare(&self, bytes: Vec<u8>) -> Self::Payload;
    /// Publishes one setpoint; called once per control period.
    fn publish(&self, payload: Self::Payload);
    /// Publishes a gripper command, just before the setpoint it precedes (inside the loop, so it
    /// must not block; `GripperCommand` holds no heap data, so passing it allocates nothing).
    /// The default drops it, for sinks that only care about setpoints.
    fn publish_gripper(&self, command: msgs::GripperCommand) {
        let _ = command;
    }
}

/// What interrupts a stream, in increasing severity.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
#[repr(u8)]
pub enum InterruptKind {
    /// Nothing.
    None = 0,
    /// Jerk-limited stop.
    Cancel = 1,
    /// Stop publishing at once.
    EStop = 2,
    /// Stop publishing at once: the executor is shutting down.
    Shutdown = 3,
}

/// A lock-free interrupt flag shared by the command thread and the streaming thread. Requests
/// only raise the severity, so a cancel cannot downgrade an e-stop.
#[derive(Debug, Default)]
pub struct Interrupt(AtomicU8);

impl Interrupt {
    /// Raises the interrupt to at least `kind`.
    pub fn request(&self, kind: InterruptKind) {
        self.0.fetch_max(kind as u8, Ordering::SeqCst);
    }

    /// Current interrupt.
    pub fn get(&self) -> InterruptKind {
        match self.0.load(Ordering::SeqCst) {
            0 => InterruptKind::None,
            1 => InterruptKind::Cancel,
            2 => InterruptKind::EStop,
            _ => InterruptKind::Shutdown,
        }
    }

    /// Clears a cancel or e-stop (done before a new motion starts, never during one). A shutdown
    /// is never cleared, so a motion accepted while the executor stops cannot delay the exit.
    pub fn clear(&self) {
        let _ = self
            .0
            .fetch_update(Ordering::SeqCst, Ordering::SeqCst, |v| {
                (v < InterruptKind::Shutdown as u8).then_some(0)
            });
    }

    fn hard(&self) -> bool {
        self.get() >= InterruptKind::EStop
    }
}

/// How a stream went.
#[derive(Debug, Clone, PartialEq)]
pub struct StreamReport {
    /// The streamed command.
    pub command_id: u64,
    /// Why it ended.
    pub outcome: Outcome,
    /// Setpoints published, including those of a stop.
    pub setpoints_sent: u32,
    /// `time_from_start` of the last published setpoint, seconds (0 when none was published).
    pub duration: f64,
    /// Position the robot was last commanded to, 14 joints (the start when nothing was sent).
    pub final_position: Vec<f64>,
    /// Largest delay of a publication after its deadline.
    pub max_lateness: Duration,
    /// Mean delay of a publication after its deadline.
    pub mean_lateness: Duration,
    /// Time spent planning and encoding the stop after a cancel.
    pub stop_planning: Option<Duration>,
    /// Gripper events of the motion that were published (the first `grippers_sent` of
    /// [`Motion::gripper`]).
    pub grippers_sent: usize,
    /// Setpoints the helper thread published because it was at their deadline first
    /// ([`stream_paired`]; 0 for [`stream`]).
    pub helper_published: u32,
    /// Time spent waiting for the simulator to take setpoints ([`stream_lockstep`]; zero for the
    /// real-time pace): how much of the motion's wall time the simulator set.
    pub lockstep_wait: Duration,
}

/// Flow control of [`stream_lockstep`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct LockstepParams {
    /// Most setpoints published ahead of what the simulator reports taken. Enough to cover the
    /// round trip of a setpoint and its clock report (so the simulator never waits for the
    /// executor), small enough that an e-stop leaves little on its way.
    pub window: u32,
    /// How long the simulator may take no setpoint before the motion fails.
    pub stall_timeout: Duration,
}

/// Default of [`LockstepParams::window`]: 16 setpoints, 64 ms of motion at 4 ms. The simulator
/// takes one in a few milliseconds and the round trip through the router is well under one,
/// so a handful would do; 16 leaves room for a Python thread that is descheduled now and then.
pub const DEFAULT_LOCKSTEP_WINDOW: u32 = 16;

/// Default of [`LockstepParams::stall_timeout`]: generous, because the simulator's world lock is
/// also taken by captures and ground-truth queries, which can hold it for a good fraction of a
/// second; a simulator that is gone (or was never started) takes nothing at all, which this
/// still reports within seconds. (A simulator running on the wall clock does take setpoints, as
/// fast as they come, which is why the launcher pairs lockstep pace only with a lockstep one.)
pub const DEFAULT_STALL_TIMEOUT: Duration = Duration::from_secs(10);

impl Default for LockstepParams {
    fn default() -> Self {
        Self {
            window: DEFAULT_LOCKSTEP_WINDOW,
            stall_timeout: DEFAULT_STALL_TIMEOUT,
        }
    }
}

/// What the simulator reports it has taken, for [`stream_lockstep`]: the node feeds it from
/// `ltodo/sim/clock`, tests from a fake simulator.
pub trait TakenClock: Sync {
    /// The latest report: the command of the last setpoint taken (`SimClock.last_command_id`)
    /// and how many setpoints of that command were taken (`SimClock.setpoints_taken`).
    fn report(&self) -> (u64, u32);
    /// Waits at most `timeout` for a report other than `seen` and returns the latest (which is
    /// `seen` on a timeout). Comparing with what the caller saw, rather than waiting for the
    /// next notification, means a report that lands between two calls is never slept through.
    fn wait_change(&self, seen: (u64, u32), timeout: Duration) -> (u64, u32);
}

/// The latest `SimClock` report behind a lock, with a condition variable so the streaming thread
/// wakes as soon as a report arrives (rather than polling, which would add up to a poll period
/// per window of setpoints). Writers are the clock subscriber's callback; the lock is held only
/// to copy two integers.
#[derive(Debug, Default)]
pub struct SimClockReport {
    latest: Mutex<(u64, u32)>,
    changed: Condvar,
}

impl SimClockReport {
    /// Records a report and wakes the streaming thread.
    pub fn update(&self, last_command_id: u64, setpoints_taken: u32) {
        *self.latest.lock().unwrap_or_else(|p| p.into_inner()) = (last_command_id, setpoints_taken);
        self.changed.notify_all();
    }
}

impl TakenClock for SimClockReport {
    fn report(&self) -> (u64, u32) {
        *self.latest.lock().unwrap_or_else(|p| p.into_inner())
    }

    fn wait_change(&self, seen: (u64, u32), timeout: Duration) -> (u64, u32) {
        let guard = self.latest.lock().unwrap_or_else(|p| p.into_inner());
        let (guard, _) = self
            .changed
            .wait_timeout_while(guard, timeout, |latest| *latest == seen)
            .unwrap_or_else(|p| p.into_inner());
        *guard
    }
}

/// Timing and identity parameters of one stream.
#[derive(Debug, Clone)]
pub struct StreamParams {
    /// Control period.
    pub period: Duration,
    /// Limits for a cancel's stop (normally the full robot limits: stop as fast as allowed).
    pub stop_limits: KinematicLimits,
    /// How long before each deadline the loop stops sleeping and spins (see [`SPIN_MARGIN`]).
    pub spin_margin: Duration,
}

fn unix_ns(time: SystemTime) -> u64 {
    time.duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64)
}

fn split(values: &[f64]) -> (msgs::JointVector, msgs::JointVector) {
    let (left, right) = values.split_at(ARM_DOFS.min(values.len()));
    (
        msgs::JointVector {
            values: left.to_vec(),
        },
        msgs::JointVector {
            values: right.to_vec(),
        },
    )
}

/// The `JointSetpoint` message for a 14-joint setpoint.
pub fn joint_setpoint(
    command_id: u64,
    index: u32,
    time_from_start: f64,
    setpoint: &Setpoint,
    stamp_ns: u64,
    last: bool,
) -> msgs::JointSetpoint {
    let (left_position, right_position) = split(&setpoint.position);
    let (left_velocity, right_velocity) = split(&setpoint.velocity);
    msgs::JointSetpoint {
        command_id,
        index,
        time_from_start,
        left_position: Some(left_position),
        right_position: Some(right_position),
        left_velocity: Some(left_velocity),
        right_velocity: Some(right_velocity),
        stamp_ns,
        last,
        grippers: Vec::new(),
    }
}

/// Where a segment sits in the stream: its first index and the time its setpoints are offset by.
#[derive(Debug, Clone, Copy)]
struct SegmentTiming {
    first_index: u32,
    /// Added to each setpoint's `t`, seconds (0 for the motion, the cancel time for a stop).
    time_offset: f64,
    /// Smallest `t` a setpoint is given, seconds: a stop shorter than one period still lands one
    /// period after the setpoint it follows.
    min_t: f64,
}

impl SegmentTiming {
    fn time(&self, setpoint: &Setpoint) -> f64 {
        self.time_offset + setpoint.t.max(self.min_t)
    }
}

/// Encodes a segment: setpoint `j` gets index `first_index + j`, time `timing.time(..)` and
/// stamp `stamp0 + index * period`; the segment's last setpoint is the stream's last.
///
/// `grippers` are the segment's gripper events: each rides on the setpoint it precedes (events
/// after the last setpoint ride on the last one), because Zenoh does not keep order across keys.
fn encode_segment<S: SetpointSink>(
    sink: &S,
    command_id: u64,
    plan: &Plan,
    timing: SegmentTiming,
    stamp0_ns: u64,
    period: Duration,
    grippers: &[crate::primitives::GripperEvent],
) -> Vec<S::Payload> {
    let n = plan.setpoints.len();
    plan.setpoints
        .iter()
        .enumerate()
        .map(|(j, s)| {
            let index = timing.first_index + j as u32;
            let stamp_ns = stamp0_ns + u64::from(index) * period.as_nanos() as u64;
            let mut message =
                joint_setpoint(command_id, index, timing.time(s), s, stamp_ns, j + 1 == n);
            message.grippers = grippers
                .iter()
                .filter(|e| e.before_setpoint == j || (j + 1 == n && e.before_setpoint > j))
                .map(|e| gripper_message(command_id, e, stamp_ns))
                .collect();
            sink.prepare(message.encode_to_vec())
        })
        .collect()
}

/// The `GripperCommand` message of one gripper event.
pub fn gripper_message(
    command_id: u64,
    event: &crate::primitives::GripperEvent,
    stamp_ns: u64,
) -> msgs::GripperCommand {
    msgs::GripperCommand {
        command_id,
        arm: match event.side {
            crate::kinematics::Side::Left => msgs::Arm::Left as i32,
            crate::kinematics::Side::Right => msgs::Arm::Right as i32,
        },
        action: event.action as i32,
        stamp_ns,
    }
}

/// Waits until `deadline`; returns how late it woke, or `None` on an e-stop or shutdown.
fn wait_until(deadline: Instant, margin: Duration, interrupt: &Interrupt) -> Option<Duration> {
    loop {
        if interrupt.hard() {
            return None;
        }
        let now = Instant::now();
        if now >= deadline {
            return Some(now - deadline);
        }
        let remaining = deadline - now;
        if remaining > margin {
            std::thread::sleep((remaining - margin).min(MAX_SLEEP));
        } else {
            std::hint::spin_loop();
        }
    }
}

/// Rough upper bound of the time to encode `n` setpoints, used to schedule the first deadline
/// far enough ahead that encoding finishes first (prost encodes a setpoint in well under 1 us).
fn encode_budget(n: usize) -> Duration {
    Duration::from_millis(1) + Duration::from_micros(2 * n as u64)
}

fn hard_outcome(interrupt: &Interrupt) -> Outcome {
    match interrupt.get() {
        InterruptKind::Shutdown => Outcome::Aborted {
            code: ErrorCode::Cancelled,
            message: "the executor shut down while streaming; stopped without a stop trajectory"
                .into(),
        },
        _ => Outcome::EStopped {
            reason: String::new(),
        },
    }
}

/// Which setpoint was published last: in the motion or in the stop, and where in it.
#[derive(Debug, Clone, Copy)]
struct Sent {
    in_stop: bool,
    position: usize,
    time: f64,
}

/// Streams `motion` to `sink` (see the module docs), returning how it went. Blocks for the
/// duration of the motion. An e-stop outcome carries an empty reason; the caller knows it.
pub fn stream<S: SetpointSink>(
    motion: &Motion,
    sink: &S,
    interrupt: &Interrupt,
    params: &StreamParams,
) -> StreamReport {
    run(motion, sink, interrupt, params, Pacer::Alone)
}

/// Streams `motion` as fast as the simulator takes it (see the module docs): flow control from
/// `clock`, no deadlines, no spinning, and it returns only once the simulator has taken every
/// published setpoint (or on an e-stop, a shutdown or a stall). A cancel plans the same stop as
/// [`stream`]. Blocks for the duration of the motion.
pub fn stream_lockstep<S: SetpointSink>(
    motion: &Motion,
    sink: &S,
    interrupt: &Interrupt,
    params: &StreamParams,
    clock: &dyn TakenClock,
    lockstep: &LockstepParams,
) -> StreamReport {
    let flow = Flow {
        clock,
        params: *lockstep,
        command_id: motion.command_id,
        taken: 0,
        progress_at: Instant::now(),
        waited: Duration::ZERO,
    };
    run(motion, sink, interrupt, params, Pacer::Lockstep(flow))
}

/// How [`run`] decides when a setpoint goes out.
enum Pacer<'a, P> {
    /// At its deadline, by the calling thread ([`stream`]).
    Alone,
    /// At its deadline, by the calling thread or the helper ([`stream_paired`]).
    Paired(&'a Shared<P>, &'a Thread),
    /// When the simulator has room for it ([`stream_lockstep`]).
    Lockstep(Flow<'a>),
}

/// The lockstep pace's view of the simulator: what it has taken and since when nothing.
struct Flow<'a> {
    clock: &'a dyn TakenClock,
    params: LockstepParams,
    command_id: u64,
    /// Most setpoints of this command the simulator has reported taken.
    taken: u32,
    /// When `taken` last grew (the stream's start before the first report).
    progress_at: Instant,
    /// Total time spent waiting for the simulator.
    waited: Duration,
}

/// How a wait for the simulator ended.
enum Room {
    /// It has taken enough.
    Ready,
    /// An e-stop or a shutdown came first.
    Interrupted,
    /// It took nothing for the stall timeout.
    Stalled,
}

impl Flow<'_> {
    /// Takes in a report: only this command's counts count, and only growth is progress (a
    /// report of another command is the previous motion's tail, or someone else's).
    fn note(&mut self, (command_id, taken): (u64, u32)) {
        if command_id == self.command_id && taken > self.taken {
            self.taken = taken;
            self.progress_at = Instant::now();
        }
    }

    /// Waits until the simulator has taken at least `need` setpoints of the command.
    fn wait_taken(&mut self, need: u32, interrupt: &Interrupt) -> Room {
        let began = Instant::now();
        let mut seen = self.clock.report();
        self.note(seen);
        let room = loop {
            if interrupt.hard() {
                break Room::Interrupted;
            }
            if self.taken >= need {
                break Room::Ready;
            }
            let quiet = self.progress_at.elapsed();
            if quiet >= self.params.stall_timeout {
                break Room::Stalled;
            }
            // Short waits, so an e-stop is seen within about a millisecond here too.
            seen = self
                .clock
                .wait_change(seen, MAX_SLEEP.min(self.params.stall_timeout - quiet));
            self.note(seen);
        };
        self.waited += began.elapsed();
        room
    }

    fn stalled(&self, published: u32) -> Outcome {
        Outcome::Aborted {
            code: ErrorCode::Timeout,
            message: format!(
                "lockstep: the simulator took no setpoint of command {} for {:.1} s (taken {} of \
                 {published} published); is a simulator in lockstep mode on the bus?",
                self.command_id,
                self.params.stall_timeout.as_secs_f64(),
                self.taken,
            ),
        }
    }
}

/// [`stream`] with a helper thread on another CPU that publishes a setpoint when it reaches the
/// deadline first.
///
/// On a virtual machine each vCPU is taken away now and then (for hundreds of microseconds to
/// milliseconds, see `executor-rs bench`'s machine check), mostly not both at once, and no
/// priority inside the guest helps. So the calling thread stages each setpoint (with the gripper
/// commands before it) in a one-item slot, then both threads wait for its deadline; whichever
/// is first takes it from the slot and hands it to the sink while holding the slot's lock, so
/// order is kept and nothing goes out twice. Only the calling thread decides: the next setpoint
/// is staged after it has accounted for the last one, and a cancel's stop is planned there, as
/// in [`stream`]. Both threads check for an e-stop before publishing. Falls back to [`stream`]
/// on a machine with one CPU.
pub fn stream_paired<S>(
    motion: &Motion,
    sink: &S,
    interrupt: &Interrupt,
    params: &StreamParams,
) -> StreamReport
where
    S: SetpointSink + Sync,
    S::Payload: Send,
{
    let cpus = crate::rt::online_cpus();
    let Some(here) = crate::rt::current_cpu().filter(|_| cpus >= 2) else {
        return stream(motion, sink, interrupt, params);
    };
    // Pinned apart for this stream, so the kernel never puts both on the CPU that is stalled.
    let _pinned = crate::rt::pin_for_now(here);
    let shared = Shared {
        slot: Mutex::new(Slot {
            staged: None,
            helper_lateness: Duration::ZERO,
            by_helper: 0,
        }),
        done: AtomicBool::new(false),
    };
    let out = Out {
        sink,
        events: &motion.gripper,
        command_id: motion.command_id,
    };
    std::thread::scope(|scope| {
        let helper = std::thread::Builder::new()
            .name("stream-helper".into())
            .spawn_scoped(scope, || {
                let _ = crate::rt::setup_current_thread(false, crate::rt::FIFO_PRIORITY);
                crate::rt::pin_current_thread((here + 1) % cpus);
                helper_loop(&out, &shared, params.spin_margin, interrupt);
            });
        let Ok(helper) = helper else {
            tracing::warn!("cannot start the stream's helper thread; streaming alone");
            return stream(motion, sink, interrupt, params);
        };
        let mut report = run(
            motion,
            sink,
            interrupt,
            params,
            Pacer::Paired(&shared, helper.thread()),
        );
        shared.done.store(true, Ordering::Release);
        helper.thread().unpark();
        let _ = helper.join();
        report.helper_published = lock(&shared.slot).by_helper;
        report
    })
}

/// One setpoint ready to go out at its deadline, with the motion's gripper events before it.
struct Staged<P> {
    index: u32,
    deadline: Instant,
    events: Range<usize>,
    stamp_ns: u64,
    payload: P,
}

/// Hands staged setpoints to the sink.
struct Out<'a, S> {
    sink: &'a S,
    events: &'a [crate::primitives::GripperEvent],
    command_id: u64,
}

impl<S: SetpointSink> Out<'_, S> {
    fn publish(&self, item: Staged<S::Payload>) {
        for event in &self.events[item.events] {
            self.sink
                .publish_gripper(gripper_message(self.command_id, event, item.stamp_ns));
        }
        self.sink.publish(item.payload);
    }
}

/// What the streaming thread and its helper share ([`stream_paired`]).
struct Shared<P> {
    slot: Mutex<Slot<P>>,
    done: AtomicBool,
}

struct Slot<P> {
    staged: Option<Staged<P>>,
    /// How late the helper published the setpoint it took last.
    helper_lateness: Duration,
    by_helper: u32,
}

fn lock<P>(slot: &Mutex<Slot<P>>) -> MutexGuard<'_, Slot<P>> {
    slot.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
}

/// The streaming thread's side of [`stream_paired`]: stage, wait, publish unless the helper did.
/// Returns how late the setpoint went out, or `None` when an e-stop came first.
fn publish_paired<S: SetpointSink>(
    out: &Out<'_, S>,
    shared: &Shared<S::Payload>,
    helper: &Thread,
    item: Staged<S::Payload>,
    params: &StreamParams,
    interrupt: &Interrupt,
) -> Option<Duration> {
    let deadline = item.deadline;
    lock(&shared.slot).staged = Some(item);
    helper.unpark();
    let woke = wait_until(deadline, params.spin_margin, interrupt);
    let mut slot = lock(&shared.slot);
    match (woke, slot.staged.take()) {
        (Some(late), Some(item)) => {
            out.publish(item);
            Some(late)
        }
        (None, Some(_)) => None,
        // The helper published it (an e-stop since is seen before the next one).
        (_, None) => Some(slot.helper_lateness),
    }
}

/// The helper's side of [`stream_paired`]: wait for each staged setpoint's deadline and publish
/// it if the streaming thread has not.
fn helper_loop<S: SetpointSink>(
    out: &Out<'_, S>,
    shared: &Shared<S::Payload>,
    margin: Duration,
    interrupt: &Interrupt,
) {
    let mut last = None;
    while !shared.done.load(Ordering::Acquire) {
        let peek = lock(&shared.slot)
            .staged
            .as_ref()
            .map(|s| (s.index, s.deadline));
        match peek {
            Some((index, deadline)) if last != Some(index) => {
                last = Some(index);
                let Some(late) = wait_until(deadline, margin, interrupt) else {
                    continue;
                };
                let mut slot = lock(&shared.slot);
                if slot.staged.as_ref().is_some_and(|s| s.index == index) {
                    if let Some(item) = slot.staged.take() {
                        out.publish(item);
                        slot.helper_lateness = late;
                        slot.by_helper += 1;
                    }
                }
            }
            _ => std::thread::park_timeout(MAX_SLEEP),
        }
    }
}

fn run<S: SetpointSink>(
    motion: &Motion,
    sink: &S,
    interrupt: &Interrupt,
    params: &StreamParams,
    mut pacer: Pacer<'_, S::Payload>,
) -> StreamReport {
    let out = Out {
        sink,
        events: &motion.gripper,
        command_id: motion.command_id,
    };
    let period = params.period;
    let dt = period.as_secs_f64();
    let id = motion.command_id;

    // Schedule: the first setpoint is due once encoding is surely done.
    let lead = encode_budget(motion.plan.setpoints.len());
    let stamp0_ns = unix_ns(SystemTime::now() + lead);
    let mut start = Instant::now() + lead;
    let main_timing = SegmentTiming {
        first_index: 0,
        time_offset: 0.0,
        min_t: 0.0,
    };
    let main = encode_segment(
        sink,
        id,
        &motion.plan,
        main_timing,
        stamp0_ns,
        period,
        &motion.gripper,
    );
    let now = Instant::now();
    if matches!(pacer, Pacer::Lockstep(_)) {
        // No deadlines in lockstep; `start` only anchors the nominal stamps.
        start = now;
    } else if now > start {
        tracing::warn!(
            command_id = id,
            overrun_us = (now - start).as_micros() as u64,
            "encoding overran its budget; the stream starts late"
        );
        start = now;
    }

    let mut payloads = main.into_iter();
    let mut stop_plan: Option<Plan> = None;
    let mut timing = main_timing;
    let mut index: u32 = 0; // global index of the next setpoint
    let mut sent: Option<Sent> = None;
    let mut max_lateness = Duration::ZERO;
    let mut total_lateness = Duration::ZERO;
    let mut stop_planning = None;
    let mut next_event = 0usize;
    let gripper_command = |event: &crate::primitives::GripperEvent, index: u32| {
        gripper_message(
            id,
            event,
            stamp0_ns + u64::from(index) * period.as_nanos() as u64,
        )
    };

    // The loop only waits, publishes and does arithmetic; a cancel's stop is the exception.
    let mut outcome = loop {
        let Some(payload) = payloads.next() else {
            break if stop_plan.is_some() {
                Outcome::Cancelled
            } else {
                Outcome::Succeeded
            };
        };
        let deadline = start + period * index;
        let mut events_end = next_event;
        if stop_plan.is_none() {
            while motion
                .gripper
                .get(events_end)
                .is_some_and(|e| e.before_setpoint <= index as usize)
            {
                events_end += 1;
            }
        }
        let item = Staged {
            index,
            deadline,
            events: next_event..events_end,
            stamp_ns: stamp0_ns + u64::from(index) * period.as_nanos() as u64,
            payload,
        };
        let published = match &mut pacer {
            Pacer::Alone => {
                wait_until(deadline, params.spin_margin, interrupt).inspect(|_| out.publish(item))
            }
            Pacer::Paired(shared, thread) => {
                publish_paired(&out, shared, thread, item, params, interrupt)
            }
            // Setpoint `index` may go once more than `index - window` are taken.
            Pacer::Lockstep(flow) => {
                match flow.wait_taken((index + 1).saturating_sub(flow.params.window), interrupt) {
                    Room::Ready => {
                        out.publish(item);
                        Some(Duration::ZERO)
                    }
                    Room::Interrupted => None,
                    Room::Stalled => break flow.stalled(index),
                }
            }
        };
        let Some(lateness) = published else {
            break hard_outcome(interrupt);
        };
        next_event = events_end;
        max_lateness = max_lateness.max(lateness);
        total_lateness += lateness;

        let in_stop = stop_plan.is_some();
        let segment = stop_plan.as_ref().unwrap_or(&motion.plan);
        let position = (index - timing.first_index) as usize;
        let time = timing.time(&segment.setpoints[position]);
        let remaining = segment.setpoints.len() - position - 1;
        sent = Some(Sent {
            in_stop,
            position,
            time,
        });
        index += 1;

        if !in_stop && remaining > 0 && interrupt.get() == InterruptKind::Cancel {
            let began = Instant::now();
            let s = &motion.plan.setpoints[position];
            let state = KinematicState {
                position: s.position.clone(),
                velocity: s.velocity.clone(),
                acceleration: s.acceleration.clone(),
            };
            match planner::plan_stop(&state, &params.stop_limits, dt) {
                Ok(plan) => {
                    timing = SegmentTiming {
                        first_index: index,
                        time_offset: time,
                        min_t: dt,
                    };
                    payloads =
                        encode_segment(sink, id, &plan, timing, stamp0_ns, period, &[]).into_iter();
                    stop_plan = Some(plan);
                    stop_planning = Some(began.elapsed());
                }
                Err(err) => {
                    break Outcome::Aborted {
                        code: ErrorCode::PlanningFailed,
                        message: format!(
                            "cancel: the stop could not be planned ({err}); streaming stopped at once"
                        ),
                    };
                }
            }
        }
    };

    if outcome == Outcome::Succeeded {
        for event in &motion.gripper[next_event.min(motion.gripper.len())..] {
            sink.publish_gripper(gripper_command(event, index));
        }
        next_event = motion.gripper.len();
    }

    // Lockstep: done when the simulator has taken everything (so the result means done there).
    let mut lockstep_wait = Duration::ZERO;
    if let Pacer::Lockstep(flow) = &mut pacer {
        if matches!(outcome, Outcome::Succeeded | Outcome::Cancelled) {
            match flow.wait_taken(index, interrupt) {
                Room::Ready => {}
                Room::Interrupted => outcome = hard_outcome(interrupt),
                Room::Stalled => outcome = flow.stalled(index),
            }
        }
        lockstep_wait = flow.waited;
    }

    let (duration, final_position) = match sent {
        None => (0.0, motion.start.position.clone()),
        Some(sent) => {
            let segment = if sent.in_stop {
                stop_plan.as_ref().expect("a stop was streamed")
            } else {
                &motion.plan
            };
            (sent.time, segment.setpoints[sent.position].position.clone())
        }
    };
    StreamReport {
        command_id: id,
        outcome,
        setpoints_sent: index,
        duration,
        final_position,
        max_lateness,
        mean_lateness: if index > 0 {
            total_lateness / index
        } else {
            Duration::ZERO
        },
        stop_planning,
        grippers_sent: next_event.min(motion.gripper.len()),
        helper_published: 0,
        lockstep_wait,
    }
}
