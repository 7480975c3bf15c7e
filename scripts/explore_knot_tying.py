"""Does a sequence of pick-and-place moves tie an overhand knot (3_1) in a loose cable here?

Issue 12's reference task, tried first with the simulator's :class:`World` alone (no bus, no
executor, no perception), so a recipe's physics is measured before any policy is built on it:

* the scene is a knot-tying tier (``tie_b1``: one loose, unknotted cable; ``--scene`` for others);
  the cable of interest is cable 0 and its *free end* is its last capsule (the recipe ties there);
* each step is the executor's ``pick_place`` geometry (executor-rs/src/primitives.rs) with a virtual
  pinch gripper: pinch at the point (tool centre 8 mm over the table, as GraspPlanner puts it),
  dwell 0.3 s, lift straight up by ``APPROACH_HEIGHT`` (5 cm), carry in a straight line at that
  height to above the place, descend, dwell, open, and let the cable settle; speeds ``--speed``
  (carry) and ``--vspeed`` (lift and descend), m/s. No physics setting is changed: the world's
  tension, press and cage limits stay on (a grasp that trips them lets go, and is counted);
* points are chosen from the *current* state between steps (perfect perception: the true
  centreline), in the cable's own frame: arc length from the free end, and an offset across the
  cable (positive: to the left walking from the free end towards the standing end) and along it.
  A step relative to a crossing takes the first self-crossing's two visits in the cable's order;
* after every step: the ground truth knot type of the cable (closed above, as World.ground_truth),
  the self-crossings with over/under along the cable, ``World.checks()`` (worst joint gap, deepest
  overlap) and the slips. A trial succeeds when the final type is 3_1, the worst joint gap over the
  trial stayed <= 10 mm and no grasp slipped.

Recipes (``--recipe``), all ending at the cable's free end:

* ``loop_tuck``: (1) carry the end across the standing part ``--loop`` m from the end, to
  ``--cross`` m beyond it (an over crossing: the loop); (2) pick the loop's far side (crossing
  fraction ``--frac`` between the crossing's two visits) and lay it over the tail, ``--over`` m
  beyond it (the tail then runs under the loop side); (3) pick the tail end and carry it back over
  the loop's other side, ``--tuck`` m beyond it (over again: under-over after the first crossing).
* ``loop_fold``: (1) as above; (2) only the fold of the loop's far side over the tail.

Usage::

    nice -n 5 .venv/bin/python scripts/explore_knot_tying.py --seeds 0-9 --recipe loop_tuck
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from services.simulator.world import World  # noqa: E402
from services.simulator.world.truth import knot_type  # noqa: E402

APPROACH_HEIGHT = 0.05  # m, executor-rs primitives.rs
GRIPPER_DWELL = 0.3  # s
TOOL_Z = 0.008  # m, GraspPlanner's lowest tool-centre height (the tool centre on a 10 mm cable)
MAX_GAP = 0.010  # m: a joint opened further is not honest physics


@dataclass
class Step:
    """One pick-and-place in the world frame (x, y), and why it was chosen."""

    pick: np.ndarray
    place: np.ndarray
    what: str


def axis(world: World) -> np.ndarray:
    """Cable 0's axis (n + 2, 3), ordered from the free end (its last capsule) to the standing end."""
    return world.cables[0].axis_points(world.client)[::-1].copy()


def arcs(pts: np.ndarray) -> np.ndarray:
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts[:, :2], axis=0), axis=1))])


def at(pts: np.ndarray, s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Point (x, y), unit tangent (towards the standing end) and left normal at arc length ``s``."""
    a = arcs(pts)
    s = float(np.clip(s, 0.0, a[-1]))
    xy = np.array([np.interp(s, a, pts[:, 0]), np.interp(s, a, pts[:, 1])])
    lo, hi = np.interp([max(s - 0.03, 0.0), min(s + 0.03, a[-1])], a, np.arange(len(a)))
    p0 = np.array([np.interp(lo, np.arange(len(a)), pts[:, k]) for k in (0, 1)])
    p1 = np.array([np.interp(hi, np.arange(len(a)), pts[:, k]) for k in (0, 1)])
    t = (p1 - p0) / (np.linalg.norm(p1 - p0) or 1.0)
    return xy, t, np.array([-t[1], t[0]])


def crossings(pts: np.ndarray) -> list[tuple[float, float, bool]]:
    """Self-crossings in plan: (arc of the first visit, arc of the second, first visit is over),
    in the order of the first visit along the cable (from the free end)."""
    a = arcs(pts)
    p, d = pts[:-1, :2], np.diff(pts[:, :2], axis=0)
    out = []
    for i in range(len(d)):
        for j in range(i + 2, len(d)):
            den = d[i, 0] * d[j, 1] - d[i, 1] * d[j, 0]
            if abs(den) < 1e-12:
                continue
            q = p[j] - p[i]
            u = (q[0] * d[j, 1] - q[1] * d[j, 0]) / den
            v = (q[0] * d[i, 1] - q[1] * d[i, 0]) / den
            if 0 <= u < 1 and 0 <= v < 1:
                zi = pts[i, 2] + u * (pts[i + 1, 2] - pts[i, 2])
                zj = pts[j, 2] + v * (pts[j + 1, 2] - pts[j, 2])
                out.append((a[i] + u * (a[i + 1] - a[i]), a[j] + v * (a[j + 1] - a[j]), bool(zi > zj)))
    return sorted(out)


def sequence(pts: np.ndarray) -> str:
    """Over/under along the cable from the free end, e.g. ``O1 U2 O3 U1 O2 U3``."""
    visits = []
    for k, (s1, s2, over) in enumerate(crossings(pts)):
        visits += [(s1, f"{'O' if over else 'U'}{k + 1}"), (s2, f"{'U' if over else 'O'}{k + 1}")]
    return " ".join(v for _, v in sorted(visits)) or "-"


def pick_place(world: World, pick: np.ndarray, place: np.ndarray, speed: float, vspeed: float) -> str:
    """The executor's pick_place with a virtual pinch gripper; '' or what went wrong."""
    rate = world.physics.rate
    start = np.array([pick[0], pick[1], TOOL_Z])
    try:
        world.grasp("demo", "pinch", start, reach=0.02, speed=vspeed)
    except Exception as exc:  # GraspError: nothing within reach
        return f"no grasp: {exc}"
    slips = world.slips
    path = [
        (start + [0, 0, APPROACH_HEIGHT], vspeed),
        (np.array([place[0], place[1], TOOL_Z + APPROACH_HEIGHT]), speed),
        (np.array([place[0], place[1], TOOL_Z]), vspeed),
    ]
    world.step(int(GRIPPER_DWELL * rate))
    here = start
    for target, v in path:
        world.move_grasp("demo", target, speed=v)
        world.step(int(np.linalg.norm(target - here) / v * rate) + 5)
        here = target
        if world.slips != slips:
            return "slipped (tension limit)"
    world.step(int(GRIPPER_DWELL * rate))
    world.release("demo")
    world._settle()
    return ""


def plan(recipe: str, k: int, pts: np.ndarray, args) -> Step | str:
    """Step ``k`` of ``recipe`` on the current cable, or why there is none (no crossing, done)."""
    if k == 0:
        end, _, _ = at(pts, 0.02)
        q, _, n = at(pts, args.loop)
        side = -1.0 if args.left else 1.0
        return Step(end, q - side * n * args.cross, f"end over the standing part at {args.loop} m")
    xs = crossings(pts)
    if not xs:
        return "no crossing after the loop"
    s1, s2, _ = xs[0]
    if k == 1:
        # the loop side next to the tail (crossing fraction --frac, near 1), laid over the tail's
        # middle and --over beyond it
        p, _, _ = at(pts, s1 + args.frac * (s2 - s1))
        tail, _, _ = at(pts, s1 / 2)
        d = tail - p
        return Step(
            p, tail + d / (np.linalg.norm(d) or 1.0) * args.over, f"loop side at {args.frac} over the tail"
        )
    if k == 2 and recipe == "loop_tuck":
        # the tail end out over the loop's other side (fraction --tuck-frac), --tuck beyond it
        end, _, _ = at(pts, 0.02)
        side, _, _ = at(pts, s1 + args.tuck_frac * (s2 - s1))
        centre = np.mean([at(pts, s)[0] for s in np.linspace(s1, s2, 9)], axis=0)
        d = side - centre
        return Step(
            end, side + d / (np.linalg.norm(d) or 1.0) * args.tuck, "tail end over the loop's far side"
        )
    return "done"


def parse_moves(text: str) -> list[tuple[str, str]]:
    """``PICK>PLACE;PICK>PLACE;...`` (see :func:`spec_point`)."""
    out = []
    for part in text.split(";"):
        if part.strip():
            pick, _, place = part.partition(">")
            out.append((pick.strip(), place.strip()))
    return out


def spec_arc(ref: str, pts: np.ndarray) -> float | str:
    """The arc length a point spec names on the current cable: ``aS`` (S m from the free end),
    ``vK:F`` (fraction F of the way from self-crossing visit K, in arc order from 0, to the next
    visit; K = -1 from the free end, the last interval ends at the standing end: the crossing
    fraction of ltodo.policy.demo_params), ``tF`` (fraction F of the tail, from the free end to the
    first crossing's first visit), ``fF`` (fraction F between the first crossing's two visits),
    ``sF`` (fraction F of the way from the first crossing's second visit to the standing end); or
    why there is none."""
    kind = ref[0]
    if kind == "v":
        k, _, f = ref[1:].partition(":")
        visits = sorted(v for s1, s2, _ in crossings(pts) for v in (s1, s2))
        bounds = [0.0, *visits, float(arcs(pts)[-1])]
        if not -1 <= int(k) < len(visits) + 0:
            return f"no crossing visit {k} for {ref} ({len(visits)} visits)"
        lo, hi = bounds[int(k) + 1], bounds[int(k) + 2]
        return lo + float(f) * (hi - lo)
    value = float(ref[1:])
    if kind == "a":
        return value
    xs = crossings(pts)
    if not xs:
        return f"no crossing for {ref}"
    s1, s2, _ = xs[0]
    if kind == "t":
        return value * s1
    if kind == "f":
        return s1 + value * (s2 - s1)
    if kind == "s":
        return s2 + value * (arcs(pts)[-1] - s2)
    raise ValueError(f"unknown point spec {ref!r}")


def spec_point(spec: str, pts: np.ndarray) -> np.ndarray | str:
    """``REF`` or ``REF+ALONG,ACROSS``: the point :func:`spec_arc` names, moved ALONG m on the
    cable's tangent (towards the standing end) and ACROSS m on its left normal."""
    ref, _, off = spec.partition("+")
    s = spec_arc(ref, pts)
    if isinstance(s, str):
        return s
    p, t, n = at(pts, s)
    if off:
        along, across = (float(v) for v in off.split(","))
        p = p + along * t + across * n
    return p


def plan_moves(moves: list[tuple[str, str]], k: int, pts: np.ndarray) -> Step | str:
    if k >= len(moves):
        return "done"
    pick = spec_point(moves[k][0], pts)
    place = spec_point(moves[k][1], pts)
    for v in (pick, place):
        if isinstance(v, str):
            return v
    return Step(pick, place, f"{moves[k][0]} > {moves[k][1]}")


def trial(world: World, scene: str, seed: int, args) -> dict:
    world.load(scene, seed)
    steps = len(args.moves) if args.moves else {"loop_tuck": 3, "loop_fold": 2}[args.recipe]
    worst = 0.0
    note = ""
    t0 = time.perf_counter()
    lines = []
    for k in range(steps):
        pts = axis(world)
        step = plan_moves(args.moves, k, pts) if args.moves else plan(args.recipe, k, pts, args)
        if isinstance(step, str):
            note = step
            break
        err = pick_place(world, step.pick, step.place, args.speed, args.vspeed)
        pts = axis(world)
        checks = world.checks()
        worst = max(worst, checks.max_joint_gap)
        lines.append(
            f"    step {k + 1} {step.what}: pick {np.round(step.pick, 3).tolist()} place "
            f"{np.round(step.place, 3).tolist()} -> {knot_type(pts[::-1])} [{sequence(pts)}] "
            f"gap {checks.max_joint_gap * 1000:.1f} mm overlap {checks.max_penetration * 1000:.1f} mm"
            f" crossings {[(round(a, 2), round(b, 2)) for a, b, _ in crossings(pts)]}"
            f"{' ' + err if err else ''}"
        )
        if args.images:
            import cv2

            args.images.mkdir(parents=True, exist_ok=True)
            cv2.imwrite(str(args.images / f"{scene}_{seed}_step{k + 1}.png"), world.capture().rgb[:, :, ::-1])
        if err:
            note = err
            break
    final = world.ground_truth().cables[0].knot_type
    ok = final == "3_1" and worst <= MAX_GAP and not note.startswith(("slipped", "no grasp"))
    return {
        "seed": seed,
        "type": final,
        "ok": ok,
        "gap": worst,
        "note": note,
        "lines": lines,
        "wall": time.perf_counter() - t0,
        "sim": world.sim_time,
    }


def seeds(text: str) -> list[int]:
    out: list[int] = []
    for part in text.split(","):
        lo, _, hi = part.partition("-")
        out += list(range(int(lo), int(hi or lo) + 1))
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default="tie_b1")
    ap.add_argument("--seeds", type=seeds, default=seeds("0-4"))
    ap.add_argument("--recipe", choices=("loop_tuck", "loop_fold"), default="loop_tuck")
    ap.add_argument("--loop", type=float, default=0.3, help="m from the end where the end crosses")
    ap.add_argument("--cross", type=float, default=0.08, help="m beyond the standing part")
    ap.add_argument("--left", action="store_true", help="lay the loop to the left instead")
    ap.add_argument("--frac", type=float, default=0.75, help="crossing fraction of the loop pick")
    ap.add_argument("--tuck-frac", type=float, default=0.25, help="crossing fraction the tail end crosses")
    ap.add_argument("--over", type=float, default=0.06, help="m the loop side goes beyond the tail")
    ap.add_argument("--tuck", type=float, default=0.06, help="m the tail end goes beyond the loop side")
    ap.add_argument("--speed", type=float, default=0.2, help="carry speed, m/s")
    ap.add_argument("--vspeed", type=float, default=0.05, help="lift and descend speed, m/s")
    ap.add_argument(
        "--moves",
        type=parse_moves,
        help="a recipe as PICK>PLACE;... in the cable's frame (spec_point), instead of --recipe",
    )
    ap.add_argument("--images", type=Path, help="write the camera's view after every step here")
    ap.add_argument("--quiet", action="store_true", help="one line per trial")
    args = ap.parse_args(argv)

    world = World(robot=False)
    results = []
    for seed in args.seeds:
        r = trial(world, args.scene, seed, args)
        results.append(r)
        print(
            f"{args.scene} seed {seed}: {r['type']} {'TIED' if r['ok'] else 'not tied'} "
            f"(worst joint gap {r['gap'] * 1000:.1f} mm{'; ' + r['note'] if r['note'] else ''}; "
            f"{r['sim']:.0f} s simulated, {r['wall']:.0f} s wall)",
            flush=True,
        )
        if not args.quiet:
            print("\n".join(r["lines"]), flush=True)
    tied = sum(r["ok"] for r in results)
    name = "moves " + ";".join(f"{a}>{b}" for a, b in args.moves) if args.moves else args.recipe
    print(f"{name} on {args.scene}: {tied}/{len(results)} tied (3_1, gap <= 10 mm, no slip)")
    world.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
