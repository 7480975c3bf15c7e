"""``ltodo data make`` and ``ltodo trace`` command lines: ``ltodo trace`` reads what a user has (JPEG,
RGBA, 16-bit, greyscale, PNGs saved by OpenCV), and a bad file gets one clear line and exit 2."""

from __future__ import annotations

import json
import subprocess
import sys

import cv2
import numpy as np
import pytest
from scipy.spatial import cKDTree

from ltodo import image_io
from ltodo.perception.pipeline import trace_image
from services.perception import cli
from services.perception.cli import data_main, main, read_dataset
from services.topology.cli import main as topology_main
from tests.conftest import REPO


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


def _trace_json(capsys, image, start, *extra) -> dict:
    code = main([str(image), "--start", f"{start[0]},{start[1]}", "--json", *extra])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    return json.loads(captured.out)


def test_trace_json_and_overlay(tmp_path, capsys, scene):
    img = tmp_path / "scene.png"
    image_io.write(img, scene.rgb)
    out = tmp_path / "overlay.png"
    doc = _trace_json(capsys, img, scene.cables[0].pixels[0], "--overlay", str(out))
    (t,) = doc["traces"]
    assert t["termination"] in ("ENDPOINT", "EDGE")
    assert len(t["points"]) == len(t["confidence"])
    drawn = image_io.read_rgb(out)
    assert drawn.shape == scene.rgb.shape and not np.array_equal(drawn, scene.rgb)
    # the overlay is ltodo.viz.overlay's drawing of these traces and endpoints
    from ltodo.viz.overlay import Scene, draw

    expected = draw(scene.rgb, Scene(traces=[np.array(t["points"])], endpoints=np.array(doc["endpoints"])))
    # the JSON rounds endpoints to 0.1 px, which can move a box by a pixel: compare most pixels
    differ = np.abs(drawn.astype(int) - expected).max(axis=2) > 2
    assert differ.mean() < 0.002, differ.mean()


def _variants(rgb: np.ndarray) -> dict[str, tuple[bytes, str]]:
    """The scene as files a user might have, each written by OpenCV (not by image_io)."""
    bgr = rgb[:, :, ::-1]
    grey = cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY)
    rgba = np.dstack([bgr, np.full(rgb.shape[:2], 255, np.uint8)])

    def enc(ext, img, params=()):
        ok, buf = cv2.imencode(ext, img, list(params))
        assert ok
        return buf.tobytes()

    return {
        "jpeg": (enc(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, 95]), "scene.jpg"),
        "rgba": (enc(".png", rgba), "scene-rgba.png"),
        "16-bit": (enc(".png", bgr.astype(np.uint16) * 257), "scene16.png"),
        "grey": (enc(".png", grey), "scene-grey.png"),
        "opencv-png": (enc(".png", bgr, [cv2.IMWRITE_PNG_COMPRESSION, 9]), "scene-cv.png"),
    }


@pytest.mark.parametrize("kind", ["jpeg", "rgba", "16-bit", "grey", "opencv-png"])
def test_trace_reads_the_files_users_have(tmp_path, capsys, scene, kind):
    data, name = _variants(scene.rgb)[kind]
    (tmp_path / name).write_bytes(data)
    start = scene.cables[0].pixels[0]
    (t,) = _trace_json(capsys, tmp_path / name, start, "--tracer", "analytic")["traces"]
    assert len(t["points"]) >= 5 and np.allclose(t["points"][0], start, atol=15)
    if kind in ("rgba", "16-bit", "opencv-png"):  # lossless: the very trace of the PNG we wrote
        image_io.write(tmp_path / "ref.png", scene.rgb)
        (ref,) = _trace_json(capsys, tmp_path / "ref.png", start, "--tracer", "analytic")["traces"]
        assert t["points"] == ref["points"]


def _polyline_distance(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    """(Hausdorff, mean nearest-vertex) distance in pixels between two traced paths."""
    da, db = cKDTree(b).query(a)[0], cKDTree(a).query(b)[0]
    return float(max(da.max(), db.max())), float(np.concatenate([da, db]).mean())


def test_jpeg_trace_matches_the_png_trace(tmp_path, capsys, scene):
    """The learned tracer (``ltodo trace``'s default) on a JPEG (quality 95) of a render, against the
    lossless PNG of the same render. Measured on SynthParams(516 x 386) scenes, seeds 3-8: Hausdorff
    distance 2.2-10.6 px, mean nearest-vertex distance 0.7-4.3 px, length within 1 %, same
    termination; this scene (seed 3): 2.2 px and 0.7 px. The bounds are half a cable width (the
    cables are 14-18 px wide) and a quarter of one. (The analytic tracer is not held to this: on
    JPEG it took another branch at a crossing in 3 of those 6 scenes.)"""
    files = {}
    for ext in (".png", ".jpg"):
        image_io.write(tmp_path / f"scene{ext}", scene.rgb)
        files[ext] = _trace_json(capsys, tmp_path / f"scene{ext}", scene.cables[0].pixels[0])["traces"][0]
    png, jpg = files[".png"], files[".jpg"]
    hausdorff, mean = _polyline_distance(np.array(png["points"]), np.array(jpg["points"]))
    assert hausdorff <= 7.0 and mean <= 3.5, (hausdorff, mean)
    assert abs(png["length_px"] - jpg["length_px"]) <= 0.02 * png["length_px"]
    assert png["termination"] == jpg["termination"]


def _bad_files(tmp_path, rgb) -> dict[str, str]:
    """name -> what the one error line must say."""
    png = image_io.encode(rgb, ".png")
    (tmp_path / "truncated.png").write_bytes(png[: len(png) // 3])
    (tmp_path / "notes.png").write_bytes(b"shopping: milk, cable ties\n")
    (tmp_path / "empty.jpg").write_bytes(b"")
    image_io.write(tmp_path / "tiny.png", rgb[:10, :10])
    image_io.write(tmp_path / "small.png", rgb[:40, :40])
    return {
        "truncated.png": "truncated PNG",
        "notes.png": "not an image",
        "empty.jpg": "empty file",
        "missing.png": "no such file",
        "tiny.png": "10 x 10 pixels is too small to trace",
        "small.png": "too small to detect endpoints in",
    }


def test_bad_files_get_one_line_and_exit_2(tmp_path, capfd, scene):
    for name, why in _bad_files(tmp_path, scene.rgb).items():
        code = main([str(tmp_path / name)])
        out, err = capfd.readouterr()
        assert code == 2, (name, err)
        assert out == "" and err.count("\n") == 1, (name, err)  # one line, libpng's own lines kept out
        assert err.startswith(f"ltodo trace: {tmp_path / name}: ") and why in err, err


def test_bad_file_through_the_ltodo_command_has_no_traceback(tmp_path, scene):
    _bad_files(tmp_path, scene.rgb)
    for name in ("truncated.png", "notes.png"):
        run = subprocess.run(
            [sys.executable, "-m", "services.cli", "trace", str(tmp_path / name)],
            cwd=REPO,
            capture_output=True,
            text=True,
            timeout=600,
        )
        assert run.returncode == 2 and run.stdout == ""
        assert run.stderr.count("\n") == 1 and "Traceback" not in run.stderr, run.stderr


def test_trace_errors(tmp_path, capsys, scene):
    img = tmp_path / "scene.png"
    image_io.write(img, scene.rgb)
    assert main([str(img), "--start", "1,1"]) == 2
    assert "not on a cable" in capsys.readouterr().err
    assert main([str(img), "--start", "12;40"]) == 2
    assert "expected X,Y" in capsys.readouterr().err
    assert main([str(img), "--start", "200,200", "--overlay", str(tmp_path / "o.gif")]) == 2
    assert "use .png, .jpg or .jpeg" in capsys.readouterr().err and not (tmp_path / "o.gif").exists()


def test_size_limits_are_the_tracers_own():
    """MIN_SIDE and MIN_SIDE_ENDPOINTS are where trace_image starts to refuse (so the CLI's message
    comes before, not instead of, a working trace)."""
    y, x = np.mgrid[0:200, 0:200]
    picture = np.full((200, 200, 3), 180, np.uint8)
    picture[np.abs(y - x) < 3] = (20, 20, 200)  # a diagonal cable
    s = cli.MIN_SIDE
    trace_image(picture[:s, :s], [(s / 2, s / 2)], tracer="analytic")
    with pytest.raises(ValueError, match="too small"):
        trace_image(picture[: s - 1, : s - 1], [(s / 2, s / 2)], tracer="analytic")
    e = cli.MIN_SIDE_ENDPOINTS
    trace_image(picture[:e, :e], None, tracer="analytic")
    with pytest.raises(ValueError, match="too small"):
        trace_image(picture[: e - 1, : e - 1], None, tracer="analytic")


def test_topology_with_a_bad_image_gets_one_line(tmp_path, capfd):
    (tmp_path / "broken.png").write_bytes(b"\x89PNG\r\n\x1a\n" + bytes(40))
    doc = {"image": str(tmp_path / "broken.png"), "traces": [{"points": [[0, 0], [10, 0], [10, 10]]}]}
    (tmp_path / "t.json").write_text(json.dumps(doc))
    assert topology_main([str(tmp_path / "t.json")]) == 2
    out, err = capfd.readouterr()
    assert out == "" and err.count("\n") == 1
    assert err.startswith("ltodo topology: error: ") and "broken.png: truncated PNG" in err
