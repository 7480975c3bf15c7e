"""The tracing benchmark's scoring (the benchmark itself runs with ``ltodo bench tracing``)."""

from __future__ import annotations

import numpy as np

from benchmarks.tracing import report, score


def _cable(index=0):
    x = np.linspace(100, 400, 14)
    pix = np.stack([x, np.full_like(x, 200.0)], 1)
    return {
        "index": index,
        "pixels": pix.tolist(),
        "endpoint_a": pix[0].tolist(),
        "endpoint_b": pix[-1].tolist(),
        "adapter_pixel": None,
    }


def test_a_true_trace_succeeds_and_a_short_one_fails():
    c = _cable()
    path = np.asarray(c["pixels"])[::-1]
    assert score(path, c, [c])["success"]
    short = score(path[:7], c, [c])
    assert not short["success"] and not short["end_ok"] and short["max_skip"] > 100
    off = path + [0, 20]
    assert not score(off, c, [c])["success"]


def test_report_has_every_tier():
    row = {"traces": 1, "success": 1, "success_rate": 1.0, "wrong_end": 0, "mean_error_px": 0.5}
    r = {
        "n": 1,
        "seed": 1000,
        "tiers": {"multi2": {"analytic": row, "learned": row}},
        "timing": {
            "analytic_mean_trace_s": 0.1,
            "learned_mean_trace_s": 0.2,
            "learned_mean_steps": 50,
            "tiny_forward_ms": 1.0,
            "tiny_parameters": 1,
            "reference_forward_ms": 50.0,
            "reference_parameters": 2,
            "reference_trace_s": 2.5,
            "ratio_full_trace": 12.5,
            "ratio_network": 50.0,
        },
    }
    text = report(r)
    assert "| multi2 | 1 | 1/1 (100 %)" in text and "12.5x" in text
