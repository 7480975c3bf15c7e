"""Helpers for replies that carry an ``Error`` field (every ``*Reply`` message has one)."""

from __future__ import annotations

from google.protobuf.message import Message

from ltodo_msgs import common_pb2


def error_reply(reply_type: type[Message], code: int, message: str) -> Message:
    """A reply of ``reply_type`` whose ``error`` says what went wrong and nothing else."""
    return reply_type(error=common_pb2.Error(code=code, message=message))


def unsupported(reply_type: type[Message], what: str, issue: str) -> Message:
    """The honest answer of a service whose capability has not been built yet."""
    return error_reply(
        reply_type,
        common_pb2.ERROR_CODE_UNSUPPORTED,
        f"{what} is not available in this build yet ({issue})",
    )
