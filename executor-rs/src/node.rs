//! The executor node: Zenoh session, declarations, the command thread and the streaming thread.
//!
//! Everything that decides lives in [`Supervisor`](crate::supervisor::Supervisor) and
//! [`stream`](crate::stream); this module only connects them to Zenoh.
//!
//! Bus conventions (every key is checked against the registry before anything is declared):
//!
//! | key | kind | payload |
//! |---|---|---|
//! | `ltodo/executor/command` | queryable | `MotionCommand` -> `CommandAck` |
//! | `ltodo/executor/setpoint` | publisher | `JointSetpoint`, one per control period |
//! | `ltodo/executor/result` | publisher | `MotionResult`, once per accepted motion |
//! | `ltodo/executor/state` | publisher | `RobotState`, at start and after each motion |
//! | `ltodo/executor/gripper` | publisher | `GripperCommand`, in stream order with the setpoints |
//! | `ltodo/status/executor/<instance>` | queryable | `StatusRequest` -> `ServiceStatus` |
//! | `ltodo/alive/executor/<instance>` | liveliness token | - |
//! | `ltodo/tap/executor/<instance>` | publisher (unless `--tap false`) | `QueryExchange`: each answered command with its ack, after the ack left |
//! | `ltodo/stream/executor/<instance>` | publisher (unless `--tap false`) | `MessageBatch`: the setpoints, batched every 50 ms while anybody subscribes ([`crate::batch`]) |
//! | `ltodo/sim/clock` | subscriber, lockstep pace only | `SimClock`: what the simulator has taken |
//! | `ltodo/sim/robot_state` | subscriber | `RobotState`: the robot's measured state (simulator or robot driver); the start waits a bounded time for it ([`crate::measured`]) |
//!
//! Every payload is protobuf bytes with the Zenoh encoding `application/protobuf` and the full
//! message name as schema (e.g. `application/protobuf;ltodo_msgs.CommandAck`). Replies are sent on
//! the queryable's own key. Setpoints are published express (no batching) at priority
//! `RealTime`. Every publisher uses congestion control `Block`, so nothing is dropped on the way
//! to a subscriber that keeps up; the real-time thread never calls Zenoh itself: it hands each
//! pre-encoded setpoint to the publisher thread through a bounded, pre-allocated queue
//! (`try_send`, never blocking). Only if the network falls a whole queue behind
//! ([`HANDOFF_CAPACITY`] setpoints) are setpoints dropped, counted and reported.
//!
//! Threads: Zenoh runs its own runtime; the command thread takes queries from a FIFO channel,
//! decides, replies and hands accepted motions to the streaming thread (a plain `std::thread`,
//! no async runtime) over a channel; cancel and e-stop reach it through a lock-free
//! [`Interrupt`]. The streaming thread hands setpoints, then the result and the robot state, in
//! that order, to the publisher thread, which owns the Zenoh publishers. With `--paired-loop`
//! (the default) each motion is streamed by [`stream::stream_paired`]: a helper thread on
//! another CPU hands a setpoint over when it is at the deadline first. The status queryable
//! answers from a Zenoh callback (it only encodes). At its start the streaming thread applies the
//! best-effort real-time setup of [`crate::rt`] (memory locked, `SCHED_FIFO`, stack pre-faulted);
//! what it achieved is logged and reported in the status details (`realtime`). The command thread,
//! which plans, runs at a lower `SCHED_FIFO` priority when permitted, so planning stays a few
//! milliseconds on a loaded machine and never delays a setpoint.
//!
//! Start and restart: before the command queryable and the liveliness token are declared, the
//! node waits up to `--initial-state-wait-ms` for a measured robot state at rest (the same
//! position for [`measured::SETTLE_WINDOW`]) and starts its commanded state there (an executor restarted while the arms are mid-primitive plans from where they are);
//! with no robot answering it starts at home and logs a warning. Each command is then decided
//! against the latest measured position: a motion whose first setpoint would jump from it is
//! rejected `STATE_MISMATCH` ([`Supervisor::handle_measured`]). The status details say where the
//! start came from (`start_state`: `measured` or `home`) and how old the last measured state is.
//!
//! With `--pace lockstep` each motion is streamed by [`stream::stream_lockstep`] instead: the
//! node subscribes to `ltodo/sim/clock`, a Zenoh callback copies each clock's
//! `last_command_id` and `setpoints_taken` into a [`SimClockReport`], and the streaming thread
//! publishes as far ahead of that as the window allows. The result of a motion then follows the
//! simulator's taking of its last setpoint. The status details say which pace runs (`pace`).

use std::sync::atomic::{AtomicBool, AtomicU32, AtomicU64, Ordering};
use std::sync::mpsc::{self, Receiver, Sender, SyncSender};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use anyhow::{anyhow, Context as _};
use prost::{Message, Name};
use zenoh::bytes::{Encoding, ZBytes};
use zenoh::pubsub::Publisher;
use zenoh::qos::{CongestionControl, Priority};
use zenoh::query::Query;
use zenoh::{Session, Wait};

use crate::batch::{BatchSink, StreamBatcher};
use crate::config::{NodeConfig, Pace};
use crate::limits::{robot_home, scaled_robot_limits};
use crate::measured::{self, MeasuredStore};
use crate::msgs;
use crate::registry::{self, LoadedRegistry};
use crate::stream::{
    self, Interrupt, InterruptKind, LockstepParams, SetpointSink, SimClockReport, StreamParams,
};
use crate::supervisor::{Decision, Motion, Outcome, RobotModel, Supervisor};
use crate::validate::CAPABILITIES;

/// How often the command thread checks for shutdown while no query arrives.
const COMMAND_POLL: Duration = Duration::from_millis(50);

/// The `application/protobuf` encoding with the full name of `M` as schema.
pub fn protobuf_encoding<M: Name>() -> Encoding {
    Encoding::APPLICATION_PROTOBUF.with_schema(M::full_name())
}

/// The Zenoh configuration: client mode, the configured endpoints, no multicast scouting.
pub fn zenoh_config(config: &NodeConfig) -> anyhow::Result<zenoh::Config> {
    let mut zc = zenoh::Config::default();
    let set = |zc: &mut zenoh::Config, key: &str, value: String| {
        zc.insert_json5(key, &value)
            .map_err(|e| anyhow!("zenoh config {key} = {value}: {e}"))
    };
    set(&mut zc, "mode", "\"client\"".into())?;
    set(
        &mut zc,
        "connect/endpoints",
        serde_json::to_string(&config.connect)?,
    )?;
    set(&mut zc, "scouting/multicast/enabled", "false".into())?;
    // Credentials for a router that authenticates (`ltodo router --users FILE`), as the Python
    // services take them (services/runtime/bus.py): both or neither.
    let user = std::env::var("LTODO_ZENOH_USER").unwrap_or_default();
    let password = std::env::var("LTODO_ZENOH_PASSWORD").unwrap_or_default();
    if user.is_empty() != password.is_empty() {
        anyhow::bail!("set both LTODO_ZENOH_USER and LTODO_ZENOH_PASSWORD, or neither");
    }
    if !user.is_empty() {
        set(
            &mut zc,
            "transport/auth/usrpwd/user",
            serde_json::to_string(&user)?,
        )?;
        set(
            &mut zc,
            "transport/auth/usrpwd/password",
            serde_json::to_string(&password)?,
        )?;
    }
    Ok(zc)
}

/// Asks the status queryable of the executor `config.instance` (through `config.connect`, with the
/// same credentials as `run`) and returns its answer when it says READY, else why not: what a
/// container healthcheck needs, in an image that has no shell or Python to run `ltodo health`.
pub fn health(config: &NodeConfig, timeout: Duration) -> anyhow::Result<msgs::ServiceStatus> {
    let key = registry::resolve_key(registry::KEY_STATUS, "executor", &config.instance);
    let session: Session = zenoh::open(zenoh_config(config)?)
        .wait()
        .map_err(|e| anyhow!("cannot reach {:?}: {e}", config.connect))?;
    let replies = session
        .get(key.as_str())
        .timeout(timeout)
        .wait()
        .map_err(|e| anyhow!("query {key}: {e}"));
    let mut answer = Err(anyhow!("no reply on {key} within {timeout:?}"));
    if let Ok(replies) = replies {
        while let Ok(reply) = replies.recv() {
            answer = match reply.result() {
                Ok(sample) => msgs::ServiceStatus::decode(sample.payload().to_bytes().as_ref())
                    .map_err(|e| anyhow!("{key}: undecodable status: {e}")),
                Err(e) => Err(anyhow!("{key}: error reply: {:?}", e.payload().to_bytes())),
            };
            if answer.is_ok() {
                break;
            }
        }
    }
    let _ = session.close().wait();
    let status = answer?;
    if status.state != msgs::ServiceState::Ready as i32 {
        anyhow::bail!("{key}: state {} (not READY)", status.state);
    }
    Ok(status)
}

pub(crate) fn now_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64)
}

/// Per-publisher header source: producer clock and a sequence number.
#[derive(Debug, Default)]
struct HeaderSource(AtomicU64);

impl HeaderSource {
    fn next(&self) -> msgs::Header {
        msgs::Header {
            stamp_ns: now_ns(),
            seq: self.0.fetch_add(1, Ordering::Relaxed),
            frame_id: String::new(),
            trace_id: String::new(),
        }
    }
}

fn lock(supervisor: &Mutex<Supervisor>) -> MutexGuard<'_, Supervisor> {
    // A panic elsewhere must not take the e-stop path down with it.
    supervisor.lock().unwrap_or_else(|p| p.into_inner())
}

/// Setpoints the publisher thread may fall behind before the real-time thread drops them: about
/// four seconds at the default 4 ms period. The queue is allocated once, at start.
pub const HANDOFF_CAPACITY: usize = 1024;

// The lockstep window must bound what is in flight before the hand-off queue does (with room for
// the gripper commands between setpoints).
const _: () = assert!(2 * crate::config::MAX_LOCKSTEP_WINDOW as usize <= HANDOFF_CAPACITY);

/// What the streaming thread hands to the publisher thread, in publication order.
enum Outgoing {
    Setpoint(ZBytes),
    Gripper(msgs::GripperCommand),
    Result(Vec<u8>),
    State(Vec<u8>),
}

/// The real-time side of the hand-off: `try_send` into a bounded, pre-allocated queue, so the
/// loop neither blocks nor allocates; a full queue drops the setpoint and counts it.
struct HandoffSink<'a> {
    tx: &'a Handoff<Outgoing>,
    dropped: AtomicU32,
    dropped_gripper: AtomicU32,
}

impl SetpointSink for HandoffSink<'_> {
    type Payload = ZBytes;

    fn prepare(&self, bytes: Vec<u8>) -> ZBytes {
        ZBytes::from(bytes)
    }

    fn publish(&self, payload: ZBytes) {
        if !self.tx.try_send(Outgoing::Setpoint(payload)) {
            self.dropped.fetch_add(1, Ordering::Relaxed);
        }
    }

    fn publish_gripper(&self, command: msgs::GripperCommand) {
        // Same queue as the setpoints, so the order is kept; the publisher thread encodes it.
        if !self.tx.try_send(Outgoing::Gripper(command)) {
            self.dropped_gripper.fetch_add(1, Ordering::Relaxed);
        }
    }
}

/// Publishers, owned by the publisher thread.
struct Outputs {
    setpoint: Publisher<'static>,
    gripper: Publisher<'static>,
    result: Publisher<'static>,
    state: Publisher<'static>,
}

/// Header sequences of the streaming thread's messages.
#[derive(Default)]
struct Headers {
    result: HeaderSource,
    state: HeaderSource,
}

fn state_bytes(headers: &Headers, supervisor: &Mutex<Supervisor>) -> Vec<u8> {
    lock(supervisor)
        .robot_state(headers.state.next())
        .encode_to_vec()
}

/// Longest the publisher thread sleeps with an empty hand-off queue before looking again (a
/// safety net: every hand-off wakes it at once, see [`Handoff`]).
pub const DRAIN_IDLE: Duration = Duration::from_millis(10);

/// The sending side of the hand-off to the publisher thread: a bounded, pre-allocated queue and a
/// wake-up of the thread that drains it ([`drain`]).
///
/// Why not a blocking `recv` on the publisher side: a blocked receiver makes each `try_send` of
/// the real-time thread take the channel's waker lock, and a sender that finds that lock held by
/// the (ordinary, preemptible) publisher thread waits for it, a priority inversion measured at up
/// to 99 ms on a loaded machine. Why not polling: waking every few hundred microseconds costs
/// thousands of wake-ups a second, and on a virtual machine each one of a halted vCPU is time the
/// host can take (measured as CPU steal, seconds per minute on a busy host). Instead the
/// publisher parks, and the sender unparks it after each item: `Thread::unpark` is an atomic swap
/// and, only when the publisher sleeps, one futex wake; no lock, no allocation.
pub struct Handoff<T> {
    tx: SyncSender<T>,
    publisher: std::thread::Thread,
}

impl<T> Handoff<T> {
    /// The hand-off into `tx`, whose receiver `publisher` drains.
    pub fn new(tx: SyncSender<T>, publisher: std::thread::Thread) -> Self {
        Self { tx, publisher }
    }

    /// Queues `item` without blocking and wakes the publisher; `false` when the queue is full
    /// (or the publisher is gone) and `item` was dropped. Safe in the real-time loop.
    pub fn try_send(&self, item: T) -> bool {
        let ok = self.tx.try_send(item).is_ok();
        self.publisher.unpark();
        ok
    }

    /// Queues `item`, waiting for room; `false` when the publisher is gone. Not for the loop.
    pub fn send(&self, item: T) -> bool {
        let ok = self.tx.send(item).is_ok();
        self.publisher.unpark();
        ok
    }
}

impl<T> Drop for Handoff<T> {
    fn drop(&mut self) {
        // The queue closes right after this; the publisher notices within DRAIN_IDLE at worst.
        self.publisher.unpark();
    }
}

/// Hands every item of `rx` to `f`, in order, until the sender is gone; parks while the queue
/// is empty (woken by [`Handoff`], or after [`DRAIN_IDLE`]). Run on the thread the hand-off's
/// `publisher` names.
pub fn drain<T>(rx: &Receiver<T>, mut f: impl FnMut(T)) {
    loop {
        match rx.try_recv() {
            Ok(item) => f(item),
            Err(mpsc::TryRecvError::Empty) => std::thread::park_timeout(DRAIN_IDLE),
            Err(mpsc::TryRecvError::Disconnected) => return,
        }
    }
}

/// Publishes what the streaming thread hands over, in order, until the streaming thread exits;
/// with a batcher, setpoints are also collected for `ltodo/stream/executor/<instance>`
/// ([`crate::batch`]). Like [`drain`], it parks for at most [`DRAIN_IDLE`] when nothing is queued,
/// so a batch goes out within that of its period.
fn publisher_thread(
    rx: Receiver<Outgoing>,
    outputs: Outputs,
    mut batcher: Option<StreamBatcher<ZenohBatchSink>>,
) -> Outputs {
    loop {
        match rx.try_recv() {
            Ok(item) => {
                let (what, result) = match item {
                    Outgoing::Setpoint(p) => {
                        if let Some(b) = batcher.as_mut() {
                            b.offer(registry::KEY_SETPOINT, &p.to_bytes(), now_ns());
                        }
                        ("JointSetpoint", outputs.setpoint.put(p).wait())
                    }
                    Outgoing::Gripper(g) => (
                        "GripperCommand",
                        outputs.gripper.put(g.encode_to_vec()).wait(),
                    ),
                    Outgoing::Result(b) => ("MotionResult", outputs.result.put(b).wait()),
                    Outgoing::State(b) => ("RobotState", outputs.state.put(b).wait()),
                };
                if let Err(e) = result {
                    tracing::warn!(error = %e, message = what, "could not publish");
                }
            }
            Err(mpsc::TryRecvError::Empty) => std::thread::park_timeout(DRAIN_IDLE),
            Err(mpsc::TryRecvError::Disconnected) => break,
        }
        if let Some(b) = batcher.as_mut() {
            b.tick(Instant::now());
        }
    }
    if let Some(b) = batcher.as_mut() {
        b.flush();
    }
    outputs
}

/// The batcher's way out: a background-priority publisher on the stream key, congestion control
/// `Drop` (a lost batch shows as a gap in the batch numbers).
struct ZenohBatchSink {
    publisher: Publisher<'static>,
}

impl BatchSink for ZenohBatchSink {
    fn listening(&self) -> bool {
        self.publisher
            .matching_status()
            .wait()
            .map(|s| s.matching())
            .unwrap_or(false)
    }

    fn send(&self, batch: Vec<u8>) {
        if let Err(e) = self.publisher.put(batch).wait() {
            tracing::debug!(error = %e, "stream batch publication failed");
        }
    }
}

/// How the streaming thread runs its loop (from the node's configuration).
struct LoopSettings {
    period: Duration,
    spin_margin: Duration,
    /// With the helper thread ([`stream::stream_paired`]).
    paired: bool,
    /// Lockstep pace: the simulator's clock and the flow control ([`stream::stream_lockstep`]);
    /// `None`: real-time pace.
    lockstep: Option<(Arc<SimClockReport>, LockstepParams)>,
}

fn streaming_thread(
    jobs: Receiver<Motion>,
    tx: Handoff<Outgoing>,
    supervisor: Arc<Mutex<Supervisor>>,
    interrupt: Arc<Interrupt>,
    settings: LoopSettings,
    realtime: Arc<std::sync::OnceLock<String>>,
) {
    let LoopSettings {
        period,
        spin_margin,
        paired,
        lockstep,
    } = settings;
    let rt = crate::rt::setup_current_thread(true, crate::rt::FIFO_PRIORITY);
    if rt.fifo_priority.is_some() && rt.memory_locked {
        tracing::info!(realtime = %rt.summary(), "setpoint thread is real-time");
    } else {
        tracing::warn!(
            realtime = %rt.summary(),
            "setpoint thread runs without full real-time setup; jitter may suffer under load"
        );
    }
    let _ = realtime.set(rt.summary());
    let params = StreamParams {
        period,
        stop_limits: scaled_robot_limits(1.0),
        spin_margin,
    };
    let headers = Headers::default();
    let _ = tx.send(Outgoing::State(state_bytes(&headers, &supervisor)));
    while let Ok(motion) = jobs.recv() {
        let sink = HandoffSink {
            tx: &tx,
            dropped: AtomicU32::new(0),
            dropped_gripper: AtomicU32::new(0),
        };
        let report = match &lockstep {
            Some((clock, flow)) => {
                stream::stream_lockstep(&motion, &sink, &interrupt, &params, clock.as_ref(), flow)
            }
            None if paired => stream::stream_paired(&motion, &sink, &interrupt, &params),
            None => stream::stream(&motion, &sink, &interrupt, &params),
        };
        let dropped = sink.dropped.load(Ordering::Relaxed);
        let outcome = match report.outcome.clone() {
            Outcome::EStopped { .. } => Outcome::EStopped {
                reason: lock(&supervisor)
                    .estop_reason()
                    .unwrap_or("e-stop")
                    .to_string(),
            },
            other => other,
        };
        {
            let mut s = lock(&supervisor);
            s.apply_gripper_events(&motion.gripper[..report.grippers_sent]);
            s.finish(report.command_id, &report.final_position);
        }
        let (status, error) = outcome.to_status(report.command_id);
        let result = msgs::MotionResult {
            header: Some(headers.result.next()),
            command_id: report.command_id,
            status: status as i32,
            error,
            setpoints_sent: report.setpoints_sent - dropped,
            duration: report.duration,
        };
        // Blocking sends: outside the real-time part, and they keep the result behind the last
        // setpoint.
        let _ = tx.send(Outgoing::Result(result.encode_to_vec()));
        let _ = tx.send(Outgoing::State(state_bytes(&headers, &supervisor)));
        tracing::info!(
            command_id = report.command_id,
            primitive = motion.primitive,
            status = status.as_str_name(),
            setpoints_sent = report.setpoints_sent,
            planned_setpoints = motion.plan.setpoints.len(),
            duration_s = report.duration,
            max_late_us = report.max_lateness.as_micros() as u64,
            mean_late_us = report.mean_lateness.as_micros() as u64,
            stop_planning_us = report.stop_planning.map(|d| d.as_micros() as u64),
            lockstep_wait_ms = report.lockstep_wait.as_millis() as u64,
            dropped_setpoints = dropped,
            "motion finished"
        );
        if sink.dropped_gripper.load(Ordering::Relaxed) > 0 {
            tracing::error!(
                command_id = report.command_id,
                dropped = sink.dropped_gripper.load(Ordering::Relaxed),
                "the network fell behind: gripper commands were dropped"
            );
        }
        if dropped > 0 {
            tracing::warn!(
                command_id = report.command_id,
                dropped,
                "the network fell behind: setpoints were dropped"
            );
        }
    }
}

struct CommandContext {
    supervisor: Arc<Mutex<Supervisor>>,
    /// The robot's latest measured state: every motion's first setpoint is checked against it.
    measured: Arc<MeasuredStore>,
    interrupt: Arc<Interrupt>,
    jobs: Sender<Motion>,
    encoding: Encoding,
    tap: Option<Tap>,
}

/// The query tap: each answered command, its ack and times, published for recorders after the ack
/// left. Congestion control `Drop`: a slow recorder loses exchanges (it counts what it misses by
/// sequence number), it never delays the command thread.
struct Tap {
    publisher: Publisher<'static>,
    instance: String,
    headers: HeaderSource,
}

impl Tap {
    fn publish(&self, key: &str, request: &[u8], ack: &[u8], received_ns: u64, replied_ns: u64) {
        let mut header = self.headers.next();
        header.stamp_ns = replied_ns;
        let exchange = msgs::QueryExchange {
            header: Some(header),
            key: key.to_string(),
            request_type: msgs::MotionCommand::full_name(),
            request: request.to_vec(),
            reply_type: msgs::CommandAck::full_name(),
            reply: ack.to_vec(),
            error: String::new(),
            received_ns,
            replied_ns,
            service: registry::EXECUTOR_SERVICE.into(),
            instance: self.instance.clone(),
        };
        if let Err(e) = self.publisher.put(exchange.encode_to_vec()).wait() {
            tracing::debug!(error = %e, "tap publication failed");
        }
    }
}

fn primitive_of(payload: &[u8]) -> &'static str {
    msgs::MotionCommand::decode(payload)
        .ok()
        .and_then(|c| c.primitive.as_ref().map(crate::validate::primitive_name))
        .unwrap_or("-")
}

fn handle_command(ctx: &CommandContext, query: &Query) {
    let received_ns = now_ns();
    let payload = query.payload().map(|p| p.to_bytes()).unwrap_or_default();
    let measured = ctx.measured.latest().map(|(state, _age)| state.position);
    let decision = lock(&ctx.supervisor).handle_payload_measured(&payload, measured.as_ref());
    // An e-stop stops the stream before the ack leaves.
    if let Decision::EStop {
        running: Some(_), ..
    } = &decision
    {
        ctx.interrupt.request(InterruptKind::EStop);
    }
    let ack = decision.ack();
    let ack_bytes = ack.encode_to_vec();
    let reply = query
        .reply(query.key_expr().clone(), ack_bytes.clone())
        .encoding(ctx.encoding.clone())
        .wait();
    let replied_ns = now_ns();
    let (code, message) = ack.error.as_ref().map_or((msgs::ErrorCode::Ok, ""), |e| {
        (
            msgs::ErrorCode::try_from(e.code).unwrap_or(msgs::ErrorCode::Internal),
            e.message.as_str(),
        )
    });
    tracing::info!(
        command_id = ack.command_id,
        primitive = primitive_of(&payload),
        accepted = ack.accepted,
        code = code.as_str_name(),
        message,
        planned_duration_s = ack.planned_duration,
        planned_setpoints = ack.planned_setpoints,
        "command"
    );
    if let Err(e) = reply {
        tracing::warn!(command_id = ack.command_id, error = %e, "could not reply CommandAck");
    } else if let Some(tap) = &ctx.tap {
        tap.publish(
            registry::KEY_COMMAND,
            &payload,
            &ack_bytes,
            received_ns,
            replied_ns,
        );
    }
    match decision {
        Decision::Start { motion, .. } => {
            ctx.interrupt.clear();
            let id = motion.command_id;
            if ctx.jobs.send(motion).is_err() {
                tracing::error!(command_id = id, "streaming thread is gone; motion dropped");
                lock(&ctx.supervisor).finish(id, &[]);
            }
        }
        Decision::Cancel { .. } => ctx.interrupt.request(InterruptKind::Cancel),
        Decision::EStop { .. } | Decision::Reject(_) | Decision::Nothing(_) => {}
    }
}

/// Static facts reported by the status queryable.
struct StatusInfo {
    instance: String,
    digest: String,
    started: Instant,
    control_period_ms: f64,
    pace: Pace,
    connect: String,
    headers: HeaderSource,
    realtime: Arc<std::sync::OnceLock<String>>,
    /// `measured` or `home`: where the commanded state started.
    start_state: &'static str,
    measured: Arc<MeasuredStore>,
}

fn status_message(info: &StatusInfo, supervisor: &Mutex<Supervisor>) -> msgs::ServiceStatus {
    let (active, estop) = {
        let s = lock(supervisor);
        (s.active(), s.estop_reason().map(str::to_string))
    };
    let detail = |key: &str, value: String| msgs::KeyValue {
        key: key.into(),
        value,
    };
    msgs::ServiceStatus {
        header: Some(info.headers.next()),
        service: registry::EXECUTOR_SERVICE.into(),
        instance: info.instance.clone(),
        state: msgs::ServiceState::Ready as i32,
        version: env!("CARGO_PKG_VERSION").into(),
        uptime: info.started.elapsed().as_secs_f64(),
        pid: std::process::id(),
        capabilities: CAPABILITIES.iter().map(|c| c.to_string()).collect(),
        details: vec![
            detail("control_period_ms", info.control_period_ms.to_string()),
            detail("pace", info.pace.as_str().to_string()),
            detail("connect", info.connect.clone()),
            detail(
                "active_command_id",
                active.map_or_else(String::new, |id| id.to_string()),
            ),
            detail("estopped", estop.is_some().to_string()),
            detail("estop_reason", estop.unwrap_or_default()),
            detail("realtime", info.realtime.get().cloned().unwrap_or_default()),
            detail("start_state", info.start_state.to_string()),
            detail(
                "measured_state_age_ms",
                info.measured
                    .latest()
                    .map_or_else(String::new, |(_, age)| age.as_millis().to_string()),
            ),
        ],
        registry_digest: info.digest.clone(),
    }
}

/// Runs the node until `shutdown` receives (or its sender is dropped).
///
/// The registry must already have been checked (see [`registry::check`]); `registry` gives the
/// digest reported in status replies.
pub fn run(
    config: &NodeConfig,
    registry: &LoadedRegistry,
    model: RobotModel,
    shutdown: Receiver<()>,
) -> anyhow::Result<()> {
    let started = Instant::now();
    let instance = config.instance.as_str();
    let service = registry::EXECUTOR_SERVICE;
    let status_key = registry::resolve_key(registry::KEY_STATUS, service, instance);
    let alive_key = registry::resolve_key(registry::KEY_ALIVE, service, instance);

    let session: Session = zenoh::open(zenoh_config(config)?).wait().map_err(|e| {
        anyhow!(
            "cannot open a Zenoh client session to {:?}: {e}",
            config.connect
        )
    })?;
    tracing::info!(zid = %session.zid(), "zenoh session open");

    let period = config.control_period();
    let spin_margin = config.spin_margin();
    let paired = config.paired_loop;
    let supervisor = Arc::new(Mutex::new(Supervisor::with_model(
        period.as_secs_f64(),
        model,
    )));
    let interrupt = Arc::new(Interrupt::default());
    lock(&supervisor)
        .set_state_tolerance(config.state_tolerance_rad)
        .map_err(|e| anyhow!("{e}"))?;

    // The robot's measured state: kept for every command's check, and the start waits for it.
    let measured_store = Arc::new(MeasuredStore::default());
    let state_subscriber = {
        let store = measured_store.clone();
        let key = registry::KEY_ROBOT_STATE;
        session
            .declare_subscriber(key)
            .callback(move |sample| {
                let dropped =
                    match msgs::RobotState::decode(sample.payload().to_bytes().as_ref()) {
                        Ok(state) => store.offer(&state).err(),
                        Err(e) => Some(e.to_string()),
                    };
                if let Some(why) = dropped {
                    let (count, _) = store.invalid();
                    // The first, then every 1000th: the key runs at the control rate.
                    if count <= 1 || count % 1000 == 0 {
                        tracing::warn!(key, error = %why, dropped = count, "measured robot state dropped");
                    }
                }
            })
            .wait()
            .map_err(|e| anyhow!("cannot declare subscriber {key}: {e}"))?
    };
    let waited = Instant::now();
    let start_state = match measured_store
        .wait_settled(config.initial_state_wait(), measured::SETTLE_WINDOW)
    {
        Some((state, at_rest)) => {
            if !at_rest {
                tracing::warn!(
                    waited_ms = config.initial_state_wait_ms,
                    "the robot did not come to rest within the wait: starting from its latest state; each motion is checked against where it is then"
                );
            }
            let (joint, from_home) = measured::largest_difference(&state.position, &robot_home());
            lock(&supervisor)
                .start_at(&state)
                .map_err(|e| anyhow!("cannot start from the measured state: {e}"))?;
            tracing::info!(
                key = registry::KEY_ROBOT_STATE,
                waited_ms = waited.elapsed().as_millis() as u64,
                position = ?state.position,
                from_home_rad = from_home,
                farthest_joint = %measured::joint_name(joint),
                max_speed_rad_s = state.max_speed,
                grippers = ?state.grippers,
                "starting from the robot's measured state"
            );
            "measured"
        }
        None => {
            tracing::warn!(
                key = registry::KEY_ROBOT_STATE,
                waited_ms = config.initial_state_wait_ms,
                "no robot answered: no measured robot state arrived, starting at home; each motion is checked against the measured state once one arrives"
            );
            "home"
        }
    };

    let declare_pub = |key: &str, encoding: Encoding, realtime: bool| {
        let builder = session
            .declare_publisher(key.to_string())
            .encoding(encoding);
        let builder = if realtime {
            builder.priority(Priority::RealTime).express(true)
        } else {
            builder
        };
        let builder = builder.congestion_control(CongestionControl::Block);
        builder
            .wait()
            .map_err(|e| anyhow!("cannot declare publisher {key}: {e}"))
    };
    let outputs = Outputs {
        setpoint: declare_pub(
            registry::KEY_SETPOINT,
            protobuf_encoding::<msgs::JointSetpoint>(),
            true,
        )?,
        gripper: declare_pub(
            registry::KEY_GRIPPER,
            protobuf_encoding::<msgs::GripperCommand>(),
            true,
        )?,
        result: declare_pub(
            registry::KEY_RESULT,
            protobuf_encoding::<msgs::MotionResult>(),
            false,
        )?,
        state: declare_pub(
            registry::KEY_STATE,
            protobuf_encoding::<msgs::RobotState>(),
            false,
        )?,
    };

    // Batched copies of the setpoints for recorders, with the taps (off with `--tap false`).
    let batcher = if config.tap && registry.is_batched(registry::KEY_SETPOINT) {
        let key = registry::resolve_key(registry::KEY_STREAM, service, instance);
        let publisher = session
            .declare_publisher(key.clone())
            .encoding(protobuf_encoding::<msgs::MessageBatch>())
            .congestion_control(CongestionControl::Drop)
            .priority(Priority::Background)
            .wait()
            .map_err(|e| anyhow!("cannot declare publisher {key}: {e}"))?;
        Some(StreamBatcher::new(
            ZenohBatchSink { publisher },
            service,
            instance,
            crate::batch::PERIOD,
            Instant::now(),
        ))
    } else {
        None
    };

    // Lockstep: the simulator's clock, copied by a callback (it only decodes and stores).
    let lockstep = match config.pace {
        Pace::Realtime => None,
        Pace::Lockstep => Some((Arc::new(SimClockReport::default()), config.lockstep())),
    };
    let clock_subscriber = match &lockstep {
        None => None,
        Some((report, _)) => {
            let report = report.clone();
            let key = registry::KEY_SIM_CLOCK;
            let subscriber = session
                .declare_subscriber(key)
                .callback(move |sample| {
                    match msgs::SimClock::decode(sample.payload().to_bytes().as_ref()) {
                        Ok(clock) => report.update(clock.last_command_id, clock.setpoints_taken),
                        Err(e) => tracing::warn!(error = %e, key, "undecodable SimClock dropped"),
                    }
                })
                .wait()
                .map_err(|e| anyhow!("cannot declare subscriber {key}: {e}"))?;
            Some(subscriber)
        }
    };

    let (out_tx, out_rx) = mpsc::sync_channel::<Outgoing>(HANDOFF_CAPACITY);
    let publisher = std::thread::Builder::new()
        .name("publisher".into())
        .spawn(move || publisher_thread(out_rx, outputs, batcher))
        .context("cannot start the publisher thread")?;
    let out_tx = Handoff::new(out_tx, publisher.thread().clone());
    let (job_tx, job_rx) = mpsc::channel::<Motion>();
    let realtime = Arc::new(std::sync::OnceLock::new());
    let streamer = {
        let supervisor = supervisor.clone();
        let interrupt = interrupt.clone();
        let realtime = realtime.clone();
        std::thread::Builder::new()
            .name("setpoint-stream".into())
            .spawn(move || {
                streaming_thread(
                    job_rx,
                    out_tx,
                    supervisor,
                    interrupt,
                    LoopSettings {
                        period,
                        spin_margin,
                        paired,
                        lockstep,
                    },
                    realtime,
                )
            })
            .context("cannot start the streaming thread")?
    };

    let info = Arc::new(StatusInfo {
        instance: instance.to_string(),
        digest: registry.digest.clone(),
        started,
        control_period_ms: config.control_period_ms,
        pace: config.pace,
        connect: config.connect.join(","),
        headers: HeaderSource::default(),
        realtime,
        start_state,
        measured: measured_store.clone(),
    });
    let status_queryable = {
        let supervisor = supervisor.clone();
        let info = info.clone();
        let key = status_key.clone();
        let encoding = protobuf_encoding::<msgs::ServiceStatus>();
        session
            .declare_queryable(status_key.clone())
            .callback(move |query| {
                let status = status_message(&info, &supervisor);
                if let Err(e) = query
                    .reply(key.clone(), status.encode_to_vec())
                    .encoding(encoding.clone())
                    .wait()
                {
                    tracing::warn!(error = %e, "could not reply ServiceStatus");
                }
            })
            .wait()
            .map_err(|e| anyhow!("cannot declare queryable {status_key}: {e}"))?
    };

    let tap = if config.tap {
        let key = registry::resolve_key(registry::KEY_TAP, service, instance);
        let publisher = session
            .declare_publisher(key.clone())
            .encoding(protobuf_encoding::<msgs::QueryExchange>())
            .congestion_control(CongestionControl::Drop)
            .wait()
            .map_err(|e| anyhow!("cannot declare publisher {key}: {e}"))?;
        Some(Tap {
            publisher,
            instance: instance.to_string(),
            headers: HeaderSource::default(),
        })
    } else {
        None
    };
    let command_queryable = session
        .declare_queryable(registry::KEY_COMMAND)
        .wait()
        .map_err(|e| anyhow!("cannot declare queryable {}: {e}", registry::KEY_COMMAND))?;
    let stopping = Arc::new(AtomicBool::new(false));
    let commander = {
        let stopping = stopping.clone();
        let ctx = CommandContext {
            supervisor: supervisor.clone(),
            measured: measured_store.clone(),
            interrupt: interrupt.clone(),
            jobs: job_tx,
            encoding: protobuf_encoding::<msgs::CommandAck>(),
            tap,
        };
        std::thread::Builder::new()
            .name("commands".into())
            .spawn(move || {
                let rt = crate::rt::setup_current_thread(false, crate::rt::PLANNING_PRIORITY);
                tracing::info!(realtime = %rt.summary(), "command (planning) thread");
                while !stopping.load(Ordering::SeqCst) {
                    match command_queryable.recv_timeout(COMMAND_POLL) {
                        Ok(Some(query)) => handle_command(&ctx, &query),
                        Ok(None) => {}
                        Err(e) => {
                            tracing::error!(error = %e, "command queryable closed");
                            break;
                        }
                    }
                }
                // Dropping `ctx` closes the job channel, which ends the streaming thread (and
                // undeclares the tap publisher).
                command_queryable
            })
            .context("cannot start the command thread")?
    };

    let token = session
        .liveliness()
        .declare_token(alive_key.clone())
        .wait()
        .map_err(|e| anyhow!("cannot declare liveliness token {alive_key}: {e}"))?;
    tracing::info!(
        command = registry::KEY_COMMAND,
        pace = config.pace.as_str(),
        status = %status_key,
        alive = %alive_key,
        "executor ready"
    );

    // Wait for SIGINT/SIGTERM (or the sender going away).
    let _ = shutdown.recv();
    tracing::info!("shutting down");
    stopping.store(true, Ordering::SeqCst);
    interrupt.request(InterruptKind::Shutdown);
    let command_queryable = commander
        .join()
        .map_err(|_| anyhow!("the command thread panicked"))?;
    streamer
        .join()
        .map_err(|_| anyhow!("the streaming thread panicked"))?;
    let outputs = publisher
        .join()
        .map_err(|_| anyhow!("the publisher thread panicked"))?;

    let mut errors = Vec::new();
    let mut note = |what: &str, r: zenoh::Result<()>| {
        if let Err(e) = r {
            errors.push(format!("{what}: {e}"));
        }
    };
    note("liveliness token", token.undeclare().wait());
    note("command queryable", command_queryable.undeclare().wait());
    note("status queryable", status_queryable.undeclare().wait());
    note("setpoint publisher", outputs.setpoint.undeclare().wait());
    note("gripper publisher", outputs.gripper.undeclare().wait());
    note("result publisher", outputs.result.undeclare().wait());
    note("state publisher", outputs.state.undeclare().wait());
    if let Some(subscriber) = clock_subscriber {
        note("clock subscriber", subscriber.undeclare().wait());
    }
    note(
        "robot state subscriber",
        state_subscriber.undeclare().wait(),
    );
    note("session", session.close().wait());
    for e in &errors {
        tracing::warn!(error = %e, "clean-up");
    }
    tracing::info!(
        uptime_s = started.elapsed().as_secs_f64(),
        "executor stopped"
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn handoff_delivers_everything_in_order_and_ends_the_drain_when_dropped() {
        let (tx, rx) = mpsc::sync_channel::<u32>(4);
        let drain_thread = std::thread::spawn(move || {
            let mut got = Vec::new();
            drain(&rx, |item| got.push(item));
            got
        });
        let handoff = Handoff::new(tx, drain_thread.thread().clone());
        let mut dropped = 0;
        for i in 0..1000 {
            if !handoff.try_send(i) {
                dropped += 1;
                // Outside the loop a full queue is waited on instead.
                assert!(handoff.send(i));
            }
        }
        drop(handoff);
        let got = drain_thread.join().unwrap();
        assert_eq!(
            got,
            (0..1000).collect::<Vec<_>>(),
            "{dropped} waited for room"
        );
    }

    #[test]
    fn try_send_reports_a_full_queue_without_blocking() {
        let (tx, rx) = mpsc::sync_channel::<u32>(2);
        // No drain running: the queue fills and further items are refused, not waited for.
        let handoff = Handoff::new(tx, std::thread::current());
        assert!(handoff.try_send(1));
        assert!(handoff.try_send(2));
        assert!(!handoff.try_send(3));
        drop(rx);
        assert!(!handoff.send(4), "a gone publisher is reported");
    }
}
