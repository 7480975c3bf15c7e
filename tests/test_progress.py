"""ltodo.progress: silent off a terminal, including a stream closed since import (pytest swaps
sys.stderr per test; the default used to be bound at import and then read closed)."""

from __future__ import annotations

import io
import sys

from ltodo.progress import progress


def test_a_closed_stream_is_no_terminal():
    s = io.StringIO()
    s.close()
    assert list(progress(range(3), "x", stream=s)) == [0, 1, 2]


def test_the_default_is_stderr_at_call_time(monkeypatch):
    s = io.StringIO()
    s.close()
    monkeypatch.setattr(sys, "stderr", s)
    assert list(progress(range(2), "x")) == [0, 1]
