#!/usr/bin/env bash
# GTTP calibration (issue 24): plan-eval rows per (embodiment, curriculum offset c, episode
# length L), one results directory per cell under cells/. Skips cells already present
# (commit them as they finish; a later sitting runs the rest). Then: python3 table.py.
#   bash results/gttp-calibration/run.sh CELL...   CELL = EMB:C:L:ROWS, ROWS = baseline | smc | cem
# baseline: motionless (Gaussian std 0.01) and Gaussian std 0.5, 1, 2 alone, 4 episodes;
# smc / cem: ground truth + SMC / CEM with the Gaussian (std 1), 2 episodes, the cheap budget.
set -euo pipefail
cd "$(dirname "$0")/../.."
MBRL=${MBRL:-.venv/bin/mbrl}
export OMP_NUM_THREADS=1
for cell in "$@"; do
    IFS=: read -r emb c len rows <<< "$cell"
    out="results/gttp-calibration/cells/$emb-c$c-L$len-$rows"
    if [ -f "$out/results.json" ]; then echo "skip $out (done)"; continue; fi
    case "$rows" in
        baseline) args=(--planner none --proposal gaussian:0.01,0.5,1.0,2.0 --episodes 4) ;;
        smc|cem) args=(--planner "$rows" --proposal gaussian:1.0 --episodes 2) ;;
        *) echo "unknown rows $rows" >&2; exit 2 ;;
    esac
    "$MBRL" plan-eval --task "$emb-gttp" "${args[@]}" --seed 21 --episode-steps "$len" \
        --config "curriculum_offset=$c" --workers 1 --out "$out"
done
