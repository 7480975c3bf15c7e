"""Deterministic sample instances of every message, the shared test vectors of Python and Rust.

Each message type gets one instance with every field set to a non-default value derived from the
field number (the first member of each oneof), so a decoder that drops or misreads a field shows up
as a byte difference. ``python -m ltodo_msgs.vectors DIR`` writes ``DIR/<full name>.bin``.
"""

from __future__ import annotations

import sys
from pathlib import Path

from google.protobuf.descriptor import FieldDescriptor
from google.protobuf.message import Message

from ltodo_msgs import MESSAGES

_MAX_DEPTH = 4


def _scalar(field: FieldDescriptor, salt: int):
    n = field.number + salt
    t = field.type
    if t in (FieldDescriptor.TYPE_DOUBLE, FieldDescriptor.TYPE_FLOAT):
        return n + 0.25  # exactly representable in float32 too
    if t == FieldDescriptor.TYPE_BOOL:
        return True
    if t == FieldDescriptor.TYPE_STRING:
        return f"{field.name}-{n}"
    if t == FieldDescriptor.TYPE_BYTES:
        return bytes((n + i) % 256 for i in range(5))
    if t == FieldDescriptor.TYPE_ENUM:
        return field.enum_type.values[-1].number
    if t in (
        FieldDescriptor.TYPE_INT32,
        FieldDescriptor.TYPE_SINT32,
        FieldDescriptor.TYPE_SFIXED32,
    ):
        return -n
    if t in (
        FieldDescriptor.TYPE_INT64,
        FieldDescriptor.TYPE_SINT64,
        FieldDescriptor.TYPE_SFIXED64,
    ):
        return -(n << 33)
    if t in (FieldDescriptor.TYPE_UINT64, FieldDescriptor.TYPE_FIXED64):
        return n << 33
    return n  # uint32, fixed32


def fill(msg: Message, depth: int = 0, salt: int = 0) -> Message:
    """Set every field of ``msg`` (recursively, first oneof member) and return it."""
    seen_oneofs: set[str] = set()
    for field in msg.DESCRIPTOR.fields:
        oneof = field.containing_oneof
        if oneof is not None:
            if oneof.name in seen_oneofs:
                continue
            seen_oneofs.add(oneof.name)
        repeated = field.is_repeated
        if field.type == FieldDescriptor.TYPE_MESSAGE:
            if depth >= _MAX_DEPTH:
                continue
            if repeated:
                for i in range(2):
                    fill(getattr(msg, field.name).add(), depth + 1, salt + i)
            else:
                fill(getattr(msg, field.name), depth + 1, salt)
                if not getattr(msg, field.name).ListFields():
                    getattr(msg, field.name).SetInParent()
        elif repeated:
            getattr(msg, field.name).extend([_scalar(field, salt), _scalar(field, salt + 1)])
        else:
            setattr(msg, field.name, _scalar(field, salt))
    return msg


def sample(full_name: str) -> Message:
    """The canonical sample instance of ``full_name``."""
    return fill(MESSAGES[full_name]())


def write_vectors(out_dir: Path) -> list[Path]:
    """Write one ``<full name>.bin`` per message type into ``out_dir``."""
    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    for name in sorted(MESSAGES):
        path = out_dir / f"{name}.bin"
        path.write_bytes(sample(name).SerializeToString())
        written.append(path)
    return written


if __name__ == "__main__":
    target = Path(sys.argv[1]) if len(sys.argv) > 1 else Path("tests/vectors")
    paths = write_vectors(target)
    print(f"wrote {len(paths)} vectors to {target}")
