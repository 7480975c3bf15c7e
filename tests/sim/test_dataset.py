"""``ltodo sim dataset`` / ``ltodo sim view``: files, formats, reproducibility."""

from __future__ import annotations

import json

import numpy as np

from ltodo import image_io
from services.simulator import cli


def test_dataset_writes_samples(tmp_path):
    out = cli.dataset("overhand", 2, 3, tmp_path / "ds", width=200, height=150)
    index = json.loads((out / "index.json").read_text())
    assert index["format"] == cli.DATASET_FORMAT and index["samples"] == ["000000", "000001"]
    for k, name in enumerate(index["samples"]):
        d = out / name
        rgb = image_io.read_rgb(d / "rgb.png")
        depth, seg = image_io.read_unchanged(d / "depth.png"), image_io.read_unchanged(d / "seg.png")
        assert rgb.shape == (150, 200, 3) and depth.shape == seg.shape == (150, 200)
        assert depth.dtype == seg.dtype == np.uint16 and 9000 < np.median(depth) < 10100  # 0.1 mm units, ~1 m
        truth = json.loads((d / "truth.json").read_text())
        assert truth["seed"] == 3 + k and truth["scenario"] == "overhand"
        assert truth["cables"][0]["knot_type"] == "3_1"
        ids = set(np.unique(seg).tolist())
        base = truth["cables"][0]["segment_id_base"]
        assert base + 1 in ids or base + 2 in ids  # capsule bodies appear (value = objectUid + 1)
        assert truth["table_id"] + 1 in ids
    # sample k is scenario seed + k: same truth again
    again = cli.dataset("overhand", 1, 4, tmp_path / "again", width=200, height=150)
    t1 = json.loads((out / "000001" / "truth.json").read_text())
    t2 = json.loads((again / "000000" / "truth.json").read_text())
    assert t1["cables"] == t2["cables"]


def test_view_and_main(tmp_path, capsys):
    assert (
        cli.main(
            [
                "view",
                "--scenario",
                "loops",
                "--seed",
                "2",
                "--out",
                str(tmp_path / "v.png"),
                "--downscale",
                "2",
            ]
        )
        == 0
    )
    assert image_io.read_rgb(tmp_path / "v.png").shape == (386, 516, 3)
    assert cli.main(["view", "--scenario", "nope", "--out", str(tmp_path / "x.png")]) == 2
    assert "unknown scenario" in capsys.readouterr().err
