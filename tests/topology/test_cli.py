"""``ltodo topology --input FILE.json [--json]``: reports and clear errors on malformed files."""

from __future__ import annotations

import json
import re

import pytest

from services.topology.cli import main
from tests.topology.state_cases import figure_eight, from_polyline, trefoil


def run(tmp_path, capsys, payload, *flags):
    path = tmp_path / "in.json"
    path.write_text(payload if isinstance(payload, str) else json.dumps(payload))
    code = main(["--input", str(path), *flags])
    out = capsys.readouterr()
    return code, out.out, out.err


def test_polyline_input(tmp_path, capsys):
    code, out, _ = run(tmp_path, capsys, {"polyline": trefoil(150).tolist()}, "--json")
    assert code == 0
    rep = json.loads(out)
    assert rep["knotted"] is True and rep["knot_type"] == "3_1"
    assert len(rep["crossings"]) == 6 and len(rep["cancelled"]) == 6
    (k,) = rep["knots"]
    assert 0 <= k["first"] < k["last"] < 6 and k["confidence"] == pytest.approx(1.0)
    assert rep["crossings"][k["first"]]["over"] is False and rep["crossings"][k["last"]]["over"] is True


def test_crossings_input_with_cancelled_indices(tmp_path, capsys):
    seq = [c.record() for c in from_polyline(figure_eight())]
    # a trivial loop in front, given with classifier confidences
    xy, h = [5.0, 5.0], [1.0, 0.0]
    loop = [
        {"id": 100, "over": True, "confidence": 0.9, "xy": xy, "heading": h},
        {"id": 100, "over": False, "confidence": 0.8, "xy": xy, "heading": [0.0, 1.0]},
    ]
    for r in seq:
        r.pop("trace_index", None)
    code, out, _ = run(tmp_path, capsys, {"crossings": loop + seq}, "--json")
    assert code == 0
    rep = json.loads(out)
    assert rep["knot_type"] == "4_1" and rep["knotted"]
    assert [c["index"] for c in rep["cancelled"]] == list(range(2, 2 + len(seq)))
    (k,) = rep["knots"]
    assert k["first"] >= 2 and k["knot_type"] == "4_1"
    assert rep["crossings"][0]["confidence"] == pytest.approx(0.72 / 0.74)


def test_unknot_and_text_output(tmp_path, capsys):
    code, out, _ = run(tmp_path, capsys, {"polyline": [[0, 0, 0], [1, 0, 0], [2, 1, 0]]})
    assert code == 0 and "knotted: False" in out and "0_1" in out
    code, out, _ = run(tmp_path, capsys, {"crossings": []}, "--json")
    assert code == 0 and json.loads(out)["knots"] == []


def test_disagreeing_labels_are_corrected(tmp_path, capsys):
    seq = [c.record() for c in from_polyline(trefoil())]
    seq[0]["over"] = not seq[0]["over"]
    seq[0]["confidence"] = 0.6
    code, out, _ = run(tmp_path, capsys, {"crossings": seq}, "--json")
    assert code == 0 and json.loads(out)["knot_type"] == "3_1"


def _visit(**over):
    rec = {"id": 0, "over": True, "confidence": 0.9, "xy": [0, 0], "heading": [1, 0]}
    rec.update(over)
    return rec


@pytest.mark.parametrize(
    ("payload", "message"),
    [
        ("{not json", "not valid JSON"),
        ("[1, 2]", "expected an object"),
        ({"foo": 1}, 'exactly one of "traces", "crossings" or "polyline", found foo'),
        ({"crossings": [], "polyline": []}, "exactly one of"),
        ({"crossings": {}}, '"crossings" must be a list'),
        ({"crossings": [5]}, r"crossings\[0\] must be an object"),
        ({"crossings": [{"id": 0, "over": True, "xy": [0, 0]}]}, r'crossings\[0\] has no "heading"'),
        ({"crossings": [_visit(id="a")]}, r"crossings\[0\].id must be a non-negative integer"),
        ({"crossings": [_visit(over=1)]}, r"crossings\[0\].over must be true or false"),
        ({"crossings": [_visit(confidence=2)]}, r"confidence must be a number in \[0, 1\]"),
        ({"crossings": [_visit(xy=[0])]}, r"crossings\[0\].xy must be a list of two numbers"),
        ({"crossings": [_visit(heading=[0, 0])]}, "zero vector"),
        ({"crossings": [_visit()]}, "crossing id 0 occurs 1 times"),
        ({"crossings": [_visit(), _visit(over=False), _visit()]}, "occurs 3 times"),
        ({"polyline": [[0, 0]]}, r"polyline\[0\] must be a list of three numbers"),
        ({"polyline": [[0, 0, 0]]}, "at least 2 points"),
        ({"polyline": []}, "non-empty list"),
    ],
)
def test_malformed_files_exit_2_with_a_clear_message(tmp_path, capsys, payload, message):
    code, out, err = run(tmp_path, capsys, payload, "--json")
    assert code == 2 and out == ""
    assert err.startswith("ltodo topology: error:")
    assert re.search(message, err), err


def test_missing_file(tmp_path, capsys):
    assert main(["--input", str(tmp_path / "nope.json")]) == 2
    assert "cannot read" in capsys.readouterr().err


def test_parallel_headings_are_an_input_error(tmp_path, capsys):
    seq = [_visit(), _visit(over=False)]
    code, _, err = run(tmp_path, capsys, {"crossings": seq})
    assert code == 2 and "parallel" in err
