"""Every docstring example runs with the tests: a module with ``>>>`` lines must lie under one of
pytest's ``testpaths`` (collected with ``--doctest-modules``, set in ``pyproject.toml``)."""

from __future__ import annotations

import tomllib

from tests.conftest import REPO


def test_every_module_with_an_example_is_collected():
    opts = tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["pytest"]["ini_options"]
    assert "--doctest-modules" in opts["addopts"].split()
    roots = [REPO / p for p in opts["testpaths"]]
    with_examples = [
        p
        for top in ("ltodo", "services", "benchmarks", "assets")
        for p in (REPO / top).rglob("*.py")
        if ">>> " in p.read_text()
    ]
    assert len(with_examples) >= 17
    missed = [
        str(p.relative_to(REPO)) for p in with_examples if not any(p == r or r in p.parents for r in roots)
    ]
    assert missed == []
