#!/usr/bin/env bash
# Evolve a skill library, then fail the job unless the archive looks sane.
# Usage: PRESET=quick examples/evolve-and-check.sh OUT_DIR
set -euo pipefail
out=${1:?usage: $0 OUT_DIR}
preset=${PRESET:-quick}
mkdir -p "$out"

ucmesl evolve --preset "$preset" -o "$out/skills.h5"
ucmesl inspect-archive "$out/skills.h5" --json > "$out/report.json"

python3 - "$out/report.json" <<'PY'
import json
import sys

report = json.load(open(sys.argv[1]))
required = ("coverage", "qd_score", "filled", "iterations", "max_q", "normalization")
missing = [k for k in required if k not in report]
if missing:
    sys.exit(f"archive report lacks {', '.join(missing)}")
if not report["coverage"] > 0 or report["filled"] < 1:
    sys.exit(f"empty archive: coverage {report['coverage']}, {report['filled']} cells")
if report["iterations"] < 1:
    sys.exit(f"no iteration recorded: {report['iterations']}")
print(f"ok: {report['iterations']} iterations, coverage {report['coverage']:.1%}, "
      f"QD-score {report['qd_score']:.2f}")
PY
