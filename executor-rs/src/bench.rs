//! `executor-rs bench`: planning time per primitive (IK, Ruckig and the collision check
//! together, and the collision check alone) on deterministic pseudo-random reachable inputs,
//! and the setpoint loop's period jitter over a long run into a null sink and, with `--zenoh`,
//! through the node's hand-off queue into a Zenoh publisher. Prints one JSON object on stdout
//! and a markdown table on stderr.

use std::cell::RefCell;
use std::process::ExitCode;
use std::sync::mpsc;
use std::time::{Duration, Instant};

use clap::Args;
use serde::Serialize;
use zenoh::Wait;

use crate::kinematics::Side;
use crate::limits::{robot_home, scaled_robot_limits, ROBOT_DOFS};
use crate::planner::{KinematicState, Plan, Setpoint};
use crate::primitives::{plan_primitive, PlanContext, PrimitiveRequest};
use crate::stream::{stream, Interrupt, SetpointSink, StreamParams};
use crate::supervisor::{Motion, RobotModel};

/// Flags of `bench`.
#[derive(Debug, Clone, Args)]
pub struct BenchArgs {
    /// Random inputs planned per primitive.
    #[arg(long, default_value_t = 20)]
    pub samples: usize,
    /// Length of each jitter run, seconds.
    #[arg(long, default_value_t = 60.0)]
    pub seconds: f64,
    /// Control period, milliseconds.
    #[arg(long, default_value_t = 4.0)]
    pub period_ms: f64,
    /// Microseconds before each deadline the loop spins instead of sleeping (the node's
    /// `--spin-margin-us`).
    #[arg(long, default_value_t = crate::stream::SPIN_MARGIN.as_secs_f64() * 1e6)]
    pub spin_margin_us: f64,
    /// Also measure the loop publishing into Zenoh (a peer session on loopback, no router
    /// needed; with --connect, a client of that router).
    #[arg(long)]
    pub zenoh: bool,
    /// Router endpoint for the Zenoh run, e.g. tcp/127.0.0.1:7447.
    #[arg(long)]
    pub connect: Option<String>,
    /// Stream the Zenoh run with the helper thread, as the node does by default (the null sink
    /// is measured both ways).
    #[arg(long, default_value_t = true, action = clap::ArgAction::Set)]
    pub paired_loop: bool,
    /// Length of the machine check before the jitter runs, seconds (0: skip it): a thread set up
    /// like the loop's that only reads the clock, timing how long the CPU is taken from it.
    #[arg(long, default_value_t = 10.0)]
    pub check_seconds: f64,
}

/// Summary of a sample of durations, microseconds.
#[derive(Debug, Clone, Serialize)]
pub struct Summary {
    /// Number of samples.
    pub n: usize,
    /// Median, µs.
    pub p50_us: f64,
    /// 99th percentile, µs.
    pub p99_us: f64,
    /// Largest, µs.
    pub max_us: f64,
}

fn summary(mut values: Vec<f64>) -> Summary {
    values.sort_by(f64::total_cmp);
    let at = |q: f64| -> f64 {
        if values.is_empty() {
            return 0.0;
        }
        values[((values.len() - 1) as f64 * q).round() as usize]
    };
    Summary {
        n: values.len(),
        p50_us: at(0.5),
        p99_us: at(0.99),
        max_us: values.last().copied().unwrap_or(0.0),
    }
}

/// Planning figures of one primitive.
#[derive(Debug, Clone, Serialize)]
pub struct PlanningResult {
    /// Primitive name.
    pub primitive: String,
    /// Inputs accepted (planned) of those tried.
    pub accepted: usize,
    /// Inputs tried.
    pub tried: usize,
    /// Whole planning time of accepted inputs (IK + Ruckig + limits + collision check).
    pub total: Summary,
    /// The collision checks of the primitive's segments, summed per input.
    pub collision: Summary,
    /// Per input: whole planning time divided by its number of motion segments.
    pub per_segment: Summary,
    /// Every single motion segment of every accepted input (IK + Ruckig + its collision check).
    pub segment: Summary,
    /// Median number of motion segments (Ruckig trajectories; gripper dwells not counted).
    pub segments_p50: usize,
    /// Median number of setpoints.
    pub setpoints_p50: usize,
}

/// Loop jitter of one run: |interval between publications - period|, and lateness.
#[derive(Debug, Clone, Serialize)]
pub struct JitterResult {
    /// `null` or `zenoh`.
    pub sink: String,
    /// Streamed with the helper thread ([`crate::stream::stream_paired`]).
    pub paired: bool,
    /// Setpoints the helper published because it was at their deadline first.
    pub by_helper: u32,
    /// Setpoints published.
    pub setpoints: usize,
    /// Period jitter.
    pub jitter: Summary,
    /// Largest lateness of a publication after its deadline, µs.
    pub max_late_us: f64,
    /// Intervals off the period by more than 1 ms.
    pub over_1ms: usize,
    /// CPU time the hypervisor took from this machine's CPUs during the run (`steal` in
    /// `/proc/stat`, all CPUs), ms; `None` where that is not available. A guest cannot schedule
    /// around it: a stolen vCPU stalls even a `SCHED_FIFO` thread.
    pub steal_ms: Option<f64>,
    /// Time the loop thread spent runnable but waiting for this machine's own scheduler during
    /// the run (`/proc/thread-self/schedstat`), ms; `None` where that is not available. Near zero
    /// while intervals are off by milliseconds means the guest never made the loop wait: the
    /// time went to the host (steal), not to another thread here.
    pub run_wait_ms: Option<f64>,
}

/// What the machine check saw: gaps between consecutive clock reads of a thread that never
/// sleeps, at the loop's priority. Such a thread is only ever kept from running by interrupts, by
/// kernel code that does not yield (a kernel built without preemption), or by the hypervisor (a
/// vCPU that is not running; a nested guest is not even told, so that part need not show as
/// steal). A setpoint loop on the same machine is late by at least as much, whatever it does.
#[derive(Debug, Clone, Serialize)]
pub struct CpuGaps {
    /// Time spent spinning (the check sleeps a quarter of the time), s.
    pub seconds: f64,
    /// Gaps longer than 100 µs.
    pub over_100us: usize,
    /// Gaps longer than 1 ms.
    pub over_1ms: usize,
    /// Sum of the gaps longer than 100 µs, ms.
    pub total_ms: f64,
    /// Longest gap, µs.
    pub max_us: f64,
    /// Kernel preemption model, from `uname -v` and the kernel command line.
    pub kernel_preemption: String,
}

/// The kernel's preemption model as far as an unprivileged reader can tell: `PREEMPT_RT`,
/// `PREEMPT` (full), or `PREEMPT_DYNAMIC` with the mode the command line chose, if any.
fn kernel_preemption() -> String {
    let version = std::fs::read_to_string("/proc/sys/kernel/version").unwrap_or_default();
    let cmdline = std::fs::read_to_string("/proc/cmdline").unwrap_or_default();
    let chosen = cmdline
        .split_whitespace()
        .find_map(|w| w.strip_prefix("preempt="))
        .map(str::to_string);
    if version.contains("PREEMPT_RT") {
        "PREEMPT_RT".to_string()
    } else if version.contains("PREEMPT_DYNAMIC") {
        match chosen {
            Some(mode) => format!("PREEMPT_DYNAMIC, preempt={mode}"),
            None => "PREEMPT_DYNAMIC, the build's default mode (no preempt= given)".to_string(),
        }
    } else if version.contains("PREEMPT") {
        "PREEMPT (full)".to_string()
    } else {
        "none or voluntary (no PREEMPT in the version)".to_string()
    }
}

/// One spin of the machine check.
const CHECK_SPIN: Duration = Duration::from_millis(3);

/// Spins for three quarters of `seconds` on a thread set up like the loop's, recording every gap
/// over 100 µs.
fn machine_check(seconds: f64) -> CpuGaps {
    let (gaps, spun) = std::thread::scope(|scope| {
        std::thread::Builder::new()
            .name("bench-check".to_string())
            .spawn_scoped(scope, || {
                let _rt = crate::rt::setup_current_thread(true, crate::rt::FIFO_PRIORITY);
                let mut gaps = Vec::new();
                let end = Instant::now() + Duration::from_secs_f64(seconds);
                let mut spun = Duration::ZERO;
                // Spin 3 ms, sleep 1 ms: a real-time thread that never sleeps is throttled by
                // the kernel (sched_rt_runtime_us, 50 ms in every second by default), which is
                // not what is measured here; only gaps inside the spins count.
                while Instant::now() < end {
                    let start = Instant::now();
                    let mut last = start;
                    while last - start < CHECK_SPIN {
                        let now = Instant::now();
                        if now - last > Duration::from_micros(100) {
                            gaps.push((now - last).as_secs_f64() * 1e6);
                        }
                        last = now;
                    }
                    spun += last - start;
                    std::thread::sleep(CHECK_SPIN / 3);
                }
                (gaps, spun.as_secs_f64())
            })
            .expect("spawn the check thread")
            .join()
            .expect("the check thread does not panic")
    });
    CpuGaps {
        seconds: spun,
        over_100us: gaps.len(),
        over_1ms: gaps.iter().filter(|g| **g > 1000.0).count(),
        total_ms: gaps.iter().sum::<f64>() / 1e3,
        max_us: gaps.iter().copied().fold(0.0, f64::max),
        kernel_preemption: kernel_preemption(),
    }
}

/// Run-queue wait of the calling thread so far, ns (the second field of Linux's
/// `/proc/thread-self/schedstat`).
fn run_wait_ns() -> Option<u64> {
    let stat = std::fs::read_to_string("/proc/thread-self/schedstat").ok()?;
    stat.split_whitespace().nth(1)?.parse().ok()
}

/// Total steal time of all CPUs so far, ms (Linux `/proc/stat`, in USER_HZ = 100 ticks/s).
fn steal_ms() -> Option<f64> {
    let stat = std::fs::read_to_string("/proc/stat").ok()?;
    let cpu = stat.lines().next()?.split_whitespace().collect::<Vec<_>>();
    cpu.get(8)?.parse::<f64>().ok().map(|ticks| ticks * 10.0)
}

/// Everything `bench` measures.
#[derive(Debug, Clone, Serialize)]
pub struct BenchReport {
    /// Control period, ms.
    pub period_ms: f64,
    /// The loop's spin margin, us.
    pub spin_margin_us: f64,
    /// Length of each jitter run, s.
    pub seconds: f64,
    /// Per primitive.
    pub planning: Vec<PlanningResult>,
    /// Per sink.
    pub jitter: Vec<JitterResult>,
    /// Real-time setup of the loop thread in the jitter runs.
    pub realtime: crate::rt::RtStatus,
    /// Real-time setup of the planning thread (as the node's command thread).
    pub planning_realtime: crate::rt::RtStatus,
    /// The machine check before the jitter runs (`None`: skipped).
    pub check: Option<CpuGaps>,
}

/// Small deterministic generator (SplitMix64), so runs are comparable.
struct Rng(u64);

impl Rng {
    fn unit(&mut self) -> f64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64
    }
    fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.unit()
    }
}

fn table_pose(rng: &mut Rng, side: Side) -> k::nalgebra::Isometry3<f64> {
    use k::nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
    let s = if side == Side::Left { 1.0 } else { -1.0 };
    Isometry3::from_parts(
        Translation3::new(
            rng.range(0.32, 0.45),
            s * rng.range(0.12, 0.3),
            rng.range(0.01, 0.03),
        ),
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), rng.range(-0.6, 0.6))
            * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI),
    )
}

fn random_request(rng: &mut Rng, kind: usize) -> PrimitiveRequest {
    use crate::msgs::GripperAction;
    use crate::primitives::Grasp;
    use k::nalgebra::Vector3;
    let side = if rng.unit() < 0.5 {
        Side::Left
    } else {
        Side::Right
    };
    let grasp = |rng: &mut Rng, side| Grasp {
        side,
        pose: table_pose(rng, side),
    };
    match kind {
        0 => PrimitiveRequest::Grasp {
            grasp: grasp(rng, side),
            action: GripperAction::Pinch,
        },
        1 => PrimitiveRequest::Grasp {
            grasp: grasp(rng, side),
            action: GripperAction::Cage,
        },
        2 => PrimitiveRequest::Dilation {
            cage: grasp(rng, side),
            pinch: grasp(rng, side.other()),
            distance: rng.range(0.02, 0.1),
        },
        3 => PrimitiveRequest::EndpointSeparation {
            left: table_pose(rng, Side::Left),
            right: table_pose(rng, Side::Right),
            lift: rng.range(0.05, 0.15),
            separation: rng.range(0.0, 0.1),
        },
        4 => {
            let g = grasp(rng, side);
            let p = g.pose.translation.vector;
            PrimitiveRequest::Exposure {
                grasp: g,
                place: Vector3::new(p.x - rng.range(0.0, 0.08), p.y, p.z),
            }
        }
        5 => PrimitiveRequest::Perturbation {
            grasp: grasp(rng, side),
            offset: Vector3::new(rng.range(-0.05, 0.05), rng.range(-0.05, 0.05), 0.0),
        },
        _ => PrimitiveRequest::PickPlace {
            pick: grasp(rng, side),
            place: table_pose(rng, side),
        },
    }
}

fn bench_planning(model: &RobotModel, samples: usize, dt: f64) -> Vec<PlanningResult> {
    let timings = RefCell::new(Vec::new());
    let ctx = PlanContext {
        timings: Some(&timings),
        ..PlanContext::new(&model.kinematics, &model.collision, dt)
    };
    let home = robot_home();
    let mut rng = Rng(42);
    // One untimed plan first, so lazily initialised state does not count.
    let _ = plan_primitive(&ctx, &home, &random_request(&mut Rng(1), 0));
    (0..7)
        .map(|kind| {
            let mut total = Vec::new();
            let mut collision = Vec::new();
            let mut per_segment = Vec::new();
            let mut segment = Vec::new();
            let mut segments = Vec::new();
            let mut setpoints = Vec::new();
            let mut name = String::new();
            for _ in 0..samples {
                let request = random_request(&mut rng, kind);
                name = request.name().to_string();
                timings.borrow_mut().clear();
                let began = Instant::now();
                let result = plan_primitive(&ctx, &home, &request);
                let elapsed = began.elapsed().as_secs_f64() * 1e6;
                if let Ok(planned) = result {
                    let times = timings.borrow();
                    total.push(elapsed);
                    collision.push(
                        times
                            .iter()
                            .map(|t| t.collision.as_secs_f64() * 1e6)
                            .sum::<f64>(),
                    );
                    let motion_segments = planned
                        .segments
                        .iter()
                        .filter(|s| s.name != "dwell")
                        .count();
                    per_segment.push(elapsed / motion_segments.max(1) as f64);
                    segment.extend(times.iter().map(|t| t.total.as_secs_f64() * 1e6));
                    segments.push(motion_segments);
                    setpoints.push(planned.plan.setpoints.len());
                }
            }
            setpoints.sort_unstable();
            segments.sort_unstable();
            PlanningResult {
                primitive: name,
                accepted: total.len(),
                tried: samples,
                total: summary(total),
                collision: summary(collision),
                per_segment: summary(per_segment),
                segment: summary(segment),
                segments_p50: segments.get(segments.len() / 2).copied().unwrap_or(0),
                setpoints_p50: setpoints.get(setpoints.len() / 2).copied().unwrap_or(0),
            }
        })
        .collect()
}

/// A motion holding home for `seconds` (the loop's cost does not depend on the values).
fn hold_motion(seconds: f64, dt: f64) -> Motion {
    let n = (seconds / dt).ceil().max(1.0) as usize;
    let home = robot_home().to_vec();
    let setpoints = (0..n)
        .map(|k| Setpoint {
            t: (k + 1) as f64 * dt,
            position: home.clone(),
            velocity: vec![0.0; ROBOT_DOFS],
            acceleration: vec![0.0; ROBOT_DOFS],
        })
        .collect();
    Motion {
        command_id: 1,
        primitive: "bench",
        start: KinematicState::at_rest(home),
        plan: Plan {
            duration: n as f64 * dt,
            control_period: dt,
            setpoints,
        },
        gripper: Vec::new(),
    }
}

struct TimingSink<F: Fn(Vec<u8>)> {
    times: std::sync::Mutex<Vec<Instant>>,
    forward: F,
}

impl<F: Fn(Vec<u8>)> SetpointSink for TimingSink<F> {
    type Payload = Vec<u8>;
    fn prepare(&self, bytes: Vec<u8>) -> Vec<u8> {
        bytes
    }
    fn publish(&self, payload: Vec<u8>) {
        // Pre-allocated; taken by one thread at a time (the streaming thread or its helper).
        self.times
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .push(Instant::now());
        (self.forward)(payload);
    }
}

/// Streams `motion` on a fresh thread with the node's real-time setup, timing every publication.
fn jitter_run<F: Fn(Vec<u8>) + Send + Sync>(
    name: &str,
    motion: &Motion,
    period: Duration,
    spin_margin: Duration,
    paired: bool,
    forward: F,
) -> (JitterResult, crate::rt::RtStatus) {
    let steal_before = steal_ms();
    let (times, report, rt, run_wait_ms) = std::thread::scope(|scope| {
        std::thread::Builder::new()
            .name(format!("bench-{name}"))
            .spawn_scoped(scope, || {
                let rt = crate::rt::setup_current_thread(true, crate::rt::FIFO_PRIORITY);
                let wait_before = run_wait_ns();
                let sink = TimingSink {
                    times: std::sync::Mutex::new(Vec::with_capacity(motion.plan.setpoints.len())),
                    forward,
                };
                let params = StreamParams {
                    period,
                    stop_limits: scaled_robot_limits(1.0),
                    spin_margin,
                };
                let report = if paired {
                    crate::stream::stream_paired(motion, &sink, &Interrupt::default(), &params)
                } else {
                    stream(motion, &sink, &Interrupt::default(), &params)
                };
                let wait = wait_before
                    .zip(run_wait_ns())
                    .map(|(a, b)| b.saturating_sub(a) as f64 / 1e6);
                let times = sink.times.into_inner().unwrap_or_else(|p| p.into_inner());
                (times, report, rt, wait)
            })
            .expect("spawn the bench thread")
            .join()
            .expect("the bench thread does not panic")
    });
    let p = period.as_secs_f64() * 1e6;
    let jitter: Vec<f64> = times
        .windows(2)
        .map(|w| ((w[1] - w[0]).as_secs_f64() * 1e6 - p).abs())
        .collect();
    (
        JitterResult {
            sink: name.to_string(),
            paired,
            by_helper: report.helper_published,
            setpoints: times.len(),
            over_1ms: jitter.iter().filter(|j| **j > 1000.0).count(),
            steal_ms: steal_before.zip(steal_ms()).map(|(a, b)| b - a),
            run_wait_ms,
            jitter: summary(jitter),
            max_late_us: report.max_lateness.as_secs_f64() * 1e6,
        },
        rt,
    )
}

fn zenoh_run(
    args: &BenchArgs,
    motion: &Motion,
    period: Duration,
    spin_margin: Duration,
) -> anyhow::Result<JitterResult> {
    let mut config = zenoh::Config::default();
    let set = |c: &mut zenoh::Config, k: &str, v: &str| {
        c.insert_json5(k, v)
            .map_err(|e| anyhow::anyhow!("zenoh config {k}: {e}"))
    };
    set(&mut config, "scouting/multicast/enabled", "false")?;
    match &args.connect {
        Some(endpoint) => {
            set(&mut config, "mode", "\"client\"")?;
            set(
                &mut config,
                "connect/endpoints",
                &serde_json::to_string(&[endpoint])?,
            )?;
        }
        None => set(&mut config, "mode", "\"peer\"")?,
    }
    let session = zenoh::open(config)
        .wait()
        .map_err(|e| anyhow::anyhow!("cannot open a Zenoh session: {e}"))?;
    let publisher = session
        .declare_publisher("ltodo/bench/setpoint")
        .express(true)
        .priority(zenoh::qos::Priority::RealTime)
        .wait()
        .map_err(|e| anyhow::anyhow!("cannot declare the publisher: {e}"))?;
    // The node's hand-off: a bounded queue drained by a publisher thread.
    let (tx, rx) = mpsc::sync_channel::<Vec<u8>>(crate::node::HANDOFF_CAPACITY);
    let drain = std::thread::spawn(move || {
        crate::node::drain(&rx, |bytes| {
            let _ = publisher.put(bytes).wait();
        });
        publisher
    });
    let tx = crate::node::Handoff::new(tx, drain.thread().clone());
    let (result, _) = jitter_run(
        "zenoh",
        motion,
        period,
        spin_margin,
        args.paired_loop,
        |bytes| {
            let _ = tx.try_send(bytes);
        },
    );
    drop(tx);
    let publisher = drain
        .join()
        .map_err(|_| anyhow::anyhow!("publisher thread panicked"))?;
    let _ = publisher.undeclare().wait();
    let _ = session.close().wait();
    Ok(result)
}

fn markdown(report: &BenchReport) -> String {
    let mut md = format!(
        "Planning (IK + Ruckig + collision check) from home on random reachable inputs; a segment is one Ruckig trajectory with its IK and collision check. Planning thread: {}.\n\n\
         | primitive | planned | segments | total p50 (ms) | total p99 (ms) | collision p50 (ms) | per segment p50 (ms) | per segment p99 (ms) | single segment p99 (ms) | single segment max (ms) |\n\
         |---|---|---|---|---|---|---|---|---|---|\n",
        report.planning_realtime.summary()
    );
    for p in &report.planning {
        md.push_str(&format!(
            "| {} | {}/{} | {} | {:.2} | {:.2} | {:.2} | {:.3} | {:.3} | {:.3} | {:.3} |\n",
            p.primitive,
            p.accepted,
            p.tried,
            p.segments_p50,
            p.total.p50_us / 1e3,
            p.total.p99_us / 1e3,
            p.collision.p50_us / 1e3,
            p.per_segment.p50_us / 1e3,
            p.per_segment.p99_us / 1e3,
            p.segment.p99_us / 1e3,
            p.segment.max_us / 1e3,
        ));
    }
    md.push_str(&format!(
        "\nLoop jitter: |interval between publications - period| over {:.0} s per sink; loop thread: {}; spins the last {:.0} us before each deadline.\n\n\
         | sink ({} ms period) | loop | setpoints | jitter p50 (us) | jitter p99 (us) | jitter max (us) | max late (us) | intervals off by > 1 ms | published by the helper | CPU steal during the run (ms) | loop thread's run-queue wait (ms) |\n|---|---|---|---|---|---|---|---|---|---|---|\n",
        report.seconds,
        report.realtime.summary(),
        report.spin_margin_us,
        report.period_ms
    ));
    for j in &report.jitter {
        md.push_str(&format!(
            "| {} | {} | {} | {:.1} | {:.1} | {:.1} | {:.1} | {} | {} | {} | {} |\n",
            j.sink,
            if j.paired { "paired" } else { "one thread" },
            j.setpoints,
            j.jitter.p50_us,
            j.jitter.p99_us,
            j.jitter.max_us,
            j.max_late_us,
            j.over_1ms,
            j.by_helper,
            j.steal_ms
                .map_or_else(|| "-".to_string(), |v| format!("{v:.0}")),
            j.run_wait_ms
                .map_or_else(|| "-".to_string(), |v| format!("{v:.2}"))
        ));
    }
    if let Some(c) = &report.check {
        md.push_str(&format!(
            "\nMachine check before the jitter runs: a thread set up like the loop's that only reads the clock, in {:.1} s of \
             3 ms spins, was kept from running {} times for over 100 us ({} over 1 ms, longest {:.0} us, {:.1} ms in all). Those gaps are \
             interrupts, kernel code that does not yield, or the hypervisor: no single thread on this machine can be more punctual \
             (the paired loop's helper covers for a CPU that is taken away). Kernel preemption: {}.\n",
            c.seconds, c.over_100us, c.over_1ms, c.max_us, c.total_ms, c.kernel_preemption
        ));
    }
    md
}

/// Runs the benchmark and prints it.
pub fn main(args: &BenchArgs) -> ExitCode {
    if !(args.period_ms.is_finite()
        && args.period_ms >= 0.5
        && args.seconds.is_finite()
        && args.seconds > 0.0
        && args.spin_margin_us.is_finite()
        && args.spin_margin_us >= 0.0
        && args.spin_margin_us < args.period_ms * 1e3
        && args.check_seconds.is_finite()
        && args.check_seconds >= 0.0)
    {
        eprintln!(
            "executor-rs bench: --period-ms must be >= 0.5, --seconds > 0, --spin-margin-us in [0, period) \
             and --check-seconds >= 0"
        );
        return ExitCode::from(crate::cli::EXIT_BAD_INPUT);
    }
    let dt = args.period_ms / 1e3;
    let period = Duration::from_secs_f64(dt);
    // Planned on a thread set up like the node's command thread.
    let (planning, planning_rt) = std::thread::scope(|scope| {
        scope
            .spawn(|| {
                let rt = crate::rt::setup_current_thread(false, crate::rt::PLANNING_PRIORITY);
                let model = RobotModel::embedded();
                (bench_planning(&model, args.samples, dt), rt)
            })
            .join()
            .expect("the planning thread does not panic")
    });
    let motion = hold_motion(args.seconds, dt);
    let spin_margin = Duration::from_secs_f64(args.spin_margin_us / 1e6);
    let check = (args.check_seconds > 0.0).then(|| machine_check(args.check_seconds));
    // The null sink both ways (one thread, and with the helper), Zenoh as the node streams.
    let (null, realtime) = jitter_run("null", &motion, period, spin_margin, false, |_| {});
    let (null_paired, _) = jitter_run("null", &motion, period, spin_margin, true, |_| {});
    let mut jitter = vec![null, null_paired];
    if args.zenoh {
        match zenoh_run(args, &motion, period, spin_margin) {
            Ok(result) => jitter.push(result),
            Err(e) => {
                eprintln!("executor-rs bench: {e:#}");
                return ExitCode::from(crate::cli::EXIT_FAILURE);
            }
        }
    }
    let report = BenchReport {
        period_ms: args.period_ms,
        spin_margin_us: args.spin_margin_us,
        seconds: args.seconds,
        planning,
        jitter,
        realtime,
        planning_realtime: planning_rt,
        check,
    };
    eprintln!("{}", markdown(&report));
    match serde_json::to_string_pretty(&report) {
        Ok(json) => {
            println!("{json}");
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("executor-rs bench: {e}");
            ExitCode::from(crate::cli::EXIT_FAILURE)
        }
    }
}
