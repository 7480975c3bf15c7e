"""Replicas of a scalable service share its queries: each query goes to exactly one replica.

A Zenoh query reaches every matching queryable (the default target), so two perception replicas
both traced every image and the first answer won: measured, each replica spent the CPU of all the
requests and throughput fell. Zenoh's own means do not spread load (``BEST_MATCHING`` sends to one
complete queryable, always the same at equal distance). So a registry entry marked
``"scalable": true`` is also served by each replica on ``<key>/<instance>`` (its instance name,
from its liveliness token ``ltodo/alive/<service>/<instance>``), and a querier sends each query to
one replica of its choosing with :class:`BalancedQuerier`:

- the replica with the fewest of this querier's queries in flight, round robin among equals, so
  concurrent queries spread and a slow replica gets fewer;
- the replicas are the live liveliness tokens, asked again every ``refresh`` seconds and at once
  after a failure; a replica whose token is gone is skipped;
- when the chosen replica gives no answer (it died, its token vanished while it held the query,
  or it did not answer within the timeout: stuck, or on a host that was cut off from the mesh),
  the query goes to another live replica, so a request is answered once, by one replica, and the
  silent one is left out for ``refresh`` seconds (unless no other is left); an error *reply* is
  an answer and is not retried (the replica did the work and refused). A replica that is only
  slower than the timeout may still finish its copy: answered once, worked twice;
- when no untried replica is known, but replicas were seen before, the querier looks again for
  up to ``patience`` seconds (default: the query's timeout) before it gives up: tokens can vanish
  for a moment while replicas are fine (a mesh of routers stalls for seconds when the link to a
  cut-off host times out; tests/test_mesh.py lost requests to that before);
- with no replica ever known (a process that publishes no token, an old deployment) the query
  goes to ``<key>`` itself, as before.

The choice lives in the querying process; nothing is shared between queriers, which is enough for
the few clients of this system (the policy, the tools).
"""

from __future__ import annotations

import itertools
import threading
import time
from collections.abc import Callable

from google.protobuf.message import Message

#: seconds between asks for the live replicas
REFRESH = 1.0


def replica_key(key: str, instance: str) -> str:
    """The key one replica of a scalable queryable also answers on."""
    return f"{key}/{instance}"


class BalancedQuerier:
    """Sends each query on a scalable key to one live replica (see the module's docstring).

    ``query(key, request, reply_type, timeout)`` is the bus's; ``alive()`` returns the liveliness
    keys of the live replicas (``ltodo/alive/<service>/<instance>``); ``no_answer`` is the
    exception type the bus raises when nobody answered (an error reply raises another)."""

    def __init__(
        self,
        key: str,
        query: Callable[..., list[Message]],
        alive: Callable[[], list[str]],
        no_answer: type[Exception],
        refresh: float = REFRESH,
        clock: Callable[[], float] = time.monotonic,
        patience: float | None = None,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        self.key = key
        self._query, self._alive, self._no_answer = query, alive, no_answer
        self.refresh, self.clock, self.patience, self._sleep = refresh, clock, patience, sleep
        self._seen = False  # replicas were known once: their tokens missing is a moment, not a fact
        self._lock = threading.Lock()
        self._instances: list[str] = []
        self._asked = -float("inf")
        self._in_flight: dict[str, int] = {}
        self._silent_until: dict[str, float] = {}  # replicas that did not answer, left out till then
        self._turn = itertools.count()
        #: queries each replica answered (this querier's), for tests and status
        self.answered: dict[str, int] = {}
        self.retried = 0

    def instances(self, fresh: bool = False) -> list[str]:
        """Instance names of the live replicas (asked again after ``refresh`` s, or now)."""
        now = self.clock()
        with self._lock:
            stale = fresh or now - self._asked >= self.refresh
        if stale:
            names = sorted({k.rsplit("/", 1)[-1] for k in self._alive()})
            with self._lock:
                self._instances, self._asked = names, now
                self._seen = self._seen or bool(names)
        with self._lock:
            return list(self._instances)

    def _choose(self, exclude: set[str], fresh: bool) -> str | None:
        candidates = [i for i in self.instances(fresh) if i not in exclude]
        if not candidates:
            return None
        now = self.clock()
        with self._lock:
            answering = [i for i in candidates if self._silent_until.get(i, -float("inf")) <= now]
            candidates = answering or candidates
            least = min(self._in_flight.get(i, 0) for i in candidates)
            tied = [i for i in candidates if self._in_flight.get(i, 0) == least]
            chosen = tied[next(self._turn) % len(tied)]
            self._in_flight[chosen] = self._in_flight.get(chosen, 0) + 1
            return chosen

    def query(self, request: Message | None, reply_type: type[Message], timeout: float = 5.0) -> Message:
        """The one reply of one replica; raises the bus's errors as a plain query would."""
        tried: set[str] = set()
        fresh = False
        patience = timeout if self.patience is None else self.patience
        looking_since: float | None = None
        while True:
            instance = self._choose(tried, fresh)
            if instance is None:
                if tried or self._seen:
                    # no untried replica known now: look again for a while before giving up
                    now = self.clock()
                    looking_since = now if looking_since is None else looking_since
                    if now - looking_since < patience:
                        self._sleep(0.25)
                        fresh = True
                        continue
                if tried:  # every live replica was tried and none answered
                    raise self._no_answer(
                        f"no replica of {self.key} answered (tried {', '.join(sorted(tried))})"
                    )
                if self._seen:
                    raise self._no_answer(f"no replica of {self.key} live for {patience:.1f} s")
                return self._query(self.key, request, reply_type, timeout=timeout)[0]
            looking_since = None
            try:
                (reply,) = self._query(replica_key(self.key, instance), request, reply_type, timeout=timeout)
            except self._no_answer:
                tried.add(instance)
                self.retried += 1
                with self._lock:
                    self._silent_until[instance] = self.clock() + self.refresh
                fresh = True  # a replica that died has lost its token by now, or will
                continue
            finally:
                with self._lock:
                    self._in_flight[instance] -= 1
            with self._lock:
                self.answered[instance] = self.answered.get(instance, 0) + 1
            return reply


def balanced(bus, key: str, producer: str) -> BalancedQuerier:
    """A :class:`BalancedQuerier` over ``bus`` for the scalable ``key`` served by ``producer``
    (its replicas: the tokens ``ltodo/alive/<producer>/*``). Built from ``bus.query`` and
    ``bus.alive``, so a wrapper of the bus (a test's perturbed perception) sees every query."""
    from services.runtime.bus import NoReply

    return BalancedQuerier(
        key, bus.query, lambda: bus.alive(f"ltodo/alive/{producer}/*", timeout=1.0), NoReply
    )
