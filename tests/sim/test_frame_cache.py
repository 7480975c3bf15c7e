"""Frame caches keyed by the code and settings that made them: reused while both hold, rendered
afresh when either changes, never half-written."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from services.simulator import frame_cache
from services.simulator.frame_cache import cached_frames


class FakeRenderer:
    """Stands in for ``dataset`` (the real one takes seconds per frame): writes an index naming
    the code digest it ran under, and counts its calls."""

    def __init__(self) -> None:
        self.calls: list[Path] = []

    def __call__(self, tier, n, seed, out, width, height) -> Path:
        out = Path(out)
        out.mkdir(parents=True)
        index = {
            "tier": tier,
            "n": n,
            "seed": seed,
            "size": [width, height],
            "code": frame_cache.code_digest(),
        }
        (out / "index.json").write_text(json.dumps(index))
        self.calls.append(out)
        return out


def test_a_cache_from_other_code_is_rendered_afresh(tmp_path, monkeypatch):
    render = FakeRenderer()
    monkeypatch.setattr(frame_cache, "code_digest", lambda: "0ld0ld0ld0ld")
    old = cached_frames(tmp_path, "loops", 1000, 2, render=render)
    assert cached_frames(tmp_path, "loops", 1000, 2, render=render) == old  # same code: reused
    assert len(render.calls) == 1
    monkeypatch.setattr(frame_cache, "code_digest", lambda: "e1e1e1e1e1e1")  # the simulator changed
    new = cached_frames(tmp_path, "loops", 1000, 2, render=render)
    assert new != old and len(render.calls) == 2
    assert json.loads((new / "index.json").read_text())["code"] == "e1e1e1e1e1e1"


def test_other_settings_get_their_own_frames(tmp_path):
    render = FakeRenderer()
    dirs = {
        cached_frames(tmp_path, "loops", 1000, 2, render=render),
        cached_frames(tmp_path, "loops", 1001, 2, render=render),
        cached_frames(tmp_path, "loops", 1000, 3, render=render),
        cached_frames(tmp_path, "overhand", 1000, 2, render=render),
        cached_frames(tmp_path, "loops", 1000, 2, 516, 386, render=render),
    }
    assert len(dirs) == 5 and len(render.calls) == 5


def test_an_interrupted_render_leaves_nothing_that_looks_complete(tmp_path):
    def broken(tier, n, seed, out, width, height):
        Path(out).mkdir(parents=True)
        (Path(out) / "index.json").write_text("{}")  # written, then the run dies
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        cached_frames(tmp_path, "loops", 1000, 2, render=broken)
    render = FakeRenderer()
    cached_frames(tmp_path, "loops", 1000, 2, render=render)
    assert len(render.calls) == 1  # the half-written frames were not taken for finished ones


def _copy_sources(repo: Path) -> None:
    for part in ("services/simulator", "assets"):
        shutil.copytree(frame_cache.REPO / part, repo / part, ignore=shutil.ignore_patterns("__pycache__"))


def test_the_digest_follows_the_simulator_code_and_assets_only(tmp_path):
    digest = frame_cache.code_digest.__wrapped__  # uncached: the files change under it here
    _copy_sources(tmp_path)
    before = digest(tmp_path)
    (tmp_path / "notes.txt").write_text("not simulator code")
    assert digest(tmp_path) == before
    world = next((tmp_path / "services/simulator/world").glob("*.py"))
    world.write_text(world.read_text() + "\n# a change\n")
    changed = digest(tmp_path)
    assert changed != before
    urdf = tmp_path / "assets/table.urdf"
    urdf.write_text(urdf.read_text().replace("<robot", "<robot ", 1))
    assert digest(tmp_path) != changed
