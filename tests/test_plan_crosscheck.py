"""``executor-rs plan`` (official ruckig crate) against the Python ``ruckig`` package, offline.

Only state-to-state trajectories are planned (no intermediate waypoints, which the Python wheel
would send to a cloud service)."""

from __future__ import annotations

import json
import subprocess

import numpy as np
import pytest

ruckig = pytest.importorskip("ruckig")

DOF = 7
CASES = 60


def _python_duration(start, target, limits) -> float:
    otg = ruckig.Ruckig(DOF)
    inp = ruckig.InputParameter(DOF)
    inp.current_position, inp.current_velocity, inp.current_acceleration = start
    inp.target_position, inp.target_velocity, inp.target_acceleration = target
    inp.max_velocity, inp.max_acceleration, inp.max_jerk = limits
    traj = ruckig.Trajectory(DOF)
    result = otg.calculate(inp, traj)
    assert result == ruckig.Result.Working, result
    return traj.duration


def _random_case(rng):
    vmax = rng.uniform(0.5, 7.0, DOF)
    amax = rng.uniform(1.0, 20.0, DOF)
    jmax = rng.uniform(5.0, 200.0, DOF)
    start = (
        rng.uniform(-2, 2, DOF).tolist(),
        (rng.uniform(-0.5, 0.5, DOF) * vmax).tolist(),
        (rng.uniform(-0.5, 0.5, DOF) * amax).tolist(),
    )
    target = (
        rng.uniform(-2, 2, DOF).tolist(),
        (rng.uniform(-0.3, 0.3, DOF) * vmax).tolist(),
        [0.0] * DOF,
    )
    return start, target, (vmax.tolist(), amax.tolist(), jmax.tolist())


def test_durations_match_python_ruckig_within_1ms(tmp_path, executor_bin):
    rng = np.random.default_rng(2026)
    worst = 0.0
    for i in range(CASES):
        start, target, limits = _random_case(rng)
        request = {
            "start": dict(zip(("position", "velocity", "acceleration"), start, strict=True)),
            "target": dict(zip(("position", "velocity", "acceleration"), target, strict=True)),
            "limits": dict(zip(("velocity", "acceleration", "jerk"), limits, strict=True)),
            "control_period": 0.004,
        }
        path = tmp_path / f"req{i}.json"
        path.write_text(json.dumps(request))
        out = subprocess.run(
            [str(executor_bin), "plan", "--request", str(path)], capture_output=True, timeout=30, check=True
        )
        plan = json.loads(out.stdout)
        expected = _python_duration(start, target, limits)
        worst = max(worst, abs(plan["duration"] - expected))
        assert plan["duration"] == pytest.approx(expected, abs=1e-3), (i, request)
        final = plan["setpoints"][-1]
        np.testing.assert_allclose(final["position"], target[0], atol=1e-8)
        assert final["t"] == pytest.approx(plan["duration"], abs=1e-9)
        assert len(plan["setpoints"]) == int(np.ceil(plan["duration"] / 0.004 - 1e-9))
    print(f"worst duration difference over {CASES} moves: {worst * 1e6:.3f} us")


@pytest.mark.parametrize(
    ("mutate", "needle"),
    [
        (lambda r: r["start"]["position"].__setitem__(0, float("nan")), "start.position"),
        (lambda r: r["target"]["position"].pop(), "target.position: has 2 entries"),
        (lambda r: r["limits"]["jerk"].__setitem__(2, 0.0), "limits.jerk"),
        (lambda r: r.pop("target"), "target"),
    ],
)
def test_plan_rejects_bad_requests(tmp_path, executor_bin, mutate, needle):
    request = {
        "start": {"position": [0.0] * 3},
        "target": {"position": [1.0] * 3},
        "limits": {"velocity": [1.0] * 3, "acceleration": [1.0] * 3, "jerk": [1.0] * 3},
    }
    mutate(request)
    path = tmp_path / "req.json"
    path.write_text(json.dumps(request))  # NaN is written as the bare token NaN
    out = subprocess.run([str(executor_bin), "plan", "--request", str(path)], capture_output=True, timeout=30)
    assert out.returncode == 2
    assert out.stdout == b""
    assert needle in out.stderr.decode()
