#!/usr/bin/env bash
# GTTP calibration (issue 24): plan-eval rows per (embodiment, curriculum offset c, episode
# length L), one results directory per cell under cells/. Skips cells already present
# (commit them as they finish; a later sitting runs the rest). Then: python3 table.py.
#   bash results/gttp-calibration/run.sh CELL...   CELL = EMB:C:L:ROWS[:POSES], ROWS = baseline | smc | cem
# POSES: a pose library under results/gttp-calibration/ by name (default: the built-in one), e.g.
# ant-walk-poses.h5, harvested from a walking agent's states (issue 24, item 2):
#   mbrl collect --task ant-walk-forward --episodes 3 --episode-steps 1000 --seed 31 --out FWD.h5 \
#       --policy checkpoint:results/ant-walk-agents/ant-walk-forward-mpo-bc-s0/snapshots/policy-00350000.pt
#   mbrl poses build --embodiment ant --count 1000 --from-log FWD.h5 --seed 0 \
#       --out results/gttp-calibration/ant-walk-poses.h5
# baseline: motionless (Gaussian std 0.01) and Gaussian std 0.5, 1, 2 alone, 4 episodes;
# smc / cem: ground truth + SMC / CEM with the Gaussian (std 1), 2 episodes, the cheap budget;
# smc-proposal: ground truth + SMC with the shipped GTTP proposal (builtin:EMB-gttp/proposal).
# paper-budget/: one 200-step ant-gttp episode of ground truth + SMC (Gaussian std 1) at each budget:
#   mbrl plan-eval --task ant-gttp --planner smc --proposal gaussian:1.0 --budget cheap|paper --episodes 1 \
#       --seed 21 --episode-steps 200 --workers 1 --out results/gttp-calibration/paper-budget/ant-c1-L200-smc-BUDGET
set -euo pipefail
cd "$(dirname "$0")/../.."
MBRL=${MBRL:-.venv/bin/mbrl}
export OMP_NUM_THREADS=1
for cell in "$@"; do
    IFS=: read -r emb c len rows poses <<< "$cell"
    out="results/gttp-calibration/cells/$emb-c$c-L$len-$rows${poses:+-${poses%.h5}}"
    library=()
    [ -n "$poses" ] && library=(--config "poses=results/gttp-calibration/$poses")
    if [ -f "$out/results.json" ]; then echo "skip $out (done)"; continue; fi
    case "$rows" in
        baseline) args=(--planner none --proposal gaussian:0.01,0.5,1.0,2.0 --episodes 4) ;;
        smc|cem) args=(--planner "$rows" --proposal gaussian:1.0 --episodes 2) ;;
        smc-proposal) args=(--planner smc --proposal "builtin:$emb-gttp/proposal" --episodes 2) ;;
        *) echo "unknown rows $rows" >&2; exit 2 ;;
    esac
    "$MBRL" plan-eval --task "$emb-gttp" "${args[@]}" --seed 21 --episode-steps "$len" \
        --config "curriculum_offset=$c" "${library[@]}" --workers 1 --out "$out"
done
