//! The node's one typed configuration, resolved in one direction: defaults, then `LTODO_*`
//! environment variables, then command-line flags.
//!
//! | field | default | environment | flag |
//! |---|---|---|---|
//! | Zenoh endpoints to connect to | `tcp/127.0.0.1:7447` | `LTODO_CONNECT` (comma-separated) | `--connect` (repeatable or comma-separated) |
//! | control period, milliseconds | 4 (YuMi EGM rate, 250 Hz) | `LTODO_CONTROL_PERIOD_MS` | `--control-period-ms` |
//! | spin margin, microseconds: the setpoint loop spins this long before each deadline instead of sleeping | 300, or a quarter of a shorter period | `LTODO_SPIN_MARGIN_US` | `--spin-margin-us` |
//! | pace: `realtime` (one setpoint per control period on the wall clock, for a robot) or `lockstep` (as fast as a lockstep simulator takes them, flow-controlled by `ltodo/sim/clock`) | `realtime` | `LTODO_PACE` | `--pace` |
//! | lockstep window: most setpoints published ahead of what the simulator reports taken | 16 | `LTODO_LOCKSTEP_WINDOW` | `--lockstep-window` |
//! | lockstep stall timeout, milliseconds: a simulator that takes nothing this long fails the motion | 10000 | `LTODO_LOCKSTEP_STALL_MS` | `--lockstep-stall-ms` |
//! | tap: publish every answered command (request, ack, times) on `ltodo/tap/executor/<instance>` for recorders | on | `LTODO_TAP` | `--tap` |
//! | initial state wait, milliseconds: how long the start waits for the robot's measured state (`ltodo/sim/robot_state`) before it starts at home | 2000 | `LTODO_INITIAL_STATE_WAIT_MS` | `--initial-state-wait-ms` |
//! | state tolerance, radians: farthest a motion's first setpoint may be from the measured position on any joint (further: `STATE_MISMATCH`) | 0.05 | `LTODO_STATE_TOLERANCE_RAD` | `--state-tolerance-rad` |
//! | instance name | `executor-<pid>` | `LTODO_INSTANCE` | `--instance` |
//! | registry file | the copy embedded at build time | `LTODO_REGISTRY` | `--registry` |
//! | robot description (URDF) | `assets/yumi/yumi.urdf` embedded at build time | `LTODO_URDF` | `--urdf` |
//! | log format | `text` | `LTODO_LOG_FORMAT` | `--log-format` |
//! | log level | `info` | `LTODO_LOG_LEVEL` | `--log-level` |

use std::path::PathBuf;
use std::time::Duration;

use serde::Serialize;

/// Default Zenoh endpoint: a router on this machine.
pub const DEFAULT_CONNECT: &str = "tcp/127.0.0.1:7447";

/// Default control period, milliseconds (YuMi's EGM interface runs at 250 Hz).
pub const DEFAULT_CONTROL_PERIOD_MS: f64 = 4.0;

/// Smallest accepted control period, milliseconds.
pub const MIN_CONTROL_PERIOD_MS: f64 = 0.5;

/// Largest accepted control period, milliseconds.
pub const MAX_CONTROL_PERIOD_MS: f64 = 1000.0;

/// How log lines are written to stderr.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum LogFormat {
    /// Human-readable lines.
    Text,
    /// One JSON object per line (for log collectors).
    Json,
}

impl std::str::FromStr for LogFormat {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s.to_ascii_lowercase().as_str() {
            "text" => Ok(LogFormat::Text),
            "json" => Ok(LogFormat::Json),
            other => Err(format!("`{other}` is not a log format (text or json)")),
        }
    }
}

/// How setpoints are paced (see [`crate::stream`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Pace {
    /// One setpoint per control period on the wall clock: what a real robot needs (the default).
    Realtime,
    /// As fast as a simulator in lockstep takes them, flow-controlled by its clock: for
    /// experiments, where waiting on the wall clock moves nothing real.
    Lockstep,
}

impl Pace {
    /// The name used on the command line, in the environment and in the status details.
    pub fn as_str(self) -> &'static str {
        match self {
            Pace::Realtime => "realtime",
            Pace::Lockstep => "lockstep",
        }
    }
}

impl std::str::FromStr for Pace {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s.trim().to_ascii_lowercase().as_str() {
            "realtime" => Ok(Pace::Realtime),
            "lockstep" => Ok(Pace::Lockstep),
            other => Err(format!("`{other}` is not a pace (realtime or lockstep)")),
        }
    }
}

/// Default wait for the robot's measured state at start, milliseconds: a simulator or robot
/// driver that is up publishes it every few milliseconds (the simulator at least every 0.2 s
/// while idle), so a longer silence means nobody is there.
pub const DEFAULT_INITIAL_STATE_WAIT_MS: f64 = 2000.0;

/// Longest accepted wait for the measured state at start, milliseconds (10 minutes).
pub const MAX_INITIAL_STATE_WAIT_MS: f64 = 600_000.0;

/// Largest accepted lockstep window: below the hand-off queue to the publisher thread
/// ([`crate::node::HANDOFF_CAPACITY`]), so flow control, not the queue, bounds what is in flight.
pub const MAX_LOCKSTEP_WINDOW: u32 = 512;

/// Resolved configuration of `executor-rs run`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct NodeConfig {
    /// Zenoh endpoints the client session connects to, e.g. `tcp/127.0.0.1:7447`.
    pub connect: Vec<String>,
    /// Control period, milliseconds: one setpoint is published per period.
    pub control_period_ms: f64,
    /// Microseconds before each deadline that the setpoint loop spins instead of sleeping
    /// (absorbs late wake-ups; costs that share of one core). Below the control period.
    pub spin_margin_us: f64,
    /// Stream with a helper thread on a second CPU that publishes a setpoint when it reaches the
    /// deadline first ([`crate::stream::stream_paired`]); off: one thread.
    pub paired_loop: bool,
    /// Real-time or lockstep pace.
    pub pace: Pace,
    /// Publish each answered command (request, ack, receive and reply times) on the tap key
    /// after the ack left, for recorders; dropped, never waited for, under congestion.
    pub tap: bool,
    /// Lockstep: most setpoints published ahead of what the simulator reports taken.
    pub lockstep_window: u32,
    /// Lockstep: milliseconds without a setpoint taken before the motion fails.
    pub lockstep_stall_ms: f64,
    /// Milliseconds the start waits for the robot's measured state before it starts at home.
    pub initial_state_wait_ms: f64,
    /// Farthest, radians on any joint, a motion's first setpoint may be from the measured
    /// position ([`crate::measured::check_start`]).
    pub state_tolerance_rad: f64,
    /// Unique name of this process on the bus (in the status and liveliness keys).
    pub instance: String,
    /// Registry file to check against; `None` means the copy embedded at build time.
    pub registry: Option<PathBuf>,
    /// Robot description (URDF) for kinematics and collisions; `None` means the embedded
    /// `assets/yumi/yumi.urdf`.
    pub urdf: Option<PathBuf>,
    /// Log line format.
    pub log_format: LogFormat,
    /// Most verbose level logged: error, warn, info, debug or trace.
    pub log_level: String,
}

impl Default for NodeConfig {
    fn default() -> Self {
        Self {
            connect: vec![DEFAULT_CONNECT.to_string()],
            control_period_ms: DEFAULT_CONTROL_PERIOD_MS,
            spin_margin_us: crate::stream::SPIN_MARGIN.as_secs_f64() * 1e6,
            paired_loop: true,
            pace: Pace::Realtime,
            tap: true,
            lockstep_window: crate::stream::DEFAULT_LOCKSTEP_WINDOW,
            lockstep_stall_ms: crate::stream::DEFAULT_STALL_TIMEOUT.as_secs_f64() * 1e3,
            initial_state_wait_ms: DEFAULT_INITIAL_STATE_WAIT_MS,
            state_tolerance_rad: crate::measured::DEFAULT_STATE_TOLERANCE,
            instance: format!("executor-{}", std::process::id()),
            registry: None,
            urdf: None,
            log_format: LogFormat::Text,
            log_level: "info".to_string(),
        }
    }
}

/// Values given on the command line; `None` (or empty) means "not given".
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Overrides {
    /// `--connect`.
    pub connect: Vec<String>,
    /// `--control-period-ms`.
    pub control_period_ms: Option<f64>,
    /// `--spin-margin-us`.
    pub spin_margin_us: Option<f64>,
    /// `--paired-loop`.
    pub paired_loop: Option<bool>,
    /// `--pace`.
    pub pace: Option<Pace>,
    /// `--tap`.
    pub tap: Option<bool>,
    /// `--lockstep-window`.
    pub lockstep_window: Option<u32>,
    /// `--lockstep-stall-ms`.
    pub lockstep_stall_ms: Option<f64>,
    /// `--initial-state-wait-ms`.
    pub initial_state_wait_ms: Option<f64>,
    /// `--state-tolerance-rad`.
    pub state_tolerance_rad: Option<f64>,
    /// `--instance`.
    pub instance: Option<String>,
    /// `--registry`.
    pub registry: Option<PathBuf>,
    /// `--urdf`.
    pub urdf: Option<PathBuf>,
    /// `--log-format`.
    pub log_format: Option<LogFormat>,
    /// `--log-level`.
    pub log_level: Option<String>,
}

/// A configuration value that cannot be used.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{source_name}: {message}")]
pub struct ConfigError {
    /// Where the value came from, e.g. `LTODO_CONTROL_PERIOD_MS` or `--instance`.
    pub source_name: String,
    /// What is wrong.
    pub message: String,
}

fn error(source: &str, message: impl Into<String>) -> ConfigError {
    ConfigError {
        source_name: source.to_string(),
        message: message.into(),
    }
}

fn parse_bool(source: &str, value: &str) -> Result<bool, ConfigError> {
    match value.trim() {
        "1" | "true" | "yes" | "on" => Ok(true),
        "0" | "false" | "no" | "off" => Ok(false),
        _ => Err(error(
            source,
            format!("`{value}` is not a yes or no (1/0, true/false)"),
        )),
    }
}

fn split_endpoints(value: &str) -> Vec<String> {
    value
        .split(',')
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .map(str::to_string)
        .collect()
}

impl NodeConfig {
    /// Resolves defaults, then the environment read through `env`, then `overrides`.
    ///
    /// `env` is a parameter (normally `|k| std::env::var(k).ok()`) so tests need not touch the
    /// process environment.
    pub fn resolve(
        env: impl Fn(&str) -> Option<String>,
        overrides: &Overrides,
    ) -> Result<Self, ConfigError> {
        let mut config = Self::default();
        if let Some(value) = env("LTODO_CONNECT") {
            config.connect = split_endpoints(&value);
            if config.connect.is_empty() {
                return Err(error("LTODO_CONNECT", "lists no endpoint"));
            }
        }
        if let Some(value) = env("LTODO_CONTROL_PERIOD_MS") {
            config.control_period_ms = value.trim().parse().map_err(|_| {
                error(
                    "LTODO_CONTROL_PERIOD_MS",
                    format!("`{value}` is not a number of milliseconds"),
                )
            })?;
            config.check_period("LTODO_CONTROL_PERIOD_MS")?;
        }
        if let Some(value) = env("LTODO_SPIN_MARGIN_US") {
            config.spin_margin_us = value.trim().parse().map_err(|_| {
                error(
                    "LTODO_SPIN_MARGIN_US",
                    format!("`{value}` is not a number of microseconds"),
                )
            })?;
        }
        if let Some(value) = env("LTODO_PAIRED_LOOP") {
            config.paired_loop = parse_bool("LTODO_PAIRED_LOOP", &value)?;
        }
        if let Some(value) = env("LTODO_TAP") {
            config.tap = parse_bool("LTODO_TAP", &value)?;
        }
        if let Some(value) = env("LTODO_PACE") {
            config.pace = value.parse().map_err(|e: String| error("LTODO_PACE", e))?;
        }
        if let Some(value) = env("LTODO_LOCKSTEP_WINDOW") {
            config.lockstep_window = value.trim().parse().map_err(|_| {
                error(
                    "LTODO_LOCKSTEP_WINDOW",
                    format!("`{value}` is not a number of setpoints"),
                )
            })?;
            config.check_window("LTODO_LOCKSTEP_WINDOW")?;
        }
        if let Some(value) = env("LTODO_LOCKSTEP_STALL_MS") {
            config.lockstep_stall_ms = value.trim().parse().map_err(|_| {
                error(
                    "LTODO_LOCKSTEP_STALL_MS",
                    format!("`{value}` is not a number of milliseconds"),
                )
            })?;
            config.check_stall("LTODO_LOCKSTEP_STALL_MS")?;
        }
        if let Some(value) = env("LTODO_INITIAL_STATE_WAIT_MS") {
            config.initial_state_wait_ms = value.trim().parse().map_err(|_| {
                error(
                    "LTODO_INITIAL_STATE_WAIT_MS",
                    format!("`{value}` is not a number of milliseconds"),
                )
            })?;
            config.check_state_wait("LTODO_INITIAL_STATE_WAIT_MS")?;
        }
        if let Some(value) = env("LTODO_STATE_TOLERANCE_RAD") {
            config.state_tolerance_rad = value.trim().parse().map_err(|_| {
                error(
                    "LTODO_STATE_TOLERANCE_RAD",
                    format!("`{value}` is not a number of radians"),
                )
            })?;
            config.check_tolerance("LTODO_STATE_TOLERANCE_RAD")?;
        }
        if let Some(value) = env("LTODO_INSTANCE") {
            config.instance = value;
            config.check_instance("LTODO_INSTANCE")?;
        }
        if let Some(value) = env("LTODO_REGISTRY") {
            if !value.is_empty() {
                config.registry = Some(PathBuf::from(value));
            }
        }
        if let Some(value) = env("LTODO_URDF") {
            if !value.is_empty() {
                config.urdf = Some(PathBuf::from(value));
            }
        }
        if let Some(value) = env("LTODO_LOG_FORMAT") {
            config.log_format = value
                .parse()
                .map_err(|e: String| error("LTODO_LOG_FORMAT", e))?;
        }
        if let Some(value) = env("LTODO_LOG_LEVEL") {
            config.log_level = value;
            config.check_level("LTODO_LOG_LEVEL")?;
        }

        if !overrides.connect.is_empty() {
            config.connect = overrides
                .connect
                .iter()
                .flat_map(|v| split_endpoints(v))
                .collect();
            if config.connect.is_empty() {
                return Err(error("--connect", "lists no endpoint"));
            }
        }
        if let Some(value) = overrides.control_period_ms {
            config.control_period_ms = value;
            config.check_period("--control-period-ms")?;
        }
        if let Some(value) = overrides.paired_loop {
            config.paired_loop = value;
        }
        if let Some(value) = overrides.tap {
            config.tap = value;
        }
        if let Some(value) = overrides.spin_margin_us {
            config.spin_margin_us = value;
        }
        if let Some(value) = overrides.pace {
            config.pace = value;
        }
        if let Some(value) = overrides.lockstep_window {
            config.lockstep_window = value;
            config.check_window("--lockstep-window")?;
        }
        if let Some(value) = overrides.lockstep_stall_ms {
            config.lockstep_stall_ms = value;
            config.check_stall("--lockstep-stall-ms")?;
        }
        if let Some(value) = overrides.initial_state_wait_ms {
            config.initial_state_wait_ms = value;
            config.check_state_wait("--initial-state-wait-ms")?;
        }
        if let Some(value) = overrides.state_tolerance_rad {
            config.state_tolerance_rad = value;
            config.check_tolerance("--state-tolerance-rad")?;
        }
        // The margin is checked against the period it ends up with, wherever either came from;
        // not given, it is the default or a quarter of a shorter period.
        if overrides.spin_margin_us.is_some() {
            config.check_margin("--spin-margin-us")?;
        } else if env("LTODO_SPIN_MARGIN_US").is_some() {
            config.check_margin("LTODO_SPIN_MARGIN_US")?;
        } else {
            config.spin_margin_us = config.spin_margin_us.min(config.control_period_ms * 250.0);
        }
        if let Some(value) = &overrides.instance {
            config.instance = value.clone();
            config.check_instance("--instance")?;
        }
        if let Some(value) = &overrides.registry {
            config.registry = Some(value.clone());
        }
        if let Some(value) = &overrides.urdf {
            config.urdf = Some(value.clone());
        }
        if let Some(value) = overrides.log_format {
            config.log_format = value;
        }
        if let Some(value) = &overrides.log_level {
            config.log_level = value.clone();
            config.check_level("--log-level")?;
        }
        Ok(config)
    }

    fn check_period(&self, source: &str) -> Result<(), ConfigError> {
        let ms = self.control_period_ms;
        if !ms.is_finite() || !(MIN_CONTROL_PERIOD_MS..=MAX_CONTROL_PERIOD_MS).contains(&ms) {
            return Err(error(
                source,
                format!("control period {ms} ms is outside [{MIN_CONTROL_PERIOD_MS}, {MAX_CONTROL_PERIOD_MS}] ms"),
            ));
        }
        Ok(())
    }

    fn check_margin(&self, source: &str) -> Result<(), ConfigError> {
        let us = self.spin_margin_us;
        let period_us = self.control_period_ms * 1000.0;
        if !us.is_finite() || us < 0.0 || us >= period_us {
            return Err(error(
                source,
                format!("spin margin {us} us must be at least 0 and below the control period ({period_us} us)"),
            ));
        }
        Ok(())
    }

    fn check_window(&self, source: &str) -> Result<(), ConfigError> {
        let n = self.lockstep_window;
        if !(1..=MAX_LOCKSTEP_WINDOW).contains(&n) {
            return Err(error(
                source,
                format!("lockstep window {n} is outside [1, {MAX_LOCKSTEP_WINDOW}] setpoints"),
            ));
        }
        Ok(())
    }

    fn check_stall(&self, source: &str) -> Result<(), ConfigError> {
        let ms = self.lockstep_stall_ms;
        if !ms.is_finite() || !(1.0..=3_600_000.0).contains(&ms) {
            return Err(error(
                source,
                format!("lockstep stall timeout {ms} ms is outside [1, 3600000] ms"),
            ));
        }
        Ok(())
    }

    fn check_state_wait(&self, source: &str) -> Result<(), ConfigError> {
        let ms = self.initial_state_wait_ms;
        if !ms.is_finite() || !(0.0..=MAX_INITIAL_STATE_WAIT_MS).contains(&ms) {
            return Err(error(
                source,
                format!(
                    "initial state wait {ms} ms is outside [0, {MAX_INITIAL_STATE_WAIT_MS}] ms"
                ),
            ));
        }
        Ok(())
    }

    fn check_tolerance(&self, source: &str) -> Result<(), ConfigError> {
        let rad = self.state_tolerance_rad;
        if !rad.is_finite() || rad <= 0.0 || rad > std::f64::consts::PI {
            return Err(error(
                source,
                format!("state tolerance {rad} rad must be above 0 and at most pi"),
            ));
        }
        Ok(())
    }

    fn check_instance(&self, source: &str) -> Result<(), ConfigError> {
        let ok = !self.instance.is_empty()
            && self
                .instance
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.'));
        if !ok {
            return Err(error(
                source,
                format!(
                    "instance `{}` must be non-empty and use only letters, digits, `-`, `_` and `.` (it becomes one key chunk)",
                    self.instance
                ),
            ));
        }
        Ok(())
    }

    fn check_level(&self, source: &str) -> Result<(), ConfigError> {
        self.level()
            .map(|_| ())
            .ok_or_else(|| error(source, format!("`{}` is not a log level", self.log_level)))
    }

    /// The log level as a tracing filter.
    pub fn level(&self) -> Option<tracing::Level> {
        self.log_level.parse().ok()
    }

    /// The control period.
    pub fn control_period(&self) -> Duration {
        Duration::from_secs_f64(self.control_period_ms / 1000.0)
    }

    /// The setpoint loop's spin margin.
    pub fn spin_margin(&self) -> Duration {
        Duration::from_secs_f64(self.spin_margin_us / 1e6)
    }

    /// How long the start waits for the robot's measured state.
    pub fn initial_state_wait(&self) -> Duration {
        Duration::from_secs_f64(self.initial_state_wait_ms / 1e3)
    }

    /// Flow control of the lockstep pace.
    pub fn lockstep(&self) -> crate::stream::LockstepParams {
        crate::stream::LockstepParams {
            window: self.lockstep_window,
            stall_timeout: Duration::from_secs_f64(self.lockstep_stall_ms / 1e3),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::HashMap;

    fn env(pairs: &[(&str, &str)]) -> impl Fn(&str) -> Option<String> {
        let map: HashMap<String, String> = pairs
            .iter()
            .map(|(k, v)| (k.to_string(), v.to_string()))
            .collect();
        move |k| map.get(k).cloned()
    }

    /// The configuration from these environment variables alone (no flags).
    fn from_env(pairs: &[(&str, &str)]) -> Result<NodeConfig, ConfigError> {
        NodeConfig::resolve(env(pairs), &Overrides::default())
    }

    #[test]
    fn defaults() {
        let config = from_env(&[]).unwrap();
        assert_eq!(config.connect, vec![DEFAULT_CONNECT]);
        assert_eq!(config.control_period_ms, 4.0);
        assert_eq!(config.instance, format!("executor-{}", std::process::id()));
        assert_eq!(config.registry, None);
        assert_eq!(config.control_period(), Duration::from_millis(4));
    }

    #[test]
    fn environment_then_flags() {
        let e = env(&[
            ("LTODO_CONNECT", "tcp/10.0.0.1:7447, tcp/10.0.0.2:7447"),
            ("LTODO_CONTROL_PERIOD_MS", "2"),
            ("LTODO_INSTANCE", "exec-a"),
            ("LTODO_REGISTRY", "/tmp/r.json"),
            ("LTODO_LOG_FORMAT", "json"),
        ]);
        let config = NodeConfig::resolve(&e, &Overrides::default()).unwrap();
        assert_eq!(config.connect.len(), 2);
        assert_eq!(config.control_period_ms, 2.0);
        assert_eq!(config.instance, "exec-a");
        assert_eq!(config.log_format, LogFormat::Json);

        let flags = Overrides {
            connect: vec!["tcp/127.0.0.1:7000".into()],
            control_period_ms: Some(8.0),
            instance: Some("exec-b".into()),
            ..Overrides::default()
        };
        let config = NodeConfig::resolve(&e, &flags).unwrap();
        assert_eq!(config.connect, vec!["tcp/127.0.0.1:7000"]);
        assert_eq!(config.control_period_ms, 8.0);
        assert_eq!(config.instance, "exec-b");
        assert_eq!(config.registry, Some(PathBuf::from("/tmp/r.json")));
    }

    #[test]
    fn bad_values_name_their_source() {
        let err = from_env(&[("LTODO_CONTROL_PERIOD_MS", "fast")]).unwrap_err();
        assert_eq!(err.source_name, "LTODO_CONTROL_PERIOD_MS");
        let flags = Overrides {
            control_period_ms: Some(0.0),
            ..Overrides::default()
        };
        let err = NodeConfig::resolve(env(&[]), &flags).unwrap_err();
        assert_eq!(err.source_name, "--control-period-ms");
        let flags = Overrides {
            instance: Some("a/b".into()),
            ..Overrides::default()
        };
        assert_eq!(
            NodeConfig::resolve(env(&[]), &flags)
                .unwrap_err()
                .source_name,
            "--instance"
        );
    }

    #[test]
    fn the_paired_loop_is_on_by_default_and_can_be_turned_off() {
        assert!(from_env(&[]).unwrap().paired_loop);
        assert!(!from_env(&[("LTODO_PAIRED_LOOP", "0")]).unwrap().paired_loop);
        let flags = Overrides {
            paired_loop: Some(true),
            ..Overrides::default()
        };
        let config = NodeConfig::resolve(env(&[("LTODO_PAIRED_LOOP", "false")]), &flags).unwrap();
        assert!(config.paired_loop, "the flag wins over the environment");
        let err = from_env(&[("LTODO_PAIRED_LOOP", "maybe")]).unwrap_err();
        assert_eq!(err.source_name, "LTODO_PAIRED_LOOP");
    }

    #[test]
    fn the_tap_is_on_by_default_and_can_be_turned_off() {
        assert!(from_env(&[]).unwrap().tap);
        assert!(!from_env(&[("LTODO_TAP", "off")]).unwrap().tap);
        let flags = Overrides {
            tap: Some(false),
            ..Overrides::default()
        };
        assert!(
            !NodeConfig::resolve(env(&[("LTODO_TAP", "1")]), &flags)
                .unwrap()
                .tap
        );
        assert_eq!(
            from_env(&[("LTODO_TAP", "2")]).unwrap_err().source_name,
            "LTODO_TAP"
        );
    }

    #[test]
    fn the_pace_is_realtime_unless_lockstep_is_asked_for() {
        let config = from_env(&[]).unwrap();
        assert_eq!(config.pace, Pace::Realtime);
        assert_eq!(config.lockstep(), crate::stream::LockstepParams::default());
        let config = from_env(&[
            ("LTODO_PACE", "lockstep"),
            ("LTODO_LOCKSTEP_WINDOW", "8"),
            ("LTODO_LOCKSTEP_STALL_MS", "2500"),
        ])
        .unwrap();
        assert_eq!(config.pace, Pace::Lockstep);
        assert_eq!(config.lockstep().window, 8);
        assert_eq!(config.lockstep().stall_timeout, Duration::from_millis(2500));
        let flags = Overrides {
            pace: Some(Pace::Realtime),
            lockstep_window: Some(25),
            ..Overrides::default()
        };
        let config = NodeConfig::resolve(env(&[("LTODO_PACE", "lockstep")]), &flags).unwrap();
        assert_eq!(
            config.pace,
            Pace::Realtime,
            "the flag wins over the environment"
        );
        assert_eq!(config.lockstep_window, 25);
        for (key, bad) in [
            ("LTODO_PACE", "fast"),
            ("LTODO_LOCKSTEP_WINDOW", "0"),
            ("LTODO_LOCKSTEP_WINDOW", "100000"),
            ("LTODO_LOCKSTEP_STALL_MS", "nan"),
            ("LTODO_LOCKSTEP_STALL_MS", "0"),
        ] {
            let err = from_env(&[(key, bad)]).unwrap_err();
            assert_eq!(err.source_name, key, "{bad}");
        }
    }

    #[test]
    fn the_initial_state_wait_and_the_state_tolerance_are_bounded_and_overridable() {
        let config = from_env(&[]).unwrap();
        assert_eq!(config.initial_state_wait(), Duration::from_secs(2));
        assert_eq!(
            config.state_tolerance_rad,
            crate::measured::DEFAULT_STATE_TOLERANCE
        );
        let config = from_env(&[
            ("LTODO_INITIAL_STATE_WAIT_MS", "0"),
            ("LTODO_STATE_TOLERANCE_RAD", "0.01"),
        ])
        .unwrap();
        assert_eq!(config.initial_state_wait(), Duration::ZERO);
        assert_eq!(config.state_tolerance_rad, 0.01);
        let flags = Overrides {
            initial_state_wait_ms: Some(15000.0),
            state_tolerance_rad: Some(0.2),
            ..Overrides::default()
        };
        let config =
            NodeConfig::resolve(env(&[("LTODO_INITIAL_STATE_WAIT_MS", "10")]), &flags).unwrap();
        assert_eq!(config.initial_state_wait(), Duration::from_secs(15));
        assert_eq!(config.state_tolerance_rad, 0.2);
        for (key, bad) in [
            ("LTODO_INITIAL_STATE_WAIT_MS", "-1"),
            ("LTODO_INITIAL_STATE_WAIT_MS", "nan"),
            ("LTODO_INITIAL_STATE_WAIT_MS", "1e9"),
            ("LTODO_STATE_TOLERANCE_RAD", "0"),
            ("LTODO_STATE_TOLERANCE_RAD", "inf"),
            ("LTODO_STATE_TOLERANCE_RAD", "4"),
            ("LTODO_STATE_TOLERANCE_RAD", "wide"),
        ] {
            let err = from_env(&[(key, bad)]).unwrap_err();
            assert_eq!(err.source_name, key, "{bad}");
        }
        let flags = Overrides {
            state_tolerance_rad: Some(-0.1),
            ..Overrides::default()
        };
        assert_eq!(
            NodeConfig::resolve(env(&[]), &flags)
                .unwrap_err()
                .source_name,
            "--state-tolerance-rad"
        );
    }

    #[test]
    fn spin_margin_is_checked_against_the_period() {
        assert_eq!(
            from_env(&[]).unwrap().spin_margin(),
            crate::stream::SPIN_MARGIN
        );
        let config = from_env(&[("LTODO_SPIN_MARGIN_US", "250")]).unwrap();
        assert_eq!(config.spin_margin(), Duration::from_micros(250));
        for bad in ["-1", "nan"] {
            let err = from_env(&[("LTODO_SPIN_MARGIN_US", bad)]).unwrap_err();
            assert_eq!(err.source_name, "LTODO_SPIN_MARGIN_US", "{bad}");
        }
        // A margin that fits 4 ms but not the 0.5 ms period given with it is refused.
        let flags = Overrides {
            control_period_ms: Some(0.5),
            spin_margin_us: Some(600.0),
            ..Overrides::default()
        };
        let err = NodeConfig::resolve(env(&[]), &flags).unwrap_err();
        assert_eq!(err.source_name, "--spin-margin-us");
        assert!(
            err.message.contains("below the control period"),
            "{}",
            err.message
        );
    }
}
