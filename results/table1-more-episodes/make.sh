#!/bin/bash
# The shipped Ant walking model's Table 1 rows that the target compares (issue 26), on 50 episodes per
# row instead of round 3's 10: the pre-trained proposal alone, ground truth + SMC and learned model + SMC with it.
# Episode i has seed i in every row, so episodes 0-9 are round 3's. Session 17: about 20 min per direction,
# one torch thread, the two directions side by side.
# Usage: bash results/table1-more-episodes/make.sh   (run from the repository root; launches the runs)
set -euo pipefail
export OMP_NUM_THREADS=1 MKL_NUM_THREADS=1
MBRL=${MBRL:-.venv/bin/mbrl}
for dir in forward backward; do
  "$MBRL" plan-eval --task ant-walk-$dir --planner none,smc --model ground-truth,checkpoints/ant-walk/model.pt \
    --proposal checkpoints/ant-walk/proposal-$dir.pt --episodes 50 --episode-steps 100 --seed 0 --precision bf16 \
    --compile --workers 1 --out results/table1-more-episodes/$dir
done
"${PYTHON:-.venv/bin/python}" results/table1-more-episodes/targets.py > results/table1-more-episodes/targets.md
