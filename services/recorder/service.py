"""Recorder: every message published on a registry key goes into an MCAP file.

Channels are named by key expression and carry the protobuf schema (a FileDescriptorSet), so the
files open in Foxglove and replay in tests. Log time is the receive time; publish time is the
message header's stamp when it has one.
"""

from __future__ import annotations

import dataclasses
import logging
import threading
import time
from datetime import UTC, datetime
from pathlib import Path

from google.protobuf.message import Message
from mcap_protobuf.writer import Writer

from services.runtime.config import RuntimeConfig, setting
from services.runtime.node import Service, ServiceContext
from services.runtime.node import main as run_main
from services.runtime.registry import Declaration, Registry

log = logging.getLogger(__name__)

STATUS_KEY = "ltodo/recorder/status"


@dataclasses.dataclass
class RecorderConfig(RuntimeConfig):
    """Recorder settings."""

    out_dir: str = setting("recordings", "directory of the MCAP files")
    status_period: float = setting(1.0, "seconds between RecordingStatus messages")


def recorded_keys(registry: Registry) -> list[str]:
    """Every published key of the registry except the recorder's own status."""
    return [e.key for e in registry.entries if e.kind == "publisher" and e.key != STATUS_KEY]


class McapSink:
    """Thread-safe MCAP writer of protobuf messages."""

    def __init__(self, path: Path) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        self.path = path
        self._file = open(path, "wb")  # noqa: SIM115  (closed in close())
        self._writer = Writer(self._file)
        self._lock = threading.Lock()
        self.messages = 0
        self.bytes = 0

    def write(self, topic: str, msg: Message, log_time: int | None = None) -> None:
        """Append one message; publish time is its header stamp when present."""
        log_time = log_time or time.time_ns()
        publish = log_time
        if "header" in msg.DESCRIPTOR.fields_by_name and msg.header.stamp_ns:
            publish = msg.header.stamp_ns
        with self._lock:
            self._writer.write_message(topic, msg, log_time=log_time, publish_time=publish)
            self.messages += 1
            self.bytes += msg.ByteSize()

    def close(self) -> None:
        """Write the summary section and close the file."""
        with self._lock:
            self._writer.finish()
            self._file.close()


class Recorder(Service):
    """Subscribes to every published key in the registry."""

    name = "recorder"
    config_class = RecorderConfig
    drain_on_stop = True  # what reached the recorder before SIGTERM goes into the file
    declarations = [
        Declaration(STATUS_KEY, "publisher"),
        *[Declaration(k, "subscriber") for k in recorded_keys(Registry.load())],
    ]
    capabilities = ["mcap"]

    def run(self, ctx: ServiceContext) -> None:
        cfg: RecorderConfig = ctx.cfg  # type: ignore[assignment]
        stamp = datetime.now(UTC).strftime("%Y%m%dT%H%M%SZ")
        self.sink = McapSink(Path(cfg.out_dir) / f"ltodo-{stamp}-{ctx.instance}.mcap")
        ctx.details["path"] = str(self.sink.path)
        for key in recorded_keys(ctx.registry):
            ctx.subscribe(key, lambda msg, _k, topic=key: self.sink.write(topic, msg))
        status = ctx.publisher(STATUS_KEY)
        self._stop = threading.Event()

        def report() -> None:
            from ltodo_msgs import recorder_pb2

            while not self._stop.wait(cfg.status_period):
                status.put(
                    recorder_pb2.RecordingStatus(
                        path=str(self.sink.path), messages=self.sink.messages, bytes=self.sink.bytes
                    )
                )

        self._reporter = threading.Thread(target=report, name="recorder-status", daemon=True)
        self._reporter.start()
        log.info("recording", extra={"path": str(self.sink.path)})

    def stop(self) -> None:
        self._stop.set()
        self._reporter.join(2)
        self.sink.close()
        log.info("closed recording", extra={"path": str(self.sink.path), "messages": self.sink.messages})


def main() -> int:
    """Entry point of ``python -m services.recorder``."""
    return run_main(Recorder)
