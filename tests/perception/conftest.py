"""Shared small fixtures: one procedural scene at a reduced size (fast)."""

from __future__ import annotations

import pytest

from ltodo.perception.synth import SynthParams, render


@pytest.fixture(scope="session")
def small_params() -> SynthParams:
    return SynthParams(
        width=516,
        height=386,
        cables=(1, 1),
        loops=(1, 1),
        distractors=(0, 0),
        p_plug=0.0,
        p_tangle=0.0,
        length=(1000.0, 1200.0),
        cable_width=(14.0, 18.0),
    )


@pytest.fixture(scope="session")
def scene(small_params):
    return render(3, small_params)
