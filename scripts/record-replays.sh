#!/usr/bin/env bash
# Re-record the episodes that the replay tests (tests/replay/) play back, over the whole local stack
# (router, Rust executor, every service). Run it when a change of behaviour is intended: the replay
# tests then pass again with the new decisions, and `git diff --stat tests/replay/episodes` shows
# which episodes changed. Each line below: file name, scenario, seed, action budget.
set -euo pipefail
cd "$(dirname "$0")/.."
LTODO=${LTODO:-.venv/bin/ltodo}  # a command line (word-split), e.g. "python -m services.cli"
out=tests/replay/episodes
mkdir -p "$out"
# the replay plays frames, decisions and robot answers; the 250 Hz joint streams are left out so
# that each file stays small
export LTODO_SKIP=ltodo/executor/setpoint,ltodo/sim/robot_state,ltodo/sim/clock
while read -r name scenario seed actions; do
  [ -z "$name" ] && continue
  run=$(mktemp -d)
  echo "record-replays: $name ($scenario seed $seed, $actions actions)"
  # the episode's own verdict does not matter here (a failed untangling is as good a test), so
  # its exit status is not checked; a missing recording is
  $LTODO episode --scenario "$scenario" --seed "$seed" --max-actions "$actions" --run-dir "$run" \
    --port "${LTODO_RECORD_PORT:-7491}" > "$run/episode.log" 2>&1 || true
  file=$(ls "$run"/recordings/ltodo-*-ep1-*.mcap 2>/dev/null | head -1)
  if [ -z "$file" ]; then
    echo "record-replays: $name: no episode recording (log: $run/episode.log)" >&2
    tail -20 "$run/episode.log" >&2
    exit 1
  fi
  cp "$file" "$out/$name.mcap"
  echo "record-replays: $name: $(du -h "$out/$name.mcap" | cut -f1)"
  rm -rf "$run"
done <<'LIST'
overhand-1 overhand 1 1
knot_distractors-1 knot_distractors 1 1
loops-3 loops 3 2
LIST
