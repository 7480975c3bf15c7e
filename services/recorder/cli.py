"""``ltodo record``, ``ltodo replay`` and ``ltodo inspect``: recordings from the command line.

Exit codes: 0 done; 1 the bus could not be reached; 2 bad arguments or a bad recording file
(one line on stderr saying what is wrong).
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import signal
import sys
import threading
import time
from datetime import UTC, datetime
from pathlib import Path

EXIT_BUS = 1
EXIT_BAD = 2


def _connect(args: argparse.Namespace) -> list[str]:
    return args.connect or [f"tcp/127.0.0.1:{args.port}"]


def _open_bus(args: argparse.Namespace, name: str):
    """A client session on the router, or None after one line on stderr."""
    from services.runtime.bus import ZenohBus

    endpoints = _connect(args)
    try:
        return ZenohBus.open("client", endpoints, [])
    except Exception as exc:  # zenoh raises its own error type for an unreachable router
        print(f"ltodo {name}: cannot reach a router at {','.join(endpoints)}: {exc}", file=sys.stderr)
        return None


def _stop_event() -> threading.Event:
    stop = threading.Event()
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    return stop


def cmd_record(args: argparse.Namespace) -> int:
    """Record a live system until Ctrl-C or ``--duration`` seconds, then close the files."""
    from tqdm import tqdm

    from services.recorder.service import Recorder, RecorderConfig
    from services.runtime.node import start
    from services.runtime.registry import Registry, RegistryError

    if args.duration is not None and args.duration <= 0:
        print(f"ltodo record: --duration must be > 0 seconds, got {args.duration}", file=sys.stderr)
        return EXIT_BAD
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    try:
        registry = Registry.load()
    except RegistryError as exc:
        print(f"ltodo record: {exc}", file=sys.stderr)
        return EXIT_BAD
    cfg = RecorderConfig(
        connect=_connect(args), out_dir=str(args.out), instance=f"recorder-cli-{os.getpid()}"
    )
    stop = _stop_event()
    bus = _open_bus(args, "record")
    if bus is None:
        return EXIT_BUS
    service = Recorder()
    try:
        start(service, cfg, bus, registry)
        print(f"recording from {','.join(cfg.connect)} into {args.out}; Ctrl-C stops", flush=True)
        t0 = time.monotonic()
        with tqdm(total=args.duration, unit="s", bar_format=None, disable=args.quiet) as bar:
            while not stop.wait(0.5):
                elapsed = time.monotonic() - t0
                bar.n = round(min(elapsed, args.duration or elapsed), 1)
                status = service.writer.status()
                bar.set_postfix(episode=status.episode_id, messages=status.messages, dropped=status.dropped)
                if args.duration is not None and elapsed >= args.duration:
                    break
        bus.quiesce(drop_pending=False)
        service.stop()
    finally:
        bus.close()
    writer = service.writer
    for path in writer.files:
        print(f"wrote {path}")
    print(
        f"recorded {writer.messages_total} messages in {len(writer.files)} file(s); "
        f"dropped {writer.dropped_total}"
        + (
            f" ({', '.join(f'{k}: {n}' for k, n in sorted(writer.dropped.items()))})"
            if writer.dropped
            else ""
        )
    )
    return 0


def cmd_replay(args: argparse.Namespace) -> int:
    """Republish a recording's publications on their original keys, at the recorded times scaled
    by ``--speed`` or as fast as possible (``--fast``)."""
    from tqdm import tqdm

    from services.recorder.reader import RecordingError, open_recording

    if args.speed is not None and args.speed <= 0:
        print(f"ltodo replay: --speed must be > 0, got {args.speed}", file=sys.stderr)
        return EXIT_BAD
    speed = args.speed or 1.0
    try:
        rec = open_recording(args.file)
        summary = rec.summary()
    except RecordingError as exc:
        print(f"ltodo replay: {exc}", file=sys.stderr)
        return EXIT_BAD
    total = sum(t["count"] for t in summary["topics"].values() if t["kind"] == "publication")
    bus = _open_bus(args, "replay")
    if bus is None:
        return EXIT_BUS
    stop = _stop_event()
    publishers: dict[str, object] = {}
    sent = 0
    try:
        for topic in rec.topics():  # declared up front, so the first messages find their routes
            schema = summary["topics"][topic]["schema"]
            from ltodo_msgs import MESSAGES

            publishers[topic] = bus.publisher(topic, MESSAGES[schema])
        time.sleep(args.settle)
        t_wall = time.monotonic()
        t_log = None
        with tqdm(total=total, unit="msg", disable=args.quiet) as bar:
            for m in rec.messages():
                if stop.is_set():
                    break
                if t_log is None:
                    t_log = m.log_time_ns
                if not args.fast:
                    delay = t_wall + (m.log_time_ns - t_log) / 1e9 / speed - time.monotonic()
                    if delay > 0 and stop.wait(delay):
                        break
                publishers[m.topic].put(m.message)  # type: ignore[attr-defined]
                sent += 1
                bar.update()
        elapsed = time.monotonic() - t_wall
    except RecordingError as exc:
        print(f"ltodo replay: {exc}", file=sys.stderr)
        return EXIT_BAD
    finally:
        bus.close()
    print(f"replayed {sent} of {total} messages on {len(publishers)} keys in {elapsed:.1f} s")
    return 0


def _time(ns: int | None, start: int | None) -> str:
    if ns is None or start is None:
        return "-"
    return f"{(ns - start) / 1e9:.3f}"


def format_summary(summary: dict) -> str:
    """The text ``ltodo inspect`` prints: file facts, metadata, one row per topic, dropped."""
    start, end = summary["start_ns"], summary["end_ns"]
    lines = [f"file: {summary['path']}"]
    if start:
        iso = datetime.fromtimestamp(start / 1e9, UTC).isoformat(timespec="milliseconds")
        lines.append(f"start: {iso}  duration: {(end - start) / 1e9:.3f} s  messages: {summary['messages']}")
    else:
        lines.append("no messages")
    for name, values in sorted(summary["metadata"].items()):
        shown = ", ".join(f"{k}={v}" for k, v in sorted(values.items()))
        lines.append(f"{name}: {shown}")
    rows = [("TOPIC", "KIND", "SCHEMA", "COUNT", "FIRST_S", "LAST_S")]
    for topic, t in summary["topics"].items():
        rows.append(
            (
                topic,
                t["kind"],
                t["schema"],
                str(t["count"]),
                _time(t["first_ns"], start),
                _time(t["last_ns"], start),
            )
        )
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    lines += ["  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)).rstrip() for r in rows]
    dropped = summary["dropped_by_key"]
    lines.append(
        f"dropped: {summary['dropped']}"
        + (f" ({', '.join(f'{k}: {n}' for k, n in sorted(dropped.items()))})" if dropped else "")
    )
    return "\n".join(lines)


def cmd_inspect(args: argparse.Namespace) -> int:
    """Print a recording's summary: keys, counts, first/last times, metadata, dropped."""
    from services.recorder.reader import RecordingError, open_recording

    try:
        summary = open_recording(args.file).summary()
    except RecordingError as exc:
        print(f"ltodo inspect: {exc}", file=sys.stderr)
        return EXIT_BAD
    print(json.dumps(summary, indent=2) if args.json else format_summary(summary))
    return 0


def add_parsers(sub, port: int) -> None:
    """The three commands on the ``ltodo`` parser."""

    def bus_args(p: argparse.ArgumentParser) -> None:
        p.add_argument("--port", type=int, default=port, help="router port on 127.0.0.1 (or LTODO_PORT)")
        p.add_argument(
            "--connect",
            action="append",
            default=None,
            metavar="ENDPOINT",
            help="Zenoh router endpoint(s), e.g. tcp/10.0.0.2:7447 (instead of --port)",
        )
        p.add_argument("--quiet", action="store_true", help="no progress bar")

    p = sub.add_parser("record", help="record a live system to MCAP (one file per episode)")
    bus_args(p)
    p.add_argument("--out", type=Path, default=Path("recordings"), help="directory of the files")
    p.add_argument("--duration", type=float, default=None, help="seconds to record (default: until Ctrl-C)")
    p.set_defaults(func=cmd_record)

    p = sub.add_parser("replay", help="republish a recording's publications on their original keys")
    bus_args(p)
    p.add_argument("file", type=Path, metavar="FILE.mcap")
    speed = p.add_mutually_exclusive_group()
    speed.add_argument("--speed", type=float, default=None, help="time scale (2: twice as fast; default 1)")
    speed.add_argument("--fast", action="store_true", help="as fast as possible, no waiting")
    p.add_argument(
        "--settle", type=float, default=0.5, help="seconds between declaring publishers and the first message"
    )
    p.set_defaults(func=cmd_replay)

    p = sub.add_parser("inspect", help="summarise a recording: keys, counts, times, metadata, dropped")
    p.add_argument("file", type=Path, metavar="FILE.mcap")
    p.add_argument("--json", action="store_true", help="the summary as JSON")
    p.set_defaults(func=cmd_inspect)
