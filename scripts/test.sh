#!/usr/bin/env bash
# The project's test command: set up, then the Rust tests and the Python tests.
# Extra arguments go to pytest (e.g. `bash scripts/test.sh -k executor`).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
export CARGO_TARGET_DIR=${CARGO_TARGET_DIR:-$HOME/.cache/ltodo/cargo-target}
source scripts/cxx-env.sh
echo "test: cargo test (executor-rs)"
(cd executor-rs && cargo test --release --locked)
echo "test: pytest"
.venv/bin/python -m pytest "$@"
