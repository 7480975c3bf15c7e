"""``ltodo bench scaling``: perception throughput with 1, 2 and 3 replicas on a local stack.

Issue 16: "the benchmark prints perception throughput with 1, 2 and 3 replicas ..., each request
served once, throughput rising with replicas up to the cores". For each replica count a fresh local
stack (router and ``perception`` scaled to N, nothing else) gets ``--requests`` trace requests of
one rendered scene, ``--in-flight`` at a time (default: as many as there are replicas, at least 2),
through the policy's own :class:`~services.runtime.balance.BalancedQuerier`. Reported per count:
requests per second, how many each replica served (from the replies of the querier, and from each
replica's CPU seconds, the work it did), and the mean latency. Without balancing every request
reached every replica and throughput fell with a second one (measured when the issue was filed:
1.22 -> 1.02 requests/s with 2 in flight). Figures go into BENCHMARKS.md (section ``scaling``)
unless ``--no-write``; speed figures are measurements of this machine, never asserts.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from collections.abc import Callable, Mapping
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from services import launcher

TRACE_KEY = "ltodo/perception/trace"


def trace_request(seed: int):
    """The trace request every count sends: the learned tracer on procedural scene ``seed``."""
    from ltodo.perception.synth import SynthParams, render
    from ltodo_msgs import trace_pb2
    from services.policy.ports import image_to_proto

    rgb = render(seed, SynthParams(width=516, height=386)).rgb
    return trace_pb2.TraceRequest(image=image_to_proto(rgb), tracer=trace_pb2.TRACER_KIND_LEARNED)


def measure(
    bus, request, replicas: int, requests: int, in_flight: int, cpu: Mapping[str, Callable[[], float]]
):
    """``requests`` traces through the balanced querier, ``in_flight`` at a time, once all
    ``replicas`` are seen and each has loaded its models; ``cpu``: per replica, its CPU seconds."""
    from ltodo_msgs import trace_pb2
    from services.runtime.balance import balanced, replica_key

    querier = balanced(bus, TRACE_KEY, "perception")
    deadline = time.monotonic() + 60
    while len(querier.instances(fresh=True)) < replicas and time.monotonic() < deadline:
        time.sleep(0.2)
    for instance in querier.instances():  # each replica's first trace loads its models
        bus.query(replica_key(TRACE_KEY, instance), request, trace_pb2.TraceReply, timeout=120)
    cpu0 = {n: f() for n, f in cpu.items()}
    latencies: list[float] = []

    def one(_i: int) -> int:
        t = time.monotonic()
        reply = querier.query(request, trace_pb2.TraceReply, timeout=120)
        latencies.append(time.monotonic() - t)
        return len(reply.traces)

    t0 = time.monotonic()
    with ThreadPoolExecutor(in_flight) as pool:
        traces = list(pool.map(one, range(requests)))
    wall = time.monotonic() - t0
    used = {n: f() - cpu0[n] for n, f in cpu.items()}
    return {
        "replicas": replicas,
        "requests": requests,
        "in_flight": in_flight,
        "wall_s": wall,
        "per_s": requests / wall,
        "mean_latency_s": sum(latencies) / len(latencies),
        "served": dict(sorted(querier.answered.items())),
        "cpu_s": dict(sorted(used.items())),
        "retried": querier.retried,
        "traces": traces[0] if traces else 0,
    }


def run(replicas: int, requests: int, in_flight: int, seed: int) -> dict:
    """One local stack with ``replicas`` perception replicas; what ``requests`` traces took."""
    from benchmarks.recording import cpu_seconds
    from services.runtime.bus import ZenohBus

    request = trace_request(seed)
    with tempfile.TemporaryDirectory(prefix="ltodo-bench-scaling-") as run_dir:
        stack = launcher.Stack(
            run_dir=Path(run_dir),
            port=launcher.free_port(),
            services=("perception",),
            scale={"perception": replicas},
            executor=False,
        )
        stack.start(timeout=300.0)
        bus = ZenohBus.open("client", [stack.endpoint], [])
        try:
            pids = {c.name: c.pid for c in stack.children if c.name.startswith("perception")}
            cpu = {n: (lambda p=p: cpu_seconds(p)) for n, p in pids.items()}
            return measure(bus, request, replicas, requests, in_flight, cpu)
        finally:
            bus.close()
            stack.stop()


def run_compose(replicas: int, requests: int, in_flight: int, seed: int) -> dict:
    """The same under docker compose: router and ``perception`` scaled to ``replicas`` in a
    project of their own, measured from this host through the router's published port; each
    replica's CPU seconds from its container's cgroup."""
    from services.compose import Compose
    from services.runtime.bus import ZenohBus

    request = trace_request(seed)
    port = launcher.free_port()
    compose = Compose(f"ltodo-bench-scaling-{os.getpid()}", env={"LTODO_PORT": str(port)})
    try:
        compose.up(["router", "perception"], scale={"perception": replicas})
        compose.wait_healthy(["perception"], timeout=300)
        bus = ZenohBus.open("client", [f"tcp/127.0.0.1:{port}"], [])
        try:
            cpu = {c[:12]: (lambda c=c: compose.cpu_seconds(c)) for c in compose.containers("perception")}
            return measure(bus, request, replicas, requests, in_flight, cpu)
        finally:
            bus.close()
    finally:
        compose.down()


def table(rows: list[dict]) -> str:
    lines = [
        "| replicas | in flight | requests | requests/s | vs 1 replica | mean latency (s) | served by each "
        "| CPU s of each | retried |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    base = rows[0]["per_s"] if rows else 1.0
    for r in rows:
        served = ", ".join(f"{v}" for v in r["served"].values())
        cpu = ", ".join(f"{v:.1f}" for v in r["cpu_s"].values())
        lines.append(
            f"| {r['replicas']} | {r['in_flight']} | {r['requests']} | {r['per_s']:.2f} | "
            f"{r['per_s'] / base:.2f}x | {r['mean_latency_s']:.2f} | {served} | {cpu} | {r['retried']} |"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="ltodo bench scaling", description=__doc__)
    parser.add_argument("--replicas", default="1,2,3", help="comma-separated replica counts")
    parser.add_argument("--requests", type=int, default=16)
    parser.add_argument("--in-flight", type=int, default=0, help="concurrent requests (0: max(2, replicas))")
    parser.add_argument("--seed", type=int, default=5, help="procedural scene traced (516 x 386)")
    parser.add_argument(
        "--compose", action="store_true", help="replicas as docker compose containers (images built first)"
    )
    parser.add_argument("--no-write", action="store_true")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    try:
        counts = [int(x) for x in args.replicas.split(",")]
    except ValueError:
        parser.error("--replicas must be integers, e.g. 1,2,3")
    if not counts or min(counts) < 1 or args.requests < 1 or args.in_flight < 0:
        parser.error("--replicas >= 1, --requests >= 1, --in-flight >= 0")
    from tqdm import tqdm

    rows = []
    for n in tqdm(counts, unit="stack"):
        rows.append(
            (run_compose if args.compose else run)(n, args.requests, args.in_flight or max(2, n), args.seed)
        )
    text = table(rows)
    print(json.dumps(rows, indent=1) if args.json else text)
    if not args.no_write:
        from benchmarks.results import write_section

        where = (
            "under docker compose (router and perception containers, requests from the host "
            "through the router's published port)"
            if args.compose
            else "on a local stack of router and perception only"
        )
        write_section(
            "scaling-compose" if args.compose else "scaling",
            "### Perception replicas: throughput with 1, 2 and 3"
            + (" (docker compose)" if args.compose else "")
            + "\n\n"
            f"{args.requests} learned-tracer requests of procedural scene {args.seed} (516 x 386) "
            "per count, through the policy's balanced querier (each request to one replica, the "
            f"least busy), {where}; "
            f"{os.cpu_count()} cores. Served by each: replies per replica; CPU s of each: the "
            "work each replica did (a request worked on by two would show here).\n\n" + text,
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
