"""Record a knot-tying demonstration from a recipe, and replay a demonstration, both in-process.

``record`` runs a recipe of scripts/explore_knot_tying.py (``--moves``, the cable's own frame) on one
scene (``--scene``, ``--seed``) with the simulator's :class:`World` alone, and writes what a person
clicking on the camera's frames would have given: before every step the camera's view of the cable
of interest (its true centreline projected into the image and resampled every 4 px, from the free
end: the demo's trace of that step), the step's pick pixel (on the cable) and place pixel (on the
table), and each step's mapping mode (``--modes``). The demo image (the first frame) is written
beside the JSON. It refuses to write a demonstration whose own roll-out did not end in a trefoil
with honest physics (joint gap <= 10 mm, no slip).

``replay`` rolls a demonstration out on other seeds as the ``demo`` policy would, but with perfect
perception (the projected true centreline as the trace, its self-crossings from
:func:`~ltodo.topology.trace_crossings.crossings_from_trace`) and the executor's pick_place geometry
with a virtual gripper: each step is mapped with :func:`~ltodo.policy.demo.map_demo` onto the trace
of the moment, and its pixels go back to the table through the camera model. It measures the
demonstration and its mapping, not perception or the arms.

Usage::

    nice -n 10 .venv/bin/python scripts/record_demo.py record --scene tie_b1 --seed 0 \\
        --moves "a0.01>a0.3+0,0.2;..." --out assets/demos/overhand.json
    nice -n 10 .venv/bin/python scripts/record_demo.py replay assets/demos/overhand.json --seeds 0-9
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
for p in (ROOT, ROOT / "scripts"):
    if str(p) not in sys.path:
        sys.path.insert(0, str(p))

from explore_knot_tying import MAX_GAP, axis, parse_moves, pick_place, plan_moves, seeds  # noqa: E402

from ltodo.policy.camera_model import PinholeCamera  # noqa: E402
from ltodo.policy.demo import Demonstration, PickPlace, load_demo, map_demo, save_demo  # noqa: E402
from ltodo.policy.demo_policy import context_of  # noqa: E402
from services.simulator.world import World  # noqa: E402

STEP_PX = 4.0  # the tracers' resampling step


def pinhole(world: World) -> PinholeCamera:
    c = world.camera
    return PinholeCamera(c.width, c.height, c.fx, c.fy, c.cx, c.cy, c.world_from_camera)


def trace_pixels(world: World) -> np.ndarray:
    """Cable 0's centreline from its free end, projected and resampled every ``STEP_PX`` pixels."""
    uv, _ = world.camera.project(axis(world))
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(uv, axis=0), axis=1))])
    at = np.arange(0.0, s[-1], STEP_PX)
    return np.column_stack([np.interp(at, s, uv[:, 0]), np.interp(at, s, uv[:, 1])])


def pixel(world: World, xy, z: float) -> tuple[float, float]:
    uv, _ = world.camera.project(np.array([[xy[0], xy[1], z]]))
    return (round(float(uv[0, 0]), 2), round(float(uv[0, 1]), 2))


def outcome(world: World, worst: float, note: str) -> tuple[bool, str]:
    final = world.ground_truth().cables[0].knot_type
    ok = final == "3_1" and worst <= MAX_GAP and not note
    return ok, f"{final}, worst joint gap {worst * 1000:.1f} mm{'; ' + note if note else ''}"


def record(args) -> int:
    moves = parse_moves(args.moves)
    modes = args.modes.split(",")
    if len(modes) != len(moves):
        raise SystemExit(f"{len(moves)} moves but {len(modes)} modes")
    world = World(robot=False)
    world.load(args.scene, args.seed)
    cam = world.camera
    image = world.capture().rgb
    steps, worst, note = [], 0.0, ""
    radius = world.cables[0].params.radius
    for k, mode in enumerate(modes):
        trace = trace_pixels(world)
        step = plan_moves(moves, k, axis(world))
        if isinstance(step, str):
            raise SystemExit(f"step {k + 1}: {step}")
        steps.append(
            PickPlace(
                pixel(world, step.pick, radius), pixel(world, step.place, 0.0), mode, tuple(map(tuple, trace))
            )
        )
        note = pick_place(world, step.pick, step.place, args.speed, args.vspeed)
        worst = max(worst, world.checks().max_joint_gap)
        if note:
            break
    ok, text = outcome(world, worst, note)
    print(f"{args.scene} seed {args.seed}: {text}")
    world.close()
    if not ok:
        print("not a trefoil with honest physics: no demonstration written", file=sys.stderr)
        return 1
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    img = out.with_suffix(".png")
    import cv2

    cv2.imwrite(str(img), image[:, :, ::-1])
    demo = Demonstration(
        (cam.width, cam.height),
        tuple(round(float(v), 2) for v in steps[0].trace[0]),
        tuple(steps),
        mode="auto",
        endpoint="start",
        image=img.name,
    )
    save_demo(demo, out)
    print(f"wrote {out} ({len(steps)} steps) and {img}")
    return 0


def replay(args) -> int:
    demo = load_demo(args.demo)
    world = World(robot=False)
    cam = pinhole(world)
    size = (cam.width, cam.height)
    tied = 0
    for seed in args.seeds:
        world.load(args.scene, seed)
        worst, note, used = 0.0, "", []
        for k, step in enumerate(demo.steps):
            demo_trace = np.asarray(step.trace)
            one = replace(demo, start=tuple(demo_trace[0]), steps=(step,))
            try:
                m = map_demo(one, context_of(demo_trace), context_of(trace_pixels(world)), size).steps[0]
            except Exception as exc:  # DemoError, or a trace the context refuses
                note = f"step {k + 1}: {exc}"
                break
            used.append(m.mode)
            pick, place = cam.on_plane(np.array([m.pick, m.place]), 0.0)
            note = pick_place(world, pick[:2], place[:2], args.speed, args.vspeed)
            worst = max(worst, world.checks().max_joint_gap)
            if note:
                break
        ok, text = outcome(world, worst, note)
        tied += ok
        print(
            f"{args.scene} seed {seed}: {'TIED' if ok else 'not tied'} ({text}; modes {','.join(used)})",
            flush=True,
        )
    print(f"{args.demo} on {args.scene}: {tied}/{len(args.seeds)} tied (3_1, gap <= 10 mm, no slip)")
    world.close()
    return 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("record", help="record a demonstration from a recipe on one scene")
    r.add_argument("--scene", default="tie_b1")
    r.add_argument("--seed", type=int, default=0)
    r.add_argument("--moves", required=True, help="the recipe (scripts/explore_knot_tying.py --moves)")
    r.add_argument(
        "--modes",
        default="arc_length,arc_length,crossing_fraction,crossing_fraction",
        help="each step's mapping mode, comma-separated",
    )
    r.add_argument("--out", default=str(ROOT / "assets/demos/overhand.json"))
    p = sub.add_parser("replay", help="roll a demonstration out on seeds, perfect perception")
    p.add_argument("demo")
    p.add_argument("--scene", default="tie_b1")
    p.add_argument("--seeds", type=seeds, default=seeds("0-9"))
    for q in (r, p):
        q.add_argument("--speed", type=float, default=0.2, help="carry speed, m/s")
        q.add_argument("--vspeed", type=float, default=0.05, help="lift and descend speed, m/s")
    args = ap.parse_args(argv)
    return record(args) if args.cmd == "record" else replay(args)


if __name__ == "__main__":
    raise SystemExit(main())
