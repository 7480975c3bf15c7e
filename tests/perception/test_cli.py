"""``ltodo data make`` and ``ltodo trace`` command lines."""

from __future__ import annotations

import json

import numpy as np

from services.perception.cli import data_main, main, read_dataset
from services.simulator import png


def test_data_make_synth(tmp_path, capsys):
    assert (
        data_main(
            [
                "make",
                "--kind",
                "synth",
                "--n",
                "2",
                "--seed",
                "5",
                "--out",
                str(tmp_path),
                "--width",
                "200",
                "--height",
                "150",
            ]
        )
        == 0
    )
    (rgb, truth), _ = read_dataset(tmp_path)
    assert rgb.shape == (150, 200, 3)
    assert truth["cables"] and len(truth["cables"][0]["pixels"]) > 10
    assert "wrote 2 synth samples" in capsys.readouterr().out
    assert data_main(["make", "--kind", "synth", "--n", "0", "--out", str(tmp_path)]) == 2


def test_trace_json_and_overlay(tmp_path, capsys, scene):
    img = tmp_path / "scene.png"
    png.write(img, scene.rgb)
    x, y = scene.cables[0].pixels[0]
    out = tmp_path / "overlay.png"
    assert main([str(img), "--start", f"{x},{y}", "--json", "--overlay", str(out)]) == 0
    doc = json.loads(capsys.readouterr().out)
    (t,) = doc["traces"]
    assert t["termination"] in ("ENDPOINT", "EDGE")
    assert len(t["points"]) == len(t["confidence"])
    drawn = png.read(out)
    assert drawn.shape == scene.rgb.shape and not np.array_equal(drawn, scene.rgb)


def test_trace_errors(tmp_path, capsys, scene):
    img = tmp_path / "scene.png"
    png.write(img, scene.rgb)
    assert main([str(img), "--start", "1,1"]) == 2
    assert "not on a cable" in capsys.readouterr().err
    assert main([str(tmp_path / "missing.png")]) == 2
