"""Reproduce the knot-detection miss of untangling-feasibility.md (ground truth 4_1, no knot found).

The feasibility experiment, with the simulator's :class:`World` alone (no bus, no executor):

* perception is perfect: the trace is the true cable projected into the camera, read from
  ``endpoint_b`` as the benchmarks do (``--from-a`` reads it the other way), and the over/under of
  every self-crossing comes from the true depths (nearer the camera is over);
* :func:`ltodo.topology.cable_state.analyze_traces` gives the knot and its cage and pinch points
  (``--pinch standing`` / ``outside`` moves the pinch out of the knot, ``--cage opposite`` puts the
  cage on the other tail: variants of the note's 20 cm runs);
* a cage-pinch dilation through ``grasp`` / ``move_grasp`` / ``release`` (virtual grippers, the
  executor's geometry): each gripper moves half of ``--distance`` apart along the line between them
  while rising 1 cm, at 0.1 m/s, holds 0.3 s, releases, and the world settles (1-4 s);
* after every action, two truths and two detections: the knot type closed above of the capsule
  centres alone (what the ground truth was before ``Cable.axis_points``) and of the whole axis
  (the centres and both ends, ``World.ground_truth`` now); the detection fed each of them; and
  ``World.checks()`` (worst joint gap, deepest overlap).

A state where they disagree is marked ``[DISAGREE]``; ``--save`` writes the first one as a JSON
fixture (the axis and the joint points in trace order, the camera, both truths and both detections).

Found (seed 0, 20 cm, the analysis' own grasp points, trace from ``endpoint_b``): after the second
dilation the capsule centres say 4_1 and no knot is found, but the tail's last capsule runs under a
strand (its centre 1.7 mm short of that strand in plan, 8.4 mm below it): the whole axis says 0_1,
and the detection agrees with it (docs/knot-miss.md). Usage::

    nice -n 10 .venv/bin/python scripts/repro_knot_miss.py --seed 0 --pinch grasps --actions 2 \\
        --save tests/topology/fixtures/figure8_seed0_dilation2.json
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from ltodo.topology.cable_state import CableState, analyze_traces  # noqa: E402
from services.simulator.world import World  # noqa: E402
from services.simulator.world.truth import knot_type  # noqa: E402

RISE = 0.01  # m each gripper rises during a dilation
SPEED = 0.1  # m/s
HOLD = 0.3  # s


def perfect_input(world: World, from_a: bool = False, ends: bool = False):
    """Ground truth, and cable 0's trace pixels, 3-D points (trace order) and p_over function.

    The points are the capsule centres (what ``ground_truth`` calls the centreline), or with
    ``ends`` the whole axis (:meth:`Cable.axis_points`: the centres and both ends)."""
    truth = world.ground_truth()
    cam = truth.camera
    pts3 = world.cables[0].axis_points(world.client) if ends else truth.cables[0].centreline
    if not from_a:
        pts3 = pts3[::-1].copy()
    trace, depth = cam.project(pts3)

    def p_over(visits):
        idx = np.arange(len(depth), dtype=float)
        z = [float(np.interp(v.index, idx, depth)) for v in visits]
        pos: dict[int, list[int]] = {}
        for k, v in enumerate(visits):
            pos.setdefault(v.id, []).append(k)
        p = [0.5] * len(visits)
        for a, b in pos.values():
            p[a], p[b] = (1.0, 0.0) if z[a] < z[b] else (0.0, 1.0)
        return p

    return truth, trace, pts3, p_over


def describe(state: CableState) -> str:
    a = state.analysis
    seq = " ".join(f"{c.id}{'O' if c.over else 'U'}" for c in state.crossings)
    kept = " ".join(f"{a.crossings[k].id}{'O' if a.crossings[k].over else 'U'}" for k in a.cancellation.kept)
    cands = [(k.first, k.last, k.knot_type) for k in a.candidates]
    return f"X=[{seq}] X'=[{kept}] verdict={a.verdict.knot_type} candidates={cands} knots={len(a.knots)}"


def region_span(state: CableState) -> tuple[float, float]:
    """Smallest and largest trace index of a crossing in the first knot's region."""
    k = state.analysis.knots[0]
    idx = [c.trace_index for c in state.crossings[k.start : k.end + 1]]
    return min(idx), max(idx)


def outside_pinch(state: CableState, n: int, mode: str, outside: int) -> int:
    """The pinch moved out of the knot: ``outside`` points past its region, towards the trace's
    far end (``outside``) or along the longer tail, the standing part (``standing``)."""
    lo, hi = region_span(state)
    after = mode == "outside" or (n - 1 - hi) >= lo
    k = int(np.ceil(hi)) + outside if after else int(np.floor(lo)) - outside
    return min(max(k, 0), n - 1)


def dilate(world: World, cage: np.ndarray, pinch: np.ndarray, distance: float) -> None:
    """Cage-pinch dilation with virtual grippers: apart by ``distance`` while rising, hold, release."""
    d = cage[:2] - pinch[:2]
    d = np.append(d / (np.linalg.norm(d) or 1.0), 0.0)
    world.grasp("cage_g", "cage", cage, speed=SPEED)
    world.grasp("pinch_g", "pinch", pinch, speed=SPEED)
    up = np.array([0.0, 0.0, RISE])
    world.move_grasp("cage_g", cage + d * distance / 2 + up)
    world.move_grasp("pinch_g", pinch - d * distance / 2 + up)
    move = np.hypot(distance / 2, RISE) / SPEED
    world.step(int((move + HOLD) * world.physics.rate) + 1)
    world.release("cage_g")
    world.release("pinch_g")
    world._settle()


def state_record(world: World, truth, from_a: bool, action: int, checks, states: dict) -> dict:
    """One state as a fixture: the axis in trace order, the camera, both truths and both detections."""
    cable = world.cables[0]
    axis = cable.axis_points(world.client)
    a, b = cable.joint_points(world.client)
    joints = np.vstack([axis[:1], (a + b) / 2, axis[-1:]])  # (n + 1, 3): a chain can be respawned on it
    if not from_a:
        axis, joints = axis[::-1], joints[::-1]
    cam = truth.camera
    return {
        "scenario": world.scenario,
        "seed": world.seed,
        "action": action,
        "trace_from": "endpoint_a" if from_a else "endpoint_b",
        "checks": {
            "max_joint_gap_m": round(checks.max_joint_gap, 6),
            "max_penetration_m": round(checks.max_penetration, 6),
        },
        "ground_truth": {"capsule_centres": knot_type(axis[1:-1]), "whole_axis": truth.cables[0].knot_type},
        "detection": {
            name: {
                "verdict": st.analysis.verdict.knot_type,
                "candidates": [k.knot_type for k in st.analysis.candidates],
                "knots": len(st.analysis.knots),
            }
            for name, st in states.items()
        },
        "camera": {
            "fx": cam.fx,
            "fy": cam.fy,
            "cx": cam.cx,
            "cy": cam.cy,
            "world_from_camera": np.round(cam.world_from_camera, 9).tolist(),
        },
        "axis_m": np.round(axis, 6).tolist(),
        "joints_m": np.round(joints, 6).tolist(),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default="figure8")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--distance", type=float, default=0.2, help="m the grippers move apart")
    ap.add_argument("--pinch", choices=("grasps", "outside", "standing"), default="grasps")
    ap.add_argument(
        "--cage",
        choices=("grasps", "opposite"),
        default="grasps",
        help="opposite: the cage on the other tail, as far outside the region as the pinch (tightens)",
    )
    ap.add_argument("--outside", type=int, default=2, help="points past the knot's region")
    ap.add_argument("--actions", type=int, default=8)
    ap.add_argument("--from-a", action="store_true", help="trace from endpoint_a instead of endpoint_b")
    ap.add_argument("--save", type=Path, help="write the first disagreeing state here (JSON)")
    ap.add_argument("--all-states", type=Path, help="write every state here (JSON lines)")
    args = ap.parse_args(argv)

    world = World(robot=False)
    world.load(args.scene, args.seed)
    saved = False
    out = args.all_states.open("w") if args.all_states else None
    for action in range(args.actions + 1):
        truth, trace, centres, p_over = perfect_input(world, args.from_a)
        state = analyze_traces([trace], p_over)
        _, trace_ax, _, p_over_ax = perfect_input(world, args.from_a, ends=True)
        state_ax = analyze_traces([trace_ax], p_over_ax)
        checks = world.checks()
        rec = state_record(
            world, truth, args.from_a, action, checks, {"capsule_centres": state, "whole_axis": state_ax}
        )
        old, gt = rec["ground_truth"]["capsule_centres"], rec["ground_truth"]["whole_axis"]
        found, found_ax = bool(state.analysis.knots), bool(state_ax.analysis.knots)
        odd = (old != "0_1") != found or old != gt or (gt != "0_1") != found_ax
        print(
            f"action {action}: truth of the capsule centres {old}, of the whole axis {gt}; "
            f"knot found from the centres {found}, from the whole axis {found_ax}"
            f"{' [DISAGREE]' if odd else ''}; joint gap {checks.max_joint_gap * 1000:.1f} mm, "
            f"overlap {checks.max_penetration * 1000:.1f} mm, t={world.sim_time:.1f} s\n"
            f"    centres: {describe(state)}\n    axis:    {describe(state_ax)}",
            flush=True,
        )
        if out:
            out.write(json.dumps(rec) + "\n")
        if odd and args.save and not saved:
            args.save.parent.mkdir(parents=True, exist_ok=True)
            args.save.write_text(json.dumps(rec, indent=1) + "\n")
            print(f"    saved {args.save}")
            saved = True
        if gt == "0_1" or action == args.actions or not found:  # untied (the truth now), or no grasps
            break
        pinch_g, cage_g = state.grasps
        pk = pinch_g.trace_index
        if args.pinch != "grasps":
            pk = outside_pinch(state, len(centres), args.pinch, args.outside)
        ck = cage_g.trace_index
        if args.cage == "opposite":
            lo, hi = region_span(state)
            ck = int(np.floor(lo)) - args.outside if pk > hi else int(np.ceil(hi)) + args.outside
            ck = min(max(ck, 0), len(centres) - 1)
        t0 = time.perf_counter()
        dilate(world, centres[ck], centres[pk], args.distance)
        print(f"    dilation cage={ck} pinch={pk} ({time.perf_counter() - t0:.1f} s wall)")
    if out:
        out.close()
    world.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
