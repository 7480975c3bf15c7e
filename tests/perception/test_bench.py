"""The tracing benchmark's scoring (the benchmark itself runs with ``ltodo bench tracing``)."""

from __future__ import annotations

import numpy as np

from benchmarks.tracing import FAILURES, failure_kind, report, score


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
    row = {
        "traces": 1,
        "success": 1,
        "success_rate": 1.0,
        "wrong_end": 0,
        "mean_error_px": 0.5,
        "failures": dict.fromkeys(FAILURES, 0),
    }
    r = {
        "n": 1,
        "seed": 1000,
        "tiers": {"multi2": {"analytic": row, "learned": row, "learned_torch": row}},
        "timing": {
            "analytic_mean_trace_s": 0.1,
            "learned_mean_trace_s": 0.2,
            "learned_median_trace_s": 0.2,
            "torch_mean_trace_s": 0.4,
            "torch_median_trace_s": 0.4,
            "onnx_forward_ms": 0.3,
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
    assert "learned (onnxruntime), full trace" in text and "learned (torch), full trace" in text


def test_failures_are_told_apart():
    c, other = _cable(0), _cable(1)
    other["pixels"] = (np.asarray(other["pixels"]) + [0, 100]).tolist()
    other["endpoint_a"], other["endpoint_b"] = other["pixels"][0], other["pixels"][-1]
    path = np.asarray(c["pixels"])[::-1]

    def kind(p):
        row = score(p, c, [c, other])
        row["wrong_end"] = row["reached"] is not None and row["reached"] != c["index"]
        return failure_kind(row)

    assert kind(path) is None
    assert kind(path[:7]) == "stopped early"
    onto = np.concatenate([path[:7], np.asarray(other["pixels"])[::-1][7:]])  # jumps to the other cable
    assert kind(onto) == "wrong cable"
    loop = dict(c)  # a cable with a loop-like detour; the trace cuts across it
    t = np.linspace(0, 2 * np.pi, 40)
    loop["pixels"] = np.concatenate(
        [
            np.stack([np.linspace(100, 250, 10), np.full(10, 200.0)], 1),
            np.stack([250 + 40 * np.sin(t), 160 + 40 * np.cos(t)], 1),
            np.stack([np.linspace(250, 400, 10), np.full(10, 200.0)], 1),
        ]
    ).tolist()
    row = score(np.asarray(c["pixels"])[::-1], loop, [loop])
    row["wrong_end"] = False
    assert failure_kind(row) == "skipped"
    bump = path.copy()
    bump[6] += [0, 16]
    assert kind(bump) == "off path"
