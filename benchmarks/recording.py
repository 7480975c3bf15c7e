"""``ltodo bench recording``: what recording an episode costs in its wall time.

Issue 13: "Recording a full episode costs under 5 % of its wall time". Each pair runs the same
seeded episode (``overhand`` seed 1 by default, the integration test's scene, lockstep, so both
runs make the same decisions and motions) twice, each in a fresh local stack: once with the
recorder and every query tap on (the default stack), once without the recorder and with taps off
(``LTODO_TAP=0`` for every process, the executor too, which also turns off the batched copies of
the control-rate streams). The order alternates per pair (A B, B A,
...) so that drift of a shared machine falls on both. The figure is the policy's episode query,
from request to final status (``EpisodeRunner``'s wall time; stack start and scene loading are
left out); the cost of a pair is ``with / without - 1``. Reported: each pair, the median cost and
its spread (min-max), and what the recorder wrote (messages, MB on disk, dropped).

``--max-actions`` bounds the episode (default 2: a short episode; 12 is the full budget of
``ltodo episode``, several minutes per run here). Figures go into BENCHMARKS.md (section
``recording``) unless ``--no-write``; ``--json`` prints the raw runs. Speed figures are
measurements of this machine, never asserts.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import tempfile
from pathlib import Path

from services import launcher

SCENE = ("overhand", 1)


def cpu_seconds(pid: int) -> float:
    """User + system CPU seconds of a process so far (Linux ``/proc``); 0 when it is gone."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return 0.0
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def stack_cpu(stack: launcher.Stack) -> dict[str, float]:
    """CPU seconds of every process of the stack, by service (``recorder-1`` -> ``recorder``;
    replicas summed)."""
    out: dict[str, float] = {}
    for c in stack.children:
        name = c.name.rsplit("-", 1)[0] if c.name[-1:].isdigit() and "-" in c.name else c.name
        out[name] = out.get(name, 0.0) + cpu_seconds(c.pid)
    return out


def run_episode(recording: bool, scenario: str, seed: int, max_actions: int, port: int) -> dict:
    """One episode in a fresh stack, with or without recorder and taps; what it took."""
    from services.experiment import EpisodeRunner
    from services.recorder.reader import open_recording
    from services.runtime.bus import ZenohBus

    services = tuple(s for s in launcher.PYTHON_SERVICES if recording or s != "recorder")
    with tempfile.TemporaryDirectory(prefix="ltodo-bench-recording-") as run_dir:
        stack = launcher.Stack(run_dir=Path(run_dir), port=port, services=services)
        saved = {k: os.environ.get(k) for k in ("LTODO_TAP", "LTODO_TIME_LIMIT")}
        os.environ["LTODO_TAP"] = "1" if recording else "0"  # inherited by every process started
        os.environ["LTODO_TIME_LIMIT"] = "7200"  # a loaded machine must not turn into a timeout
        try:
            stack.start(timeout=300.0)
        finally:
            for k, v in saved.items():
                if v is None:
                    os.environ.pop(k, None)
                else:
                    os.environ[k] = v
        bus = ZenohBus.open("client", [stack.endpoint], [])
        try:
            before = stack_cpu(stack)
            result, status, decisions = EpisodeRunner(bus).run("-", scenario, seed, max_actions, timeout=7200)
            after = stack_cpu(stack)
        finally:
            bus.close()
            stack.stop()
        cpu = {k: after.get(k, 0.0) - before.get(k, 0.0) for k in after}
        row = {
            "recording": recording,
            "wall_s": result.wall_seconds,
            "sim_s": result.sim_seconds,
            "actions": result.actions,
            "stop_reason": result.stop_reason,
            "decisions": len(decisions),
            "error": result.error,
            # CPU seconds each process spent during the episode (scene loading excluded)
            "cpu_s": cpu,
            "stack_cpu_s": sum(cpu.values()),
        }
        if recording:
            files = sorted((Path(run_dir) / "recordings").glob("*.mcap"))
            summaries = [open_recording(p).summary() for p in files]
            row |= {
                "files": len(files),
                "messages": sum(s["messages"] for s in summaries),
                "mb": sum(p.stat().st_size for p in files) / 1e6,
                "dropped": sum(s["dropped"] for s in summaries),
                "frames": sum(s["topics"].get("ltodo/sim/capture", {}).get("count", 0) for s in summaries),
            }
        return row


def pairs_of(rows: list[dict]) -> list[tuple[dict, dict]]:
    """(with, without) per pair, in run order."""
    with_rec = [r for r in rows if r["recording"]]
    without = [r for r in rows if not r["recording"]]
    return list(zip(with_rec, without, strict=True))


def table(rows: list[dict]) -> str:
    """Markdown: one row per pair, then the median cost and its spread."""
    lines = [
        "| pair | with recorder (s) | without (s) | wall cost | recorder CPU (s) | stack CPU with / "
        "without (s) | CPU cost | actions | recorded messages | frames | MB | dropped |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    costs, cpu_costs = [], []
    for i, (a, b) in enumerate(pairs_of(rows), 1):
        cost = a["wall_s"] / b["wall_s"] - 1.0
        costs.append(cost)
        # what recording took of the machine: the stack's extra CPU seconds (the recorder and
        # every tap) over the episode's wall time; an upper bound of the wall time it can cost
        extra = a["stack_cpu_s"] - b["stack_cpu_s"]
        cpu_cost = max(extra, a["cpu_s"].get("recorder", 0.0)) / b["wall_s"]
        cpu_costs.append(cpu_cost)
        actions = str(a["actions"]) if a["actions"] == b["actions"] else f"{a['actions']} vs {b['actions']}"
        lines.append(
            f"| {i} | {a['wall_s']:.1f} | {b['wall_s']:.1f} | {100 * cost:+.1f} % | "
            f"{a['cpu_s'].get('recorder', 0.0):.1f} | {a['stack_cpu_s']:.1f} / {b['stack_cpu_s']:.1f} | "
            f"{100 * cpu_cost:.1f} % | {actions} | "
            f"{a['messages']} | {a['frames']} | {a['mb']:.1f} | {a['dropped']} |"
        )
    if costs:
        pairs = pairs_of(rows)
        names = sorted({k for a, b in pairs for k in (*a["cpu_s"], *b["cpu_s"])})
        extra = {
            n: statistics.median(a["cpu_s"].get(n, 0.0) - b["cpu_s"].get(n, 0.0) for a, b in pairs)
            for n in names
        }
        lines.append("")
        lines.append(
            "Where the extra CPU goes (median seconds per episode, with minus without): "
            + ", ".join(f"{n} {v:+.1f}" for n, v in sorted(extra.items(), key=lambda kv: -kv[1]))
            + "."
        )
        lines.append("")
        lines.append(
            f"Median cost {100 * statistics.median(costs):+.1f} % of the episode's wall time "
            f"(min {100 * min(costs):+.1f} %, max {100 * max(costs):+.1f} %, {len(costs)} pairs): on a "
            "shared machine the wall times of two runs differ by more than recording costs. Median CPU "
            f"cost {100 * statistics.median(cpu_costs):.1f} % (max {100 * max(cpu_costs):.1f} %): the "
            "CPU seconds recording added to the stack (the larger of the recorder's own and the "
            "difference in the whole stack's), over the episode's wall time without it, an upper "
            "bound of the wall time recording can cost. Target: under 5 %."
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="ltodo bench recording", description=__doc__)
    parser.add_argument(
        "--pairs", type=int, default=3, help="episode pairs (with, without), order alternating"
    )
    parser.add_argument("--max-actions", type=int, default=2, help="action budget of each episode")
    parser.add_argument(
        "--warmup",
        type=int,
        default=1,
        help="untimed episodes first (with the recorder), so the first pair pays no cold start",
    )
    parser.add_argument("--scenario", default=SCENE[0])
    parser.add_argument("--seed", type=int, default=SCENE[1])
    parser.add_argument("--no-write", action="store_true", help="print only")
    parser.add_argument("--json", action="store_true", help="print the raw runs as JSON")
    args = parser.parse_args(argv)
    if args.pairs < 1 or args.max_actions < 1 or args.warmup < 0:
        parser.error("--pairs and --max-actions must be >= 1, --warmup >= 0")
    from tqdm import tqdm

    rows: list[dict] = []
    with tqdm(total=args.warmup + 2 * args.pairs, unit="episode") as bar:
        for _ in range(args.warmup):
            bar.set_postfix(warmup=True)
            run_episode(True, args.scenario, args.seed, args.max_actions, launcher.free_port())
            bar.update()
        for pair in range(args.pairs):
            for recording in (True, False) if pair % 2 == 0 else (False, True):
                bar.set_postfix(pair=pair + 1, recorder="on" if recording else "off")
                rows.append(
                    run_episode(recording, args.scenario, args.seed, args.max_actions, launcher.free_port())
                )
                bar.update()
    text = table(rows)
    print(json.dumps(rows, indent=1) if args.json else text)
    if not args.no_write:
        from benchmarks.results import write_section

        write_section(
            "recording",
            "### Recording cost: an episode with and without the recorder and its query taps\n\n"
            f"`{args.scenario}` seed {args.seed}, `--max-actions {args.max_actions}`, lockstep; "
            f"{args.warmup} untimed warm-up episode(s), then {args.pairs} pairs, each run in a fresh "
            "local stack (router, executor-rs, every service), "
            "the order alternating per pair. With: the default stack (recorder on, every query tapped); "
            "without: no recorder and `LTODO_TAP=0` everywhere. Time: the policy's episode query, "
            "request to final status. Cost of a pair: with / without - 1. Messages, frames (captures), "
            "MB on disk (zstd chunks) and dropped: what the recorder wrote in that pair's run.\n\n" + text,
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
