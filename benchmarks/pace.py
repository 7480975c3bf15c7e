"""``ltodo bench pace``: wall time of one primitive at the executor's real-time vs lockstep pace.

Issue 15: experiments must not wait on the wall clock where nothing real moves. This starts a
local stack (router, executor-rs, the simulator in lockstep) once per pace and runs, per trial,
on the ``overhand`` scene (seed 0) a cage-pinch dilation (8 cm) on two points of the cable and a
``home`` back, or with ``--scene empty`` (an empty table, physics much faster than real time) a
two-arm joint move and a ``home`` back; each is timed from the command to the moment the
simulator has taken its last setpoint (``step_after``, so a real-time stream's backlog in a slow
simulator is counted, and a fast simulator's waiting on the wall clock too). The cable scene is
reloaded before each trial, so every trial moves the same cable. Paces alternate per trial round
(A B A B ...), each in a fresh stack, so drift of a shared machine falls on both.

Figures go into BENCHMARKS.md (section ``pace``) unless ``--no-write``; ``--json`` prints the raw
trials. Speed figures are measurements of this machine, never asserts.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from ltodo_msgs import common_pb2, motion_pb2, sim_pb2
from services import launcher

TOP_DOWN = common_pb2.Quaternion(x=1.0, y=0.0, z=0.0, w=0.0)
DISTANCE = 0.08  # m, the dilation's pull
PACES = ("realtime", "lockstep")


def _grasp(arm: int, p: np.ndarray) -> motion_pb2.GraspTarget:
    z = max(float(p[2]), 0.008)
    return motion_pb2.GraspTarget(
        arm=arm,
        pose=common_pb2.Pose(
            position=common_pb2.Vector3(x=float(p[0]), y=float(p[1]), z=z), orientation=TOP_DOWN
        ),
    )


def _pick(points: np.ndarray, side: float) -> int:
    """The centreline point nearest the middle of one arm's reachable band."""
    return int(np.argmin(np.linalg.norm(points[:, :2] - np.array([0.39, side * 0.2]), axis=1)))


def _dilation(bus) -> motion_pb2.MotionCommand:
    (reply,) = bus.query(
        "ltodo/sim/ground_truth", sim_pb2.GroundTruthRequest(), sim_pb2.GroundTruthReply, timeout=60.0
    )
    points = np.array([[p.x, p.y, p.z] for p in reply.truth.cables[0].centreline])
    return motion_pb2.MotionCommand(
        cage_pinch_dilation=motion_pb2.CagePinchDilation(
            cage=_grasp(motion_pb2.ARM_LEFT, points[_pick(points, +1.0)]),
            pinch=_grasp(motion_pb2.ARM_RIGHT, points[_pick(points, -1.0)]),
            distance=DISTANCE,
        )
    )


def _joint_move() -> motion_pb2.MotionCommand:
    """Both arms to a fixed target in the middle of their ranges (drawn once, seeded)."""
    from ltodo import yumi

    left, right = yumi.random_targets(np.random.default_rng(3), 2, fraction=0.6)
    return motion_pb2.MotionCommand(
        joint_move=motion_pb2.JointMove(
            arm=motion_pb2.ARM_BOTH,
            left=motion_pb2.JointVector(values=left),
            right=motion_pb2.JointVector(values=right),
        )
    )


def _timed(bus, client, command: motion_pb2.MotionCommand) -> dict:
    """Runs ``command`` until the simulator has taken its last setpoint; what it took."""
    from services.simulator.client import step_after

    t0 = time.perf_counter()
    motion = client.run(command, timeout=300.0)
    t_result = time.perf_counter() - t0
    if not motion.ack.accepted or motion.result.status != motion_pb2.MOTION_STATUS_SUCCEEDED:
        error = motion.ack.error.message or motion.result.error.message
        raise RuntimeError(f"motion failed: {error}")
    (at_result,) = bus.query("ltodo/sim/step", sim_pb2.StepRequest(), sim_pb2.StepReply)
    step_after(bus, motion.result, timeout=300.0)
    wall = time.perf_counter() - t0
    taken = at_result.clock.setpoints_taken if at_result.clock.last_command_id == motion.ack.command_id else 0
    return {
        "setpoints": motion.result.setpoints_sent,
        "duration_s": motion.result.duration,
        "result_s": t_result,
        "wall_s": wall,
        "backlog_at_result": motion.result.setpoints_sent - taken,
    }


def run_pace(pace: str, trials: int, port: int, scene: str = "overhand") -> list[dict]:
    """One stack at ``pace``; ``trials`` rounds of dilation (joint move on ``empty``) + home on a
    freshly loaded scene."""
    from services.executor_client import ExecutorClient
    from services.runtime.bus import ZenohBus

    with tempfile.TemporaryDirectory(prefix="ltodo-pace-") as run_dir:
        stack = launcher.Stack(run_dir=Path(run_dir), port=port, services=("simulator",), pace=pace)
        # An empty table is no scenario: the simulator starts with none (its setting, inherited).
        saved = os.environ.get("LTODO_SCENARIO")
        if scene == "empty":
            os.environ["LTODO_SCENARIO"] = ""
        try:
            stack.start(timeout=180.0)
        finally:
            if saved is None:
                os.environ.pop("LTODO_SCENARIO", None)
            else:
                os.environ["LTODO_SCENARIO"] = saved
        bus = ZenohBus.open("client", [stack.endpoint], [])
        try:
            client = ExecutorClient(bus)
            out = []
            for trial in range(trials):
                if scene != "empty":
                    request = sim_pb2.ScenarioRequest(name=scene, seed=0)
                    (loaded,) = bus.query("ltodo/sim/scenario", request, sim_pb2.ScenarioReply, timeout=120.0)
                    if loaded.error.code:
                        raise RuntimeError(loaded.error.message)
                first = (
                    ("joint_move", _joint_move())
                    if scene == "empty"
                    else ("cage_pinch_dilation", _dilation(bus))
                )
                for name, command in (
                    first,
                    ("home", motion_pb2.MotionCommand(home=motion_pb2.Home(arm=motion_pb2.ARM_BOTH))),
                ):
                    out.append({"pace": pace, "trial": trial, "motion": name, **_timed(bus, client, command)})
            return out
        finally:
            bus.close()
            stack.stop()


def table(rows: list[dict]) -> str:
    """Markdown: per motion and pace the median wall time (min-max), and the speed-up."""
    lines = [
        "| motion | setpoints | planned (s) | pace | wall, command to last setpoint taken (s) | "
        "backlog at result | speed-up |",
        "|---|---|---|---|---|---|---|",
    ]
    for motion in dict.fromkeys(r["motion"] for r in rows):
        medians = {}
        for pace in PACES:
            mine = [r for r in rows if r["motion"] == motion and r["pace"] == pace]
            if not mine:
                continue
            walls = [r["wall_s"] for r in mine]
            medians[pace] = statistics.median(walls)
            speedup = ""
            if pace == "lockstep" and "realtime" in medians:
                speedup = f"{medians['realtime'] / medians[pace]:.2f}x"
            lines.append(
                f"| {motion} | {mine[0]['setpoints']} | {mine[0]['duration_s']:.2f} | {pace} | "
                f"{medians[pace]:.2f} ({min(walls):.2f}-{max(walls):.2f}) | "
                f"{max(r['backlog_at_result'] for r in mine)} | {speedup} |"
            )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="ltodo bench pace", description=__doc__)
    parser.add_argument("--trials", type=int, default=3, help="rounds per pace (A B A B ...)")
    parser.add_argument("--pace", choices=PACES, action="append", help="only these paces (repeatable)")
    parser.add_argument(
        "--scene",
        choices=("overhand", "empty"),
        default="overhand",
        help="overhand: dilation; empty: joint move",
    )
    parser.add_argument("--no-write", action="store_true", help="print only")
    parser.add_argument("--json", action="store_true", help="print the raw trials as JSON")
    args = parser.parse_args(argv)
    paces = tuple(args.pace or PACES)
    rows: list[dict] = []
    for _round in range(args.trials):
        for pace in paces:
            rows += run_pace(pace, 1, launcher.free_port(), args.scene)
    text = table(rows)
    print(json.dumps(rows, indent=1) if args.json else text)
    if not args.no_write and len(paces) == len(PACES):
        from benchmarks.results import write_section

        where = (
            "an empty table"
            if args.scene == "empty"
            else f"`{args.scene}` seed 0, reloaded before each round"
        )

        write_section(
            f"pace-{args.scene}",
            f"### Executor pace: real-time vs lockstep with the simulator, `{args.scene}` scene\n\n"
            f"{args.trials} rounds per pace, each in a fresh stack (router, executor-rs, simulator in "
            f"lockstep on {where}); wall time from the command to "
            "the simulator's taking of the last setpoint; median (min-max). Backlog at result: setpoints "
            "the simulator had still to take when the `MotionResult` arrived.\n\n" + text,
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
