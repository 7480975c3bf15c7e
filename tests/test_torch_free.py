"""Serving needs no torch: with runtime onnx, tracing, endpoint detection, the crossing classifier and
the perception and topology services import and run with torch unimportable, and give the same
numbers as in a process that has torch.

The serving image carries no torch (PyPI's build brings the CUDA libraries); torch is the package's
``train`` extra. Here torch is made unimportable in a child process (a meta-path finder that refuses
it, installed before anything else is imported), not uninstalled. Every call below is made there
and here, and the results must be equal to the last bit: the same code on the same runtime.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tomllib

import numpy as np

from tests.conftest import REPO

# Refuses ``torch`` and its submodules, as an environment without torch does; it records what asked.
BLOCK_TORCH = """
import importlib.abc, sys

class NoTorch(importlib.abc.MetaPathFinder):
    asked = []

    def find_spec(self, name, path=None, target=None):
        if name == "torch" or name.startswith("torch."):
            NoTorch.asked.append(name)
            raise ModuleNotFoundError(f"No module named {name!r} (blocked by the test)", name=name)
        return None

sys.meta_path.insert(0, NoTorch())
try:
    import torch
except ImportError:
    pass
else:
    raise SystemExit("the blocker let torch through")
NoTorch.asked.clear()
"""

SCENE_SEED = 5  # the render tests/test_onnx_runtime.py traces too
X = np.array([[100.0, 100.0], [300.0, 300.0], [300.0, 100.0], [100.0, 300.0]])  # crosses itself once


def _traces(out) -> list[dict]:
    return [
        {"path": t.path.tolist(), "confidence": t.confidence.tolist(), "termination": t.termination.name}
        for t in out.traces
    ]


def onnx_path_results() -> dict:
    """Everything the serving path computes on one render, with runtime onnx, as JSON values."""
    from ltodo.perception.endpoint_model import EndpointDetector
    from ltodo.perception.pipeline import DEFAULT_ENDPOINT_WEIGHTS, trace_image
    from ltodo.perception.synth import SynthParams, render
    from ltodo.topology.classifier import DEFAULT_WEIGHTS, CnnClassifier
    from ltodo.topology.trace_crossings import crossings_from_trace, crossings_from_traces
    from ltodo_msgs import camera_pb2, common_pb2, topology_pb2, trace_pb2
    from services.perception.service import Perception, PerceptionConfig
    from services.runtime.bus import FakeBus
    from services.runtime.config import load_config
    from services.runtime.node import start
    from services.runtime.registry import Registry
    from services.topology.service import Topology, TopologyConfig

    rgb = render(SCENE_SEED, SynthParams(width=516, height=386)).rgb
    out: dict = {}
    for tracer in ("learned", "analytic"):
        traced = trace_image(rgb, tracer=tracer, runtime="onnx")
        out[tracer] = {"traces": _traces(traced), "endpoints": traced.endpoints.tolist()}
    det = EndpointDetector.load(DEFAULT_ENDPOINT_WEIGHTS, runtime="onnx")
    out["endpoints"] = [[a.tolist() for a in det.detect(rgb, channel)] for channel in (0, 1)]
    clf = CnnClassifier.load(DEFAULT_WEIGHTS, runtime="onnx")
    paths = [np.asarray(t["path"]) for t in out["learned"]["traces"]]
    out["classifier"] = [clf.logits(rgb, X, crossings_from_trace(X)).tolist()] + [
        clf.logits(rgb, path, visits).tolist()
        for path, visits in zip(paths, crossings_from_traces(paths), strict=True)
    ]

    h, w = rgb.shape[:2]
    image = camera_pb2.Image(
        width=w, height=h, format=camera_pb2.PIXEL_FORMAT_RGB8, step=3 * w, data=rgb.tobytes()
    )
    bus = FakeBus()
    try:
        registry = Registry.load()
        start(Perception(), load_config(PerceptionConfig, ["--runtime", "onnx"], env={}), bus, registry)
        start(Topology(), load_config(TopologyConfig, ["--runtime", "onnx"], env={}), bus, registry)
        (traced,) = bus.query(
            "ltodo/perception/trace", trace_pb2.TraceRequest(image=image), trace_pb2.TraceReply
        )
        out["perception_reply"] = traced.SerializeToString(deterministic=True).hex()
        assert traced.error.code == 0 and len(traced.traces) > 0, traced.error.message
        x_trace = trace_pb2.Trace(
            points=[trace_pb2.TracePoint(pixel=common_pb2.Vector2(x=x, y=y)) for x, y in X]
        )
        out["topology_replies"] = []
        for traces in (list(traced.traces), [x_trace]):  # as traced; one crossing the classifier labels
            req = topology_pb2.TopologyRequest(traces=traces, image=image)
            (reply,) = bus.query("ltodo/topology/analyze", req, topology_pb2.TopologyReply)
            assert reply.error.code == 0, reply.error.message
            out["topology_replies"].append(reply.SerializeToString(deterministic=True).hex())
    finally:
        bus.close()
    return json.loads(json.dumps(out))  # what the child prints: lists, floats, strings


def run_without_torch(code: str) -> subprocess.CompletedProcess:
    """``code`` in a fresh interpreter with torch unimportable (repository root on the path)."""
    return subprocess.run(
        [sys.executable, "-c", BLOCK_TORCH + code],
        cwd=REPO,
        env={**os.environ, "PYTHONPATH": str(REPO)},
        capture_output=True,
        text=True,
        timeout=600,
    )


def test_the_onnx_path_runs_without_torch_and_gives_the_same_numbers():
    child = run_without_torch(
        "import json\n"
        "from tests.test_torch_free import onnx_path_results\n"
        "out = onnx_path_results()\n"
        "assert 'torch' not in sys.modules and not NoTorch.asked, NoTorch.asked\n"
        "print(json.dumps(out))\n"
    )
    assert child.returncode == 0, child.stderr[-4000:]
    without = json.loads(child.stdout.strip().splitlines()[-1])
    here = onnx_path_results()
    assert len(here["learned"]["traces"]) > 0 and len(here["endpoints"][0][0]) > 0
    assert len(here["classifier"][0]) == 2  # the X's crossing, both visits
    for key in here:
        assert without[key] == here[key], key


def test_the_torch_paths_without_torch_say_to_install_the_train_extra():
    """Loading weights on runtime torch, training, export and a service configured for runtime
    torch each fail with the one message naming the ``train`` extra (the CLI prints it in a line)."""
    child = run_without_torch(
        """
import contextlib, importlib, io
from pathlib import Path

from ltodo.onnx_runtime import require_runtime
from ltodo.perception.endpoint_model import EndpointDetector
from ltodo.perception.learned import LearnedTracer
from ltodo.topology.classifier import CnnClassifier
from services.cli import main

models = Path("models")
calls = [
    lambda: LearnedTracer.load(models / "tracer" / "tracer.pt", runtime="torch"),
    lambda: EndpointDetector.load(models / "endpoints" / "endpoints.pt", runtime="torch"),
    lambda: CnnClassifier.load(models / "classifier" / "classifier.pt", runtime="torch"),
    lambda: require_runtime("torch"),
    lambda: importlib.import_module("ltodo.perception.train"),
    lambda: importlib.import_module("ltodo.topology.train_classifier"),
]
for call in calls:
    try:
        call()
    except ImportError as exc:
        assert "pip install 'ltodo[train]'" in str(exc) and exc.name == "torch", exc
    else:
        raise AssertionError("no ImportError")
err = io.StringIO()
with contextlib.redirect_stderr(err):
    assert main(["export", "onnx"]) == 2
assert err.getvalue().startswith("ltodo: torch is not installed") and "ltodo[train]" in err.getvalue()
assert err.getvalue().count("\\n") == 1, err.getvalue()
print("ok")
"""
    )
    assert child.returncode == 0 and child.stdout.strip() == "ok", child.stderr[-4000:]


def test_torch_is_the_train_extra_and_the_dev_extra_still_has_it():
    project = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]
    names = [r.split("=")[0].split(">")[0].split("<")[0].strip() for r in project["dependencies"]]
    assert "torch" not in names and "onnx" not in names
    assert len(names) == len(set(names)), names  # each dependency once
    extras = project["optional-dependencies"]
    assert {r.split("==")[0] for r in extras["train"]} == {"torch", "onnx"}
    assert set(extras["train"]) <= set(extras["dev"])  # `pip install -e ".[dev]"` runs every test
