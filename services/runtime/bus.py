"""The message bus seen by services: typed publish/subscribe/query over Zenoh, or in memory.

Services never touch zenoh directly. They get a :class:`Bus` whose methods take and return protobuf
messages, so the same service logic runs on :class:`ZenohBus` (a real session) and on
:class:`FakeBus` (synchronous, in-process) in unit tests. Every payload is encoded to bytes on both
buses, so codecs are exercised either way.

Handlers run on worker threads owned by the bus, one per declaration, never on Zenoh's network
threads (blocking those stalls the whole session). One thread per declaration keeps a slow query
handler from delaying samples that it may itself be waiting for.

Query taps: queries travel point to point, so no subscriber (a recorder) sees a camera frame, a
trace or an ack. A queryable declared with a :class:`Tap` reports each answered query (request,
reply or error text, receive and reply times) to it after the reply left; the tap publishes one
``QueryExchange`` per query on ``ltodo/tap/<service>/<instance>``. On Zenoh it does so from a
thread of its own, fed through a bounded queue that drops (and counts) when full, and only while
some subscriber listens, so the answering path never waits for it; a recorder finds what it lost
from gaps in the exchanges' sequence numbers.

Why the tap publisher blocks (its own thread only) at background priority instead of dropping:
measured on loopback, a burst of ten 5 MB publications (a capture or trace exchange is 2.5 to 8 MB)
with congestion control ``DROP`` at data priority delivered 4 of 10; ``BLOCK`` delivered all 10,
and at ``BACKGROUND`` priority the session's replies and samples (data priority) are sent first.
"""

from __future__ import annotations

import itertools
import logging
import queue
import threading
import time
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from google.protobuf.message import DecodeError, Message

from services.runtime.keyexpr import intersects
from services.runtime.streams import STREAM_KEY, StreamBatcher

log = logging.getLogger(__name__)

QueryHandler = Callable[[Message], Message]
Callback = Callable[[Message, str], None]
#: ``callback(payload, key, received_ns)`` of :meth:`Bus.subscribe_raw`.
RawCallback = Callable[[bytes, str, int], None]

TAP_KEY = "ltodo/tap/{service}/{instance}"
"""Registry key template of the query taps (see :class:`Tap`)."""


class BusError(RuntimeError):
    """A query got no usable reply (timeout, error reply, undecodable reply)."""


class NoReply(BusError):
    """Nobody answered a query (no queryable, or none within the timeout); an error reply is an
    answer and raises plain :class:`BusError`."""


class MalformedMessage(ValueError):
    """A payload did not decode as the expected message type."""


def decode(msg_type: type[Message], payload: bytes) -> Message:
    """Parse ``payload`` as ``msg_type`` or raise :class:`MalformedMessage` with the type's name."""
    msg = msg_type()
    try:
        msg.ParseFromString(payload)
    except DecodeError as exc:
        raise MalformedMessage(f"payload is not a valid {msg.DESCRIPTOR.full_name}: {exc}") from None
    return msg


def encoding_of(msg_type: type[Message]) -> str:
    """Zenoh encoding string naming the schema, e.g. ``application/protobuf;ltodo_msgs.Image``."""
    return f"application/protobuf;{msg_type.DESCRIPTOR.full_name}"


class Publisher(ABC):
    """A declared publisher of one message type on one key."""

    @abstractmethod
    def put(self, msg: Message) -> None:
        """Publish one message."""


class Tap:
    """Reports every query a process answered, as ``QueryExchange`` messages on its tap key.

    ``put`` sends one encoded exchange (the bus supplies it: a background-priority Zenoh
    publisher, or the fake bus's delivery). ``listening`` says whether anybody subscribes; while
    nobody does, the exchange is not even built (a capture reply is megabytes). ``threaded`` taps
    hand exchanges to their own thread through a queue of ``capacity`` entries and drop (and count)
    what does not fit,
    so :meth:`record` never blocks the queryable's worker; unthreaded taps publish at once (the
    synchronous fake bus, whose tests read the exchange right after the query).

    Every recorded exchange takes the next sequence number (the header's ``seq``) before it may be
    dropped, so a subscriber counts every loss from the gaps."""

    def __init__(
        self,
        service: str,
        instance: str,
        put: Callable[[bytes], None],
        listening: Callable[[], bool] = lambda: True,
        threaded: bool = False,
        capacity: int = 64,
    ) -> None:
        self.service, self.instance = service, instance
        self.key = TAP_KEY.format(service=service, instance=instance)
        self._put, self._listening = put, listening
        self._seq = itertools.count()
        self.published = 0
        self.dropped = 0
        self._queue: queue.Queue[tuple | None] | None = None
        self._thread: threading.Thread | None = None
        if threaded:
            self._queue = queue.Queue(maxsize=capacity)
            self._thread = threading.Thread(target=self._loop, name=f"tap:{service}", daemon=True)
            self._thread.start()

    def record(
        self,
        key: str,
        request_type: str,
        request: bytes,
        reply_type: str,
        reply: bytes,
        error: str,
        received_ns: int,
        replied_ns: int,
    ) -> None:
        """Report one answered query (``reply`` empty and ``error`` set for an error reply)."""
        seq = next(self._seq)
        if not self._listening():
            return
        item = (seq, key, request_type, request, reply_type, reply, error, received_ns, replied_ns)
        if self._queue is None:
            self._publish(item)
            return
        try:
            self._queue.put_nowait(item)
        except queue.Full:
            self.dropped += 1

    def _publish(self, item: tuple) -> None:
        from ltodo_msgs import common_pb2, recorder_pb2

        seq, key, request_type, request, reply_type, reply, error, received_ns, replied_ns = item
        msg = recorder_pb2.QueryExchange(
            header=common_pb2.Header(stamp_ns=replied_ns, seq=seq),
            key=key,
            request_type=request_type,
            request=request,
            reply_type=reply_type,
            reply=reply,
            error=error,
            received_ns=received_ns,
            replied_ns=replied_ns,
            service=self.service,
            instance=self.instance,
        )
        try:
            self._put(msg.SerializeToString())
            self.published += 1
        except Exception:  # a closing session: the exchange is lost, the service goes on
            self.dropped += 1
            log.debug("tap publication failed", exc_info=True)

    def _loop(self) -> None:
        assert self._queue is not None
        while (item := self._queue.get()) is not None:
            self._publish(item)

    def close(self, timeout: float = 2.0) -> None:
        """Publish what is queued (for at most ``timeout`` seconds), then stop. Idempotent."""
        if self._thread is None or self._queue is None:
            return
        thread, self._thread = self._thread, None
        deadline = time.monotonic() + timeout
        while True:
            try:
                self._queue.put(None, timeout=0.05)
                break
            except queue.Full:
                if time.monotonic() > deadline:
                    break
        thread.join(max(0.0, deadline - time.monotonic()))


class Bus(ABC):
    """Typed bus operations. Declarations live until :meth:`close`."""

    @abstractmethod
    def publisher(self, key: str, msg_type: type[Message], batch: StreamBatcher | None = None) -> Publisher:
        """Declare a publisher; with ``batch``, every message put also goes to that batcher (a key
        the registry marks batched, :mod:`services.runtime.streams`)."""

    @abstractmethod
    def subscribe(self, key: str, msg_type: type[Message], callback: Callback) -> None:
        """Call ``callback(msg, key)`` on the bus worker for every sample on ``key``.

        Undecodable samples are logged and dropped."""

    @abstractmethod
    def subscribe_raw(self, key: str, callback: RawCallback) -> None:
        """Call ``callback(payload, key, received_ns)`` with every sample's bytes, undecoded, on the
        thread that received it.

        For consumers that keep bytes as they are (the recorder): a 250 Hz stream costs no decode,
        no worker hand-off and no re-encoding. The callback runs on Zenoh's network thread, so it
        must only queue the bytes and return; it never blocks."""

    @abstractmethod
    def queryable(
        self,
        key: str,
        req_type: type[Message],
        reply_type: type[Message],
        handler: QueryHandler,
        tap: Tap | None = None,
        tap_key: str | None = None,
    ) -> None:
        """Answer queries on ``key`` with ``handler(request)``.

        An undecodable request gets an error reply naming the expected type; the handler is not
        called. An exception in the handler becomes an error reply too. With a ``tap``, every
        answered query (error replies included) is reported to it after the reply left, under
        ``tap_key`` (default ``key``; a replica's own key reports as the key it replicates)."""

    @abstractmethod
    def tap(self, service: str, instance: str) -> Tap:
        """A tap publishing on ``ltodo/tap/<service>/<instance>``, closed with the bus."""

    @abstractmethod
    def stream_batcher(self, service: str, instance: str) -> StreamBatcher:
        """A batcher publishing on ``ltodo/stream/<service>/<instance>``, flushed and closed with
        the bus."""

    @abstractmethod
    def query(
        self,
        key: str,
        request: Message | None,
        reply_type: type[Message],
        timeout: float = 5.0,
        all_replies: bool = False,
    ) -> list[Message]:
        """Send a query; return decoded replies (one, unless ``all_replies``: those that came
        within ``timeout``).

        Raises :class:`NoReply` when no reply arrives in ``timeout`` seconds (nobody matched, or
        nobody answered in time) and :class:`BusError` when a reply is an error."""

    @abstractmethod
    def liveliness_token(self, key: str) -> None:
        """Declare a liveliness token held until :meth:`close`."""

    @abstractmethod
    def alive(self, key: str, timeout: float = 2.0) -> list[str]:
        """Keys of the liveliness tokens currently matching ``key``."""

    @abstractmethod
    def quiesce(self, drop_pending: bool = True, timeout: float = 5.0) -> None:
        """Stop delivering: undeclare subscribers and queryables, then let the handlers finish.

        A stopping service must not go on running a backlog of stale samples (a simulator that
        fell behind a setpoint stream would replay seconds of motion after SIGTERM), so jobs not
        yet started are dropped unless ``drop_pending`` is false (a recorder writes its backlog).
        Waits at most ``timeout`` seconds in all for handlers already running. Idempotent."""

    @abstractmethod
    def close(self) -> None:
        """Undeclare everything and release the connection. Idempotent."""


class _Worker:
    """One thread that runs handlers in arrival order, so network threads never block."""

    def __init__(self, name: str) -> None:
        self.name = name
        self._queue: queue.Queue[Callable[[], None] | None] = queue.Queue()
        self._stopping = False
        self._thread = threading.Thread(target=self._loop, name=name, daemon=True)
        self._thread.start()

    def submit(self, job: Callable[[], None]) -> None:
        if not self._stopping:
            self._queue.put(job)

    def _loop(self) -> None:
        while (job := self._queue.get()) is not None:
            try:
                job()
            except Exception:  # a handler bug must not kill the worker
                log.exception("bus handler failed")

    def request_stop(self, drop_pending: bool) -> int:
        """Refuse new jobs, optionally discard the queued ones, and end the loop after them.

        Returns how many queued jobs were discarded."""
        self._stopping = True
        dropped = 0
        if drop_pending:
            while True:
                try:
                    job = self._queue.get_nowait()
                except queue.Empty:
                    break
                dropped += job is not None
        self._queue.put(None)
        return dropped

    def join(self, timeout: float) -> bool:
        """Wait for the loop to end; True if it did."""
        self._thread.join(max(0.0, timeout))
        return not self._thread.is_alive()


USER_ENV, PASSWORD_ENV = "LTODO_ZENOH_USER", "LTODO_ZENOH_PASSWORD"

#: The error reply Zenoh itself delivers when a query's timeout expires while a queryable that
#: matched has not answered (a replica on a host that was cut off, or one stuck past the timeout).
#: It is no answer, so :meth:`ZenohBus.query` raises :class:`NoReply` for it, as for no queryable
#: at all, and a balanced querier tries another replica. Our own error replies never read so:
#: they are ``"<ExceptionType>: <message>"`` or a decoding error naming the type.
ZENOH_TIMEOUT = b"Timeout"


def zenoh_config(mode: str, connect: list[str], listen: list[str], env: dict[str, str] | None = None) -> Any:
    """A zenoh Config for our deployments: explicit endpoints, multicast scouting off; with
    ``LTODO_ZENOH_USER`` and ``LTODO_ZENOH_PASSWORD`` set, the session authenticates with them
    (a router started with ``--users`` admits nobody else, and its access control decides what
    each user may do: :mod:`services.access`)."""
    import json
    import os

    import zenoh

    env = os.environ if env is None else env
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode))
    conf.insert_json5("connect/endpoints", json.dumps(connect))
    conf.insert_json5("listen/endpoints", json.dumps(listen))
    conf.insert_json5("scouting/multicast/enabled", "false")
    user, password = env.get(USER_ENV, ""), env.get(PASSWORD_ENV, "")
    if bool(user) != bool(password):
        raise ValueError(f"set both {USER_ENV} and {PASSWORD_ENV}, or neither")
    if user:
        conf.insert_json5("transport/auth/usrpwd/user", json.dumps(user))
        conf.insert_json5("transport/auth/usrpwd/password", json.dumps(password))
    return conf


class ZenohBus(Bus):
    """The bus over a real Zenoh session."""

    def __init__(self, session: Any) -> None:
        import zenoh

        self._zenoh = zenoh
        self.session = session
        self._declared: list[Any] = []
        self._handlers: list[Any] = []  # subscribers and queryables, undeclared first on quiesce
        self._workers: list[_Worker] = []
        self._taps: list[Tap] = []
        self._batchers: list[StreamBatcher] = []
        self._quiesced = False
        self._closed = False
        self._lock = threading.Lock()

    @classmethod
    def open(
        cls, mode: str, connect: list[str], listen: list[str], env: dict[str, str] | None = None
    ) -> ZenohBus:
        """Open a session (client of a router by default); ``env``: where the credentials come
        from (default the process environment, see :func:`zenoh_config`)."""
        import zenoh

        return cls(zenoh.open(zenoh_config(mode, connect, listen, env)))

    def publisher(self, key: str, msg_type: type[Message], batch: StreamBatcher | None = None) -> Publisher:
        pub = self.session.declare_publisher(key, encoding=encoding_of(msg_type))
        self._declared.append(pub)

        class _Pub(Publisher):
            def put(self, msg: Message) -> None:
                data = msg.SerializeToString()
                pub.put(data)
                if batch is not None:
                    batch.offer(key, data)

        return _Pub()

    def _new_worker(self, key: str) -> _Worker:
        worker = _Worker(f"bus:{key}")
        self._workers.append(worker)
        return worker

    def subscribe(self, key: str, msg_type: type[Message], callback: Callback) -> None:
        worker = self._new_worker(key)

        def on_sample(sample: Any) -> None:
            payload = sample.payload.to_bytes()
            sample_key = str(sample.key_expr)

            def job() -> None:
                try:
                    msg = decode(msg_type, payload)
                except MalformedMessage as exc:
                    log.warning("dropped sample on %s: %s", sample_key, exc)
                    return
                callback(msg, sample_key)

            worker.submit(job)

        self._handlers.append(self.session.declare_subscriber(key, on_sample))

    def subscribe_raw(self, key: str, callback: RawCallback) -> None:
        def on_sample(sample: Any) -> None:
            try:
                callback(sample.payload.to_bytes(), str(sample.key_expr), time.time_ns())
            except Exception:  # a handler bug must not reach Zenoh's thread
                log.exception("raw subscriber of %s failed", key)

        self._handlers.append(self.session.declare_subscriber(key, on_sample))

    def queryable(
        self,
        key: str,
        req_type: type[Message],
        reply_type: type[Message],
        handler: QueryHandler,
        tap: Tap | None = None,
        tap_key: str | None = None,
    ) -> None:
        encoding = encoding_of(reply_type)
        worker = self._new_worker(key)
        req_name, reply_name = req_type.DESCRIPTOR.full_name, reply_type.DESCRIPTOR.full_name
        tapped = tap_key or key

        def on_query(query: Any) -> None:
            received_ns = time.time_ns()

            def job() -> None:
                payload, data, error = b"", b"", ""
                try:
                    payload = query.payload.to_bytes() if query.payload is not None else b""
                    try:
                        request = decode(req_type, payload)
                    except MalformedMessage as exc:
                        error = str(exc)
                        query.reply_err(error)
                        return
                    try:
                        reply = handler(request)
                    except Exception as exc:
                        log.exception("handler of %s failed", key)
                        error = f"{type(exc).__name__}: {exc}"
                        query.reply_err(error)
                        return
                    data = reply.SerializeToString()
                    query.reply(query.key_expr, data, encoding=encoding)
                finally:
                    query.drop()  # finalise now: Python finalisers are not prompt
                    if tap is not None:  # after the reply left: the querier never waits for it
                        tap.record(
                            tapped, req_name, payload, reply_name, data, error, received_ns, time.time_ns()
                        )

            worker.submit(job)

        self._handlers.append(self.session.declare_queryable(key, on_query))

    def query(
        self,
        key: str,
        request: Message | None,
        reply_type: type[Message],
        timeout: float = 5.0,
        all_replies: bool = False,
    ) -> list[Message]:
        zenoh = self._zenoh
        kwargs: dict[str, Any] = {"timeout": timeout}
        if request is not None:
            kwargs["payload"] = request.SerializeToString()
            kwargs["encoding"] = encoding_of(type(request))
        if all_replies:
            kwargs["target"] = zenoh.QueryTarget.ALL
            kwargs["consolidation"] = zenoh.ConsolidationMode.NONE
        replies = []
        for reply in self.session.get(key, **kwargs):
            if reply.ok is None:
                text = reply.err.payload.to_bytes()
                if text == ZENOH_TIMEOUT:  # nobody answered in time: no reply, not a refusal
                    break
                raise BusError(f"error reply on {key}: {text.decode(errors='replace')}")
            try:
                replies.append(decode(reply_type, reply.ok.payload.to_bytes()))
            except MalformedMessage as exc:
                raise BusError(f"reply on {key}: {exc}") from None
            if not all_replies:
                break
        if not replies:
            raise NoReply(f"no reply on {key} within {timeout} s")
        return replies

    def _background_publisher(self, key: str, msg_type: type[Message]) -> tuple[Any, Callable[[], bool]]:
        """A publisher for recorders (taps, stream batches) and the test of whether anybody
        subscribes: background priority, behind replies and samples on the link; congestion
        control BLOCK, which blocks only the tap's or batcher's own thread."""
        zenoh = self._zenoh
        pub = self.session.declare_publisher(
            key,
            encoding=encoding_of(msg_type),
            congestion_control=zenoh.CongestionControl.BLOCK,
            priority=zenoh.Priority.BACKGROUND,
        )
        self._declared.append(pub)

        def listening() -> bool:
            try:
                return bool(pub.matching_status.matching)
            except Exception:  # session closing: nobody to tell
                return False

        return pub, listening

    def tap(self, service: str, instance: str) -> Tap:
        from ltodo_msgs import recorder_pb2

        key = TAP_KEY.format(service=service, instance=instance)
        pub, listening = self._background_publisher(key, recorder_pb2.QueryExchange)
        tap = Tap(service, instance, pub.put, listening, threaded=True)
        self._taps.append(tap)
        return tap

    def stream_batcher(self, service: str, instance: str) -> StreamBatcher:
        from ltodo_msgs import recorder_pb2

        key = STREAM_KEY.format(service=service, instance=instance)
        pub, listening = self._background_publisher(key, recorder_pb2.MessageBatch)
        batcher = StreamBatcher(service, instance, pub.put, listening, threaded=True)
        self._batchers.append(batcher)
        return batcher

    def liveliness_token(self, key: str) -> None:
        self._declared.append(self.session.liveliness().declare_token(key))

    def alive(self, key: str, timeout: float = 2.0) -> list[str]:
        return sorted(
            str(r.ok.key_expr)
            for r in self.session.liveliness().get(key, timeout=timeout)
            if r.ok is not None
        )

    @staticmethod
    def _undeclare(decls: list[Any]) -> None:
        for decl in reversed(decls):
            try:
                decl.undeclare()
            except Exception:  # already gone with a dead session: nothing left to release
                log.debug("undeclare failed", exc_info=True)
        decls.clear()

    def quiesce(self, drop_pending: bool = True, timeout: float = 5.0) -> None:
        with self._lock:
            if self._quiesced:
                return
            self._quiesced = True
        self._undeclare(self._handlers)
        for worker in self._workers:
            if dropped := worker.request_stop(drop_pending):
                log.info("shutting down: dropped %d pending samples or queries on %s", dropped, worker.name)
        deadline = time.monotonic() + timeout
        for worker in self._workers:
            if not worker.join(deadline - time.monotonic()):
                log.warning("shutting down: the handler on %s is still running", worker.name)
        for tap in self._taps:  # the handlers are done: what they tapped goes out, briefly
            tap.close(timeout=max(0.1, min(2.0, deadline - time.monotonic())))
        for batcher in self._batchers:  # and what they published in batches
            batcher.close(timeout=max(0.1, min(2.0, deadline - time.monotonic())))

    def close(self) -> None:
        self.quiesce()
        with self._lock:
            if self._closed:
                return
            self._closed = True
        self._undeclare(self._declared)
        self.session.close()


@dataclass
class FakeBus(Bus):
    """In-memory bus for unit tests: synchronous delivery, real encoding, key-expression matching.

    Several services may share one FakeBus to test their interplay without a network."""

    subscribers: list[tuple[str, type[Message], Callback]] = field(default_factory=list)
    raw_subscribers: list[tuple[str, RawCallback]] = field(default_factory=list)
    queryables: list[tuple[str, type[Message], QueryHandler]] = field(default_factory=list)
    tokens: list[str] = field(default_factory=list)
    published: list[tuple[str, bytes]] = field(default_factory=list)
    closed: bool = False

    def _check_open(self) -> None:
        if self.closed:
            raise BusError("bus is closed")

    def publisher(self, key: str, msg_type: type[Message], batch: StreamBatcher | None = None) -> Publisher:
        bus = self

        class _Pub(Publisher):
            def put(self, msg: Message) -> None:
                if not isinstance(msg, msg_type):
                    raise TypeError(f"{key} carries {msg_type.__name__}, not {type(msg).__name__}")
                data = msg.SerializeToString()
                bus.deliver(key, data)
                if batch is not None:
                    batch.offer(key, data)

        return _Pub()

    def deliver(self, key: str, payload: bytes) -> None:
        """Route raw bytes to matching subscribers (tests use this to inject malformed data)."""
        self._check_open()
        self.published.append((key, payload))
        for pattern, msg_type, callback in list(self.subscribers):
            if intersects(pattern, key):
                try:
                    msg = decode(msg_type, payload)
                except MalformedMessage as exc:
                    log.warning("dropped sample on %s: %s", key, exc)
                    continue
                callback(msg, key)
        for pattern, raw_callback in list(self.raw_subscribers):
            if intersects(pattern, key):
                raw_callback(payload, key, time.time_ns())

    def subscribe(self, key: str, msg_type: type[Message], callback: Callback) -> None:
        self._check_open()
        self.subscribers.append((key, msg_type, callback))

    def subscribe_raw(self, key: str, callback: RawCallback) -> None:
        self._check_open()
        self.raw_subscribers.append((key, callback))

    def queryable(
        self,
        key: str,
        req_type: type[Message],
        reply_type: type[Message],
        handler: QueryHandler,
        tap: Tap | None = None,
        tap_key: str | None = None,
    ) -> None:
        self._check_open()
        req_name, reply_name = req_type.DESCRIPTOR.full_name, reply_type.DESCRIPTOR.full_name
        tapped = tap_key or key

        def answer(payload: bytes) -> bytes:
            request = decode(req_type, payload)
            reply = handler(request)
            if not isinstance(reply, reply_type):
                raise TypeError(f"{key} replies {reply_type.__name__}, not {type(reply).__name__}")
            return reply.SerializeToString()

        def raw(payload: bytes) -> bytes:
            received_ns = time.time_ns()
            try:
                data = answer(payload)
            except Exception as exc:
                if tap is not None:
                    error = str(exc) if isinstance(exc, MalformedMessage) else f"{type(exc).__name__}: {exc}"
                    tap.record(tapped, req_name, payload, reply_name, b"", error, received_ns, time.time_ns())
                raise
            if tap is not None:
                tap.record(tapped, req_name, payload, reply_name, data, "", received_ns, time.time_ns())
            return data

        self.queryables.append((key, req_type, raw))  # type: ignore[arg-type]

    def query_raw(self, key: str, payload: bytes) -> list[bytes]:
        """Query with raw bytes; errors become :class:`BusError` like an error reply would."""
        self._check_open()
        out = []
        for pattern, _req, raw in list(self.queryables):
            if intersects(pattern, key):
                try:
                    out.append(raw(payload))  # type: ignore[arg-type]
                except Exception as exc:
                    raise BusError(f"error reply on {key}: {exc}") from None
        return out

    def query(
        self,
        key: str,
        request: Message | None,
        reply_type: type[Message],
        timeout: float = 5.0,
        all_replies: bool = False,
    ) -> list[Message]:
        payload = request.SerializeToString() if request is not None else b""
        replies = [decode(reply_type, b) for b in self.query_raw(key, payload)]
        if not replies:
            raise NoReply(f"no reply on {key}")
        return replies if all_replies else replies[:1]

    def tap(self, service: str, instance: str) -> Tap:
        key = TAP_KEY.format(service=service, instance=instance)
        return Tap(service, instance, lambda data: self.deliver(key, data))

    def stream_batcher(self, service: str, instance: str) -> StreamBatcher:
        """Unthreaded: each offered message goes out at once, in a batch of its own, while a
        subscriber (typed or raw) matches the stream key."""
        key = STREAM_KEY.format(service=service, instance=instance)

        def listening() -> bool:
            return any(intersects(p, key) for p, _t, _c in self.subscribers) or any(
                intersects(p, key) for p, _c in self.raw_subscribers
            )

        put = lambda data: self.deliver(key, data)  # noqa: E731
        return StreamBatcher(service, instance, put, listening, threaded=False)

    def liveliness_token(self, key: str) -> None:
        self._check_open()
        self.tokens.append(key)

    def alive(self, key: str, timeout: float = 2.0) -> list[str]:
        return sorted(t for t in self.tokens if intersects(key, t))

    def quiesce(self, drop_pending: bool = True, timeout: float = 5.0) -> None:
        self.subscribers.clear()
        self.queryables.clear()

    def close(self) -> None:
        self.closed = True
        self.subscribers.clear()
        self.queryables.clear()
        self.tokens.clear()
