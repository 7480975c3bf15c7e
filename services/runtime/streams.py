"""Batched copies of a process's control-rate publications, for recorders.

A key marked ``"batched": true`` in the registry carries one small message per control period
(the executor's setpoints, the simulator's clock and robot state: 250 Hz each). Over Zenoh every
message costs a send, a route and a receive however small it is (measured on this project's
2-core machine: about 55, 110 and 60 microseconds of CPU), so a recorder subscribing to three
such streams costs the stack a fifth of its episode. The producer therefore also hands each such
publication to its :class:`StreamBatcher`, which, while anybody subscribes to
``ltodo/stream/<service>/<instance>``, collects them and publishes one ``MessageBatch`` every
``period`` seconds (or sooner when ``max_messages`` or ``max_bytes`` are reached): tens of
messages a second instead of hundreds, with every payload and its publication time kept. The
individual publications on the keys themselves go on as before; their consumers (the simulator
takes setpoints, the executor the clock) see no difference.

The batcher never blocks the publisher: ``offer`` appends under a lock, a thread of its own sends,
and what exceeds ``capacity`` waiting messages is dropped and counted (the next batch says how
many). Batches are numbered (the header's ``seq``), so a recorder counts lost batches from the
gaps. While nobody subscribes, ``offer`` keeps nothing (the thread asks every period).
"""

from __future__ import annotations

import itertools
import logging
import threading
import time
from collections.abc import Callable

log = logging.getLogger(__name__)

STREAM_KEY = "ltodo/stream/{service}/{instance}"
#: seconds between batches: a recorder's file lags the bus by at most this
PERIOD = 0.05
MAX_MESSAGES = 512
MAX_BYTES = 256 * 1024
#: messages waiting at most; beyond, new ones are dropped and counted
CAPACITY = 16384


class StreamBatcher:
    """Collects one process's batched publications and publishes them as ``MessageBatch``es.

    ``put`` sends one encoded batch (the bus supplies it: a background-priority Zenoh publisher,
    or the fake bus's delivery); ``listening`` says whether anybody subscribes. ``threaded=False``
    (the synchronous fake bus) sends each offered message at once, in a batch of its own, so tests
    read it right after the publication; :meth:`flush` sends what is waiting."""

    def __init__(
        self,
        service: str,
        instance: str,
        put: Callable[[bytes], None],
        listening: Callable[[], bool] = lambda: True,
        threaded: bool = True,
        period: float = PERIOD,
        max_messages: int = MAX_MESSAGES,
        max_bytes: int = MAX_BYTES,
        capacity: int = CAPACITY,
    ) -> None:
        if period <= 0 or max_messages < 1 or max_bytes < 1 or capacity < max_messages:
            raise ValueError("period, max_messages and max_bytes must be positive, capacity >= max_messages")
        self.service, self.instance = service, instance
        self.key = STREAM_KEY.format(service=service, instance=instance)
        self._put, self._listening = put, listening
        self.period, self.max_messages, self.max_bytes = period, max_messages, max_bytes
        self.capacity = capacity
        self._seq = itertools.count()
        self._lock = threading.Lock()
        self._pending: list[tuple[str, bytes, int]] = []
        self._pending_bytes = 0
        self._dropped_since = 0  # not batched since the last batch went out
        self.published = 0  # batches sent
        self.batched = 0  # messages sent in them
        self.dropped = 0  # messages not batched (queue full) or lost with a failed batch
        self._threaded = threaded
        # Asked once per period by the thread, not per message: a subscriber that appears starts
        # receiving within a period.
        self.active = False
        self._wake = threading.Event()
        self._stopping = False
        self._thread: threading.Thread | None = None
        if threaded:
            self.active = self._ask_listening()
            self._thread = threading.Thread(target=self._loop, name=f"stream:{service}", daemon=True)
            self._thread.start()

    def _ask_listening(self) -> bool:
        try:
            return bool(self._listening())
        except Exception:  # session closing: nobody to tell
            return False

    def offer(self, key: str, payload: bytes, published_ns: int | None = None) -> None:
        """Keep one publication of ``key`` for the next batch (nothing while nobody listens)."""
        if not self._threaded:
            if self._ask_listening():
                self._send([(key, payload, published_ns or time.time_ns())], 0)
            return
        if not self.active:
            return
        with self._lock:
            if len(self._pending) >= self.capacity:
                self._dropped_since += 1
                self.dropped += 1
                return
            self._pending.append((key, payload, published_ns or time.time_ns()))
            self._pending_bytes += len(payload)
            full = len(self._pending) >= self.max_messages or self._pending_bytes >= self.max_bytes
        if full:
            self._wake.set()

    def _take(self) -> tuple[list[tuple[str, bytes, int]], int]:
        with self._lock:
            items, self._pending, self._pending_bytes = self._pending, [], 0
            dropped, self._dropped_since = self._dropped_since, 0
        return items, dropped

    def flush(self) -> None:
        """Send what is waiting now (in batches of at most ``max_messages``)."""
        items, dropped = self._take()
        for start in range(0, len(items), self.max_messages):
            self._send(items[start : start + self.max_messages], dropped if start == 0 else 0)
        if not items and dropped:
            self._send([], dropped)

    def _send(self, items: list[tuple[str, bytes, int]], dropped: int) -> None:
        from ltodo_msgs import common_pb2, recorder_pb2

        batch = recorder_pb2.MessageBatch(
            header=common_pb2.Header(stamp_ns=time.time_ns(), seq=next(self._seq)),
            service=self.service,
            instance=self.instance,
            dropped=dropped,
        )
        for key, payload, published_ns in items:
            batch.messages.add(key=key, payload=payload, published_ns=published_ns)
        try:
            self._put(batch.SerializeToString())
            self.published += 1
            self.batched += len(items)
        except Exception:  # a closing session: the batch is lost, the service goes on
            self.dropped += len(items)
            log.debug("stream batch publication failed", exc_info=True)

    def _loop(self) -> None:
        while not self._stopping:
            self._wake.wait(self.period)
            self._wake.clear()
            self.flush()
            self.active = self._ask_listening()

    def close(self, timeout: float = 2.0) -> None:
        """Send what is waiting, then stop. Idempotent."""
        thread, self._thread = self._thread, None
        if thread is None:
            return
        self._stopping = True
        self._wake.set()
        thread.join(timeout)
        self.flush()
        self.active = False
