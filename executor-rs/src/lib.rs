//! The LTODO motion executor for the ABB YuMi: plans jerk-limited joint motions and manipulation
//! primitives with Ruckig, checks them for reachability, limits and collisions, and streams them
//! as setpoints (and gripper commands) over Zenoh.
//!
//! Planning is kept apart from the node, so everything that decides is testable offline:
//!
//! - [`msgs`]: the `ltodo_msgs` protobuf types, generated from `proto/` at build time;
//! - [`registry`]: the key registry and the start-up check of the executor's declarations;
//! - [`limits`]: YuMi joint limits (chain order ABB 1, 2, 7, 3, 4, 5, 6) and home;
//! - [`planner`]: pure state-to-state Ruckig planning and sampling;
//! - [`kinematics`]: FK of both arms from the URDF (`k`), limit-respecting damped least-squares IK;
//! - [`collision`]: table, arm-arm and self collision checks of sampled paths (Rapier's parry);
//! - [`primitives`]: validation and expansion of the manipulation primitives into Ruckig
//!   segments and gripper events, checked before anything moves;
//! - [`validate`]: command checks, each mapped to an `ErrorCode`;
//! - [`supervisor`]: the decision state machine (busy, e-stop latch, commanded state);
//! - [`stream`]: the real-time setpoint loop, generic over its sink;
//! - [`batch`]: batched copies of the setpoints for recorders (`ltodo/stream/...`);
//! - [`rt`]: best-effort real-time setup of the loop thread (memory locking, `SCHED_FIFO`);
//! - [`node`]: Zenoh session, declarations and threads;
//! - [`config`]: the node's layered configuration;
//! - [`codec`], [`plan_json`], [`bench`], [`cli`]: the `codec`, `plan`, `bench` and `run`
//!   subcommands.
#![warn(missing_docs)]

pub mod batch;
pub mod bench;
pub mod cli;
pub mod codec;
pub mod collision;
pub mod config;
pub mod kinematics;
pub mod limits;
pub mod measured;
pub mod msgs;
pub mod node;
pub mod plan_json;
pub mod planner;
pub mod primitives;
pub mod registry;
pub mod rt;
pub mod stream;
pub mod supervisor;
pub mod validate;
