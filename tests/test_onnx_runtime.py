"""The exported networks (models/*/*.onnx) against the torch weights they come from.

Tolerances: network outputs within 1e-5 (probabilities of the tracer and the endpoint detector)
and 1e-4 (the classifier's raw logits, which reach tens); measured here: 3e-7, 3e-7 and 1e-6
(float32 sums in another order, batch norm folded into the convolutions). The tracer steps on
from its own output, and a heatmap plateau at 1.0 lets a 1e-7 difference move a soft-argmax by a
few hundredths of a pixel, and the tracer amplifies that: on procedural renders 3, 7, 11 and 21
(23 traces) 19 traces end within 5 px of the other runtime's, but one ends 262 px away and one
stops for another reason (measured when the runtime was added). So traces are pinned on render 5,
where both runtimes agree as curves (same terminations, every point within 3 px of the other
trace, ends within 3 px): measured 1.5 px on the machine that added the runtime, 2.09 px on an AMD
EPYC with AVX2 (2026-12-18; the points part within 6 steps there, the curves stay together).
Whether a runtime traces as well is what the tracing benchmark measures (``ltodo bench tracing``
runs both).
"""

from __future__ import annotations

import shutil

import numpy as np
import pytest
import torch

from ltodo.onnx_runtime import choose_runtime, load_exported, onnx_path
from ltodo.perception.endpoint_model import EndpointDetector
from ltodo.perception.learned import LearnedTracer
from ltodo.perception.pipeline import DEFAULT_ENDPOINT_WEIGHTS, DEFAULT_WEIGHTS, trace_image
from ltodo.perception.synth import SynthParams, render
from ltodo.perception.trace import resample, segment_distance
from ltodo.topology.classifier import DEFAULT_WEIGHTS as CLASSIFIER_WEIGHTS
from ltodo.topology.classifier import CnnClassifier

PROB_TOL = 1e-5
LOGIT_TOL = 1e-4


def test_tracer_outputs_agree() -> None:
    t, o = (LearnedTracer.load(DEFAULT_WEIGHTS, runtime=r) for r in ("torch", "onnx"))
    x = np.random.default_rng(0).random((8, 3, 32, 32), dtype=np.float32)
    with torch.no_grad():
        ref = torch.sigmoid(t.model(torch.from_numpy(x))).numpy()
    assert np.abs(o.onnx(x) - ref).max() <= PROB_TOL
    # one step as the tracer takes it: a real crop, batch of one
    rgb = render(7, SynthParams(width=516, height=386)).rgb
    from ltodo.perception.learned import image_features

    feats = image_features(rgb)
    hist = np.array([[200.0, 200.0], [210.0, 200.0], [220.0, 201.0], [230.0, 203.0]])
    a, _ = t._step(feats, hist[-1], 0.1, hist)
    b, _ = o._step(feats, hist[-1], 0.1, hist)
    assert np.abs(a - b).max() <= PROB_TOL


def test_endpoint_heatmaps_agree() -> None:
    t, o = (EndpointDetector.load(DEFAULT_ENDPOINT_WEIGHTS, runtime=r) for r in ("torch", "onnx"))
    rgb = render(3, SynthParams(width=516, height=386)).rgb
    ht, ho = t.heatmaps(rgb), o.heatmaps(rgb)
    assert ht.shape == ho.shape
    assert float(np.abs(ht - ho).max()) <= PROB_TOL


def test_classifier_logits_agree() -> None:
    t, o = (CnnClassifier.load(CLASSIFIER_WEIGHTS, runtime=r) for r in ("torch", "onnx"))
    assert (t.temperature, t.crop, t.symmetric) == (o.temperature, o.crop, o.symmetric)
    from ltodo.topology.trace_crossings import crossings_from_trace

    rgb = render(5, SynthParams(width=516, height=386)).rgb
    trace = np.array([[100.0, 100.0], [300.0, 300.0], [300.0, 100.0], [100.0, 300.0]])
    visits = crossings_from_trace(trace)
    assert len(visits) == 2
    assert np.abs(t.logits(rgb, trace, visits) - o.logits(rgb, trace, visits)).max() <= LOGIT_TOL


def _curve_distance(a: np.ndarray, b: np.ndarray) -> float:
    return float(
        max(segment_distance(resample(a, 2.0), b).max(), segment_distance(resample(b, 2.0), a).max())
    )


@pytest.mark.parametrize("seed", [5])
def test_traces_agree(seed: int) -> None:
    rgb = render(seed, SynthParams(width=516, height=386)).rgb
    a = trace_image(rgb, tracer="learned", runtime="torch")
    b = trace_image(rgb, tracer="learned", runtime="onnx")
    assert np.abs(a.endpoints - b.endpoints).max() <= 0.01
    assert len(a.traces) == len(b.traces) > 0
    for x, y in zip(a.traces, b.traces, strict=True):
        assert x.termination == y.termination
        assert _curve_distance(x.path, y.path) <= 3.0
        assert np.linalg.norm(x.path[-1] - y.path[-1]) <= 3.0


def test_shipped_exports_are_current_and_reproducible(tmp_path) -> None:
    """Each .onnx was exported from the weights beside it, and exporting them again gives a
    network with the same outputs (``ltodo export onnx`` reproduces the shipped files)."""
    from ltodo.onnx_export import export_classifier, export_endpoints, export_tracer

    x = {
        "tracer": np.random.default_rng(1).random((2, 3, 32, 32), dtype=np.float32),
        "endpoints": np.random.default_rng(2).random((1, 4, 40, 56), dtype=np.float32),
        "classifier": np.random.default_rng(3).random((3, 6, 32, 32), dtype=np.float32),
    }
    for name, weights, export in (
        ("tracer", DEFAULT_WEIGHTS, export_tracer),
        ("endpoints", DEFAULT_ENDPOINT_WEIGHTS, export_endpoints),
        ("classifier", CLASSIFIER_WEIGHTS, export_classifier),
    ):
        shipped = load_exported(weights, f"ltodo-{name}")  # checks the weights' SHA-256
        copy = tmp_path / name / weights.name
        copy.parent.mkdir()
        shutil.copy(weights, copy)
        export(copy)
        again = load_exported(copy, f"ltodo-{name}")
        assert shipped.config == again.config
        assert np.abs(shipped(x[name]) - again(x[name])).max() <= 1e-6


def test_stale_or_missing_export_is_refused(tmp_path) -> None:
    weights = tmp_path / "tracer.pt"
    with pytest.raises(FileNotFoundError, match="ltodo export onnx"):
        LearnedTracer.load(weights, runtime="onnx")
    shutil.copy(onnx_path(DEFAULT_WEIGHTS), onnx_path(weights))
    weights.write_bytes(DEFAULT_WEIGHTS.read_bytes() + b"\0")  # other weights than exported
    with pytest.raises(ValueError, match="exported from other weights"):
        LearnedTracer.load(weights, runtime="onnx")
    with pytest.raises(ValueError, match="not an exported ltodo-classifier"):
        load_exported(weights, "ltodo-classifier")
    with pytest.raises(ValueError, match="unknown runtime"):
        LearnedTracer.load(DEFAULT_WEIGHTS, runtime="tensorrt")


def test_a_network_runs_on_the_runtime_it_was_given_and_only_one() -> None:
    net = torch.nn.Linear(2, 2).train()
    model, runtime = choose_runtime(net, None)
    assert model is net and runtime == "torch" and not net.training  # eval mode: inference only
    exported = load_exported(DEFAULT_ENDPOINT_WEIGHTS, "ltodo-endpoints")
    assert choose_runtime(None, exported) == (None, "onnx")
    for both_or_neither in [(net, exported), (None, None)]:
        with pytest.raises(ValueError, match="one of them"):
            choose_runtime(*both_or_neither)


@pytest.mark.parametrize("network", [LearnedTracer, EndpointDetector])
def test_network_classes_refuse_both_runtimes_or_neither(network) -> None:
    with pytest.raises(ValueError, match="give the torch model or the exported network"):
        network(None, None)
    t = network.load(
        DEFAULT_WEIGHTS if network is LearnedTracer else DEFAULT_ENDPOINT_WEIGHTS, runtime="onnx"
    )
    assert (t.model, t.runtime) == (None, "onnx") and t.onnx is not None


def test_the_classifier_refuses_both_runtimes_or_neither() -> None:
    exported = CnnClassifier.load(CLASSIFIER_WEIGHTS, runtime="onnx")
    assert (exported.net, exported.runtime) == (None, "onnx") and exported.onnx is not None
    net = CnnClassifier.load(CLASSIFIER_WEIGHTS).net.train()
    torch_clf = CnnClassifier(net)
    assert torch_clf.net is net and torch_clf.runtime == "torch" and not net.training
    for both_or_neither in [(net, exported.onnx), (None, None)]:
        with pytest.raises(ValueError, match="give the torch model or the exported network"):
            CnnClassifier(both_or_neither[0], onnx=both_or_neither[1])
    with pytest.raises(ValueError, match="temperature must be positive"):  # checked first, as before
        CnnClassifier(None, temperature=0.0)
