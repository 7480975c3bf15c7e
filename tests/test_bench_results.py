"""Benchmarks write their section of BENCHMARKS.md, and the README's copy only when asked."""

from __future__ import annotations

from benchmarks import results


def _files(tmp_path):
    bench, readme = tmp_path / "BENCHMARKS.md", tmp_path / "README.md"
    readme.write_text("intro\n<!-- bench:sim -->\nold figures\n<!-- /bench:sim -->\nrest\n")
    return bench, readme


def test_a_benchmark_leaves_the_readme_alone_by_default(tmp_path, monkeypatch):
    bench, readme = _files(tmp_path)
    monkeypatch.setattr(results, "README", readme)
    before = readme.read_text()
    results.write_section("sim", "new figures", path=bench)
    assert "new figures" in bench.read_text()
    assert readme.read_text() == before


def test_readme_asked_for_gets_the_same_section(tmp_path, monkeypatch):
    bench, readme = _files(tmp_path)
    monkeypatch.setattr(results, "README", readme)
    monkeypatch.setattr(results, "mirror_readme", True)
    results.write_section("sim", "new figures", path=bench)
    text = readme.read_text()
    assert "new figures" in text and "old figures" not in text
    assert text.startswith("intro\n") and text.endswith("rest\n")
