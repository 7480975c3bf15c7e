//! The LTODO motion executor for the ABB YuMi: plans jerk-limited joint motions with Ruckig and
//! streams them as setpoints over Zenoh.
//!
//! Planning is kept apart from the node, so everything that decides is testable offline:
//!
//! - [`msgs`]: the `ltodo_msgs` protobuf types, generated from `proto/` at build time;
//! - [`registry`]: the key registry and the start-up check of the executor's declarations;
//! - [`limits`]: YuMi joint limits (chain order ABB 1, 2, 7, 3, 4, 5, 6) and home;
//! - [`planner`]: pure state-to-state Ruckig planning and sampling;
//! - [`validate`]: command checks, each mapped to an `ErrorCode`;
//! - [`supervisor`]: the decision state machine (busy, e-stop latch, commanded state);
//! - [`stream`]: the real-time setpoint loop, generic over its sink;
//! - [`node`]: Zenoh session, declarations and threads;
//! - [`config`]: the node's layered configuration;
//! - [`codec`], [`plan_json`], [`cli`]: the `codec`, `plan` and `run` subcommands.
#![warn(missing_docs)]

pub mod cli;
pub mod codec;
pub mod config;
pub mod limits;
pub mod msgs;
pub mod node;
pub mod plan_json;
pub mod planner;
pub mod registry;
pub mod stream;
pub mod supervisor;
pub mod validate;
