"""The recorder's writer: a bounded queue, one writer thread, one MCAP file per episode.

Bus handlers only :meth:`RecordingWriter.offer_encoded` (a publication's bytes),
:meth:`~RecordingWriter.offer_batch` (a ``MessageBatch`` of control-rate publications, written as
the messages in it, each on its own key at its publication time) and
:meth:`~RecordingWriter.offer_exchange`, which never block: when the queue is full (``max_items``
messages or ``max_bytes`` of payload) the message is dropped and counted by key. Batches lost on
the way show as gaps in their numbers and count one each under their stream key, with the
messages their producer could not batch. Exchanges the recorder never received (dropped by a
tap's queue or by Zenoh's congestion control) show as gaps in each process's exchange numbers and
are counted under that process's tap key. The counts go into ``RecordingStatus``, the final log
line and each file's ``ltodo.recording`` metadata at close.

Files: recording starts in a file of its own (``ltodo-<time>-<instance>.mcap``, what happens
between episodes); the first ``EpisodeStatus`` of a new episode on ``ltodo/policy/status`` (the
policy publishes one as the episode starts, with task, scenario and seed) closes it and opens
``ltodo-<time>-ep<id>-<instance>.mcap``, which holds everything until the next episode starts or
recording stops. The last scenario load and ground-truth answer before an episode are copied into
its file (with their original times), so each episode file says what scene it ran on.
"""

from __future__ import annotations

import collections
import logging
import threading
import time
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path

from google.protobuf.message import DecodeError, Message

from ltodo_msgs import MESSAGES, camera_pb2, common_pb2, policy_pb2, recorder_pb2, trace_pb2
from services.recorder import mcap_file
from services.recorder.mcap_file import McapFile

log = logging.getLogger(__name__)

POLICY_STATUS_KEY = "ltodo/policy/status"
SCENARIO_KEY = "ltodo/sim/scenario"
GROUND_TRUTH_KEY = "ltodo/sim/ground_truth"
CARRIED_KEYS = (SCENARIO_KEY, GROUND_TRUTH_KEY)
IMAGE_SUFFIX = "/image"
ANNOTATIONS_SUFFIX = "/annotations"
#: Capture images remembered to pair trace annotations with the frame they were traced on.
RECENT_IMAGES = 8


@dataclass(slots=True)
class _Item:
    kind: str  # "pub": an encoded publication; "batch": an encoded MessageBatch; "tap": a QueryExchange
    key: str
    data: bytes | recorder_pb2.QueryExchange
    log_time: int
    size: int


class _BoundedQueue:
    """A FIFO bounded in entries and in payload bytes whose ``offer`` never waits.

    ``queue.Queue`` bounds entries only, and one camera frame is megabytes: a queue of small
    setpoints and one of frames need the same protection. The consumer takes everything queued at
    once (:meth:`take_all`) and is woken only when the queue turns non-empty, so a 250 Hz stream
    does not cost a thread switch per message."""

    def __init__(self, max_items: int, max_bytes: int) -> None:
        self.max_items, self.max_bytes = max_items, max_bytes
        self._items: collections.deque[_Item | None] = collections.deque()
        self._bytes = 0
        self._cond = threading.Condition()

    def offer(self, item: _Item | None, force: bool = False) -> bool:
        """Append unless full (``force``: always; tiny control messages and the end marker)."""
        with self._cond:
            size = item.size if item is not None else 0
            if not force and (len(self._items) >= self.max_items or self._bytes + size > self.max_bytes):
                return False
            self._items.append(item)
            self._bytes += size
            if len(self._items) == 1:
                self._cond.notify()
            return True

    def take_all(self, timeout: float | None = None) -> list[_Item | None]:
        """Everything queued, in order, waiting until there is something (or ``timeout`` s have
        passed: then an empty list)."""
        with self._cond:
            if not self._items:
                self._cond.wait_for(lambda: bool(self._items), timeout)
            items = list(self._items)
            self._items.clear()
            self._bytes = 0
            return items

    def __len__(self) -> int:
        return len(self._items)


#: seconds an episode's file stays open after the policy's final status, for the replies still on
#: their way; the answer to the episode query closes it at once
EPISODE_LINGER_S = 3.0
EPISODE_QUERY_KEY = "ltodo/policy/episode"


def _stamp_of(msg_type: type[Message], data: bytes, default: int) -> int:
    """The header stamp of an encoded message whose type has a header, else ``default``.

    Only such types are decoded (``RobotState``: a few microseconds); the rest keep their bytes."""
    if "header" not in msg_type.DESCRIPTOR.fields_by_name:
        return default
    try:
        stamp = msg_type.FromString(data).header.stamp_ns  # type: ignore[attr-defined]
    except DecodeError:
        return default
    return stamp or default


class RecordingWriter:
    """Writes offered publications and exchanges to per-episode MCAP files on its own thread."""

    def __init__(
        self,
        out_dir: Path,
        instance: str,
        compression: str = "zstd",
        foxglove: bool = True,
        max_items: int = 1024,
        max_bytes: int = 256 * 1024 * 1024,
        clock: Callable[[], int] = time.time_ns,
        types: Mapping[str, type[Message]] | None = None,
        skip: Iterable[str] = (),
    ) -> None:
        if compression not in mcap_file.COMPRESSIONS:
            raise ValueError(
                f"compression must be one of {', '.join(mcap_file.COMPRESSIONS)}, got {compression!r}"
            )
        self.out_dir, self.instance = Path(out_dir), instance
        self.compression, self.foxglove, self.clock = compression, foxglove, clock
        self._queue = _BoundedQueue(max_items, max_bytes)
        #: the message type of each published key (the registry's); offered messages add theirs
        self.types: dict[str, type[Message]] = dict(types or {})
        #: keys whose messages in batches are left out (the recorder's ``skip`` setting)
        self.skip = frozenset(skip)
        self._lock = threading.Lock()
        self.dropped: collections.Counter[str] = collections.Counter()  # since start
        self._file_dropped: collections.Counter[str] = collections.Counter()  # in the open file
        self._last_seq: dict[tuple[str, str], int] = {}
        self.code = mcap_file.git_commit()
        self.models = mcap_file.model_hashes()
        self.episode_id = 0
        self._ended: set[int] = set()  # episodes whose final status closed their file
        self._between = False  # the open file is one after an episode's end
        self._ending_at: float | None = None  # when the ended episode's file closes (monotonic s)
        self.linger = EPISODE_LINGER_S
        self.files: list[Path] = []  # closed files, in order
        self.messages_total = 0
        self._carried: dict[str, recorder_pb2.QueryExchange] = {}
        self._last_status: policy_pb2.EpisodeStatus | None = None
        self._recent_images: collections.OrderedDict[bytes, int] = collections.OrderedDict()
        # called on the writer thread with the path of each closed episode file (the report)
        self.on_episode_closed: Callable[[Path], None] | None = None
        self._file = self._open({"episode_id": "0"})
        self._closed = False
        self._thread = threading.Thread(target=self._loop, name="recorder-writer", daemon=True)
        self._thread.start()

    # -- producer side (bus worker threads): never blocks ----------------------------------------

    @property
    def path(self) -> Path:
        """The file being written."""
        return self._file.path

    @property
    def dropped_total(self) -> int:
        return sum(self.dropped.values())

    def _drop(self, key: str, n: int = 1) -> None:
        with self._lock:
            self.dropped[key] += n
            self._file_dropped[key] += n

    def offer_publication(self, key: str, msg: Message, log_time: int | None = None) -> bool:
        """Queue one decoded publication (encoded again); False (and counted) when dropped."""
        self.types.setdefault(key, type(msg))
        return self.offer_encoded(key, msg.SerializeToString(), log_time)

    def offer_encoded(self, key: str, data: bytes, log_time: int | None = None) -> bool:
        """Queue one publication's bytes as they came off the bus (the recorder's raw
        subscriptions: nothing decoded on the way in); False (and counted) when dropped."""
        item = _Item("pub", key, data, log_time or self.clock(), len(data))
        # The episode boundaries are tiny and decide which file everything goes to: always kept.
        if self._queue.offer(item, force=key == POLICY_STATUS_KEY):
            return True
        self._drop(key)
        return False

    def offer_batch(self, stream_key: str, data: bytes, log_time: int | None = None) -> bool:
        """Queue one encoded ``MessageBatch`` from ``stream_key`` (``ltodo/stream/<service>/<instance>``);
        its messages go into the file on their own keys, at their publication times. False (and
        counted under ``stream_key``) when it had to be dropped."""
        item = _Item("batch", stream_key, data, log_time or self.clock(), len(data))
        if self._queue.offer(item):
            return True
        self._drop(stream_key)
        return False

    def offer_exchange(self, exchange: recorder_pb2.QueryExchange, log_time: int | None = None) -> bool:
        """Queue one tapped exchange; False (and counted) when it had to be dropped. Gaps in the
        answering process's exchange numbers count as dropped under its tap key."""
        source = (exchange.service, exchange.instance)
        seq = exchange.header.seq
        with self._lock:
            last = self._last_seq.get(source)
            self._last_seq[source] = seq
        if last is not None and seq > last + 1:
            self._drop(f"ltodo/tap/{exchange.service}/{exchange.instance}", seq - last - 1)
        item = _Item("tap", exchange.key, exchange, log_time or self.clock(), exchange.ByteSize())
        if self._queue.offer(item):
            return True
        self._drop(exchange.key)
        return False

    def status(self) -> recorder_pb2.RecordingStatus:
        """What is being recorded, for ``ltodo/recorder/status``."""
        with self._lock:
            by_key = sorted(self.dropped.items())
        return recorder_pb2.RecordingStatus(
            header=common_pb2.Header(stamp_ns=self.clock()),
            path=str(self._file.path),
            messages=self._file.messages,
            bytes=self._file.bytes,
            dropped=sum(n for _, n in by_key),
            dropped_by_key=[common_pb2.KeyValue(key=k, value=str(n)) for k, n in by_key],
            episode_id=self.episode_id,
            files=len(self.files),
        )

    def close(self, timeout: float = 60.0) -> list[Path]:
        """Write what is queued, close the file and stop; returns every file written. Idempotent."""
        if not self._closed:
            self._closed = True
            self._queue.offer(None, force=True)
            self._thread.join(timeout)
            if self._thread.is_alive():
                log.warning(
                    "recorder writer still busy after %.0f s; closing with %d queued",
                    timeout,
                    len(self._queue),
                )
            self._close_file()
        return list(self.files)

    # -- writer thread ---------------------------------------------------------------------------

    def _loop(self) -> None:
        while True:
            if self._ending_at is not None and time.monotonic() >= self._ending_at:
                self._end_episode()
            for item in self._queue.take_all(None if self._ending_at is None else 0.2):
                if item is None:
                    return
                try:
                    if item.kind == "pub":
                        self._write_publication(item)
                    elif item.kind == "batch":
                        self._write_batch(item)
                    else:
                        self._write_exchange(item)
                except Exception:  # one bad message must not end the recording
                    log.exception("could not write a message on %s", item.key)
                    self._drop(item.key)

    def _open(self, episode: dict[str, str]) -> McapFile:
        stamp = datetime.now(UTC).strftime("%Y%m%dT%H%M%SZ")
        ep = episode.get("episode_id", "0")
        name = f"ltodo-{stamp}-{self.instance}" if ep == "0" else f"ltodo-{stamp}-ep{ep}-{self.instance}"
        path = self.out_dir / f"{name}.mcap"
        n = 1
        while path.exists():
            n += 1
            path = self.out_dir / f"{name}-{n}.mcap"
        f = McapFile(path, self.compression)
        self._opened_ns = self.clock()
        f.metadata("ltodo.episode", episode)
        f.metadata("ltodo.code", {"commit": self.code})
        f.metadata("ltodo.models", self.models)
        return f

    def _close_file(self) -> None:
        f = self._file
        if f.closed:
            return
        with self._lock:
            dropped, self._file_dropped = dict(self._file_dropped), collections.Counter()
        f.metadata(
            "ltodo.recording",
            {
                "recorder": self.instance,
                "messages": str(f.messages),
                "bytes": str(f.bytes),
                "opened_ns": str(self._opened_ns),
                "closed_ns": str(self.clock()),
                "dropped": str(sum(dropped.values())),
                **{f"dropped:{k}": str(n) for k, n in sorted(dropped.items())},
            },
        )
        status = self._last_status
        if status is not None and status.episode_id == self.episode_id and self.episode_id:
            f.metadata(
                "ltodo.outcome",
                {
                    "outcome": policy_pb2.EpisodeOutcome.Name(status.outcome).removeprefix(
                        "EPISODE_OUTCOME_"
                    ),
                    "actions": str(status.actions),
                    "last_action": status.last_action,
                    "error": status.error.message,
                    **{kv.key: kv.value for kv in status.details},
                },
            )
        f.close()
        if self._between and not f.messages and not dropped:
            # nothing came between this episode's end and the next one (or the stop): no file
            f.path.unlink(missing_ok=True)
            return
        self.messages_total += f.messages
        self.files.append(f.path)
        if self.episode_id and self.on_episode_closed is not None:
            try:
                self.on_episode_closed(f.path)
            except Exception:  # a report must never cost the recording
                log.exception("after closing %s", f.path)
        log.info(
            "closed recording",
            extra={"path": str(f.path), "messages": f.messages, "dropped": sum(dropped.values())},
        )

    def _start_episode(self, status: policy_pb2.EpisodeStatus) -> None:
        details = {kv.key: kv.value for kv in status.details}
        scenario = self._carried.get(SCENARIO_KEY)
        if scenario is not None and not details.get("scenario"):
            from ltodo_msgs import sim_pb2

            try:
                request = sim_pb2.ScenarioRequest.FromString(scenario.request)
                details["scenario"], details["seed"] = request.name, str(request.seed)
            except DecodeError:
                pass
        self._ending_at = None
        self._close_file()
        self.episode_id = status.episode_id
        self._file = self._open({**details, "episode_id": str(status.episode_id)})
        self._between = False
        self._recent_images.clear()
        for key in CARRIED_KEYS:
            if key in self._carried:
                self._write_exchange_parts(self._carried[key])
        log.info("recording episode %d", status.episode_id, extra={"path": str(self._file.path)})

    def _write_publication(self, item: _Item) -> None:
        data: bytes = item.data  # type: ignore[assignment]
        msg_type = self.types.get(item.key)
        if msg_type is None:
            raise ValueError(f"no message type known for {item.key}")
        if item.key == POLICY_STATUS_KEY and msg_type is policy_pb2.EpisodeStatus:
            msg = policy_pb2.EpisodeStatus.FromString(data)
            running = msg.outcome == policy_pb2.EPISODE_OUTCOME_RUNNING
            # the policy's start marker (its request in the details) even when a restarted policy
            # counts from 1 again; a new id alone for a policy that publishes no marker
            marker = running and msg.actions == 0 and any(kv.key == "task" for kv in msg.details)
            fresh = msg.episode_id != self.episode_id and msg.episode_id not in self._ended
            if msg.episode_id and running and (marker or fresh):
                self._start_episode(msg)
            self._last_status = msg
        f = self._file
        channel = f.channel(item.key, msg_type, mcap_file.KIND_PUBLICATION)
        f.write(channel, data, item.log_time, _stamp_of(msg_type, data, item.log_time))
        is_status = item.key == POLICY_STATUS_KEY and msg_type is policy_pb2.EpisodeStatus
        if is_status and msg.episode_id and msg.episode_id == self.episode_id and not running:
            # the episode query's answer and the last replies still come: close soon after
            self._ending_at = time.monotonic() + self.linger

    def _end_episode(self) -> None:
        """The policy's final status closes the episode's file at once (its report follows), so a
        long-running deployment (compose) has the whole episode on disk when it ends, not when the
        next one starts; what comes after goes to a file between episodes."""
        self._ending_at = None
        self._ended.add(self.episode_id)
        self._close_file()
        self.episode_id = 0
        self._file = self._open({"episode_id": "0"})
        self._between = True

    def _write_batch(self, item: _Item) -> None:
        batch = recorder_pb2.MessageBatch.FromString(item.data)  # type: ignore[arg-type]
        source = ("stream", item.key)
        last = self._last_seq.get(source)
        self._last_seq[source] = batch.header.seq
        lost = batch.dropped + (
            batch.header.seq - last - 1 if last is not None and batch.header.seq > last + 1 else 0
        )
        if lost:  # messages the producer could not batch, and whole batches that never came
            self._drop(item.key, lost)
        f = self._file
        for m in batch.messages:
            if m.key in self.skip:
                continue
            msg_type = self.types.get(m.key)
            if msg_type is None:
                self._drop(m.key)
                continue
            log_time = m.published_ns or item.log_time
            channel = f.channel(m.key, msg_type, mcap_file.KIND_PUBLICATION)
            f.write(channel, m.payload, log_time, _stamp_of(msg_type, m.payload, log_time))

    def _write_exchange(self, item: _Item) -> None:
        exchange: recorder_pb2.QueryExchange = item.data  # type: ignore[assignment]
        self._write_exchange_parts(exchange)
        if exchange.key in CARRIED_KEYS and not exchange.error:
            self._carried[exchange.key] = exchange
        if exchange.key == EPISODE_QUERY_KEY and self._ending_at is not None:
            self._end_episode()  # the policy answered the episode's query: nothing more of it comes

    def _write_exchange_parts(self, ex: recorder_pb2.QueryExchange) -> None:
        f = self._file
        req_cls, reply_cls = MESSAGES.get(ex.request_type), MESSAGES.get(ex.reply_type)
        seq = ex.header.seq
        index = recorder_pb2.QueryExchange()
        index.CopyFrom(ex)
        if req_cls is not None:
            index.ClearField("request")
            ch = f.channel(f"{ex.key}/request", req_cls, mcap_file.KIND_REQUEST, ex.service, ex.instance)
            f.write(ch, ex.request, ex.received_ns, ex.received_ns, seq)
        if reply_cls is not None:
            index.ClearField("reply")
            if not ex.error:
                ch = f.channel(f"{ex.key}/reply", reply_cls, mcap_file.KIND_REPLY, ex.service, ex.instance)
                f.write(ch, ex.reply, ex.replied_ns, ex.replied_ns, seq)
        # Unknown types keep their payloads in the exchange record itself: nothing is lost.
        ch = f.channel(
            f"{ex.key}/exchange", recorder_pb2.QueryExchange, mcap_file.KIND_EXCHANGE, ex.service, ex.instance
        )
        f.write(ch, index.SerializeToString(), ex.replied_ns, ex.replied_ns, seq)
        if self.foxglove and not ex.error and reply_cls is not None:
            self._write_foxglove(ex, reply_cls)

    def _write_foxglove(self, ex: recorder_pb2.QueryExchange, reply_cls: type[Message]) -> None:
        from services.recorder import foxglove as fg

        f = self._file
        if reply_cls is camera_pb2.CaptureReply:
            reply = camera_pb2.CaptureReply.FromString(ex.reply)
            if reply.HasField("frame") and reply.frame.HasField("rgb"):
                self._write_image(f"{ex.key}{IMAGE_SUFFIX}", reply.frame.rgb, ex.replied_ns)
        elif reply_cls is trace_pb2.TraceReply:
            request = trace_pb2.TraceRequest.FromString(ex.request)
            reply = trace_pb2.TraceReply.FromString(ex.reply)
            stamp = self._recent_images.get(fg.image_digest(request.image))
            if stamp is None:  # traced on an image no capture produced: show that image too
                stamp = ex.received_ns
                self._write_image(f"{ex.key}{IMAGE_SUFFIX}", request.image, stamp)
            ann = fg.trace_annotations(reply, stamp)
            ch = f.channel(f"{ex.key}{ANNOTATIONS_SUFFIX}", type(ann), mcap_file.KIND_FOXGLOVE)
            f.write(ch, ann.SerializeToString(), ex.replied_ns, stamp)

    def _write_image(self, topic: str, image: camera_pb2.Image, stamp_ns: int) -> None:
        from services.recorder import foxglove as fg

        msg = fg.compressed_image(image, stamp_ns)
        if msg is None:
            return
        f = self._file
        ch = f.channel(topic, type(msg), mcap_file.KIND_FOXGLOVE)
        f.write(ch, msg.SerializeToString(), stamp_ns, stamp_ns)
        self._recent_images[fg.image_digest(image)] = stamp_ns
        while len(self._recent_images) > RECENT_IMAGES:
            self._recent_images.popitem(last=False)
