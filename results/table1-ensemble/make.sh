#!/bin/bash
# Issue 26's K = 5 TS-infinity ensemble (the paper's PETS ablation, appendix F.1) beside the shipped model.
# Each member: `train-model --stochastic` (Gaussian outputs, one-step NLL on its own random half of every batch)
# with its own seed, initialisation, validation split and normaliser, on the shipped model's 696,000 transitions
# (round 3's data + DAgger rounds 1-3); joined with `mbrl join-ensemble`; then the rows the targets compare on the
# 50 episodes of results/table1-more-episodes (kept with --resume: the proposal alone, ground truth + SMC and the
# shipped model + SMC), with the ensemble and its first member alone added.
# Usage: bash results/table1-ensemble/make.sh DATA_DIR   (from the repository root; DATA_DIR as made by
#   results/table1-round3/make.sh and results/table1-round4/make.sh, with their dagger/ and heldout/ logs)
# Session 19: each member 34-37 min on one torch thread (two at once), the rows ~10 min per direction.
set -euo pipefail
D=${1:?DATA_DIR}
export OMP_NUM_THREADS=1 MKL_NUM_THREADS=1
MBRL=${MBRL:-.venv/bin/mbrl}
O=results/table1-ensemble
MODEL_DATA=$(python -c "import json,sys; print(' '.join(json.load(open(sys.argv[1]))['model_data']))" "$D/manifest.json")
DATA="$MODEL_DATA $D/dagger/forward-learned-smc.h5 $D/dagger/backward-learned-smc.h5 $D/dagger/forward-learned-smc-r2.h5
  $D/dagger/backward-learned-smc-r2.h5 $D/dagger/forward-learned-smc-r3.h5 $D/dagger/backward-learned-smc-r3.h5"

# 1. five members (this session: seeds 1, 3, 5 in one slot, 2, 4 in the other)
for k in 1 2 3 4 5; do
  "$MBRL" train-model --task ant-walk-forward --data $DATA --out "$D/ensemble/member-$k.pt" --stochastic --seed $k \
    --activation elu --steps 36000 --eval-every 1000 --patience 10 --precision bf16 --compile
done

# 2. the ensemble
"$MBRL" join-ensemble "$D"/ensemble/member-{1,2,3,4,5}.pt --out "$D/ensemble/ensemble.pt"

# 3. open-loop errors on round 3's held-out episodes: the ensemble, its first member, the shipped model
for dir in forward backward; do
  "$MBRL" model-eval --model "$D/ensemble/ensemble.pt" --data "$D"/heldout/$dir-*-sample.h5 --horizon 30 \
    --windows 500 --baseline-steps 0 --json > $O/model-eval-ensemble-$dir.json
  "$MBRL" model-eval --model "$D/ensemble/member-1.pt" --data "$D"/heldout/$dir-*-sample.h5 --horizon 30 \
    --windows 500 --baseline-steps 0 --json > $O/model-eval-member-1-$dir.json
done

# 4. the rows, on the 50 episodes of results/table1-more-episodes (its three rows kept)
for dir in forward backward; do
  mkdir -p $O/$dir && cp results/table1-more-episodes/$dir/results.* $O/$dir/
  "$MBRL" plan-eval --task ant-walk-$dir --planner none,smc \
    --model ground-truth,checkpoints/ant-walk/model.pt,"$D/ensemble/ensemble.pt","$D/ensemble/member-1.pt" \
    --proposal checkpoints/ant-walk/proposal-$dir.pt --episodes 50 --episode-steps 100 --seed 0 --precision bf16 \
    --compile --workers 1 --out $O/$dir --resume
done
"${PYTHON:-.venv/bin/python}" $O/targets.py > $O/targets.md
