"""Processes the mesh test (tests/test_mesh.py) runs on its hosts, each inside a network namespace.

The test process stays in the root namespace, where it cannot reach a host's router on that
host's loopback, so what a host does is a process of its own started with ``ip netns exec``:

- ``load``: the policy's way of tracing (:class:`services.policy.ports.BusPerception`, so its
  balanced querier), ``--concurrency`` requests in flight, until stdin says ``stop`` (or closes).
  One JSON line per finished request on stdout: its number, send and reply wall times, the
  replica that answered and every replica tried on the way. It also listens to the perception
  replicas' taps (what each replica says it worked on) and reports each as a JSON line.
- ``serve-command``: stands in for the executor on ``ltodo/executor/command`` (accepts anything),
  so the access rules can be checked across routers without the Rust build.
- ``query``: one command query; prints whether it was answered.

Credentials come from ``LTODO_ZENOH_USER`` / ``LTODO_ZENOH_PASSWORD`` as for every service. Every
command closes its session before it exits (a zenoh-python process that does not may hang).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import queue
import signal
import sys
import threading
import time
from typing import Any

import numpy as np
from google.protobuf.message import Message

from services.runtime.bus import Bus, NoReply, ZenohBus

TRACE_KEY = "ltodo/perception/trace"
COMMAND_KEY = "ltodo/executor/command"

_out_lock = threading.Lock()


def emit(**fields: Any) -> None:
    """One JSON line on stdout, whole (several threads report)."""
    with _out_lock:
        sys.stdout.write(json.dumps(fields) + "\n")
        sys.stdout.flush()


def request_id(payload: bytes) -> str:
    """What names a request on both sides: the digest of its encoded bytes (the tap reports the
    bytes as received)."""
    return hashlib.sha1(payload).hexdigest()


class WatchedBus:
    """The bus as the perception port sees it, noting on the calling thread every replica a query
    was sent to and how it ended, so each request's answering replica is known."""

    def __init__(self, bus: Bus) -> None:
        self.bus = bus
        self.local = threading.local()

    def attempts(self) -> list[list[str]]:
        if not hasattr(self.local, "attempts"):
            self.local.attempts = []
        return self.local.attempts

    def query(
        self, key: str, request: Message | None, reply_type: type[Message], **kwargs: Any
    ) -> list[Message]:
        instance = key.rsplit("/", 1)[-1] if key.startswith(TRACE_KEY + "/") else ""
        try:
            replies = self.bus.query(key, request, reply_type, **kwargs)
        except NoReply:
            self.attempts().append([instance, "no reply"])
            raise
        except Exception as exc:
            self.attempts().append([instance, f"error: {exc}"])
            raise
        self.attempts().append([instance, "answered"])
        return replies

    def alive(self, key: str, timeout: float = 2.0) -> list[str]:
        return self.bus.alive(key, timeout=timeout)


class Frames:
    """Synthetic cable images, each made unique by its first pixel so that every request has its
    own bytes (rendered once; a copy per request)."""

    def __init__(self) -> None:
        from ltodo.perception.synth import SynthParams, render
        from ltodo.policy.camera_model import PinholeCamera

        self.rgb = render(5, SynthParams(width=516, height=386)).rgb
        h, w = self.rgb.shape[:2]
        self.camera = PinholeCamera(w, h, 500.0, 500.0, (w - 1) / 2, (h - 1) / 2)
        self.depth = np.ones((h, w), np.float32)

    def __call__(self, i: int) -> Any:
        from ltodo.policy.ports import Frame

        rgb = self.rgb.copy()
        rgb[0, 0] = (i & 255, (i >> 8) & 255, 7)
        return Frame(rgb, self.depth, self.camera)


def _wait_stdin_stop(stop: threading.Event) -> None:
    for line in sys.stdin:
        if line.strip() == "stop":
            break
    stop.set()


def cmd_load(args: argparse.Namespace, bus: ZenohBus) -> int:
    from ltodo_msgs import recorder_pb2, trace_pb2
    from services.policy.ports import BusPerception, image_to_proto

    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    watched = WatchedBus(bus)
    port = BusPerception(watched, timeout=args.timeout)  # type: ignore[arg-type]
    expected = sorted(args.expect.split(","))
    deadline = time.monotonic() + args.ready_timeout
    while port.querier.instances(fresh=True) != expected:
        if time.monotonic() > deadline:
            emit(event="not ready", instances=port.querier.instances())
            return 1
        time.sleep(0.3)

    frames = Frames()
    ids: dict[str, int] = {}
    taps: queue.Queue[bytes | None] = queue.Queue()

    def report_taps() -> None:
        while (data := taps.get()) is not None:
            x = recorder_pb2.QueryExchange()
            x.ParseFromString(data)
            rid = request_id(x.request)
            emit(
                event="tap",
                instance=x.instance,
                request=ids.get(rid),
                received=x.received_ns / 1e9,
                error=x.error,
            )

    tap_thread = threading.Thread(target=report_taps, daemon=True)
    tap_thread.start()
    bus.subscribe_raw("ltodo/tap/perception/*", lambda data, _key, _ns: taps.put(data))
    emit(event="ready", instances=expected)
    threading.Thread(target=_wait_stdin_stop, args=(stop,), daemon=True).start()

    counter = iter(range(10**9))
    counter_lock = threading.Lock()

    def work() -> None:
        while not stop.is_set():
            with counter_lock:
                i = next(counter)
                frame = frames(i)
                # the bytes the port will send, to name the request in the replicas' taps
                req = trace_pb2.TraceRequest(
                    image=image_to_proto(frame.rgb), tracer=trace_pb2.TRACER_KIND_LEARNED
                )
                ids[request_id(req.SerializeToString())] = i
            watched.attempts().clear()
            sent = time.time()
            error, traces = "", 0
            try:
                traces = len(port.trace(frame).traces)
            except Exception as exc:  # a lost request: reported, and the test fails on it
                error = f"{type(exc).__name__}: {exc}"
            attempts = list(watched.attempts())
            answered = [a for a, outcome in attempts if outcome == "answered"]
            emit(
                event="request",
                id=i,
                sent=sent,
                done=time.time(),
                by=answered[-1] if answered else None,
                attempts=attempts,
                traces=traces,
                error=error,
            )

    workers = [threading.Thread(target=work, daemon=True) for _ in range(args.concurrency)]
    for w in workers:
        w.start()
    for w in workers:
        w.join()
    emit(event="end", answered=port.querier.answered, retried=port.querier.retried)
    taps.put(None)
    tap_thread.join(5)
    return 0


def cmd_serve_command(args: argparse.Namespace, bus: ZenohBus) -> int:
    from ltodo_msgs import motion_pb2

    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    served = []

    def accept(cmd: motion_pb2.MotionCommand) -> motion_pb2.CommandAck:
        served.append(cmd)
        return motion_pb2.CommandAck(command_id=len(served), accepted=True)

    bus.queryable(COMMAND_KEY, motion_pb2.MotionCommand, motion_pb2.CommandAck, accept)
    emit(event="ready")
    threading.Thread(target=_wait_stdin_stop, args=(stop,), daemon=True).start()
    stop.wait()
    emit(event="end", served=len(served))
    return 0


def cmd_query(args: argparse.Namespace, bus: ZenohBus) -> int:
    from ltodo_msgs import motion_pb2

    home = motion_pb2.MotionCommand(home=motion_pb2.Home(arm=motion_pb2.ARM_BOTH))
    try:
        (ack,) = bus.query(COMMAND_KEY, home, motion_pb2.CommandAck, timeout=args.timeout)
    except NoReply as exc:
        emit(event="query", answered=False, error=str(exc))
        return 0
    emit(event="query", answered=True, accepted=ack.accepted)
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m tests.mesh_client", description=__doc__)
    parser.add_argument("--connect", default="tcp/127.0.0.1:7447", help="this host's router")
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("load")
    p.add_argument("--expect", required=True, help="comma-separated perception instances to wait for")
    p.add_argument("--concurrency", type=int, default=2)
    p.add_argument("--timeout", type=float, default=20.0, help="seconds a replica has to answer")
    p.add_argument("--ready-timeout", type=float, default=120.0)
    p.set_defaults(func=cmd_load)
    p = sub.add_parser("serve-command")
    p.set_defaults(func=cmd_serve_command)
    p = sub.add_parser("query")
    p.add_argument("--timeout", type=float, default=3.0)
    p.set_defaults(func=cmd_query)
    args = parser.parse_args(argv)
    bus = ZenohBus.open("client", [args.connect], [])
    try:
        return args.func(args, bus)
    finally:
        bus.close()


if __name__ == "__main__":
    sys.exit(main())
