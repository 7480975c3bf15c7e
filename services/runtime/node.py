"""What every service process shares: config, registry check, session, liveliness, health, shutdown.

A service is a :class:`Service` subclass: a name, a config dataclass, the keys it declares and a
:meth:`Service.run` that wires handlers through a :class:`ServiceContext`. :func:`main` is the
process entry point; :func:`start` builds the same context on any bus, which is how unit tests
drive a service on :class:`~services.runtime.bus.FakeBus`.
"""

from __future__ import annotations

import logging
import os
import signal
import socket
import sys
import threading
import time
from abc import ABC, abstractmethod
from collections.abc import Sequence
from typing import ClassVar

from google.protobuf.message import Message

from ltodo_msgs import common_pb2, health_pb2, message_class
from services.runtime.balance import replica_key
from services.runtime.bus import TAP_KEY, Bus, Publisher, QueryHandler, RawCallback, Tap, ZenohBus
from services.runtime.config import ConfigError, RuntimeConfig, load_config
from services.runtime.logs import setup_logging
from services.runtime.registry import Declaration, Registry, RegistryError
from services.runtime.streams import STREAM_KEY, StreamBatcher

VERSION = "0.1.0"
STATUS_KEY = "ltodo/status/{service}/{instance}"
ALIVE_KEY = "ltodo/alive/{service}/{instance}"

EXIT_CONFIG = 2
EXIT_REGISTRY = 3

log = logging.getLogger(__name__)

BASE_DECLARATIONS = [
    Declaration(ALIVE_KEY, "liveliness"),
    Declaration(
        STATUS_KEY,
        "queryable",
        request="ltodo_msgs.StatusRequest",
        reply="ltodo_msgs.ServiceStatus",
    ),
    Declaration(TAP_KEY, "publisher", message="ltodo_msgs.QueryExchange"),
    Declaration(STREAM_KEY, "publisher", message="ltodo_msgs.MessageBatch"),
]


def default_instance(service: str) -> str:
    """``<service>-<host>-<pid>``: unique across containers too, where every pid is 1."""
    return f"{service}-{socket.gethostname()}-{os.getpid()}"


class ServiceContext:
    """The handle a service uses: typed bus access limited to its declared keys, and its health."""

    def __init__(
        self, service: Service, cfg: RuntimeConfig, bus: Bus, registry: Registry, instance: str
    ) -> None:
        self.service = service
        self.cfg = cfg
        self.bus = bus
        self.registry = registry
        self.instance = instance
        self.started = time.monotonic()
        self.state = health_pb2.SERVICE_STATE_STARTING
        self.details: dict[str, str] = {}
        self._declared: dict[str, list[Declaration]] = {}
        for d in [*BASE_DECLARATIONS, *service.declarations]:
            self._declared.setdefault(d.key, []).append(d)
        #: Where this service's queryables report what they answered (None: tapping is off).
        self.tap: Tap | None = None
        if cfg.tap and service.tap_queries:
            self.tap = bus.tap(service.name, instance)
        #: Batched copies of its publications on keys the registry marks batched (None: off, with
        #: the taps; made when the service first declares such a publisher).
        self.streams: StreamBatcher | None = None

    def _declaration(self, key: str, kinds: set[str]) -> Declaration:
        for decl in self._declared.get(key, []):
            if decl.kind in kinds:
                return decl
        raise RegistryError(f"{self.service.name} did not declare {key!r} as {'/'.join(sorted(kinds))}")

    def publisher(self, key: str) -> Publisher:
        """A publisher on a declared key, typed by the registry."""
        self._declaration(key, {"publisher"})
        entry = self.registry.entry(key)
        batch = None
        if entry.batched and self.cfg.tap and self.service.tap_queries:
            if self.streams is None:
                self.streams = self.bus.stream_batcher(self.service.name, self.instance)
            batch = self.streams
        return self.bus.publisher(key, message_class(entry.message), batch=batch)

    def subscribe(self, key: str, callback, concrete_key: str | None = None) -> None:
        """Subscribe to a declared key, typed by the registry (``concrete_key``: the expression
        actually subscribed, e.g. ``ltodo/tap/*/*`` for the template ``ltodo/tap/{service}/{instance}``)."""
        self._declaration(key, {"subscriber"})
        self.bus.subscribe(concrete_key or key, message_class(self.registry.entry(key).message), callback)

    def subscribe_raw(self, key: str, callback: RawCallback, concrete_key: str | None = None) -> None:
        """Subscribe to a declared key and get its samples' bytes, undecoded, on the receiving
        thread (:meth:`Bus.subscribe_raw`: the callback must only queue them)."""
        self._declaration(key, {"subscriber"})
        self.bus.subscribe_raw(concrete_key or key, callback)

    def queryable(
        self, key: str, handler: QueryHandler, concrete_key: str | None = None, tap: bool = True
    ) -> None:
        """Serve a declared queryable key; its answers are tapped unless tapping is off (the
        service's config, or ``tap=False``: health queries, which are no part of an episode). A key
        the registry marks scalable is also served on ``<key>/<instance>``, where balanced
        queriers send their queries (:mod:`services.runtime.balance`)."""
        self._declaration(key, {"queryable"})
        entry = self.registry.entry(key)
        concrete = concrete_key or key
        keys = [concrete, replica_key(concrete, self.instance)] if entry.scalable else [concrete]
        for k in keys:
            self.bus.queryable(
                k,
                message_class(entry.request),
                message_class(entry.reply),
                handler,
                tap=self.tap if tap else None,
                tap_key=concrete,
            )

    def query(self, key: str, request: Message, timeout: float = 5.0) -> Message:
        """Query a declared key and return the first reply."""
        self._declaration(key, {"querier"})
        entry = self.registry.entry(key)
        return self.bus.query(key, request, message_class(entry.reply), timeout=timeout)[0]

    def _details(self) -> dict[str, str]:
        if self.tap is None:
            return self.details
        # what the tap sent and lost: the losses after a recorder's last exchange show only here
        return {
            **self.details,
            "tap_published": str(self.tap.published),
            "tap_dropped": str(self.tap.dropped),
        }

    def status(self, _request: Message | None = None) -> health_pb2.ServiceStatus:
        """This process's health, as answered on its status key."""
        return health_pb2.ServiceStatus(
            service=self.service.name,
            instance=self.instance,
            state=self.state,
            version=VERSION,
            uptime=time.monotonic() - self.started,
            pid=os.getpid(),
            capabilities=list(self.service.capabilities),
            details=[common_pb2.KeyValue(key=k, value=v) for k, v in sorted(self._details().items())],
            registry_digest=self.registry.digest,
        )


class Service(ABC):
    """Base of every Python service. Subclasses set the class attributes and implement ``run``."""

    name: ClassVar[str]
    config_class: ClassVar[type[RuntimeConfig]] = RuntimeConfig
    declarations: ClassVar[list[Declaration]] = []
    capabilities: ClassVar[list[str]] = []
    #: At shutdown, run the samples and queries already queued (a recorder writes its backlog)
    #: instead of dropping them (everything else: a stale backlog must not act after SIGTERM).
    drain_on_stop: ClassVar[bool] = False
    #: Publish what its queryables answer on ``ltodo/tap/<service>/<instance>`` (when the config's
    #: ``tap`` is on). Off for the recorder: its own traffic is no part of what it records.
    tap_queries: ClassVar[bool] = True

    @abstractmethod
    def run(self, ctx: ServiceContext) -> None:
        """Declare handlers on ``ctx``. Must return promptly; work happens in the handlers."""

    def stop(self) -> None:  # noqa: B027  (optional hook)
        """Release resources the service owns itself; called once, after the bus stopped
        delivering (:meth:`Bus.quiesce`: no handler runs any more) and before it closes."""


def start(service: Service, cfg: RuntimeConfig, bus: Bus, registry: Registry) -> ServiceContext:
    """Check the registry, declare liveliness and status, run the service; return its context.

    Raises :class:`RegistryError` before declaring anything when the service disagrees with the
    registry."""
    registry.check(service.name, [*BASE_DECLARATIONS, *service.declarations])
    instance = cfg.instance or default_instance(service.name)
    ctx = ServiceContext(service, cfg, bus, registry, instance)
    fill = {"service": service.name, "instance": instance}
    ctx.queryable(STATUS_KEY, ctx.status, concrete_key=STATUS_KEY.format(**fill), tap=False)
    service.run(ctx)
    ctx.state = health_pb2.SERVICE_STATE_READY
    bus.liveliness_token(ALIVE_KEY.format(**fill))
    return ctx


def main(service_class: type[Service], argv: Sequence[str] | None = None) -> int:
    """Process entry point: returns the exit code (0 after a clean SIGINT/SIGTERM shutdown)."""
    argv = sys.argv[1:] if argv is None else argv
    try:
        cfg = load_config(service_class.config_class, argv, prog=f"ltodo-{service_class.name}")
    except ConfigError as exc:
        print(f"ltodo-{service_class.name}: {exc}", file=sys.stderr)
        return EXIT_CONFIG
    instance = cfg.instance or default_instance(service_class.name)
    cfg.instance = instance
    setup_logging(service_class.name, instance, cfg.log_level, cfg.log_format)
    log.info("resolved config", extra={"config": cfg.as_dict()})
    try:
        registry = Registry.load(cfg.registry or None)
        registry.check(service_class.name, [*BASE_DECLARATIONS, *service_class.declarations])
    except RegistryError as exc:
        log.error("refusing to start: %s", exc)
        return EXIT_REGISTRY

    stop = threading.Event()

    def on_signal(signum: int, _frame) -> None:
        log.info("received %s, shutting down", signal.Signals(signum).name)
        stop.set()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)

    service = service_class()
    bus = ZenohBus.open(cfg.mode, cfg.connect, cfg.listen)
    try:
        ctx = start(service, cfg, bus, registry)
        log.info("ready", extra={"capabilities": service.capabilities})
        while not stop.wait(0.5):
            pass
        ctx.state = health_pb2.SERVICE_STATE_STOPPING
        bus.quiesce(drop_pending=not service.drain_on_stop)
        service.stop()
    finally:
        bus.close()
    log.info("stopped")
    return 0
