//! Command-line interface: `executor-rs run | plan | codec | bench`.
//!
//! Exit codes: 0 success; 1 runtime failure (e.g. no Zenoh router reachable); 2 bad input or
//! usage (bad flags, a bad plan request, an unknown vector type); 3 the key registry does not
//! match the executor's declarations (the node refuses to start).

use std::io::Write as _;
use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Args, Parser, Subcommand};

use crate::config::{LogFormat, NodeConfig, Overrides, Pace};
use crate::supervisor::RobotModel;
use crate::{bench, codec, node, plan_json, planner, registry};

/// Exit code for bad input or usage.
pub const EXIT_BAD_INPUT: u8 = 2;
/// Exit code for a registry mismatch.
pub const EXIT_REGISTRY: u8 = 3;
/// Exit code for other runtime failures.
pub const EXIT_FAILURE: u8 = 1;

/// Motion executor of the LTODO cable-untangling system (ABB YuMi).
#[derive(Debug, Parser)]
#[command(name = "executor-rs", version, about)]
pub struct Cli {
    /// What to do.
    #[command(subcommand)]
    pub command: Command,
}

/// Subcommands.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// Run the executor node on the Zenoh bus until SIGINT/SIGTERM.
    Run(RunArgs),
    /// Plan one move from a JSON request (no network) and print the sampled trajectory as JSON.
    Plan {
        /// JSON request file (`-` for stdin).
        #[arg(long)]
        request: PathBuf,
    },
    /// Exit 0 when the executor (`LTODO_INSTANCE` or `--instance`) answers READY on its status
    /// key, else 1 with the reason: the healthcheck of a container with no shell.
    Health {
        /// Zenoh endpoint(s) to connect to (default: `LTODO_CONNECT`).
        #[arg(long)]
        connect: Vec<String>,
        /// Instance to ask (default: `LTODO_INSTANCE`, else this process's default name).
        #[arg(long)]
        instance: Option<String>,
        /// Milliseconds to wait for the answer.
        #[arg(long, default_value_t = 3000)]
        timeout_ms: u64,
    },
    /// Decode and re-encode every `<full.Name>.bin` protobuf vector of a directory.
    Codec {
        /// Directory with `<full.Name>.bin` files.
        #[arg(long = "in")]
        input: PathBuf,
        /// Directory to write the re-encoded files to (created if missing).
        #[arg(long = "out")]
        output: PathBuf,
    },
    /// Measure planning time per primitive and the setpoint loop's jitter; prints JSON on
    /// stdout and a markdown table on stderr.
    Bench(bench::BenchArgs),
}

/// Flags of `run`; each overrides the matching `LTODO_*` variable.
#[derive(Debug, Args)]
pub struct RunArgs {
    /// Zenoh endpoint(s) to connect to, e.g. tcp/127.0.0.1:7447 (repeat or comma-separate).
    #[arg(long)]
    pub connect: Vec<String>,
    /// Control period in milliseconds (one setpoint per period).
    #[arg(long)]
    pub control_period_ms: Option<f64>,
    /// Microseconds before each deadline the setpoint loop spins instead of sleeping
    /// (default 300; 0 sleeps all the way).
    #[arg(long)]
    pub spin_margin_us: Option<f64>,
    /// Stream with a helper thread on a second CPU that publishes a setpoint when it reaches the
    /// deadline first (default true; false: one thread).
    #[arg(long)]
    pub paired_loop: Option<bool>,
    /// realtime: one setpoint per control period on the wall clock (a robot; the default);
    /// lockstep: as fast as a lockstep simulator takes them, flow-controlled by ltodo/sim/clock.
    #[arg(long, value_enum)]
    pub pace: Option<Pace>,
    /// Publish every answered command on ltodo/tap/executor/<instance> for recorders (default
    /// true; LTODO_TAP).
    #[arg(long)]
    pub tap: Option<bool>,
    /// Lockstep pace: most setpoints published ahead of what the simulator reports taken
    /// (default 16).
    #[arg(long)]
    pub lockstep_window: Option<u32>,
    /// Lockstep pace: milliseconds the simulator may take no setpoint before the motion fails
    /// (default 10000).
    #[arg(long)]
    pub lockstep_stall_ms: Option<f64>,
    /// Milliseconds the start waits for the robot's measured state (ltodo/sim/robot_state)
    /// before it starts at home (default 2000; 0: do not wait).
    #[arg(long)]
    pub initial_state_wait_ms: Option<f64>,
    /// Farthest (radians, any joint) a motion's first setpoint may be from the measured robot
    /// position; further and the command is rejected STATE_MISMATCH (default 0.05).
    #[arg(long)]
    pub state_tolerance_rad: Option<f64>,
    /// Instance name used in the status and liveliness keys.
    #[arg(long)]
    pub instance: Option<String>,
    /// Registry file to check against (default: the copy embedded at build time).
    #[arg(long)]
    pub registry: Option<PathBuf>,
    /// Robot description for kinematics and collisions (default: the embedded
    /// assets/yumi/yumi.urdf).
    #[arg(long)]
    pub urdf: Option<PathBuf>,
    /// Log line format.
    #[arg(long, value_enum)]
    pub log_format: Option<LogFormat>,
    /// Log level: error, warn, info, debug or trace.
    #[arg(long)]
    pub log_level: Option<String>,
}

fn init_logging(config: &NodeConfig) {
    let level = config.level().unwrap_or(tracing::Level::INFO);
    let builder = tracing_subscriber::fmt()
        .with_writer(std::io::stderr)
        .with_max_level(level);
    let result = match config.log_format {
        LogFormat::Json => builder.json().try_init(),
        LogFormat::Text => builder.try_init(),
    };
    if let Err(e) = result {
        eprintln!("executor-rs: logging not initialised: {e}");
    }
}

fn run(args: RunArgs) -> ExitCode {
    let overrides = Overrides {
        connect: args.connect,
        control_period_ms: args.control_period_ms,
        spin_margin_us: args.spin_margin_us,
        paired_loop: args.paired_loop,
        pace: args.pace,
        tap: args.tap,
        lockstep_window: args.lockstep_window,
        lockstep_stall_ms: args.lockstep_stall_ms,
        initial_state_wait_ms: args.initial_state_wait_ms,
        state_tolerance_rad: args.state_tolerance_rad,
        instance: args.instance,
        registry: args.registry,
        urdf: args.urdf,
        log_format: args.log_format,
        log_level: args.log_level,
    };
    let config = match NodeConfig::resolve(|k| std::env::var(k).ok(), &overrides) {
        Ok(config) => config,
        Err(e) => {
            eprintln!("executor-rs: bad configuration: {e}");
            return ExitCode::from(EXIT_BAD_INPUT);
        }
    };
    init_logging(&config);
    tracing::info!(
        connect = ?config.connect,
        control_period_ms = config.control_period_ms,
        spin_margin_us = config.spin_margin_us,
        paired_loop = config.paired_loop,
        pace = config.pace.as_str(),
        tap = config.tap,
        lockstep_window = config.lockstep_window,
        lockstep_stall_ms = config.lockstep_stall_ms,
        initial_state_wait_ms = config.initial_state_wait_ms,
        state_tolerance_rad = config.state_tolerance_rad,
        instance = %config.instance,
        registry = %config
            .registry
            .as_ref()
            .map_or_else(|| "embedded".to_string(), |p| p.display().to_string()),
        urdf = %config
            .urdf
            .as_ref()
            .map_or_else(|| "embedded".to_string(), |p| p.display().to_string()),
        log_format = ?config.log_format,
        log_level = %config.log_level,
        version = env!("CARGO_PKG_VERSION"),
        "resolved configuration"
    );

    let loaded = registry::load(config.registry.as_deref()).and_then(|loaded| {
        registry::check(
            &loaded,
            &registry::executor_declarations(),
            registry::EXECUTOR_SERVICE,
        )
        .map(|()| loaded)
    });
    let loaded = match loaded {
        Ok(loaded) => loaded,
        Err(e) => {
            tracing::error!(error = %e, "registry check failed; refusing to start");
            eprintln!("executor-rs: {e}");
            return ExitCode::from(EXIT_REGISTRY);
        }
    };
    tracing::info!(source = %loaded.source, digest = %loaded.digest, "registry checked");
    let future = registry::undeclared(
        &loaded,
        &registry::executor_declarations(),
        registry::EXECUTOR_SERVICE,
    );
    if !future.is_empty() {
        tracing::warn!(keys = ?future, "the registry lists executor keys this build does not serve yet");
    }

    let model = match &config.urdf {
        None => Ok(RobotModel::embedded()),
        Some(path) => RobotModel::from_urdf_file(path),
    };
    let model = match model {
        Ok(model) => model,
        Err(e) => {
            tracing::error!(error = %e, "cannot load the robot description");
            eprintln!("executor-rs: {e}");
            return ExitCode::from(EXIT_BAD_INPUT);
        }
    };
    tracing::info!(
        collision_pairs = model.collision.pair_count(),
        "robot model loaded"
    );

    let (tx, rx) = std::sync::mpsc::channel();
    if let Err(e) = ctrlc::set_handler(move || {
        let _ = tx.send(());
    }) {
        eprintln!("executor-rs: cannot install the signal handler: {e}");
        return ExitCode::from(EXIT_FAILURE);
    }
    match node::run(&config, &loaded, model, rx) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            tracing::error!(error = %format!("{e:#}"), "executor failed");
            eprintln!("executor-rs: {e:#}");
            ExitCode::from(EXIT_FAILURE)
        }
    }
}

fn plan(request: &std::path::Path) -> ExitCode {
    let bad = |message: String| {
        eprintln!("executor-rs plan: {message}");
        ExitCode::from(EXIT_BAD_INPUT)
    };
    let text = if request.as_os_str() == "-" {
        let mut text = String::new();
        match std::io::Read::read_to_string(&mut std::io::stdin(), &mut text) {
            Ok(_) => text,
            Err(e) => return bad(format!("cannot read the request from stdin: {e}")),
        }
    } else {
        match std::fs::read_to_string(request) {
            Ok(text) => text,
            Err(e) => return bad(format!("cannot read {}: {e}", request.display())),
        }
    };
    let planned = plan_json::parse_request(&text).and_then(|r| planner::plan(&r));
    let plan = match planned {
        Ok(plan) => plan,
        Err(e) => return bad(e.to_string().replace('\n', " ")),
    };
    let stdout = std::io::stdout();
    let mut out = std::io::BufWriter::new(stdout.lock());
    let written = plan_json::write_plan(&plan, &mut out)
        .map_err(|e| e.to_string())
        .and_then(|()| {
            writeln!(out)
                .and_then(|()| out.flush())
                .map_err(|e| e.to_string())
        });
    match written {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("executor-rs plan: cannot write the plan: {e}");
            ExitCode::from(EXIT_FAILURE)
        }
    }
}

fn health(connect: Vec<String>, instance: Option<String>, timeout_ms: u64) -> ExitCode {
    let overrides = Overrides {
        connect,
        instance,
        ..Overrides::default()
    };
    let config = match NodeConfig::resolve(|k| std::env::var(k).ok(), &overrides) {
        Ok(config) => config,
        Err(e) => {
            eprintln!("executor-rs health: bad configuration: {e}");
            return ExitCode::from(EXIT_BAD_INPUT);
        }
    };
    match node::health(&config, std::time::Duration::from_millis(timeout_ms)) {
        Ok(status) => {
            println!("{} READY", status.instance);
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("executor-rs health: {e}");
            ExitCode::FAILURE
        }
    }
}

fn codec(input: &std::path::Path, output: &std::path::Path) -> ExitCode {
    match codec::roundtrip_dir(input, output) {
        Ok(n) => {
            eprintln!(
                "executor-rs codec: re-encoded {n} vectors from {} into {}",
                input.display(),
                output.display()
            );
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("executor-rs codec: {e}");
            ExitCode::from(EXIT_BAD_INPUT)
        }
    }
}

/// Runs the parsed command line and returns the process exit code.
pub fn main_with(cli: Cli) -> ExitCode {
    match cli.command {
        Command::Run(args) => run(args),
        Command::Plan { request } => plan(&request),
        Command::Codec { input, output } => codec(&input, &output),
        Command::Health {
            connect,
            instance,
            timeout_ms,
        } => health(connect, instance, timeout_ms),
        Command::Bench(args) => bench::main(&args),
    }
}
