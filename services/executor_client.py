"""Client side of the executor protocol: submit a command, collect its setpoints and its result.

The executor answers a command on ``ltodo/executor/command`` at once (accepted or why not), then
streams ``JointSetpoint`` messages and finally one ``MotionResult``. This client subscribes before
sending, so no setpoint can be missed, and groups what arrives by ``command_id``.
"""

from __future__ import annotations

import itertools
import threading
import time
from dataclasses import dataclass, field

from ltodo_msgs import health_pb2, motion_pb2
from services.runtime.bus import Bus, BusError
from services.runtime.registry import Declaration

COMMAND_KEY = "ltodo/executor/command"
SETPOINT_KEY = "ltodo/executor/setpoint"
RESULT_KEY = "ltodo/executor/result"
#: every executor's health queryable and liveliness token (the registry's templates, filled)
STATUS_KEYS = "ltodo/status/executor/*"
ALIVE_KEYS = "ltodo/alive/executor/*"

DECLARATIONS = [
    Declaration(COMMAND_KEY, "querier", request="ltodo_msgs.MotionCommand", reply="ltodo_msgs.CommandAck"),
    Declaration(SETPOINT_KEY, "subscriber", message="ltodo_msgs.JointSetpoint"),
    Declaration(RESULT_KEY, "subscriber", message="ltodo_msgs.MotionResult"),
    Declaration(
        "ltodo/status/{service}/{instance}",
        "querier",
        request="ltodo_msgs.StatusRequest",
        reply="ltodo_msgs.ServiceStatus",
    ),
    Declaration("ltodo/alive/{service}/{instance}", "liveliness_watch"),
]


@dataclass
class Motion:
    """Everything the executor said about one command."""

    ack: motion_pb2.CommandAck
    setpoints: list[motion_pb2.JointSetpoint] = field(default_factory=list)
    result: motion_pb2.MotionResult | None = None


class ExecutorClient:
    """Send motion commands over a bus and wait for their outcome."""

    def __init__(self, bus: Bus) -> None:
        self.bus = bus
        self._ids = itertools.count(int(time.time() * 1000) << 16)
        self._lock = threading.Condition()
        self._setpoints: dict[int, list[motion_pb2.JointSetpoint]] = {}
        self._results: dict[int, motion_pb2.MotionResult] = {}
        bus.subscribe(SETPOINT_KEY, motion_pb2.JointSetpoint, self._on_setpoint)
        bus.subscribe(RESULT_KEY, motion_pb2.MotionResult, self._on_result)

    def _on_setpoint(self, msg: motion_pb2.JointSetpoint, _key: str) -> None:
        with self._lock:
            self._setpoints.setdefault(msg.command_id, []).append(msg)
            if msg.last:
                self._lock.notify_all()  # run() may be waiting for it after the result

    def _on_result(self, msg: motion_pb2.MotionResult, _key: str) -> None:
        with self._lock:
            self._results[msg.command_id] = msg
            self._lock.notify_all()

    def alive(self, timeout: float = 1.0) -> list[str]:
        """The live executors' liveliness tokens (``ltodo/alive/executor/<instance>``)."""
        return self.bus.alive(ALIVE_KEYS, timeout=timeout)

    def statuses(self, timeout: float = 1.0) -> list[health_pb2.ServiceStatus]:
        """Every executor's health, as ``ltodo status`` asks it; empty when none answers."""
        try:
            return self.bus.query(
                STATUS_KEYS, None, health_pb2.ServiceStatus, timeout=timeout, all_replies=True
            )
        except BusError:
            return []

    def next_id(self) -> int:
        """A fresh command id (millisecond clock in the high bits, so restarts do not reuse ids)."""
        return next(self._ids)

    def submit(self, command: motion_pb2.MotionCommand, timeout: float = 5.0) -> motion_pb2.CommandAck:
        """Send ``command`` (assigning an id if it has none) and return the executor's ack."""
        if not command.command_id:
            command.command_id = self.next_id()
        (ack,) = self.bus.query(COMMAND_KEY, command, motion_pb2.CommandAck, timeout=timeout)
        return ack

    def wait(self, command_id: int, timeout: float) -> Motion | None:
        """Wait for the result of an accepted command; None on timeout."""
        deadline = time.monotonic() + timeout
        with self._lock:
            while command_id not in self._results:
                left = deadline - time.monotonic()
                if left <= 0:
                    return None
                self._lock.wait(left)
            result = self._results.pop(command_id)
            setpoints = self._setpoints.pop(command_id, [])
        return Motion(ack=motion_pb2.CommandAck(), setpoints=setpoints, result=result)

    def run(self, command: motion_pb2.MotionCommand, timeout: float = 30.0) -> Motion:
        """Submit and, when accepted, wait for the result and every setpoint.

        Setpoints may trail the result on a real bus (by milliseconds on an idle machine, longer on a
        busy one); the wait continues until the ``last`` setpoint is in, or ``timeout`` seconds
        from the start have passed."""
        deadline = time.monotonic() + timeout
        ack = self.submit(command, timeout=timeout)
        if not ack.accepted:
            with self._lock:
                setpoints = self._setpoints.pop(ack.command_id, [])
            return Motion(ack=ack, setpoints=setpoints)
        motion = self.wait(ack.command_id, deadline - time.monotonic())
        if motion is None:
            raise BusError(f"no result for command {ack.command_id} within {timeout} s")
        motion.ack = ack
        with self._lock:
            have_last = any(s.last for s in motion.setpoints)
            while not have_last and (left := deadline - time.monotonic()) > 0:
                self._lock.wait(left)
                more = self._setpoints.pop(ack.command_id, [])
                motion.setpoints.extend(more)
                have_last = any(s.last for s in more)
        motion.setpoints.sort(key=lambda s: s.index)
        return motion
