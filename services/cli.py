"""The ``ltodo`` command line.

ltodo episode            untangle a simulated cable on a local stack (started and stopped for you)
ltodo experiment         every experiment of the paper (Tables 6-10) and the command that runs it here
ltodo experiment untangle --tier D1|D2|D3 --trials N --seed S   scored episodes -> EXPERIMENTS.md
ltodo experiment inspect --tier A1|A2|A3 --trials N --seed S [--tracer T]   inspection, the same
ltodo up [--detach]      start router, executor and services; Ctrl-C or `ltodo down` stops them
ltodo down               stop a stack started with `ltodo up`
ltodo status             health of every running process
ltodo health SERVICE [--instance I]   exit 0 when it answers READY (compose healthchecks)
ltodo router             a Zenoh router (what `ltodo up` runs first)
ltodo record [--out DIR] [--duration S]   record a live system to MCAP, one file per episode
ltodo replay FILE.mcap [--speed X | --fast]   republish a recording on its original keys
ltodo inspect FILE.mcap  keys, counts, first/last times, metadata and dropped messages of a recording
ltodo viz FILE.mcap [--frame N]   a recorded frame drawn with traces, crossings, knots and grasps
ltodo report FILE.mcap   the episode's HTML report (frames, decisions, timings)
ltodo rerun FILE.mcap... today's perception, topology and policy on a recording; diff the decisions
ltodo bench NAME         roundtrip|sim|tracing|crossings|endpoints|executor|pace|knots|recording|scaling
                         -> BENCHMARKS.md
ltodo sim dataset|view|tiers   simulator datasets and pictures (`ltodo sim dataset -h`)
ltodo topology FILE.json|- [--json]   crossings, cancellation, knots, exact knot type (- reads stdin)
ltodo trace IMAGE [--start X,Y] [--json] [--overlay OUT.png]       trace a cable
ltodo data make --kind synth|sim ...   training data;  ltodo train tracer ...   train the tracer
ltodo export onnx        write models/*/*.onnx (what perception and topology serve) from the weights
"""

from __future__ import annotations

import argparse
import logging
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from services import launcher


def _scale(values: list[str]) -> dict[str, int]:
    out = {}
    for item in values:
        name, _, count = item.partition("=")
        if not count.isdigit() or int(count) < 1:
            raise SystemExit(f"ltodo: --scale expects NAME=COUNT with COUNT >= 1, got {item!r}")
        out[name] = int(count)
    return out


def _stack(args: argparse.Namespace) -> launcher.Stack:
    services = tuple(s for s in args.services.split(",") if s) if args.services else None
    return launcher.Stack(
        run_dir=Path(args.run_dir),
        port=args.port,
        services=services if services is not None else launcher.PYTHON_SERVICES,
        scale=_scale(args.scale),
        executor=not args.no_executor,
        pace=args.pace,
        secure=getattr(args, "secure", False),
    )


def cmd_router(args: argparse.Namespace) -> int:
    from services.router import run_router

    logging.basicConfig(level=logging.INFO, format="%(asctime)s router %(levelname)s %(message)s")
    from services.access import AccessError

    try:
        return run_router(args.listen, args.connect, users=Path(args.users) if args.users else None)
    except AccessError as exc:
        print(f"ltodo router: {exc}", file=sys.stderr)
        return 2


def cmd_up(args: argparse.Namespace) -> int:
    run_dir = Path(args.run_dir)
    if args.detach:
        return _up_detached(args, run_dir)
    stack = _stack(args)
    stop = threading.Event()
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    try:
        stack.start(timeout=args.timeout)
    except launcher.LaunchError as exc:
        print(f"ltodo up: {exc}", file=sys.stderr)
        return 1
    print(launcher.format_statuses(stack.statuses()), flush=True)
    print(
        f"stack up on {stack.endpoint}; logs in {run_dir / 'logs'}; Ctrl-C or `ltodo down` stops it",
        flush=True,
    )
    while not stop.wait(0.5):
        pass
    killed = stack.stop()
    print("stack stopped" + (f" (killed: {', '.join(killed)})" if killed else ""), flush=True)
    return 0


def _up_detached(args: argparse.Namespace, run_dir: Path) -> int:
    argv = [
        sys.executable,
        "-m",
        "services.cli",
        "up",
        "--run-dir",
        str(run_dir),
        "--port",
        str(args.port),
        "--timeout",
        str(args.timeout),
    ]
    if args.services is not None:
        argv += ["--services", args.services]
    for item in args.scale:
        argv += ["--scale", item]
    if args.no_executor:
        argv.append("--no-executor")
    argv += ["--pace", args.pace]
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / launcher.STATE_FILE).unlink(missing_ok=True)
    with open(run_dir / "supervisor.log", "ab") as log:
        proc = subprocess.Popen(
            argv,
            stdin=subprocess.DEVNULL,
            stdout=log,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )
    deadline = time.monotonic() + args.timeout + 15
    while time.monotonic() < deadline:
        state = launcher.read_state(run_dir)
        if state and state.get("ready"):
            stack = launcher.Stack(run_dir=run_dir, port=args.port)
            print(launcher.format_statuses(stack.statuses()))
            print(f"stack up on tcp/127.0.0.1:{args.port} (supervisor pid {proc.pid}); `ltodo down` stops it")
            return 0
        if proc.poll() is not None:
            print(
                f"ltodo up: supervisor exited with {proc.returncode}; see {run_dir}/supervisor.log:",
                file=sys.stderr,
            )
            print((run_dir / "supervisor.log").read_text(errors="replace")[-2000:], file=sys.stderr)
            return 1
        time.sleep(0.1)
    launcher.down(run_dir)
    print("ltodo up: stack did not become ready in time", file=sys.stderr)
    return 1


def cmd_down(args: argparse.Namespace) -> int:
    running, killed = launcher.down(Path(args.run_dir))
    if not running:
        print("no stack is running here")
        return 0
    print("stack stopped" + (f" (had to kill: {', '.join(killed)})" if killed else ""))
    return 0


def cmd_health(args: argparse.Namespace) -> int:
    """Exit 0 when an instance of the service answers READY on its status key, else 1 with one
    line saying what answered (a compose healthcheck runs it in the service's container)."""
    import re

    from ltodo_msgs import health_pb2
    from services.runtime.bus import BusError, ZenohBus

    for part, what in ((args.service, "service"), (args.instance, "instance")):
        if not re.fullmatch(r"[A-Za-z0-9_.*-]+", part):
            print(
                f"ltodo health: bad {what} {part!r}: one key chunk of letters, digits, _.-*", file=sys.stderr
            )
            return 2
    # zenoh spells a wildcard inside a chunk `$*` (a chunk of its own is `*`)
    instance = args.instance if args.instance == "*" else args.instance.replace("*", "$*")
    key = f"ltodo/status/{args.service}/{instance}"
    try:
        bus = ZenohBus.open("client", [args.connect], [])
    except Exception as exc:  # zenoh raises its own ZError for an unreachable or refused router
        print(f"ltodo health: cannot reach {args.connect}: {exc}", file=sys.stderr)
        return 1
    try:
        found = bus.query(key, None, health_pb2.ServiceStatus, timeout=args.timeout, all_replies=True)
    except BusError as exc:
        print(f"ltodo health: {key}: {exc}", file=sys.stderr)
        return 1
    finally:
        bus.close()
    ready = [s for s in found if s.state == health_pb2.SERVICE_STATE_READY]
    key = f"ltodo/status/{args.service}/{args.instance}"
    if ready:
        print(", ".join(f"{s.instance} READY" for s in ready))
        return 0
    states = ", ".join(f"{s.instance} {health_pb2.ServiceState.Name(s.state)}" for s in found) or "no answer"
    print(f"ltodo health: {key}: {states}", file=sys.stderr)
    return 1


def cmd_status(args: argparse.Namespace) -> int:
    stack = launcher.Stack(run_dir=Path(args.run_dir), port=args.port)
    statuses = stack.statuses(timeout=args.timeout)
    if not statuses:
        print(f"nothing answered on tcp/127.0.0.1:{args.port}", file=sys.stderr)
        return 1
    print(launcher.format_statuses(statuses))
    return 0


#: what an episode needs answering READY before it starts on a stack it did not start
EPISODE_SERVICES = ("executor", "simulator", "perception", "topology", "policy")


def wait_for_services(bus, names: tuple[str, ...], timeout: float) -> list[str]:
    """Poll the stack's status queryables until each service in ``names`` has a READY instance;
    the names still missing when ``timeout`` s have passed (empty: all ready)."""
    from ltodo_msgs import health_pb2
    from services.runtime.bus import BusError

    deadline = time.monotonic() + timeout
    while True:
        try:
            found = bus.query(
                "ltodo/status/**", None, health_pb2.ServiceStatus, timeout=2.0, all_replies=True
            )
        except BusError:
            found = []
        ready = {s.service for s in found if s.state == health_pb2.SERVICE_STATE_READY}
        missing = [n for n in names if n not in ready]
        if not missing or time.monotonic() >= deadline:
            return missing
        time.sleep(1.0)


def _with_stack(args: argparse.Namespace, name: str, body) -> int:
    """Run ``body(bus)`` against the stack on ``args.port``, starting a local one if none answers
    (and stopping it afterwards); with ``--connect ENDPOINT``, against the stack behind that router
    (a compose deployment, another host), logged in with ``LTODO_ZENOH_USER``/``PASSWORD`` when
    set, once the services an episode needs are READY."""
    from services.runtime.bus import ZenohBus

    if getattr(args, "connect", None):
        bus = ZenohBus.open("client", [args.connect], [])
        try:
            missing = wait_for_services(bus, EPISODE_SERVICES, args.timeout)
            if missing:
                print(
                    f"ltodo {name}: not ready on {args.connect} after {args.timeout:.0f} s: "
                    + ", ".join(missing),
                    file=sys.stderr,
                )
                return 1
            return body(bus)
        finally:
            bus.close()
    stack = None
    if not launcher.port_open(args.port):
        stack = _stack(args)
        print(f"starting a local stack on {stack.endpoint} ...", flush=True)
        try:
            stack.start(timeout=args.timeout)
        except launcher.LaunchError as exc:
            print(f"ltodo {name}: {exc}", file=sys.stderr)
            return 1
        print(launcher.format_statuses(stack.statuses()), flush=True)
    env = stack.credentials() if stack is not None else launcher.operator_env(Path(args.run_dir))
    bus = ZenohBus.open("client", [f"tcp/127.0.0.1:{args.port}"], [], env=env or None)
    started = time.time()
    try:
        return body(bus)
    finally:
        bus.close()
        if stack is not None:
            stack.stop()
            _say_recordings(Path(args.run_dir) / "recordings", started)


def _say_recordings(directory: Path, since: float) -> None:
    """Name the episode recordings (and their reports) a local stack's recorder left behind."""
    files = sorted(p for p in directory.glob("ltodo-*-ep*.mcap") if p.stat().st_mtime >= since)
    for p in files:
        report = p.with_suffix(".html")
        print(f"recording: {p}" + (f"  report: {report}" if report.exists() else "  (no report)"))


def _wait_for_report(directory: Path, since: float, timeout: float) -> None:
    """Wait for the recorder of a stack this command did not start to close the episode's
    recording (its report is written as the file closes), then name both."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        files = [p for p in directory.glob("ltodo-*-ep*.mcap") if p.stat().st_mtime >= since]
        if files and all(p.with_suffix(".html").exists() for p in files):
            _say_recordings(directory, since)
            return
        time.sleep(1.0)
    print(
        f"ltodo episode: no closed recording with a report in {directory} after {timeout:.0f} s",
        file=sys.stderr,
    )


def cmd_demo(args: argparse.Namespace) -> int:
    """``ltodo demo record`` (scripted, in-process: scripts/record_demo.py) and ``ltodo demo run``
    (one roll-out over the stack, scored by the simulator's ground truth)."""
    if args.demo_command == "record":
        scripts = Path(__file__).resolve().parents[1] / "scripts"
        sys.path.insert(0, str(scripts))
        import record_demo

        argv = ["record", "--scene", args.scenario, "--seed", str(args.seed), "--moves", args.moves]
        argv += ["--modes", args.modes, "--out", args.out]
        return record_demo.main(argv)

    from ltodo.policy.demo import DemoError, load_demo
    from ltodo_msgs import policy_pb2
    from services.experiment import DemoRunner, ExperimentError, describe
    from services.runtime.bus import BusError

    try:
        demo = load_demo(args.demo)
    except DemoError as exc:
        print(f"ltodo demo run: {exc}", file=sys.stderr)
        return 2

    def body(bus) -> int:
        runner = DemoRunner(bus)
        runner.on_decision = lambda d: print(describe(d), flush=True)
        print(f"demo: {args.demo} ({len(demo.steps)} steps) on {args.scenario} seed {args.seed}", flush=True)
        try:
            r, status, _ = runner.run_demo(
                args.scenario, args.seed, demo.to_json(), args.max_actions, timeout=args.episode_timeout
            )
        except (BusError, ExperimentError) as exc:
            print(f"ltodo demo run: {exc}", file=sys.stderr)
            return 1
        outcome = policy_pb2.EpisodeOutcome.Name(status.outcome).removeprefix("EPISODE_OUTCOME_")
        print(f"policy: {outcome} ({r.stop_reason}) after {r.actions} actions in {r.wall_seconds:.1f} s")
        if status.error.message:
            print(f"policy said: {status.error.message}")
        print(
            f"ground truth: cable 0 {r.initial_type} -> {r.final_type} "
            f"(policy saw {r.perceived_type or '-'}); "
            f"worst joint gap {r.max_joint_gap * 1000:.1f} mm"
        )
        return 0 if r.final_type == "3_1" else 1

    return _with_stack(args, "demo", body)


def cmd_episode(args: argparse.Namespace) -> int:
    from ltodo.experiments import untangling as U
    from ltodo_msgs import policy_pb2
    from services.experiment import EpisodeRunner, ExperimentError, describe
    from services.runtime.bus import BusError

    if args.max_actions < 1:
        print(f"ltodo episode: --max-actions must be >= 1, got {args.max_actions}", file=sys.stderr)
        return 2
    from ltodo.policy.base import UnknownTask, make

    try:
        make(args.task)
    except UnknownTask as exc:
        print(f"ltodo episode: {exc}", file=sys.stderr)
        return 2

    started = time.time()

    def body(bus) -> int:
        code = episode(bus)
        if getattr(args, "connect", None) and args.recordings:
            _wait_for_report(Path(args.recordings), started, timeout=120.0)
        return code

    def episode(bus) -> int:
        runner = EpisodeRunner(bus)
        runner.on_decision = lambda d: print(describe(d), flush=True)
        print(f"episode: task={args.task} scenario={args.scenario} seed={args.seed}", flush=True)
        try:
            result, status, _decisions = runner.run(
                "-", args.scenario, args.seed, args.max_actions, task=args.task, timeout=args.episode_timeout
            )
        except (BusError, ExperimentError) as exc:
            print(f"ltodo episode: {exc}", file=sys.stderr)
            return 1
        outcome = policy_pb2.EpisodeOutcome.Name(status.outcome).removeprefix("EPISODE_OUTCOME_")
        print(
            f"policy: {outcome} ({result.stop_reason}) after {result.actions} actions in "
            f"{result.wall_seconds:.1f} s ({result.sim_seconds:.1f} s simulated)"
        )
        if status.error.message:
            print(f"policy said: {status.error.message}")
        if args.task == "untangle":
            s = U.score(result)
            print(
                f"ground truth: {', '.join(result.initial_types)} -> {', '.join(result.final_types)}; "
                f"{s.knots_undone} of {s.knots_at_start} knots undone; "
                + ("untangled" if not s.mode else f"failure mode {s.mode}: {s.note}")
            )
            return 0 if not s.mode else 1
        return 0 if status.outcome == policy_pb2.EPISODE_OUTCOME_SUCCEEDED else 1

    return _with_stack(args, "episode", body)


def _experiment_args_ok(args: argparse.Namespace, tiers: Mapping[str, object], default_actions: int) -> bool:
    """The checks both kinds of ``ltodo experiment`` make before anything starts (the kind's action
    budget filled in when not given); says what is wrong on stderr."""
    if args.max_actions is None:
        args.max_actions = default_actions
    if args.tier is None:
        print(f"ltodo experiment: --tier is required; tiers: {', '.join(tiers)}", file=sys.stderr)
        return False
    if args.tier not in tiers:
        print(f"ltodo experiment: unknown tier {args.tier!r}; tiers: {', '.join(tiers)}", file=sys.stderr)
        return False
    if args.trials < 1 or args.max_actions < 1:
        print("ltodo experiment: --trials and --max-actions must be >= 1", file=sys.stderr)
        return False
    return True


def _run_experiment(
    args: argparse.Namespace,
    run: Callable[[Any, Path | None], tuple[Any, list]],
    table: Callable[[list], str],
    write: Callable[[Any, list, str], None],
) -> int:
    """Run an experiment on the stack and report it the same way for both kinds: ``run(bus, jsonl)``
    gives (summary, results), printed with ``table`` and, unless ``--no-write``, written with
    ``write(summary, results, code)``. The commit is taken now: the run may outlast HEAD."""
    from services.experiment import ExperimentError, code_version
    from services.runtime.bus import BusError

    code = code_version()

    def body(bus) -> int:
        try:
            summary, results = run(bus, Path(args.jsonl) if args.jsonl else None)
        except (BusError, ExperimentError) as exc:
            print(f"ltodo experiment: {exc}", file=sys.stderr)
            return 1
        print(table([summary]))
        if not args.no_write:
            write(summary, results, code)
            print("written to EXPERIMENTS.md")
        return 0

    return _with_stack(args, "experiment", body)


def cmd_experiment_inspect(args: argparse.Namespace) -> int:
    from ltodo.experiments import inspection as I
    from services.experiment import run_inspect_experiment, write_inspect_results

    if not _experiment_args_ok(args, I.TIERS, default_actions=2):
        return 2

    def run(bus, jsonl: Path | None):
        return run_inspect_experiment(
            bus, args.tier, args.trials, args.seed, args.tracer, args.max_actions, jsonl=jsonl
        )

    def write(summary, results, code: str) -> None:
        argv = (
            f"ltodo experiment inspect --tier {args.tier} --trials {args.trials} --seed {args.seed} "
            f"--tracer {args.tracer}"
        )
        write_inspect_results(summary, results, argv, code=code)

    return _run_experiment(args, run, I.table, write)


#: the paper's experiments (appendix Tables 6-10): what reproduces each here, and where it writes
EXPERIMENTS = (
    ("tracing unseen cables", "Table 6", "ltodo bench tracing --tiers unseen", "BENCHMARKS.md"),
    ("multi-cable inspection", "Table 7", "ltodo experiment inspect --tier A1|A2|A3", "EXPERIMENTS.md"),
    (
        "learning from one demonstration",
        "Table 8",
        "not built yet (`ltodo demo run` rolls out one demonstration; no scored experiment)",
        "-",
    ),
    ("knot detection", "Table 9", "ltodo bench knots", "BENCHMARKS.md"),
    ("untangling", "Table 10", "ltodo experiment untangle --tier D1|D2|D3", "EXPERIMENTS.md"),
)


def list_experiments() -> str:
    """The table `ltodo experiment` prints without a kind."""
    rows = [("EXPERIMENT", "PAPER", "COMMAND", "WRITES"), *EXPERIMENTS]
    widths = [max(len(r[i]) for r in rows) for i in range(3)]
    return "\n".join(
        "  ".join(c.ljust(w) for c, w in zip(r[:3], widths, strict=True)) + "  " + r[3] for r in rows
    )


def cmd_experiment(args: argparse.Namespace) -> int:
    from ltodo.experiments import untangling as U

    if args.kind is None:
        print(list_experiments())
        return 0
    if args.kind == "inspect":
        return cmd_experiment_inspect(args)
    from services.experiment import run_experiment, write_results

    if not _experiment_args_ok(args, U.TIERS, default_actions=12):
        return 2

    def run(bus, jsonl: Path | None):
        return run_experiment(bus, args.tier, args.trials, args.seed, args.max_actions, jsonl=jsonl)

    def write(summary, results, code: str) -> None:
        argv = f"ltodo experiment untangle --tier {args.tier} --trials {args.trials} --seed {args.seed}"
        write_results(args.tier, summary, results, argv, code=code)

    return _run_experiment(args, run, U.table, write)


BENCHMARKS = {
    "roundtrip": "benchmarks.roundtrip",
    "sim": "services.simulator.bench",
    "tracing": "benchmarks.tracing",
    "crossings": "benchmarks.crossings",
    "endpoints": "benchmarks.endpoints",
    "executor": "benchmarks.executor",
    "pace": "benchmarks.pace",
    "knots": "benchmarks.knots",
    "recording": "benchmarks.recording",
    "scaling": "benchmarks.scaling",
}


def cmd_bench(args: argparse.Namespace) -> int:
    import importlib

    from benchmarks import results

    rest = [a for a in args.rest if a != "--readme"]  # BENCHMARKS.md only, unless asked
    results.mirror_readme = len(rest) < len(args.rest)
    return importlib.import_module(BENCHMARKS[args.name]).main(rest)


# Commands with parsers (and -h) of their own: `ltodo --help` lists them with the others, and
# main() hands them their arguments before this parser sees any. name: (help, module, function).
#: the overhand-knot recipe (docs/knot-tying-exploration.md), what ``ltodo demo record`` records
OVERHAND_RECIPE = "a0.01>a0.4+0,0.2;a0.01>a0.6+0,-0.06;v0:0.7>a0+-0.04,0;a0.01>v1:0.5+0,-0.05"

DELEGATED = {
    "sim": ("simulator datasets and pictures: dataset | view | tiers", "services.simulator.cli", "main"),
    "trace": (
        "trace cables in an image (--json output pipes to topology -)",
        "services.perception.cli",
        "main",
    ),
    "topology": (
        "knots in traces, crossings or a polyline (FILE or - for stdin)",
        "services.topology.cli",
        "main",
    ),
    "data": ("make training data: data make --kind synth|sim", "services.perception.cli", "data_main"),
    "train": ("train the tracer or the endpoint detector", "services.perception.cli", "train_main"),
    "export": ("export the shipped networks: export onnx (models/*/*.onnx)", "ltodo.onnx_export", "main"),
}


def run_delegated(name: str, argv: list[str]) -> int:
    import importlib

    _help, module, function = DELEGATED[name]
    return getattr(importlib.import_module(module), function)(argv)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="ltodo", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    sub = parser.add_subparsers(dest="command", required=True, title="commands", metavar="COMMAND")
    port = int(os.environ.get("LTODO_PORT", launcher.DEFAULT_PORT))

    def stack_args(p: argparse.ArgumentParser) -> None:
        p.add_argument("--run-dir", default=str(launcher.default_run_dir()))
        p.add_argument("--port", type=int, default=port, help="router port on 127.0.0.1")
        p.add_argument(
            "--services",
            default=None,
            help=f"comma-separated subset of {','.join(launcher.PYTHON_SERVICES)}",
        )
        p.add_argument(
            "--scale",
            action="append",
            default=[],
            metavar="NAME=COUNT",
            help="replicas of a service, e.g. perception=2",
        )
        p.add_argument("--no-executor", action="store_true")
        p.add_argument(
            "--pace",
            choices=launcher.PACES,
            default="auto",
            help="the executor's pace; auto: lockstep with a lockstep simulator, else realtime",
        )
        p.add_argument("--timeout", type=float, default=60.0, help="seconds to become ready")
        p.add_argument(
            "--connect",
            default=None,
            metavar="ENDPOINT",
            help="use the running stack behind this router (e.g. tcp/router:7447 under compose) "
            "instead of starting a local one",
        )

    p = sub.add_parser("router", help="run a Zenoh router")
    p.add_argument("--listen", action="append", default=None)
    p.add_argument(
        "--connect",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help="another host's router to connect to (repeatable): the routers of several hosts form a "
        "mesh; with --users this router logs in to them as the file's 'router' user",
    )
    p.add_argument(
        "--users",
        default=None,
        help="user:password file: admit only these users, and only the policy and operator may "
        "command the executor (services/access.py)",
    )
    p.set_defaults(func=cmd_router)

    p = sub.add_parser("up", help="start the local stack")
    stack_args(p)
    p.add_argument(
        "--secure",
        action="store_true",
        help="the router admits only the stack's users (random passwords in <run dir>/zenoh-users.txt) "
        "and only the policy and operator may command the executor",
    )
    p.add_argument("--detach", action="store_true", help="return once everything is ready")
    p.set_defaults(func=cmd_up)

    p = sub.add_parser("down", help="stop the local stack")
    p.add_argument("--run-dir", default=str(launcher.default_run_dir()))
    p.set_defaults(func=cmd_down)

    p = sub.add_parser("status", help="health of every process")
    p.add_argument("--run-dir", default=str(launcher.default_run_dir()))
    p.add_argument("--port", type=int, default=port)
    p.add_argument("--timeout", type=float, default=1.0)
    p.set_defaults(func=cmd_status)

    p = sub.add_parser("episode", help="run one untangling episode on a simulated scene (the main job)")
    stack_args(p)
    p.add_argument("--task", default="untangle", help="untangle (default) or motion-check (arms only)")
    p.add_argument("--scenario", default="overhand", help="simulator scenario (overhand: tier D1)")
    p.add_argument(
        "--seed",
        type=int,
        default=1,
        help="scenario seed, also seeds the policy's draws (1: a loose overhand the policy undoes, the "
        "integration test's scene; most held-out seeds are not undone yet, see EXPERIMENTS.md)",
    )
    p.add_argument("--max-actions", type=int, default=12, help="action budget of the episode")
    p.add_argument("--episode-timeout", type=float, default=1200.0, help="seconds to wait for the policy")
    p.add_argument(
        "--recordings",
        default=None,
        metavar="DIR",
        help="with --connect: wait (up to 120 s) for the recorder to close the episode's recording "
        "and report in DIR, and name them",
    )
    p.set_defaults(func=cmd_episode)

    p = sub.add_parser("demo", help="learning from one demo: record one, or run one on a scene")
    dsub = p.add_subparsers(dest="demo_command", required=True, metavar="record|run")
    q = dsub.add_parser(
        "record", help="scripted: a recipe's roll-out on one scene, in-process, as a demo file"
    )
    q.add_argument("--scenario", default="tie_b1")
    q.add_argument("--seed", type=int, default=0)
    q.add_argument(
        "--moves",
        default=OVERHAND_RECIPE,
        help="the recipe, PICK>PLACE;... in the cable's frame (scripts/explore_knot_tying.py; "
        "default: the overhand knot of docs/knot-tying-exploration.md)",
    )
    q.add_argument("--modes", default="arc_length,arc_length,crossing_fraction,crossing_fraction")
    q.add_argument("--out", default="assets/demos/overhand.json")
    q.set_defaults(func=cmd_demo)
    q = dsub.add_parser("run", help="roll a demo file out on a scene over the stack, scored by ground truth")
    stack_args(q)
    q.add_argument("demo", help="the demo file (JSON)")
    q.add_argument("--scenario", default="tie_b1")
    q.add_argument("--seed", type=int, default=1)
    q.add_argument("--max-actions", type=int, default=10)
    q.add_argument("--episode-timeout", type=float, default=1200.0)
    q.set_defaults(func=cmd_demo)

    p = sub.add_parser("health", help="exit 0 when a service answers READY (healthchecks)")
    p.add_argument("service", help="service name, e.g. perception")
    p.add_argument("--instance", default="*", help="instance name or key pattern (default: any)")
    p.add_argument(
        "--connect",
        default=os.environ.get("LTODO_CONNECT", f"tcp/127.0.0.1:{port}"),
        help="router endpoint (default: LTODO_CONNECT, else the local port)",
    )
    p.add_argument("--timeout", type=float, default=3.0)
    p.set_defaults(func=cmd_health)

    p = sub.add_parser("experiment", help="seeded episodes over a tier, scored -> EXPERIMENTS.md")
    p.add_argument(
        "kind",
        nargs="?",
        choices=["untangle", "inspect"],
        help="without one: every experiment and its command",
    )
    stack_args(p)
    p.add_argument(
        "--tier",
        default=None,
        help="untangle: D1 (overhand, figure8), D2 (knot_distractors), D3 (two_knots); "
        "inspect: A1 (multi2), A2 (multi3), A3 (multi4)",
    )
    p.add_argument("--trials", type=int, default=30)
    p.add_argument(
        "--seed", type=int, default=2000, help="first scenario seed (held out: untangle 2000+, inspect 3000+)"
    )
    p.add_argument("--max-actions", type=int, default=None, help="untangle: 12; inspect: 2 perturbations")
    p.add_argument("--tracer", choices=["learned", "analytic"], default="learned", help="inspect: the tracer")
    p.add_argument("--jsonl", default="", help="also append every episode's result to this file")
    p.add_argument("--no-write", action="store_true", help="print only; leave EXPERIMENTS.md alone")
    p.set_defaults(func=cmd_experiment)

    from services.recorder.cli import add_parsers as recording_parsers

    recording_parsers(sub, port)

    from services.episode_cli import add_parsers as episode_parsers

    episode_parsers(sub)

    p = sub.add_parser("bench", help="run a benchmark")
    p.add_argument("name", choices=sorted(BENCHMARKS))
    p.add_argument(
        "rest", nargs=argparse.REMAINDER, help="arguments of the benchmark; --readme also updates the README"
    )
    p.set_defaults(func=cmd_bench)

    for name, (text, _module, _function) in DELEGATED.items():
        sub.add_parser(name, help=text, add_help=False)  # never parsed here: see main()
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    try:
        if argv[:1] and argv[0] in DELEGATED:  # own parsers, including their -h
            return run_delegated(argv[0], argv[1:])
        args = build_parser().parse_args(argv)
        if getattr(args, "listen", "unset") is None:
            args.listen = [f"tcp/127.0.0.1:{port_default()}"]
        return args.func(args)
    except ImportError as exc:
        # torch is the `train` extra: training, export and runtime torch say so (ltodo.torch_import)
        # in one line, not in a traceback
        if exc.name != "torch":
            raise
        print(f"ltodo: {exc}", file=sys.stderr)
        return 2


def port_default() -> int:
    return int(os.environ.get("LTODO_PORT", launcher.DEFAULT_PORT))


if __name__ == "__main__":
    raise SystemExit(main())
