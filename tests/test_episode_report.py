"""A real episode's recording, looked back at: its HTML report in a browser, its frames drawn, and
its decisions replayed offline. The whole stack (router, Rust executor, every service) runs as for
``ltodo episode``; the recorder writes the report itself when the episode's file closes."""

from __future__ import annotations

import numpy as np
import pytest

from services.episode_view import draw_step, episode_steps
from services.policy.replay import episode_from_recording, replay
from services.recorder.reader import open_recording
from tests.viz import browser

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def recorded(stack_runner, tmp_path_factory):
    run_dir = tmp_path_factory.mktemp("stack")
    with stack_runner(run_dir) as runner:  # stopped before the recording is read: its file closed
        _result, status, decisions = runner.run("D1", "overhand", 1, max_actions=1, timeout=3600)
    (path,) = sorted((run_dir / "recordings").glob("ltodo-*-ep1-*.mcap"))
    return path, status, decisions


def test_the_episode_file_holds_its_decisions_and_frames(recorded):
    path, status, decisions = recorded
    rec = open_recording(path)
    assert rec.metadata["ltodo.episode"]["scenario"] == "overhand"
    got = [m.message for m in rec.messages("ltodo/policy/decision")]
    assert [d.branch for d in got] == [d.branch for d in decisions]
    view = episode_steps(rec)
    assert len(view.steps) >= 1 and view.status.episode_id == status.episode_id
    assert view.steps[0].frame.rgb.width == 1032 and view.steps[0].topology


def test_the_report_is_written_and_shows_the_frames_in_a_browser(recorded, tmp_path):
    path, _status, _decisions = recorded
    report = path.with_suffix(".html")
    assert report.exists(), "the recorder wrote no report when the episode's file closed"
    loaded = browser.load(report, width=1200, height=1500)
    assert loaded.console == [], loaded.console
    first = draw_step(episode_steps(open_recording(path)).steps[0]).astype(np.float32)
    import cv2

    # the first frame, as drawn, is somewhere on the page at full size (JPEG in the page)
    shot = loaded.screenshot.astype(np.float32)
    res = cv2.matchTemplate(shot, first[300:500, 300:700], cv2.TM_SQDIFF_NORMED)
    best, _max, (x, y), _ = cv2.minMaxLoc(res)
    assert best < 0.02, f"the first frame is not on the page (best match {best:.3f})"


def test_replaying_the_recording_gives_the_same_decisions(recorded):
    path, _status, decisions = recorded
    result = replay(episode_from_recording(open_recording(path)))
    assert result.same, "\n".join(result.differences)
    assert [d.branch for d in result.decisions] == [d.branch for d in decisions]


def test_viz_draws_a_recorded_frame(recorded, tmp_path):
    import cv2

    from services.cli import main

    path, _status, _decisions = recorded
    out = tmp_path / "f1.png"
    assert main(["viz", str(path), "--frame", "1", "--out", str(out)]) == 0
    img = cv2.imread(str(out))
    assert img is not None and img.shape == (772, 1032, 3)
    plain = episode_steps(open_recording(path)).steps[0].frame
    raw = np.frombuffer(plain.rgb.data, np.uint8).reshape(772, 1032, 3)[:, :, ::-1]
    assert (np.abs(img.astype(int) - raw).sum(axis=2) > 60).mean() > 0.005  # marks were drawn on it
    assert main(["viz", str(path), "--frame", "99"]) == 2
