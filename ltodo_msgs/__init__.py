"""Python bindings of the LTODO message schemas in ``proto/ltodo_msgs``.

The ``*_pb2`` modules in this package are generated from ``proto/`` (the one schema source) and are
never edited or committed. They are (re)generated automatically when this package is imported and the
schemas changed since the last generation, and explicitly by ``python -m ltodo_msgs``; container builds
run the latter so images never generate at run time.

Use :data:`MESSAGES` to find a message class by its full protobuf name (``"ltodo_msgs.JointMove"``).
"""

from __future__ import annotations

from ltodo_msgs._generate import PACKAGE_DIR, PROTO_DIR, ensure_generated, proto_files

ensure_generated()

from ltodo_msgs import (  # noqa: E402  (must follow generation)
    camera_pb2,
    common_pb2,
    health_pb2,
    motion_pb2,
    policy_pb2,
    recorder_pb2,
    sim_pb2,
    topology_pb2,
    trace_pb2,
)

_MODULES = (
    common_pb2,
    camera_pb2,
    trace_pb2,
    topology_pb2,
    motion_pb2,
    health_pb2,
    sim_pb2,
    policy_pb2,
    recorder_pb2,
)


def _collect() -> dict[str, type]:
    found: dict[str, type] = {}
    for module in _MODULES:
        for name in module.DESCRIPTOR.message_types_by_name:
            cls = getattr(module, name)
            found[cls.DESCRIPTOR.full_name] = cls
    return found


MESSAGES: dict[str, type] = _collect()
"""Every top-level message class, keyed by full protobuf name."""


def message_class(full_name: str) -> type:
    """Return the class of ``full_name`` or raise ``KeyError`` naming the known types."""
    try:
        return MESSAGES[full_name]
    except KeyError:
        raise KeyError(f"unknown message type {full_name!r}; known: {sorted(MESSAGES)}") from None


__all__ = [
    "MESSAGES",
    "PACKAGE_DIR",
    "PROTO_DIR",
    "message_class",
    "proto_files",
    *[m.__name__.rsplit(".", 1)[1] for m in _MODULES],
]
