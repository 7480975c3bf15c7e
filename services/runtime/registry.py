"""The key registry (``proto/registry.json``): which key carries which message, produced by whom.

Services declare the keys they use in code (:class:`Declaration`); :meth:`Registry.check` compares
those declarations with the registry before a session is opened, and the service refuses to start
on any disagreement. The same file is embedded in, and checked by, the Rust executor.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path

from ltodo_msgs import MESSAGES

DEFAULT_REGISTRY = Path(__file__).resolve().parents[2] / "proto" / "registry.json"

PRODUCER_KINDS = {"publisher", "queryable", "liveliness"}
CONSUMER_KINDS = {
    "subscriber": "publisher",
    "querier": "queryable",
    "liveliness_watch": "liveliness",
}


class RegistryError(ValueError):
    """The registry file is malformed or a service's declarations disagree with it."""


@dataclass(frozen=True)
class Declaration:
    """One key a service uses. ``kind`` is a producer kind (publisher, queryable, liveliness) or a
    consumer kind (subscriber, querier, liveliness_watch)."""

    key: str
    kind: str
    message: str = ""
    request: str = ""
    reply: str = ""


@dataclass(frozen=True)
class Entry:
    """One registry line."""

    key: str
    kind: str
    producer: str
    message: str = ""
    request: str = ""
    reply: str = ""
    doc: str = ""
    #: a control-rate publication (one message per control period): its producer also publishes
    #: it in batches on ltodo/stream/{service}/{instance} (services.runtime.streams)
    batched: bool = False
    #: a queryable its service may run in replicas: each replica also answers on
    #: ``<key>/<instance>``, and queriers send each query to one of them (services.runtime.balance)
    scalable: bool = False

    def expand(self, service: str, instance: str) -> str:
        """The concrete key for one process (fills ``{service}`` and ``{instance}``)."""
        return self.key.replace("{service}", service).replace("{instance}", instance)


class Registry:
    """Parsed registry with lookups by key pattern."""

    def __init__(self, entries: list[Entry], digest: str, path: Path) -> None:
        self.entries = entries
        self.digest = digest
        self.path = path
        self._by_key = {e.key: e for e in entries}

    @classmethod
    def load(cls, path: str | Path | None = None) -> Registry:
        """Read and validate a registry file (default: the repository's ``proto/registry.json``)."""
        path = Path(path) if path else DEFAULT_REGISTRY
        try:
            raw = path.read_bytes()
        except OSError as exc:
            raise RegistryError(f"registry {path}: {exc.strerror}") from None
        try:
            data = json.loads(raw)
        except json.JSONDecodeError as exc:
            raise RegistryError(f"registry {path}: {exc}") from None
        entries = []
        for i, item in enumerate(data.get("entries", [])):
            try:
                entry = Entry(**item)
            except TypeError as exc:
                raise RegistryError(f"registry {path}: entry {i}: {exc}") from None
            if entry.kind not in PRODUCER_KINDS:
                raise RegistryError(f"registry {path}: {entry.key}: unknown kind {entry.kind!r}")
            for flag, kind in (("batched", "publisher"), ("scalable", "queryable")):
                value = getattr(entry, flag)
                if value is not False and (value is not True or entry.kind != kind):
                    raise RegistryError(f"registry {path}: {entry.key}: {flag} is for {kind}s, true or false")
            for type_name in (entry.message, entry.request, entry.reply):
                if type_name and type_name not in MESSAGES:
                    raise RegistryError(f"registry {path}: {entry.key}: unknown message type {type_name!r}")
            entries.append(entry)
        if not entries:
            raise RegistryError(f"registry {path}: no entries")
        keys = [e.key for e in entries]
        if len(set(keys)) != len(keys):
            raise RegistryError(f"registry {path}: duplicate keys")
        return cls(entries, hashlib.sha256(raw).hexdigest(), path)

    def entry(self, key: str) -> Entry:
        """The entry for a key pattern, or :class:`RegistryError`."""
        try:
            return self._by_key[key]
        except KeyError:
            raise RegistryError(f"key {key!r} is not in the registry {self.path}") from None

    def check(self, service: str, declarations: list[Declaration]) -> None:
        """Raise :class:`RegistryError` listing every way ``declarations`` disagree with the file."""
        problems = []
        for d in declarations:
            entry = self._by_key.get(d.key)
            if entry is None:
                problems.append(f"{d.key}: not in the registry")
                continue
            if d.kind in PRODUCER_KINDS:
                if d.kind != entry.kind:
                    problems.append(f"{d.key}: declared {d.kind}, registry says {entry.kind}")
                if entry.producer not in ("*", service):
                    problems.append(f"{d.key}: produced by {entry.producer!r}, not {service!r}")
            elif d.kind in CONSUMER_KINDS:
                if CONSUMER_KINDS[d.kind] != entry.kind:
                    problems.append(f"{d.key}: declared {d.kind}, registry says {entry.kind}")
            else:
                problems.append(f"{d.key}: unknown declaration kind {d.kind!r}")
            for attr in ("message", "request", "reply"):
                mine, theirs = getattr(d, attr), getattr(entry, attr)
                if mine and mine != theirs:
                    problems.append(f"{d.key}: {attr} {mine!r}, registry says {theirs!r}")
        if problems:
            raise RegistryError(
                f"service {service!r} disagrees with registry {self.path}: " + "; ".join(problems)
            )
