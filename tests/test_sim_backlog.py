"""A simulator behind the executor's setpoint stream still answers queries (real Zenoh, real pybullet).

The executor streams at wall-clock pace; a simulator slower than real time queues setpoints, one
world step each. Every handler shares the one world lock: a query must still get it between two
setpoints, not wait for the backlog."""

from __future__ import annotations

import time

from ltodo_msgs import motion_pb2, sim_pb2
from services.simulator.world.robot import HOME
from tests.conftest import start_simulator, stop_process, wait_ready


def test_a_query_is_answered_promptly_while_setpoints_queue_up(router, bus):
    proc = start_simulator(router, "sim-busy", "overhand")
    try:
        wait_ready(bus, "ltodo/status/simulator/sim-busy")
        pub = bus.publisher("ltodo/executor/setpoint", motion_pb2.JointSetpoint)
        home = motion_pb2.JointVector(values=HOME["left"].tolist())
        for i in range(20_000):  # 80 s of motion: far more than the simulator takes in a second
            pub.put(motion_pb2.JointSetpoint(command_id=6, index=i, left_position=home))
        time.sleep(0.5)
        waits = []
        for _ in range(3):
            t0 = time.monotonic()
            (reply,) = bus.query("ltodo/sim/step", sim_pb2.StepRequest(), sim_pb2.StepReply, timeout=10.0)
            waits.append(time.monotonic() - t0)
            assert 0 < reply.clock.setpoints_taken < 20_000, reply.clock  # still behind
        assert max(waits) < 1.0, waits
    finally:
        stop_process(proc)
