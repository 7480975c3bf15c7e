"""The seeded-trials runner both experiments share (services/experiment.py, ``run_trials``): its
checks, the seeds and order of its trials, what it prints and what it appends to the jsonl file."""

from __future__ import annotations

import json

import numpy as np
import pytest

from services.experiment import ExperimentError, Trial, run_trials

TIERS = {"T1": "one", "T2": "two"}


def _scorer(started: list[str]):
    """A scorer that records when it is built and scores trial k as (k, seed)."""

    def build():
        started.append("built")

        def trial(k: int, seed: int) -> Trial[tuple[int, int]]:
            return Trial((k, seed), f"trial {k} seed {seed}", {"k": k, "seed": seed, "x": np.float32(0.5)})

        return trial

    return build


def test_trials_run_in_order_from_the_first_seed_and_are_printed_and_kept(tmp_path, capsys):
    started: list[str] = []
    jsonl = tmp_path / "runs.jsonl"
    jsonl.write_text('{"earlier": true}\n')
    tallies: list[int] = []
    results = run_trials(
        TIERS,
        "T2",
        3,
        100,
        _scorer(started),
        desc="test",
        tally=lambda rs: str(tallies.append(len(rs))),
        progress=False,
        jsonl=jsonl,
        json_default=float,
    )
    assert results == [(0, 100), (1, 101), (2, 102)]
    assert started == ["built"] and tallies == [1, 2, 3]
    assert capsys.readouterr().out.splitlines() == [f"trial {k} seed {100 + k}" for k in range(3)]
    lines = [json.loads(line) for line in jsonl.read_text().splitlines()]
    assert lines == [{"earlier": True}] + [{"k": k, "seed": 100 + k, "x": 0.5} for k in range(3)]


def test_a_record_json_cannot_hold_is_refused_without_a_default(tmp_path):
    with pytest.raises(TypeError):
        run_trials(TIERS, "T1", 1, 0, _scorer([]), desc="t", tally=str, progress=False, jsonl=tmp_path / "x")


@pytest.mark.parametrize(
    ("tier", "trials", "match"),
    [("T3", 1, "unknown tier 'T3'; tiers: T1, T2"), ("T1", 0, "trials must be >= 1, got 0")],
)
def test_a_refused_request_builds_no_scorer(tier, trials, match, tmp_path):
    started: list[str] = []
    with pytest.raises(ExperimentError, match=match):
        run_trials(TIERS, tier, trials, 0, _scorer(started), desc="t", tally=str, jsonl=tmp_path / "x")
    assert started == [] and not (tmp_path / "x").exists()
