"""The recording benchmark's arithmetic, on runs made up here (the benchmark itself runs episodes)."""

from __future__ import annotations

import os

from benchmarks.recording import cpu_seconds, table


def _run(recording: bool, wall: float, cpu: dict[str, float]) -> dict:
    row = {
        "recording": recording,
        "wall_s": wall,
        "actions": 2,
        "cpu_s": cpu,
        "stack_cpu_s": sum(cpu.values()),
    }
    if recording:
        row |= {"messages": 100, "frames": 2, "mb": 0.5, "dropped": 0}
    return row


def test_cpu_cost_is_the_extra_cpu_over_the_wall_time_without():
    rows = [
        _run(True, 110.0, {"recorder": 3.0, "perception": 50.0}),
        _run(False, 100.0, {"perception": 49.0}),
    ]
    text = table(rows)
    # wall +10 %; CPU: stack 53 vs 49 -> 4 s extra > recorder's 3 s -> 4 % of 100 s
    assert "| 1 | 110.0 | 100.0 | +10.0 % | 3.0 | 53.0 / 49.0 | 4.0 % |" in text
    assert "Median CPU cost 4.0 %" in text


def test_cpu_seconds_of_this_process_and_of_none():
    assert cpu_seconds(os.getpid()) > 0
    assert cpu_seconds(2**22 + 12345) == 0.0
