"""``ltodo viz``, ``ltodo report`` and ``ltodo rerun``: looking back at a recorded episode.

- ``ltodo viz FILE.mcap [--frame N] [--out PNG]``: frame N of the episode with what the policy saw
  and planned on it (traces, crossings, knots, cage/pinch points, the planned grasps);
- ``ltodo report FILE.mcap [--out HTML]``: the episode's HTML page (frames, decisions, timings);
- ``ltodo rerun FILE.mcap...``: today's perception, topology and policy on the recorded frames
  and robot answers; prints the decisions that changed, exit 1 if any did.

Bad files and bad frame numbers get one line and exit 2.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def _open(path: Path, name: str):
    from services.recorder.reader import RecordingError, open_recording

    try:
        return open_recording(path)
    except RecordingError as exc:
        print(f"ltodo {name}: {exc}", file=sys.stderr)
        return None


def cmd_viz(args: argparse.Namespace) -> int:
    import cv2

    from services.episode_view import ViewError, draw_step, episode_steps

    rec = _open(args.file, "viz")
    if rec is None:
        return 2
    try:
        view = episode_steps(rec, args.episode)
    except ViewError as exc:
        print(f"ltodo viz: {exc}", file=sys.stderr)
        return 2
    if not 1 <= args.frame <= len(view.steps):
        print(
            f"ltodo viz: no frame {args.frame}: the episode has {len(view.steps)} (1..{len(view.steps)})",
            file=sys.stderr,
        )
        return 2
    step = view.steps[args.frame - 1]
    out = args.out or args.file.with_name(f"{args.file.stem}-frame{args.frame}.png")
    if not cv2.imwrite(str(out), draw_step(step)[:, :, ::-1]):
        print(f"ltodo viz: could not write {out}", file=sys.stderr)
        return 2
    obs = step.observe
    where = f"step {obs.step}): {obs.reason}" if obs else "no observation)"
    print(f"frame {args.frame} of {len(view.steps)} ({where}")
    for d in step.decisions:
        if d.branch != "observe":
            print(f"  {d.branch}: {d.reason}")
    print(f"wrote {out}")
    return 0


def cmd_report(args: argparse.Namespace) -> int:
    from services.episode_view import ViewError, write_report

    rec = _open(args.file, "report")
    if rec is None:
        return 2
    out = args.out or args.file.with_suffix(".html")
    try:
        write_report(rec, out, args.episode)
    except ViewError as exc:
        print(f"ltodo report: {exc}", file=sys.stderr)
        return 2
    print(f"wrote {out}")
    return 0


def cmd_rerun(args: argparse.Namespace) -> int:
    from services.policy.replay import ReplayError, episode_from_recording, local_services, replay

    bus = local_services()
    changed = 0
    try:
        for path in args.files:
            rec = _open(path, "rerun")
            if rec is None:
                return 2
            try:
                recorded = episode_from_recording(rec, args.episode)
            except ReplayError as exc:
                print(f"ltodo rerun: {exc}", file=sys.stderr)
                return 2
            result = replay(recorded, bus)
            if result.same:
                print(f"{path}: {len(result.decisions)} decisions, all as recorded")
            else:
                changed += 1
                print(f"{path}: the decisions changed:")
                for line in result.differences:
                    print(f"  {line}")
    finally:
        bus.close()
    return 1 if changed else 0


def add_parsers(sub) -> None:
    """The three commands on the ``ltodo`` parser."""
    p = sub.add_parser("viz", help="a recorded frame drawn with what the policy saw")
    p.add_argument("file", type=Path, metavar="FILE.mcap")
    p.add_argument("--frame", type=int, default=1, help="which observed frame, from 1 (default 1)")
    p.add_argument("--episode", type=int, default=None, help="episode id in the file (default: the last)")
    p.add_argument("--out", type=Path, default=None, help="PNG to write (default: FILE-frameN.png)")
    p.set_defaults(func=cmd_viz)

    p = sub.add_parser("report", help="HTML report of a recorded episode")
    p.add_argument("file", type=Path, metavar="FILE.mcap")
    p.add_argument("--episode", type=int, default=None, help="episode id in the file (default: the last)")
    p.add_argument("--out", type=Path, default=None, help="HTML to write (default: FILE.html)")
    p.set_defaults(func=cmd_report)

    p = sub.add_parser("rerun", help="re-run recorded episodes offline; diff the decisions")
    p.add_argument("files", type=Path, nargs="+", metavar="FILE.mcap")
    p.add_argument("--episode", type=int, default=None, help="episode id in each file (default: the last)")
    p.set_defaults(func=cmd_rerun)
