"""The HTML episode report: what it holds, and that a real browser shows its frames."""

from __future__ import annotations

import numpy as np

from ltodo.viz.report import EpisodeReportData, ReportDecision, ReportFrame, render_html
from tests.viz import browser


def _png(img: np.ndarray) -> bytes:
    import cv2

    ok, buf = cv2.imencode(".png", img[:, :, ::-1])
    assert ok
    return buf.tobytes()


def _frame_image(seed: int) -> np.ndarray:
    """A picture no page background looks like: coloured blocks."""
    rng = np.random.default_rng(seed)
    blocks = rng.integers(0, 256, (8, 12, 3), dtype=np.uint8)
    return np.kron(blocks, np.ones((96, 86, 1), np.uint8))  # 768 x 1032


def _data(frames: int = 2) -> EpisodeReportData:
    d = ReportDecision(
        1,
        0,
        "knot",
        "3_1 <script>alert(1)</script>",
        "cage_pinch_dilation",
        "succeeded",
        "",
        0.8,
        {"trace": 0.4},
    )
    return EpisodeReportData(
        "Episode 1: untangle",
        {"scenario": "overhand", "seed": "1"},
        [
            ReportFrame(f"Frame {i + 1}", _png(_frame_image(i)), "image/png", "seen", [d])
            for i in range(frames)
        ],
        timings={"compute per action": [0.8, 1.2]},
    )


def test_the_page_holds_every_frame_and_decision_and_escapes_text():
    page = render_html(_data(3))
    assert page.count("<img ") == 3 and page.count('id="frame-') == 3
    assert "cage_pinch_dilation" in page and "median 1.00 s" in page
    assert "<script>alert(1)</script>" not in page and "&lt;script&gt;" in page


def test_a_headless_browser_shows_the_frames_without_console_errors(tmp_path):
    page = tmp_path / "report.html"
    data = _data(1)
    page.write_text(render_html(data))
    loaded = browser.load(page, width=1200, height=1400)
    assert loaded.console == [], loaded.console
    # the frame is drawn 1032 px wide: find it in the screenshot and compare it with the picture
    shot = loaded.screenshot.astype(int)
    want = _frame_image(0).astype(int)
    found = _locate(shot, want)
    assert found is not None, "the frame does not appear in the screenshot"
    y, x = found
    region = shot[y : y + want.shape[0], x : x + want.shape[1]]
    assert region.shape == want.shape
    assert np.abs(region - want).mean() < 3.0


def test_the_console_check_can_fail(tmp_path):
    """Control: a page with a script error is reported (so an empty console list means something)."""
    page = tmp_path / "broken.html"
    page.write_text("<!DOCTYPE html><html><body><script>notDefined();</script></body></html>")
    loaded = browser.load(page, width=400, height=300)
    assert any("notDefined" in m for m in loaded.console)


def _locate(shot: np.ndarray, want: np.ndarray) -> tuple[int, int] | None:
    """Top-left corner (row, col) of ``want`` in ``shot`` by template matching of its top-left
    corner; None when nothing matches closely."""
    import cv2

    res = cv2.matchTemplate(
        shot.astype(np.float32), want[:200, :200].astype(np.float32), cv2.TM_SQDIFF_NORMED
    )
    _min, _max, loc, _ = cv2.minMaxLoc(res)
    if _min > 0.01:
        return None
    return loc[1], loc[0]
