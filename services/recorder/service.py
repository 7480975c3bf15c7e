"""Recorder: everything the system exchanges goes into MCAP files, one per episode.

It subscribes to every published key of the registry (raw: the bytes go into the file as they
came), to the batched control-rate streams (``ltodo/stream/<service>/<instance>``, see
:mod:`services.runtime.streams`; their messages are written on their own keys) and to the query taps
(``ltodo/tap/<service>/<instance>``, where each process reports the queries it answered: camera
frames, traces, topology answers, acks), and hands each message to a
:class:`~services.recorder.writer.RecordingWriter`, which never blocks the bus (a bounded queue,
one writer thread; what does not fit is dropped and counted by key). The file layout is described
in :mod:`services.recorder.mcap_file`; :mod:`services.recorder.reader` reads it back.

The recorder does not tap its own queries (its status) and does not record its own status.
"""

from __future__ import annotations

import dataclasses
import logging
import queue
import threading
from pathlib import Path

from ltodo_msgs import message_class
from services.recorder.writer import RecordingWriter
from services.runtime.bus import TAP_KEY
from services.runtime.config import RuntimeConfig, setting
from services.runtime.node import Service, ServiceContext
from services.runtime.node import main as run_main
from services.runtime.registry import Declaration, Registry
from services.runtime.streams import STREAM_KEY

log = logging.getLogger(__name__)

STATUS_KEY = "ltodo/recorder/status"
TAP_SUBSCRIPTION = "ltodo/tap/*/*"
STREAM_SUBSCRIPTION = "ltodo/stream/*/*"


@dataclasses.dataclass
class RecorderConfig(RuntimeConfig):
    """Recorder settings."""

    out_dir: str = setting("recordings", "directory of the MCAP files")
    status_period: float = setting(1.0, "seconds between RecordingStatus messages")
    compression: str = setting("zstd", "MCAP chunk compression: zstd, lz4 or none")
    foxglove: bool = setting(True, "also write frames and traces in Foxglove's schemas (PNG, annotations)")
    queue_items: int = setting(1024, "messages waiting for the writer at most; beyond, new ones are dropped")
    queue_mb: float = setting(
        256.0, "payload waiting for the writer at most, MiB; beyond, new ones are dropped"
    )
    reports: bool = setting(True, "write each episode's HTML report next to its file when the file closes")
    skip: str = setting(
        "",
        "comma-separated published keys not to record, e.g. the 250 Hz streams "
        "ltodo/executor/setpoint,ltodo/sim/robot_state,ltodo/sim/clock (queries are always recorded)",
    )


def recorded_keys(registry: Registry) -> list[str]:
    """Every published key of the registry except the recorder's own status, the taps (whose
    exchanges are recorded as requests and replies, not as tap messages) and the streams (whose
    batches are recorded as the messages in them, on their own keys)."""
    return [
        e.key
        for e in registry.entries
        if e.kind == "publisher" and e.key not in (STATUS_KEY, TAP_KEY, STREAM_KEY)
    ]


def batched_keys(registry: Registry) -> set[str]:
    """The recorded keys that come in batches (``ltodo/stream/...``), not one message at a time."""
    return {e.key for e in registry.entries if e.batched}


class ReportWriter:
    """Writes episode reports (:mod:`services.episode_view`) on a thread of its own, so drawing
    frames never holds up the recording; ``close`` waits for the ones queued."""

    def __init__(self) -> None:
        self._jobs: queue.Queue[Path | None] = queue.Queue()
        self.written: list[Path] = []
        self._thread = threading.Thread(target=self._loop, name="recorder-reports", daemon=True)
        self._thread.start()

    def submit(self, path: Path) -> None:
        self._jobs.put(path)

    def _loop(self) -> None:
        from services.episode_view import write_report
        from services.recorder.reader import open_recording

        while (path := self._jobs.get()) is not None:
            try:
                out = write_report(open_recording(path), path.with_suffix(".html"))
                self.written.append(out)
                log.info("episode report", extra={"path": str(out)})
            except Exception:  # a recording without an episode in it, or one cut short
                log.exception("no report for %s", path)

    def close(self, timeout: float = 60.0) -> None:
        self._jobs.put(None)
        self._thread.join(timeout)
        if self._thread.is_alive():
            log.warning("episode reports still being written after %.0f s", timeout)


class Recorder(Service):
    """Subscribes to every published key in the registry and to every query tap."""

    name = "recorder"
    config_class = RecorderConfig
    drain_on_stop = True  # what reached the recorder before SIGTERM goes into the file
    tap_queries = False  # its own status queries are no part of what it records
    declarations = [
        Declaration(STATUS_KEY, "publisher"),
        Declaration(TAP_KEY, "subscriber"),
        Declaration(STREAM_KEY, "subscriber"),
        *[Declaration(k, "subscriber") for k in recorded_keys(Registry.load())],
    ]
    capabilities = ["mcap"]

    def run(self, ctx: ServiceContext) -> None:
        cfg: RecorderConfig = ctx.cfg  # type: ignore[assignment]
        if cfg.queue_items < 1 or cfg.queue_mb <= 0:
            raise ValueError("queue_items and queue_mb must be positive")
        self.writer = RecordingWriter(
            Path(cfg.out_dir),
            ctx.instance,
            compression=cfg.compression,
            foxglove=cfg.foxglove,
            max_items=cfg.queue_items,
            max_bytes=int(cfg.queue_mb * 1024 * 1024),
            types={k: message_class(ctx.registry.entry(k).message) for k in recorded_keys(ctx.registry)},
        )
        ctx.details["path"] = str(self.writer.path)
        self.reports = ReportWriter() if cfg.reports else None
        if self.reports is not None:
            self.writer.on_episode_closed = self.reports.submit
        skip = {k.strip() for k in cfg.skip.split(",") if k.strip()}
        unknown = skip - set(recorded_keys(ctx.registry))
        if unknown:
            raise ValueError(
                f"skip names keys that are not recorded publications: {', '.join(sorted(unknown))}"
            )
        self.writer.skip = frozenset(skip)
        batched = batched_keys(ctx.registry)
        for key in recorded_keys(ctx.registry):
            if key not in skip and key not in batched:  # bytes as they came: no decode, no re-encoding
                ctx.subscribe_raw(key, lambda data, k, received: self.writer.offer_encoded(k, data, received))
        # control-rate streams (setpoints, clock, robot state) in batches: tens of messages a
        # second instead of hundreds (services.runtime.streams)
        ctx.subscribe_raw(
            STREAM_KEY,
            lambda data, k, received: self.writer.offer_batch(k, data, received),
            concrete_key=STREAM_SUBSCRIPTION,
        )
        ctx.subscribe(TAP_KEY, lambda msg, _k: self.writer.offer_exchange(msg), concrete_key=TAP_SUBSCRIPTION)
        status = ctx.publisher(STATUS_KEY)
        self._stop = threading.Event()

        def report() -> None:
            while not self._stop.wait(cfg.status_period):
                ctx.details["path"] = str(self.writer.path)
                status.put(self.writer.status())

        self._reporter = threading.Thread(target=report, name="recorder-status", daemon=True)
        self._reporter.start()
        log.info("recording", extra={"path": str(self.writer.path)})

    def stop(self) -> None:
        self._stop.set()
        self._reporter.join(2)
        files = self.writer.close()
        if self.reports is not None:
            self.reports.close()
        log.info(
            "recorder stopped",
            extra={
                "files": [str(p) for p in files],
                "messages": self.writer.messages_total,
                "dropped": self.writer.dropped_total,
                "dropped_by_key": dict(sorted(self.writer.dropped.items())),
            },
        )


def main() -> int:
    """Entry point of ``python -m services.recorder``."""
    return run_main(Recorder)
