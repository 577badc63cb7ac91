#!/usr/bin/env bash
# The whole study at one preset (default lab): the MAP-Elites skill archive, the Single NEAT
# baseline, the learned selector, PPO and SAC, then Tables 1-2 (`evaluate --degradation all
# --trace` with every method), Table 3 (`ablate`), every figure and the report. Run the same
# command again after an interruption: the trainings continue from their checkpoints and
# finished stages are skipped. `ucmesl reproduce --preset P -o OUT_DIR` runs the same stages
# into the same files in one process (one training after the other).
# Usage: [PRESET=lab] [WORKERS=N] [NORM=paper|norm.h5] examples/full-study.sh OUT_DIR
# NORM is evolve's --norm (default: the App. A.1 pilot episodes in this simulator).
set -euo pipefail
out=${1:?usage: $0 OUT_DIR}
preset=${PRESET:-lab}
workers=(--workers "${WORKERS:-0}")
norm=()
if [ -n "${NORM:-}" ]; then norm=(--norm "$NORM"); fi
mkdir -p "$out"
log() { echo "[$(date -u +%H:%M:%S)] $*"; }

# Evolution: --resume starts a missing archive and continues a partial one.
log "skills (MAP-Elites)"
ucmesl evolve --preset "$preset" "${workers[@]}" "${norm[@]}" --resume -o "$out/skills.h5"
log "Single NEAT"
ucmesl evolve --preset "$preset" "${workers[@]}" "${norm[@]}" --mode single --resume \
  -o "$out/single.h5"

# The selector lives in the archive; --resume continues one that is there and starts one
# that is not.
selector() {
  log "learned selector"
  ucmesl train-selector "$out/skills.h5" --preset "$preset" --resume
}

baselines() {
  for algo in ppo sac; do
    log "$algo"
    if [ -s "$out/$algo.h5" ]; then
      ucmesl train-baseline "$algo" --resume -o "$out/$algo.h5"
    else
      ucmesl train-baseline "$algo" --preset "$preset" -o "$out/$algo.h5"
    fi
  done
}

# Each training runs on one core. PPO and SAC never read the archive, so unless WORKERS=1
# they train beside the selector, their output going to OUT/baselines.log.
if [ "${WORKERS:-0}" = 1 ] || [ "$(nproc)" -lt 2 ]; then
  selector
  baselines
else
  log "ppo and sac beside the selector: $out/baselines.log"
  baselines > "$out/baselines.log" 2>&1 &
  rl=$!
  # Leaving early (a failed selector, Ctrl-C) asks the running training to stop at its next
  # checkpoint, as Ctrl-C would, and waits for it.
  trap 'pkill -TERM -P "$rl" 2>/dev/null || true; wait "$rl" 2>/dev/null || true' EXIT
  selector
  if ! wait "$rl"; then
    echo "error: a baseline's training failed; see $out/baselines.log" >&2
    exit 1
  fi
  trap - EXIT
fi

log "Tables 1-2: every method at every degradation level"
# The same command continues an unfinished all.h5 and only shows a complete one.
ucmesl evaluate --preset "$preset" "${workers[@]}" --archive "$out/skills.h5" \
  --single "$out/single.h5" --ppo "$out/ppo.h5" --sac "$out/sac.h5" \
  --degradation all --trace -o "$out/all.h5" --json > "$out/all.json.tmp"
mv "$out/all.json.tmp" "$out/all.json"
log "Table 3: ablations"
ucmesl ablate "$out/skills.h5" --preset "$preset" "${workers[@]}" -o "$out/ablate.h5" \
  --json > "$out/ablate.json.tmp"
mv "$out/ablate.json.tmp" "$out/ablate.json"

log "figures: $out/figures"
fig="$out/figures"
mkdir -p "$fig"
ucmesl plot archive "$out/skills.h5" -o "$fig/archive.png" --force > /dev/null
ucmesl plot growth "$out/skills.h5" -o "$fig/growth.png" --force > /dev/null
ucmesl plot results "$out/all.h5" -o "$fig/results.png" --force > /dev/null
ucmesl plot ablation "$out/ablate.h5" -o "$fig/ablation.png" --force > /dev/null
ucmesl plot training "$out/skills.h5" "$out/ppo.h5" "$out/sac.h5" "$out/ablate.h5" \
  -o "$fig/training.png" --force > /dev/null
for method in learned rule; do  # Figure 1: episode 0 on rubble at level low
  ucmesl plot skill-usage "$out/all.h5" --method "$method" --family rubble \
    --degradation low -o "$fig/skill-usage-$method.png" --force > /dev/null
done
log "report: $out/report"
ucmesl report "$out/all.h5" "$out/ablate.h5" "$out/skills.h5" "$out/ppo.h5" "$out/sac.h5" \
  -o "$out/report" --force > /dev/null
log "done: $out"
