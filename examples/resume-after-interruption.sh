#!/usr/bin/env bash
# A pre-emptible job: the same command starts the run and, after an interruption,
# continues it to the end.
# Usage: PRESET=quick [ITERS=N] examples/resume-after-interruption.sh OUT_DIR
set -euo pipefail
out=${1:?usage: $0 OUT_DIR}
preset=${PRESET:-quick}
mkdir -p "$out"
archive="$out/skills.h5"
# The run's length: ITERS, or the preset's map_elites.iterations.
target=${ITERS:-$(ucmesl config show --preset "$preset" --json \
  | python3 -c 'import json, sys; print(json.load(sys.stdin)["map_elites"]["iterations"])')}
job=(ucmesl evolve --preset "$preset" --iters "$target" --checkpoint-every 1 -o "$archive"
     --resume)

iterations() {  # iterations in the archive's last checkpoint (0 if there is none yet)
  ucmesl inspect-archive "$archive" --json 2>/dev/null \
    | python3 -c 'import json, sys; print(json.load(sys.stdin)["iterations"])' 2>/dev/null \
    || echo 0
}

"${job[@]}" &
pid=$!
# Checkpoints are written atomically: once the file is there, it holds one.
until [ -s "$archive" ]; do
  kill -0 "$pid" 2>/dev/null || break  # finished (or failed) before the first checkpoint
  sleep 0.2
done
kill -TERM "$pid" 2>/dev/null || true  # the pre-emption: evolve checkpoints and stops
status=0
wait "$pid" || status=$?
# 130: stopped at a checkpoint; 143: the signal came before or after evolve listened for it.
case $status in
  0 | 130 | 143) ;;
  *) echo "evolve failed with status $status" >&2; exit 1 ;;
esac
echo "stopped after $(iterations) of $target iterations"

"${job[@]}"  # the very same command continues it

reached=$(iterations)
if [ "$reached" -ne "$target" ]; then
  echo "the resumed run reached $reached of $target iterations" >&2
  exit 1
fi
echo "ok: $reached of $target iterations"
