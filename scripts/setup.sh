#!/usr/bin/env bash
# Set up everything the project needs on a fresh machine, and reuse what is already there:
# a virtualenv in .venv (pip's cache makes reinstalling cheap), the generated Python bindings, and a
# release build of executor-rs in $CARGO_TARGET_DIR (default ~/.cache/ltodo/cargo-target, outside
# the clone, so clean clones on one machine share one build).
set -euo pipefail
cd "$(dirname "$0")/.."

need() { command -v "$1" >/dev/null 2>&1 || { echo "setup: '$1' not found: $2" >&2; exit 1; }; }
PY=${PYTHON:-python3}
need "$PY" "install CPython >= 3.11"
need cargo "install Rust (rustup) to build executor-rs"
need c++ "install a C++ compiler (Debian: build-essential); the ruckig crate compiles C++"

# Headless Chromium (Debian's package) for the test that opens the HTML episode report in a real
# browser; installed here when this user can (root or password-less sudo), else that test skips
# (CI sets LTODO_REQUIRE_BROWSER=1, which turns the skip into a failure).
if ! command -v chromium >/dev/null 2>&1 && command -v apt-get >/dev/null 2>&1; then
  if [ "$(id -u)" = 0 ]; then SUDO=""; elif sudo -n true 2>/dev/null; then SUDO="sudo -n"; else SUDO=none; fi
  if [ "$SUDO" != none ]; then
    echo "setup: installing chromium (Debian) for the browser test of the episode report"
    $SUDO env DEBIAN_FRONTEND=noninteractive apt-get install -y -q chromium >/dev/null \
      || { $SUDO apt-get update -q >/dev/null && $SUDO env DEBIAN_FRONTEND=noninteractive apt-get install -y -q chromium >/dev/null; } \
      || echo "setup: could not install chromium; the browser test will be skipped" >&2
  else
    echo "setup: no chromium and no root: the browser test of the episode report will be skipped" >&2
  fi
fi

if [ ! -x .venv/bin/python ]; then
  echo "setup: creating .venv"
  "$PY" -m venv .venv
fi
echo "setup: installing Python packages (editable, with dev extras)"
.venv/bin/python -m pip install --disable-pip-version-check -q -e ".[dev]"
.venv/bin/python -m ltodo_msgs

export CARGO_TARGET_DIR=${CARGO_TARGET_DIR:-$HOME/.cache/ltodo/cargo-target}
source scripts/cxx-env.sh
echo "setup: building executor-rs (release) and its test binaries in $CARGO_TARGET_DIR"
# One build: the test binaries share every dependency with the executor (Cargo.toml turns on the
# features the dev-dependencies would add), so building them here costs only the crate's own test
# targets, and `cargo test --release` in scripts/test.sh compiles nothing.
(cd executor-rs && cargo build --release --locked && cargo test --release --locked --no-run -q)
echo "setup: done (executor: $CARGO_TARGET_DIR/release/executor-rs)"
