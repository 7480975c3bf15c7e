"""Python -> Rust command round trip next to a bare zenoh-python round trip, in one run.

Three figures over a router on loopback, every hop a separate process (client, router, server):
- bare: zenoh-python query -> zenoh-python queryable echoing the payload (the transport floor);
- executor, rejected: a MotionCommand the executor decodes, validates and rejects (transport +
  decode + validation + ack encode);
- executor, accepted: a small joint move, timed to its ack (adds Ruckig planning and pre-encoding
  of every setpoint), waiting for each motion to finish before the next.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time

import numpy as np

from benchmarks.results import write_section
from ltodo_msgs import motion_pb2
from services import launcher
from services.executor_client import ExecutorClient
from services.runtime.bus import ZenohBus

ECHO = """
import signal, sys, threading, zenoh
conf = zenoh.Config()
conf.insert_json5("mode", '"client"')
conf.insert_json5("connect/endpoints", '["%s"]')
conf.insert_json5("scouting/multicast/enabled", "false")
s = zenoh.open(conf)
def on_query(q):
    with q:
        q.reply(q.key_expr, q.payload.to_bytes() if q.payload is not None else b"")
qa = s.declare_queryable("bench/echo", on_query)
stop = threading.Event()
signal.signal(signal.SIGTERM, lambda *_: stop.set())
print("ready", flush=True)
stop.wait()
qa.undeclare(); s.close()
"""


def percentiles(samples: list[float]) -> tuple[float, float, float]:
    """p50, p99 and max in microseconds."""
    a = np.asarray(samples) * 1e6
    return float(np.percentile(a, 50)), float(np.percentile(a, 99)), float(a.max())


def time_queries(bus: ZenohBus, key: str, payload: bytes, n: int) -> list[float]:
    out = []
    for _ in range(n):
        t0 = time.perf_counter()
        replies = list(bus.session.get(key, payload=payload, timeout=5))
        out.append(time.perf_counter() - t0)
        if not replies or replies[0].ok is None:
            raise RuntimeError(f"no reply on {key}")
    return out


def run(n: int, moves: int) -> str:
    port = launcher.free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    router = subprocess.Popen(
        [sys.executable, "-m", "services.cli", "router", "--listen", endpoint],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    procs = [router]
    try:
        while not launcher.port_open(port):
            time.sleep(0.05)
        echo = subprocess.Popen([sys.executable, "-c", ECHO % endpoint], stdout=subprocess.PIPE, text=True)
        procs.append(echo)
        assert echo.stdout.readline().strip() == "ready"
        executor = subprocess.Popen(
            [str(launcher.executor_binary()), "run", "--connect", endpoint, "--log-format", "text"],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        procs.append(executor)
        bus = ZenohBus.open("client", [endpoint], [])
        try:
            client = ExecutorClient(bus)
            while True:
                try:
                    client.submit(motion_pb2.MotionCommand(home=motion_pb2.Home(arm=motion_pb2.ARM_BOTH)))
                    break
                except Exception:
                    time.sleep(0.1)
            time.sleep(3)  # let the home move finish
            rejected = motion_pb2.MotionCommand(
                command_id=1,
                joint_move=motion_pb2.JointMove(
                    arm=motion_pb2.ARM_LEFT, left=motion_pb2.JointVector(values=[9.0] * 7)
                ),
            ).SerializeToString()
            warm = min(200, n // 10)
            time_queries(bus, "bench/echo", rejected, warm)
            time_queries(bus, "ltodo/executor/command", rejected, warm)
            bare = time_queries(bus, "bench/echo", rejected, n)
            rej = time_queries(bus, "ltodo/executor/command", rejected, n)
            bare64 = time_queries(bus, "bench/echo", b"x" * 64, n)

            accepted = []
            home = [0.0] * 7
            for i in range(moves):
                target = list(home)
                target[0] = 0.01 * (1 + i % 2)
                cmd = motion_pb2.MotionCommand(
                    command_id=client.next_id(),
                    joint_move=motion_pb2.JointMove(
                        arm=motion_pb2.ARM_LEFT, left=motion_pb2.JointVector(values=target)
                    ),
                )
                t0 = time.perf_counter()
                ack = client.submit(cmd)
                accepted.append(time.perf_counter() - t0)
                if not ack.accepted:
                    raise RuntimeError(f"benchmark move rejected: {ack.error.message}")
                if client.wait(ack.command_id, timeout=10) is None:
                    raise RuntimeError("benchmark move did not finish")
        finally:
            bus.close()
    finally:
        for p in reversed(procs):
            p.terminate()
            p.wait(10)

    rows = [
        ("bare zenoh-python query, 64 B echo", bare64, n),
        (f"bare zenoh-python query, MotionCommand ({len(rejected)} B) echo", bare, n),
        ("executor-rs MotionCommand -> CommandAck, rejected by validation", rej, n),
        ("executor-rs MotionCommand -> CommandAck, accepted joint move (plans)", accepted, moves),
    ]
    lines = [
        "### Command round trip (Python -> executor-rs) vs bare zenoh-python",
        "",
        "Client, router (zenoh-python, router mode) and server are separate processes on loopback.",
        "",
        "| path | n | p50 (us) | p99 (us) | max (us) |",
        "|---|---|---|---|---|",
    ]
    for label, samples, count in rows:
        p50, p99, mx = percentiles(samples)
        lines.append(f"| {label} | {count} | {p50:.0f} | {p99:.0f} | {mx:.0f} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="ltodo bench roundtrip", description=__doc__)
    parser.add_argument("--n", type=int, default=2000, help="queries per measured path")
    parser.add_argument("--moves", type=int, default=100, help="accepted moves to time")
    parser.add_argument("--no-write", action="store_true", help="print only")
    args = parser.parse_args(argv)
    report = run(args.n, args.moves)
    print(report)
    if not args.no_write:
        write_section("roundtrip", report)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
