"""One MCAP file of protobuf channels: how the recorder lays out publications and query exchanges.

Layout (the reader, :mod:`services.recorder.reader`, is its other half):

- a publication on key ``K`` is a message on topic ``K`` whose schema is the key's message type;
- a tapped query on key ``K`` is up to three messages on channels of the answering process
  (channel metadata ``service`` and ``instance``): its request on ``K/request`` (log time: when the
  query reached the process), its reply on ``K/reply`` (log time: when the reply left; absent for
  an error reply) and ``K/exchange``, a ``QueryExchange`` with the payloads left out (types, times,
  error text). The three share the MCAP ``sequence``, the process's exchange number, so a reader
  pairs them however it orders messages. Request and reply are the real message types, so any
  MCAP + protobuf reader gets a ``CaptureReply`` or a ``TraceReply`` back;
- Foxglove views (``foxglove.CompressedImage``, ``foxglove.ImageAnnotations``) on topics of their
  own, so Foxglove shows frames and traces with no plugin;
- every channel says what it is in its metadata (``ltodo.kind``: publication, request, reply,
  exchange or foxglove), so a reader never guesses from a topic name;
- metadata records: ``ltodo.episode`` (scenario, seed, task, ...), ``ltodo.code`` (git commit),
  ``ltodo.models`` (sha256 of every file in ``models/``) at the start, ``ltodo.recording``
  (counts, dropped messages by key) and ``ltodo.outcome`` (the episode's last status) at close.

Chunks are compressed (zstd by default) so raw camera frames stay small on disk.
"""

from __future__ import annotations

import hashlib
import subprocess
from pathlib import Path
from typing import BinaryIO

from google.protobuf.message import Message
from mcap.writer import CompressionType, Writer
from mcap_protobuf.schema import build_file_descriptor_set

REPO = Path(__file__).resolve().parents[2]
MODELS = REPO / "models"
PROFILE = "protobuf"
LIBRARY = "ltodo-recorder"

KIND_PUBLICATION = "publication"
KIND_REQUEST = "request"
KIND_REPLY = "reply"
KIND_EXCHANGE = "exchange"
KIND_FOXGLOVE = "foxglove"

COMPRESSIONS = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}

#: MCAP chunk size: a few raw frames per chunk compress well and keep seeking cheap.
CHUNK_SIZE = 4 * 1024 * 1024


def git_commit() -> str:
    """The commit the running code comes from, ``+dirty`` with uncommitted changes; ``unknown``
    outside a git checkout."""
    try:
        head = subprocess.run(
            ["git", "rev-parse", "HEAD"], capture_output=True, text=True, cwd=REPO, check=True, timeout=10
        )
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"],
            capture_output=True,
            text=True,
            cwd=REPO,
            timeout=10,
        )
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return head.stdout.strip() + ("+dirty" if dirty.stdout.strip() else "")


def model_hashes(root: Path = MODELS) -> dict[str, str]:
    """sha256 of every file under ``root`` (weights, cards, metrics), keyed by path relative to it."""
    out = {}
    for path in sorted(p for p in root.rglob("*") if p.is_file()):
        digest = hashlib.sha256()
        with open(path, "rb") as f:
            for block in iter(lambda: f.read(1 << 20), b""):
                digest.update(block)
        out[str(path.relative_to(root))] = digest.hexdigest()
    return out


class McapFile:
    """An MCAP file being written: schemas and channels registered on first use.

    Not thread-safe: the recorder's one writer thread owns it."""

    def __init__(self, path: Path, compression: str = "zstd") -> None:
        if compression not in COMPRESSIONS:
            raise ValueError(f"compression must be one of {', '.join(COMPRESSIONS)}, got {compression!r}")
        path.parent.mkdir(parents=True, exist_ok=True)
        self.path = path
        self._stream: BinaryIO = open(path, "wb")  # noqa: SIM115  (closed in close())
        self._writer = Writer(self._stream, chunk_size=CHUNK_SIZE, compression=COMPRESSIONS[compression])
        self._writer.start(profile=PROFILE, library=LIBRARY)
        self._schemas: dict[str, int] = {}
        self._channels: dict[tuple[str, str, str, str], int] = {}
        self.messages = 0
        self.bytes = 0
        self.closed = False

    def _schema(self, msg_type: type[Message]) -> int:
        name = msg_type.DESCRIPTOR.full_name
        if name not in self._schemas:
            fds = build_file_descriptor_set(msg_type)
            self._schemas[name] = self._writer.register_schema(
                name=name, encoding="protobuf", data=fds.SerializeToString()
            )
        return self._schemas[name]

    def channel(
        self, topic: str, msg_type: type[Message], kind: str, service: str = "", instance: str = ""
    ) -> int:
        """The channel id of ``topic`` carrying ``msg_type`` (one per answering process for
        exchanges), registered on first use."""
        ident = (topic, kind, service, instance)
        if ident not in self._channels:
            metadata = {"ltodo.kind": kind}
            if service:
                metadata |= {"service": service, "instance": instance}
            self._channels[ident] = self._writer.register_channel(
                topic=topic, message_encoding="protobuf", schema_id=self._schema(msg_type), metadata=metadata
            )
        return self._channels[ident]

    def write(
        self,
        channel: int,
        data: bytes,
        log_time: int,
        publish_time: int | None = None,
        sequence: int = 0,
    ) -> None:
        """Append one encoded message."""
        self._writer.add_message(
            channel_id=channel,
            log_time=log_time,
            data=data,
            publish_time=log_time if publish_time is None else publish_time,
            sequence=sequence & 0xFFFFFFFF,
        )
        self.messages += 1
        self.bytes += len(data)

    def metadata(self, name: str, values: dict[str, str]) -> None:
        """A metadata record (string to string)."""
        self._writer.add_metadata(name, {k: str(v) for k, v in values.items()})

    def close(self) -> None:
        """Write the summary section (index, statistics) and close. Idempotent."""
        if self.closed:
            return
        self.closed = True
        try:
            self._writer.finish()
        finally:
            self._stream.close()
