"""Client side of the simulator's lockstep clock: step physics, after a motion has been taken.

The executor streams a motion's setpoints at wall-clock pace and reports its ``MotionResult`` when
it has sent the last one; a simulator on a busy machine may still have some queued. Anything that
measures or captures after a motion (a policy's next image, a test's ground truth) steps through
:func:`step_after`, which makes the simulator wait for the motion's last setpoint first.
"""

from __future__ import annotations

from ltodo_msgs import motion_pb2, sim_pb2
from services.runtime.bus import Bus, BusError
from services.runtime.registry import Declaration

STEP_KEY = "ltodo/sim/step"

DECLARATIONS = [
    Declaration(STEP_KEY, "querier", request="ltodo_msgs.StepRequest", reply="ltodo_msgs.StepReply"),
]


def step_after(
    bus: Bus, result: motion_pb2.MotionResult | None, steps: int = 0, timeout: float = 30.0
) -> sim_pb2.SimClock:
    """Advance ``steps`` physics steps once the simulator has taken every setpoint of ``result``.

    With ``result`` None this is a plain step. Raises :class:`BusError` when the simulator refuses
    (not in lockstep, the setpoints did not all arrive within ``timeout`` seconds, ...)."""
    req = sim_pb2.StepRequest(steps=steps)
    if result is not None:
        req.after_command_id = result.command_id
        req.after_setpoints = result.setpoints_sent
        req.wait_timeout = timeout
    (reply,) = bus.query(STEP_KEY, req, sim_pb2.StepReply, timeout=timeout + 10.0)
    if reply.error.code:
        raise BusError(f"{STEP_KEY}: {reply.error.message}")
    return reply.clock
