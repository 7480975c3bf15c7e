#!/usr/bin/env bash
# The compose test stage: build every image (scripts/build-images.sh, reusing what survives), then
# run the deployment tests (tests/compose) against compose.yaml, then the compose scaling
# benchmark (-> BENCHMARKS.md, section scaling-compose). `.ci/run` calls it when a Docker engine is
# present. Extra arguments go to pytest.
set -euo pipefail
cd "$(dirname "$0")/.."
[ -x .venv/bin/python ] || bash scripts/setup.sh
bash scripts/build-images.sh
echo "test-compose: pytest tests/compose"
LTODO_COMPOSE=1 .venv/bin/python -m pytest tests/compose -v -p no:cacheprovider "$@"
echo "test-compose: ltodo bench scaling --compose"
.venv/bin/ltodo bench scaling --compose --requests 24
