#!/usr/bin/env bash
# Measure the descriptor percentiles once (App. A.1), then evolve with them.
# Usage: PRESET=quick examples/normalize-then-evolve.sh OUT_DIR
set -euo pipefail
out=${1:?usage: $0 OUT_DIR}
preset=${PRESET:-quick}
mkdir -p "$out"

ucmesl normalize --preset "$preset" -o "$out/norm.h5"
ucmesl evolve --preset "$preset" --norm "$out/norm.h5" -o "$out/skills.h5"

# The archive must record the file it was normalised with.
ucmesl inspect-archive "$out/skills.h5" --json | python3 -c '
import json, sys
source = json.load(sys.stdin)["normalization"].get("source", "")
if source != sys.argv[1]:
    sys.exit(f"archive normalised with {source!r}, not {sys.argv[1]!r}")
print(f"ok: normalised with {source}")
' "$out/norm.h5"
