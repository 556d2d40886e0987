#!/bin/bash
# Table 1 round 4 (issue 26): round 3's shipped refit trained on to early stopping, and a third DAgger round.
# The commands that made results/table1-round4/, in order, after results/table1-round3/make.sh DATA_DIR (whose
# step 6 leaves DATA_DIR/model-dagger2.pt, the shipped model's run with its resume state). Session 16: the refit
# 56 min (19-20 steps/s), its errors and rows 8 min, beside a transfer run.
# Usage: bash results/table1-round4/make.sh DATA_DIR   (run from the repository root)
set -euo pipefail
D=${1:?usage: make.sh DATA_DIR}
export OMP_NUM_THREADS=1 MKL_NUM_THREADS=1
O=results/table1-round4
MODEL_DATA=$(python -c "import json,sys; print(' '.join(json.load(open(sys.argv[1]))['model_data']))" "$D/manifest.json")
DAGGER="$D/dagger/forward-learned-smc.h5 $D/dagger/backward-learned-smc.h5 $D/dagger/forward-learned-smc-r2.h5
  $D/dagger/backward-learned-smc-r2.h5"
SHIPPED=$D/eval/dagger2.pt   # round 3's step 6, stripped: checkpoints/ant-walk/model.pt (sha256 a2e5c1b6...)
strip() {  # a model checkpoint without its resume state
  python -c "import sys; from mbrl_tools.core.artifacts import load_checkpoint as l, save_checkpoint as s
c = l(sys.argv[1], 'dynamics-model'); s(sys.argv[2], c['metadata'], {'model': c['state']['model']})" "$1" "$2"
}
heldout_errors() {  # MODEL OUT_PREFIX: open-loop errors on the held-out episodes, per direction
  for dir in forward backward; do
    mbrl model-eval --model "$1" --data "$D"/heldout/$dir-*-sample.h5 --horizon 30 --windows 500 \
      --baseline-steps 0 --json > "$2"-$dir.json
  done
}
against_shipped() {  # MODEL OUT_PREFIX: learned + SMC + pre-trained proposal, the shipped model and MODEL side by side
  for dir in forward backward; do
    mbrl plan-eval --task ant-walk-$dir --planner smc --model "$SHIPPED,$1" \
      --proposal checkpoints/ant-walk/proposal-$dir.pt --episodes 10 --episode-steps 100 --seed 0 --precision bf16 \
      --compile --workers 1 --out "$2-$dir"
  done
}

# 1. the shipped model's run, resumed from its 41,000 steps with the step limit raised to 150,000: early stopping
#    (10 evaluations, 1,000 steps apart, without a better validation loss) ended it at 108,000, best at 98,000
mbrl train-model --task ant-walk-forward --data $MODEL_DATA $DAGGER --out "$D/model-dagger2.pt" --resume \
  --steps 150000 --eval-every 1000 --patience 10 --precision bf16 --compile --seed 0
strip "$D/model-dagger2.pt" "$D/eval/dagger2-converged.pt"
heldout_errors "$D/eval/dagger2-converged.pt" $O/model-eval
against_shipped "$D/eval/dagger2-converged.pt" $O/final-vs-41k
# its Table 1: round 3's tables with --resume, which re-runs the four learned rows with the model given
cp "$D/eval/dagger2-converged.pt" checkpoints/ant-walk/model.pt
for dir in forward backward; do
  mkdir -p $O/$dir; cp -r results/table1-round3/$dir/. $O/$dir/
  mbrl plan-eval --task ant-walk-$dir --table --model checkpoints/ant-walk/model.pt \
    --agent-run results/ant-walk-agents/ant-walk-$dir-mpo-bc-s0 \
    --proposal checkpoints/ant-walk/proposal-$dir.pt --episodes 10 --episode-steps 100 --seed 0 --precision bf16 \
    --compile --workers 1 --out $O/$dir --resume
done
git checkout checkpoints/ant-walk/model.pt   # not shipped: see README.md

# 2. DAgger round 3: the shipped model + SMC + its proposal acting (64 x 250 steps per direction, seeds 3101 / 3102:
#    also the shipped model's evaluation on 64 new episodes), then a refit from the shipped model on all 696,000
#    transitions
for dir in forward backward; do
  seed=$([ $dir = forward ] && echo 3101 || echo 3102)
  mbrl collect --task ant-walk-$dir \
    --policy planner:smc,model=$SHIPPED,proposal=checkpoints/ant-walk/proposal-$dir.pt,samples=250,horizon=10,precision=bf16,compile=1 \
    --episodes 64 --episode-steps 250 --seed $seed --out "$D/dagger/$dir-learned-smc-r3.h5"
done
mbrl train-model --task ant-walk-forward --data $MODEL_DATA $DAGGER "$D/dagger/forward-learned-smc-r3.h5" \
  "$D/dagger/backward-learned-smc-r3.h5" --out "$D/model-dagger3.pt" --init-from "$SHIPPED" --steps 45000 \
  --eval-every 1000 --patience 10 --precision bf16 --compile --seed 0
# (this session: stopped at 24,000 by a stopper meant for step 1, whose errors and rows are $O/dagger3/model-eval-*
#  and $O/dagger3/vs-41k-*; then the same command with --resume instead of --init-from went on to 45,000)
strip "$D/model-dagger3.pt" "$D/eval/dagger3.pt"
mkdir -p $O/dagger3/resumed
heldout_errors "$D/eval/dagger3.pt" $O/dagger3/resumed/model-eval
against_shipped "$D/eval/dagger3.pt" $O/dagger3/resumed/vs-41k
for dir in forward backward; do mbrl data info "$D/dagger/$dir-learned-smc-r3.h5" --json > $O/dagger3/collect-$dir.json; done
