"""Codec round trips of every message on shared vectors, within Python and across to Rust."""

from __future__ import annotations

import subprocess

import pytest

from ltodo_msgs import MESSAGES
from ltodo_msgs.vectors import sample, write_vectors
from tests.conftest import REPO

VECTORS = REPO / "tests" / "vectors"


def test_every_message_has_a_committed_vector_that_matches_the_schema():
    committed = {p.stem for p in VECTORS.glob("*.bin")}
    assert committed == set(MESSAGES), "run `python -m ltodo_msgs.vectors tests/vectors`"
    for name in MESSAGES:
        assert (VECTORS / f"{name}.bin").read_bytes() == sample(name).SerializeToString(), (
            f"{name}: committed vector is stale; run `python -m ltodo_msgs.vectors tests/vectors`"
        )


@pytest.mark.parametrize("name", sorted(MESSAGES))
def test_python_round_trip(name):
    data = (VECTORS / f"{name}.bin").read_bytes()
    msg = MESSAGES[name].FromString(data)
    assert msg == sample(name)
    assert msg.SerializeToString() == data
    assert msg.ListFields(), f"{name} sample is empty: the vector would test nothing"


def test_rust_decodes_python_bytes_and_python_decodes_rust_bytes(tmp_path, executor_bin):
    py_dir, rust_dir = tmp_path / "py", tmp_path / "rust"
    write_vectors(py_dir)
    subprocess.run(
        [str(executor_bin), "codec", "--in", str(py_dir), "--out", str(rust_dir)],
        check=True,
        capture_output=True,
        timeout=60,
    )
    assert {p.name for p in rust_dir.glob("*.bin")} == {p.name for p in py_dir.glob("*.bin")}
    for name, cls in MESSAGES.items():
        rust_bytes = (rust_dir / f"{name}.bin").read_bytes()
        assert cls.FromString(rust_bytes) == sample(name), name
        assert rust_bytes == (py_dir / f"{name}.bin").read_bytes(), f"{name}: encodings differ"


def test_rust_codec_rejects_garbage(tmp_path, executor_bin):
    src, out = tmp_path / "in", tmp_path / "out"
    src.mkdir()
    (src / "ltodo_msgs.JointMove.bin").write_bytes(b"\xff\xff\xff\xff")
    proc = subprocess.run(
        [str(executor_bin), "codec", "--in", str(src), "--out", str(out)], capture_output=True, timeout=60
    )
    assert proc.returncode != 0
    assert b"JointMove" in proc.stderr
