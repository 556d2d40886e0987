#!/bin/bash
# Table 1 round 2 (issue 26): the commands that made results/table1-round2/ and checkpoints/ant-walk/,
# in order, from committed inputs only (the walking policies' snapshots under results/ant-walk-agents/).
# About 3.5 hours on one core in all (data 11 min, model 100 min, proposals 10 min, tables 75 min);
# each step is resumable. Usage: bash results/table1-round2/make.sh DATA_DIR   (run from the repository root)
set -euo pipefail
D=${1:?usage: make.sh DATA_DIR (the training logs go there, ~275 MB)}
export OMP_NUM_THREADS=1 MKL_NUM_THREADS=1
F=results/ant-walk-agents/ant-walk-forward-mpo-bc-s0/snapshots
B=results/ant-walk-agents/ant-walk-backward-mpo-bc-s0/snapshots

# 1. the logs: 600,000 transitions (300k per direction), Gaussian share 0.1, no SMC share
python results/table1-data/make_data.py --out "$D" --transitions 300000 --episode-steps 1000 --gaussian-share 0.1 \
  --workers 1 --smc-share 0 \
  --forward $F/policy-00050000.pt $F/policy-00100000.pt $F/policy-00150000.pt $F/policy-00200000.pt \
            $F/policy-00250000.pt $F/policy-00300000.pt $F/policy-00350000.pt \
  --backward $B/policy-00050000.pt $B/policy-00100000.pt $B/policy-00150000.pt $B/policy-00200000.pt \
             $B/policy-00250000.pt $B/policy-00300000.pt $B/policy-00350000.pt $B/policy-00400000.pt
MODEL_DATA=$(python -c "import json,sys; print(' '.join(json.load(open(sys.argv[1]))['model_data']))" "$D/manifest.json")

# 2. the model (both directions share dynamics and spec): the shipped one is the run at 20,000 steps (session 12
#    copied that checkpoint while the run went on); --resume to 70,000 gives the longer-trained one, which was
#    stopped by the sitting's deadline at 65,000 (its rows: model-65k-*/); the same with --activation silu
#    --steps 20000 is the activation comparison (activation/)
mbrl train-model --task ant-walk-forward --data $MODEL_DATA --out "$D/model-20k.pt" --steps 20000 --eval-every 1000 \
  --patience 10 --precision bf16 --compile --activation elu --seed 0
cp "$D/model-20k.pt" "$D/model.pt"
mbrl train-model --task ant-walk-forward --data $MODEL_DATA --out "$D/model.pt" --steps 70000 --eval-every 1000 \
  --patience 10 --precision bf16 --compile --activation elu --seed 0 --resume

# 3. one proposal per direction, from that direction's policy-sample logs, to early stopping
for dir in forward backward; do
  mbrl train-proposal --task ant-walk-$dir --data "$D"/$dir/*-sample.h5 --out "$D/proposal-$dir.pt" \
    --steps 100000 --eval-every 500 --patience 10 --seed 0
done

# 4. held-out episodes (seeds no training log used) and the open-loop errors
mbrl collect --task ant-walk-forward --policy checkpoint:$F/policy-00350000.pt --episodes 5 --episode-steps 1000 \
  --seed 1001 --out "$D/heldout/forward-350k-sample.h5"
mbrl collect --task ant-walk-backward --policy checkpoint:$B/policy-00400000.pt --episodes 5 --episode-steps 1000 \
  --seed 1002 --out "$D/heldout/backward-400k-sample.h5"
for dir in forward backward; do
  mbrl model-eval --model "$D/model.pt" --data "$D"/heldout/$dir-*-sample.h5 --horizon 30 --windows 500 \
    --baseline-steps 0 --json > results/table1-round2/model-eval-65k-$dir.json
done
git show 31ad76f:checkpoints/ant-walk/model.pt > "$D/shipped-model-before.pt"  # the model shipped before round 2
for dir in forward backward; do
  mbrl model-eval --model "$D/shipped-model-before.pt" --data "$D"/heldout/$dir-*-sample.h5 --horizon 30 \
    --windows 500 --baseline-steps 0 --json > results/table1-round2/model-eval-shipped-before-$dir.json
done

# 5. Table 1, 10 episodes x 100 steps, budget cheap: first with the model shipped before (its learned rows
#    are shipped-model-*/), then --resume with each new model, which keeps every row that does not use it
strip() {  # a model checkpoint without its resume state
  python -c "import sys; from mbrl_tools.core.artifacts import load_checkpoint as l, save_checkpoint as s
c = l(sys.argv[1], 'dynamics-model'); s(sys.argv[2], c['metadata'], {'model': c['state']['model']})" "$1" "$2"
}
table() {  # DIR [--resume]   (the near-optimal row: the agent whose snapshots made the data)
  mbrl plan-eval --task ant-walk-$1 --table --model checkpoints/ant-walk/model.pt \
    --agent-run results/ant-walk-agents/ant-walk-$1-mpo-bc-s0 \
    --proposal checkpoints/ant-walk/proposal-$1.pt --episodes 10 --episode-steps 100 --seed 0 --precision bf16 \
    --compile --workers 1 --out results/table1-round2/$1 "${@:2}"
}
cp "$D"/proposal-*.pt checkpoints/ant-walk/
for dir in forward backward; do table $dir; cp -r results/table1-round2/$dir results/table1-round2/shipped-model-$dir; done
strip "$D/model.pt" checkpoints/ant-walk/model.pt
for dir in forward backward; do table $dir --resume; cp -r results/table1-round2/$dir results/table1-round2/model-65k-$dir; done
strip "$D/model-20k.pt" checkpoints/ant-walk/model.pt
for dir in forward backward; do table $dir --resume; done
for dir in forward backward; do
  mbrl model-eval --model checkpoints/ant-walk/model.pt --data "$D"/heldout/$dir-*-sample.h5 --horizon 30 \
    --windows 500 --baseline-steps 0 --json > results/table1-round2/model-eval-$dir.json
done
mbrl plot results/table1-round2/forward/results.json --out docs/ant-walk-forward-table1.png --force
