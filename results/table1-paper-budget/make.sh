#!/bin/bash
# Issue 26's learned rows at the paper's planner budget (S 2000, H 30; the walking budget's τ 0.1): the shipped model
# + SMC + the direction's pre-trained proposal on Table 1's first 10 episodes (seed 0, 100 steps, as
# results/table1-more-episodes' episodes 0-9), and ground truth + SMC at the same budget on their first 5
# (`--resume --episodes 10` adds the rest). Session 19: the learned rows ~8 min per direction (466 ms per action), the
# simulator rows ~20 min per direction, one torch thread each, two at once. paired.py compares them by episode.
# Usage: bash results/table1-paper-budget/make.sh   (run from the repository root)
set -euo pipefail
export OMP_NUM_THREADS=1 MKL_NUM_THREADS=1
MBRL=${MBRL:-.venv/bin/mbrl}
O=results/table1-paper-budget
for dir in forward backward; do
  "$MBRL" plan-eval --task ant-walk-$dir --planner smc --model checkpoints/ant-walk/model.pt \
    --proposal checkpoints/ant-walk/proposal-$dir.pt --budget paper --episodes 10 --episode-steps 100 --seed 0 \
    --precision bf16 --compile --workers 1 --out $O/$dir
  "$MBRL" plan-eval --task ant-walk-$dir --planner smc --model ground-truth \
    --proposal checkpoints/ant-walk/proposal-$dir.pt --budget paper --episodes 5 --episode-steps 100 --seed 0 \
    --workers 1 --out $O/simulator-$dir
done
"${PYTHON:-.venv/bin/python}" $O/paired.py > $O/paired.md
