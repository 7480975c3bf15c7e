"""Reading recordings back: publications, tapped query exchanges and metadata of an MCAP file.

Usage (needs a recorded file, so not a doctest)::

    rec = open_recording("recordings/ltodo-...-ep1-recorder-1.mcap")
    branches = [m.message.branch for m in rec.messages("ltodo/policy/decision")]
    frames = [x.reply.frame for x in rec.exchanges("ltodo/sim/capture")]
    rec.metadata["ltodo.episode"]["seed"], rec.summary()["dropped"]

Messages come back as the real protobuf classes of :mod:`ltodo_msgs` (or of Foxglove's schemas,
which :meth:`Recording.messages` leaves out: they are views, not traffic). The file layout is
described in :mod:`services.recorder.mcap_file`. Decoding uses the generated classes, not the
schemas stored in the file: a recording is read by the code of its time, and a schema that no
longer matches fails loudly (:class:`RecordingError`) instead of decoding to nonsense silently.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from google.protobuf.message import DecodeError, Message
from mcap.exceptions import McapError
from mcap.reader import make_reader

from ltodo_msgs import MESSAGES, recorder_pb2
from services.recorder import mcap_file
from services.runtime.keyexpr import intersects

MAGIC = b"\x89MCAP0\r\n"


class RecordingError(ValueError):
    """The file is missing, not an MCAP file, truncated, or holds messages that do not decode."""


@dataclass(frozen=True)
class RecordedMessage:
    """One publication: its key, when the recorder received it, its header stamp (or the receive
    time when it has none) and the decoded message."""

    topic: str
    log_time_ns: int
    publish_time_ns: int
    message: Message


@dataclass(frozen=True)
class RecordedExchange:
    """One answered query: the request, the reply (None for an error reply, whose text is
    ``error``), when the answering process received it and replied, and which process it was."""

    key: str
    request: Message
    reply: Message | None
    error: str
    received_ns: int
    replied_ns: int
    service: str
    instance: str


def _decode(type_name: str, data: bytes, where: str) -> Message:
    cls = MESSAGES.get(type_name)
    if cls is None:
        raise RecordingError(f"{where}: unknown message type {type_name!r}")
    try:
        return cls.FromString(data)
    except DecodeError as exc:
        raise RecordingError(f"{where}: does not decode as {type_name}: {exc}") from None


class Recording:
    """An MCAP file written by the recorder. Reading is lazy; each call reads the file again."""

    def __init__(self, path: Path) -> None:
        self.path = path
        summary = self._summary()
        self._channels = summary.channels
        self._schemas = summary.schemas
        self._stats = summary.statistics
        self.metadata: dict[str, dict[str, str]] = self._read_metadata()

    def _reader(self, f) -> Any:
        return make_reader(f)

    def _summary(self) -> Any:
        try:
            with open(self.path, "rb") as f:
                summary = self._reader(f).get_summary()
        except (McapError, EOFError, ValueError, OSError) as exc:
            raise RecordingError(f"{self.path}: not a complete MCAP file ({exc})") from None
        if summary is None:
            raise RecordingError(f"{self.path}: MCAP file has no summary (not closed properly?)")
        return summary

    def _read_metadata(self) -> dict[str, dict[str, str]]:
        out: dict[str, dict[str, str]] = {}
        try:
            with open(self.path, "rb") as f:
                for record in self._reader(f).iter_metadata():
                    out.setdefault(record.name, {}).update(record.metadata)
        except (McapError, EOFError, ValueError, OSError) as exc:
            raise RecordingError(f"{self.path}: cannot read metadata ({exc})") from None
        return out

    def _kind(self, channel_id: int) -> str:
        return self._channels[channel_id].metadata.get("ltodo.kind", mcap_file.KIND_PUBLICATION)

    def _iter(self, channel_ids: set[int], log_time_order: bool = True) -> Iterator[tuple[Any, Any, Any]]:
        if not channel_ids:
            return
        topics = sorted({self._channels[c].topic for c in channel_ids})
        try:
            with open(self.path, "rb") as f:
                for schema, channel, message in self._reader(f).iter_messages(
                    topics=topics, log_time_order=log_time_order
                ):
                    if channel.id in channel_ids:
                        yield schema, channel, message
        except (McapError, EOFError, OSError) as exc:
            raise RecordingError(f"{self.path}: {exc}") from None

    def _publication_channels(self, topic: str | None) -> set[int]:
        return {
            cid
            for cid, ch in self._channels.items()
            if self._kind(cid) == mcap_file.KIND_PUBLICATION
            and (topic is None or intersects(topic, ch.topic))
        }

    def topics(self) -> list[str]:
        """The published keys in the file."""
        return sorted({self._channels[c].topic for c in self._publication_channels(None)})

    def messages(self, topic: str | None = None) -> Iterator[RecordedMessage]:
        """Publications in log-time order; ``topic`` may be a Zenoh key expression (``ltodo/sim/*``)."""
        for schema, channel, message in self._iter(self._publication_channels(topic)):
            yield RecordedMessage(
                topic=channel.topic,
                log_time_ns=message.log_time,
                publish_time_ns=message.publish_time,
                message=_decode(schema.name, message.data, f"{self.path}: {channel.topic}"),
            )

    def exchanges(self, key: str | None = None) -> list[RecordedExchange]:
        """Tapped queries in reply order; ``key`` may be a Zenoh key expression."""
        wanted: dict[int, str] = {}
        for cid, ch in self._channels.items():
            kind = self._kind(cid)
            if kind not in (mcap_file.KIND_REQUEST, mcap_file.KIND_REPLY, mcap_file.KIND_EXCHANGE):
                continue
            base = ch.topic.rsplit("/", 1)[0]
            if key is None or intersects(key, base):
                wanted[cid] = kind
        parts: dict[tuple[str, str, str, int], dict[str, Any]] = {}
        for schema, channel, message in self._iter(set(wanted), log_time_order=False):
            base = channel.topic.rsplit("/", 1)[0]
            ident = (
                base,
                channel.metadata.get("service", ""),
                channel.metadata.get("instance", ""),
                message.sequence,
            )
            parts.setdefault(ident, {})[wanted[channel.id]] = (schema.name, message.data)
        out = []
        for (base, _service, _instance, _seq), found in parts.items():
            where = f"{self.path}: {base}"
            if mcap_file.KIND_EXCHANGE not in found:
                raise RecordingError(f"{where}: a request or reply without its exchange record")
            index = _decode(found[mcap_file.KIND_EXCHANGE][0], found[mcap_file.KIND_EXCHANGE][1], where)
            assert isinstance(index, recorder_pb2.QueryExchange)
            req_data = found[mcap_file.KIND_REQUEST][1] if mcap_file.KIND_REQUEST in found else index.request
            request = _decode(index.request_type, req_data, f"{where} request")
            reply = None
            if not index.error:
                rep_data = found[mcap_file.KIND_REPLY][1] if mcap_file.KIND_REPLY in found else index.reply
                reply = _decode(index.reply_type, rep_data, f"{where} reply")
            out.append(
                RecordedExchange(
                    key=index.key,
                    request=request,
                    reply=reply,
                    error=index.error,
                    received_ns=index.received_ns,
                    replied_ns=index.replied_ns,
                    service=index.service,
                    instance=index.instance,
                )
            )
        out.sort(key=lambda x: (x.replied_ns, x.received_ns))
        return out

    def summary(self) -> dict:
        """Per-topic counts and first/last log times (publications, exchanges by key and the
        Foxglove views), dropped counts and metadata, from the file's index and one pass."""
        topics: dict[str, dict[str, Any]] = {}
        counts = self._stats.channel_message_counts if self._stats is not None else {}
        firsts: dict[int, int] = {}
        lasts: dict[int, int] = {}
        try:
            with open(self.path, "rb") as f:
                for _schema, channel, message in self._reader(f).iter_messages(log_time_order=False):
                    t = message.log_time
                    firsts[channel.id] = min(firsts.get(channel.id, t), t)
                    lasts[channel.id] = max(lasts.get(channel.id, t), t)
        except (McapError, EOFError, OSError) as exc:
            raise RecordingError(f"{self.path}: {exc}") from None
        for cid, ch in self._channels.items():
            kind = self._kind(cid)
            if kind in (mcap_file.KIND_REQUEST, mcap_file.KIND_REPLY):
                continue  # counted once, as the exchange
            name = ch.topic.rsplit("/", 1)[0] if kind == mcap_file.KIND_EXCHANGE else ch.topic
            entry = topics.setdefault(
                name,
                {"kind": kind, "schema": "", "count": 0, "first_ns": None, "last_ns": None},
            )
            if kind == mcap_file.KIND_EXCHANGE:
                entry["schema"] = "query"
            else:
                entry["schema"] = self._schemas[ch.schema_id].name
            entry["count"] += counts.get(cid, 0)
            if cid in firsts:
                entry["first_ns"] = min(filter(None, [entry["first_ns"], firsts[cid]]))
                entry["last_ns"] = max(filter(None, [entry["last_ns"], lasts[cid]]))
        rec = self.metadata.get("ltodo.recording", {})
        dropped = {k.removeprefix("dropped:"): int(v) for k, v in rec.items() if k.startswith("dropped:")}
        stats = self._stats
        return {
            "path": str(self.path),
            "messages": stats.message_count
            if stats is not None
            else sum(e["count"] for e in topics.values()),
            "start_ns": stats.message_start_time if stats is not None else None,
            "end_ns": stats.message_end_time if stats is not None else None,
            "topics": dict(sorted(topics.items())),
            "dropped": int(rec.get("dropped", 0)),
            "dropped_by_key": dropped,
            "metadata": self.metadata,
        }


def open_recording(path: str | Path) -> Recording:
    """Open a recording, or raise :class:`RecordingError` (a ValueError) naming what is wrong:
    missing, not an MCAP file, truncated (never closed), unreadable."""
    path = Path(path)
    if not path.is_file():
        raise RecordingError(f"{path}: no such file")
    with open(path, "rb") as f:
        head = f.read(len(MAGIC))
    if head != MAGIC:
        raise RecordingError(f"{path}: not an MCAP file")
    return Recording(path)
