#!/usr/bin/env bash
# Build every image of the docker deployment from nothing on this machine, reusing what survives:
#
#   ltodo-base:bookworm     Debian bookworm with python3 and venv, made with mmdebstrap and
#                           `docker import` (no registry is needed; skipped when --base is given)
#   ltodo-runtime:bookworm  libc6, libgcc-s1, libstdc++6 only (mmdebstrap's extract variant): the
#                           executor's base, ~15 MB
#   ltodo-python:dev        every Python service and the router (onnxruntime serving, no torch, so
#                           no CUDA libraries), on BASE
#   ltodo-executor:dev      the executor binary on the runtime base
#
# Usage: scripts/build-images.sh [--base IMAGE] [--runtime-base IMAGE] [--rebuild-bases]
#   --base IMAGE          a stock base instead of ltodo-base, e.g. python:3.11-slim-bookworm
#                         (anything with python3 >= 3.11 and its venv module; LTODO_BASE_IMAGE)
#   --runtime-base IMAGE  e.g. debian:bookworm-slim (LTODO_RUNTIME_BASE_IMAGE)
#
# Caches: the Python wheels are downloaded by pip inside BASE with this machine's pip cache
# mounted (~/.cache/pip), into ~/.cache/ltodo/wheels/<base>; the executor is the release build of
# scripts/setup.sh in $CARGO_TARGET_DIR (built here when missing), so image rebuilds compile and
# download nothing that has not changed. Docker's layer cache keeps the rest.
set -euo pipefail
cd "$(dirname "$0")/.."

BASE=${LTODO_BASE_IMAGE:-}
RUNTIME_BASE=${LTODO_RUNTIME_BASE_IMAGE:-}
REBUILD_BASES=0
while [ $# -gt 0 ]; do
  case "$1" in
    --base) BASE=$2; shift 2 ;;
    --runtime-base) RUNTIME_BASE=$2; shift 2 ;;
    --rebuild-bases) REBUILD_BASES=1; shift ;;
    -h|--help) sed -n '2,21p' "$0"; exit 0 ;;
    *) echo "build-images: unknown argument $1 (see --help)" >&2; exit 2 ;;
  esac
done

need() { command -v "$1" >/dev/null 2>&1 || { echo "build-images: '$1' not found: $2" >&2; exit 1; }; }
need docker "install Docker Engine"
docker info >/dev/null 2>&1 || { echo "build-images: the Docker daemon does not answer (is it running?)" >&2; exit 1; }
start=$(date +%s)
SUITE=bookworm
MIRROR=${LTODO_DEBIAN_MIRROR:-http://deb.debian.org/debian}
PY=${PYTHON:-python3}
[ -x .venv/bin/python ] && PY=.venv/bin/python

# A base made with mmdebstrap carries the hash of its recipe as a label: a changed recipe rebuilds it.
debian_base() {  # tag variant packages
  local tag=$1 variant=$2 packages=$3
  local recipe
  recipe=$(printf '%s %s %s %s' "$SUITE" "$variant" "$packages" "$MIRROR" | sha256sum | cut -c1-16)
  if [ "$REBUILD_BASES" = 0 ] && [ "$(docker image inspect -f '{{index .Config.Labels "ltodo.recipe"}}' "$tag" 2>/dev/null)" = "$recipe" ]; then
    echo "build-images: $tag is up to date (recipe $recipe)"
    return
  fi
  if ! command -v mmdebstrap >/dev/null 2>&1; then
    if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then
      echo "build-images: installing mmdebstrap (Debian)"
      DEBIAN_FRONTEND=noninteractive apt-get install -y -q mmdebstrap >/dev/null \
        || { apt-get update -q >/dev/null && DEBIAN_FRONTEND=noninteractive apt-get install -y -q mmdebstrap >/dev/null; }
    else
      echo "build-images: mmdebstrap not found (Debian: apt-get install mmdebstrap), or pass --base IMAGE" >&2
      exit 1
    fi
  fi
  local tar
  tar=$(mktemp --suffix=.tar)
  echo "build-images: mmdebstrap $SUITE ($variant: $packages) -> $tag"
  mmdebstrap --quiet --variant="$variant" --include="$packages" \
    --aptopt='Acquire::Languages "none"' \
    --dpkgopt='path-exclude=/usr/share/doc/*' --dpkgopt='path-exclude=/usr/share/man/*' \
    --dpkgopt='path-exclude=/usr/share/locale/*' --dpkgopt='path-exclude=/usr/share/info/*' \
    "$SUITE" "$tar" "$MIRROR"
  docker import --change "LABEL ltodo.recipe=$recipe" \
    --change 'ENV PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin' \
    --change 'ENV LANG=C.UTF-8' "$tar" "$tag" >/dev/null
  rm -f "$tar"
}

if [ -z "$BASE" ]; then
  BASE=ltodo-base:$SUITE
  debian_base "$BASE" apt "python3,python3-venv,ca-certificates,libgomp1"
fi
if [ -z "$RUNTIME_BASE" ]; then
  RUNTIME_BASE=ltodo-runtime:$SUITE
  debian_base "$RUNTIME_BASE" extract "libc6,libgcc-s1,libstdc++6"
fi

# Wheels of the serving dependencies (pyproject's, without the training extra), fetched by the
# base's own pip and python so that they fit the image, with the machine's pip cache mounted.
WHEELS=docker/.wheels
rm -rf "$WHEELS" && mkdir -p "$WHEELS" "$HOME/.cache/pip"  # afresh from the pip cache: only what this build uses
"$PY" - "$WHEELS/requirements.txt" <<'EOF'
import sys, tomllib
deps = tomllib.load(open("pyproject.toml", "rb"))["project"]["dependencies"]
serving = sorted({d for d in deps if not d.lower().startswith(("torch", "nvidia"))})
open(sys.argv[1], "w").write("\n".join(serving) + "\n")
EOF
# The versions the tests ran with here (the venv scripts/setup.sh made), as constraints, so the
# images serve what was tested; without a venv, the newest that pyproject allows.
: > "$WHEELS/constraints.txt"
if [ -x .venv/bin/pip ]; then
  .venv/bin/pip freeze --exclude-editable | grep -viE '^(torch|nvidia|triton)' > "$WHEELS/constraints.txt" || true
fi
echo "build-images: wheels for $BASE (pip cache: ~/.cache/pip)"
# Behind a TLS-inspecting proxy the host trusts its CA through PIP_CERT / SSL_CERT_FILE: the
# container's pip is given the same bundle (read-only), and the proxy variables pass through.
CA=()
for f in "${PIP_CERT:-}" "${SSL_CERT_FILE:-}"; do
  if [ -n "$f" ] && [ -f "$f" ]; then CA=(-v "$f:/etc/ltodo-host-ca.crt:ro" -e PIP_CERT=/etc/ltodo-host-ca.crt); break; fi
done
docker run --rm "${CA[@]}" -e HTTPS_PROXY -e HTTP_PROXY -e NO_PROXY -e https_proxy -e http_proxy -e no_proxy \
  -v "$HOME/.cache/pip:/root/.cache/pip" -v "$PWD/$WHEELS:/wheels" "$BASE" sh -c \
  'python3 -m venv /tmp/venv && /tmp/venv/bin/pip install -q --disable-pip-version-check -U pip >/dev/null \
   && /tmp/venv/bin/pip wheel -q --disable-pip-version-check -w /wheels -r /wheels/requirements.txt \
   && chown -R '"$(id -u):$(id -g)"' /wheels'
if ls "$WHEELS" | grep -qiE '^(torch|nvidia)'; then
  echo "build-images: a torch or CUDA wheel reached the serving wheels: $(ls "$WHEELS" | grep -iE '^(torch|nvidia)')" >&2
  exit 1
fi

# The executor: the release build setup.sh makes (compiled here when missing or stale).
export CARGO_TARGET_DIR=${CARGO_TARGET_DIR:-$HOME/.cache/ltodo/cargo-target}
if command -v cargo >/dev/null 2>&1; then
  source scripts/cxx-env.sh
  echo "build-images: executor-rs (release) in $CARGO_TARGET_DIR"
  (cd executor-rs && cargo build --release --locked -q)
fi
EXE=$CARGO_TARGET_DIR/release/executor-rs
[ -x "$EXE" ] || { echo "build-images: no executor binary at $EXE (install Rust, or run scripts/setup.sh)" >&2; exit 1; }
mkdir -p docker/.bin
cp "$EXE" docker/.bin/executor-rs

echo "build-images: ltodo-python:dev on $BASE"
docker build -q -f docker/python.Dockerfile --build-arg BASE_IMAGE="$BASE" -t ltodo-python:dev . >/dev/null
echo "build-images: ltodo-executor:dev on $RUNTIME_BASE"
docker build -q -f docker/executor.Dockerfile --build-arg BASE_IMAGE="$RUNTIME_BASE" -t ltodo-executor:dev . >/dev/null

# Smoke checks: the executor runs on its base (its libraries are there), the Python image imports
# the services with no torch in it.
docker run --rm ltodo-executor:dev --version >/dev/null \
  || { echo "build-images: the executor does not start on $RUNTIME_BASE (missing libraries?)" >&2; exit 1; }
docker run --rm --entrypoint python ltodo-python:dev -c \
  'import importlib.util as u, services.perception.service, services.topology.service, services.simulator.service, services.policy.service; assert u.find_spec("torch") is None, "torch in the serving image"' \
  || { echo "build-images: the Python image cannot import its services" >&2; exit 1; }
docker image ls --format '{{.Repository}}:{{.Tag}}  {{.Size}}' | grep -E '^ltodo-' | sort
echo "build-images: done in $(( $(date +%s) - start )) s"
