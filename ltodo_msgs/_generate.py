"""Generation of the ``*_pb2`` modules from ``proto/ltodo_msgs`` with grpcio-tools' bundled protoc.

Generation is keyed on a digest of the schema files, so an unchanged schema costs one hash at import,
and it holds an exclusive file lock so that many services starting at once generate only once.
"""

from __future__ import annotations

import fcntl
import hashlib
import os
from pathlib import Path

PACKAGE_DIR = Path(__file__).resolve().parent
PROTO_DIR = Path(os.environ.get("LTODO_PROTO_DIR", PACKAGE_DIR.parent / "proto")).resolve()
_STAMP = PACKAGE_DIR / ".stamp"


def proto_files() -> list[Path]:
    """The schema files, sorted, as absolute paths."""
    files = sorted((PROTO_DIR / "ltodo_msgs").glob("*.proto"))
    if not files:
        raise FileNotFoundError(f"no .proto files under {PROTO_DIR / 'ltodo_msgs'}")
    return files


def schema_digest() -> str:
    """sha256 over the names and bytes of every schema file."""
    h = hashlib.sha256()
    for path in proto_files():
        h.update(path.name.encode())
        h.update(b"\0")
        h.update(path.read_bytes())
    return h.hexdigest()


def _up_to_date(digest: str) -> bool:
    return _STAMP.exists() and _STAMP.read_text().strip() == digest


def generate(force: bool = False) -> bool:
    """Run protoc if the schemas changed (or ``force``); return True when files were written."""
    if not PROTO_DIR.is_dir():
        # An installed wheel ships the generated modules and no schemas: nothing to do.
        if any(PACKAGE_DIR.glob("*_pb2.py")):
            return False
        raise FileNotFoundError(f"proto directory {PROTO_DIR} not found and no generated modules")
    digest = schema_digest()
    if not force and _up_to_date(digest):
        return False
    from grpc_tools import protoc  # heavy import, only when generating

    lock_path = PACKAGE_DIR / ".lock"
    with open(lock_path, "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not force and _up_to_date(digest):
            return False
        args = [
            "protoc",
            f"-I{PROTO_DIR}",
            f"--python_out={PACKAGE_DIR.parent}",
            f"--pyi_out={PACKAGE_DIR.parent}",
            *[str(p) for p in proto_files()],
        ]
        code = protoc.main(args)
        if code != 0:
            raise RuntimeError(f"protoc failed with exit code {code}: {' '.join(args)}")
        _STAMP.write_text(digest + "\n")
    return True


def ensure_generated() -> None:
    """Generate when stale; called on import of :mod:`ltodo_msgs`."""
    generate(force=False)
