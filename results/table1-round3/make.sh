#!/bin/bash
# Table 1 round 3 (issue 26): two DAgger rounds on the round-2 model. The commands that made results/table1-round3/,
# in order, from committed inputs only (the walkers' snapshots under results/ant-walk-agents/ and the round-2 model
# and proposals, `git show 49ec06c:checkpoints/ant-walk/...`). About 75 min on one core beside another run
# (data 5 min, the planner's own states 13 min, the refit 45 min, the rows 12 min).
# Usage: bash results/table1-round3/make.sh DATA_DIR   (run from the repository root; DATA_DIR gets ~290 MB)
set -euo pipefail
D=${1:?usage: make.sh DATA_DIR}
export OMP_NUM_THREADS=1 MKL_NUM_THREADS=1
F=results/ant-walk-agents/ant-walk-forward-mpo-bc-s0/snapshots
B=results/ant-walk-agents/ant-walk-backward-mpo-bc-s0/snapshots
R2=$D/round2   # the round-2 model and proposals, the DAgger round's start
mkdir -p "$R2" "$D/dagger" "$D/heldout" "$D/eval"
for f in model proposal-forward proposal-backward; do git show 49ec06c:checkpoints/ant-walk/$f.pt > "$R2/$f.pt"; done

# 1. round 2's logs: 600,000 transitions of the walkers' snapshots (300k per direction, Gaussian share 0.1)
python results/table1-data/make_data.py --out "$D" --transitions 300000 --episode-steps 1000 --gaussian-share 0.1 \
  --workers 1 --smc-share 0 \
  --forward $F/policy-00050000.pt $F/policy-00100000.pt $F/policy-00150000.pt $F/policy-00200000.pt \
            $F/policy-00250000.pt $F/policy-00300000.pt $F/policy-00350000.pt \
  --backward $B/policy-00050000.pt $B/policy-00100000.pt $B/policy-00150000.pt $B/policy-00200000.pt \
             $B/policy-00250000.pt $B/policy-00300000.pt $B/policy-00350000.pt $B/policy-00400000.pt
MODEL_DATA=$(python -c "import json,sys; print(' '.join(json.load(open(sys.argv[1]))['model_data']))" "$D/manifest.json")

# 2. the planner's own states: the round-2 model + SMC + its proposal acting in the simulator (64 x 250 steps per
#    direction, 16,000 transitions each)
for dir in forward backward; do
  seed=$([ $dir = forward ] && echo 2001 || echo 2002)
  mbrl collect --task ant-walk-$dir \
    --policy planner:smc,model=$R2/model.pt,proposal=$R2/proposal-$dir.pt,samples=250,horizon=10,precision=bf16,compile=1 \
    --episodes 64 --episode-steps 250 --seed $seed --out "$D/dagger/$dir-learned-smc.h5"
done

# 3. held-out episodes (seeds no training log used), as in round 2
mbrl collect --task ant-walk-forward --policy checkpoint:$F/policy-00350000.pt --episodes 5 --episode-steps 1000 \
  --seed 1001 --out "$D/heldout/forward-350k-sample.h5"
mbrl collect --task ant-walk-backward --policy checkpoint:$B/policy-00400000.pt --episodes 5 --episode-steps 1000 \
  --seed 1002 --out "$D/heldout/backward-400k-sample.h5"

# 4. DAgger round 1, the refit: the round-2 model's weights and normaliser, 45,000 more steps on all 632,000 transitions
mbrl train-model --task ant-walk-forward --data $MODEL_DATA "$D/dagger/forward-learned-smc.h5" \
  "$D/dagger/backward-learned-smc.h5" --out "$D/model-dagger.pt" --init-from "$R2/model.pt" --steps 45000 \
  --eval-every 1000 --patience 10 --precision bf16 --compile --seed 0

strip() {  # a model checkpoint without its resume state
  python -c "import sys; from mbrl_tools.core.artifacts import load_checkpoint as l, save_checkpoint as s
c = l(sys.argv[1], 'dynamics-model'); s(sys.argv[2], c['metadata'], {'model': c['state']['model']})" "$1" "$2"
}
strip "$D/model-dagger.pt" "$D/eval/dagger1.pt"
heldout_errors() {  # MODEL OUT_PREFIX: open-loop errors on the held-out episodes, per direction
  for dir in forward backward; do
    mbrl model-eval --model "$1" --data "$D"/heldout/$dir-*-sample.h5 --horizon 30 --windows 500 \
      --baseline-steps 0 --json > "$2"-$dir.json
  done
}
table() {  # MODEL OUT_DIR: round 2's Table 1 with --resume, which re-runs the four learned rows with MODEL and
           # keeps the simulator, proposal-alone and near-optimal rows (the same 10 x 100-step episodes, seed 0)
  cp "$1" checkpoints/ant-walk/model.pt
  for dir in forward backward; do
    mkdir -p "$2/$dir"; cp -r results/table1-round2/$dir/. "$2/$dir/"
    mbrl plan-eval --task ant-walk-$dir --table --model checkpoints/ant-walk/model.pt \
      --agent-run results/ant-walk-agents/ant-walk-$dir-mpo-bc-s0 \
      --proposal checkpoints/ant-walk/proposal-$dir.pt --episodes 10 --episode-steps 100 --seed 0 --precision bf16 \
      --compile --workers 1 --out "$2/$dir" --resume
  done
}

# 5. round 1's model: its errors, its Table 1, and learned + SMC + pre-trained proposal for checkpoints of the refit
#    on the way (copies the sitting took of model-dagger.pt every 12 minutes while step 4 ran, `cp "$D/model-dagger.pt"
#    "$D/model-dagger-tN.pt"`, best weights at steps 13,000, 23,000 and 37,000; each stripped to $D/eval/dagger-tN.pt)
heldout_errors "$D/eval/dagger1.pt" results/table1-round3/dagger1/model-eval
table "$D/eval/dagger1.pt" results/table1-round3/dagger1
for dir in forward backward; do
  mbrl plan-eval --task ant-walk-$dir --planner smc \
    --model "$R2/model.pt,$D/eval/dagger1.pt,$D/eval/dagger-t1.pt,$D/eval/dagger-t2.pt,$D/eval/dagger-t3.pt" \
    --proposal checkpoints/ant-walk/proposal-$dir.pt --episodes 10 --episode-steps 100 --seed 0 --precision bf16 \
    --compile --workers 1 --out results/table1-round3/dagger1/checkpoints-$dir
done

# 6. DAgger round 2: round 1's model + SMC acting (64 x 250 steps per direction, seeds 3001 / 3002), then a refit from
#    round 1's model on all 664,000 transitions (the sitting's deadline stopped it at 41,000 of the 45,000 asked)
for dir in forward backward; do
  seed=$([ $dir = forward ] && echo 3001 || echo 3002)
  mbrl collect --task ant-walk-$dir \
    --policy planner:smc,model=$D/eval/dagger1.pt,proposal=$R2/proposal-$dir.pt,samples=250,horizon=10,precision=bf16,compile=1 \
    --episodes 64 --episode-steps 250 --seed $seed --out "$D/dagger/$dir-learned-smc-r2.h5"
done
mbrl train-model --task ant-walk-forward --data $MODEL_DATA "$D/dagger/forward-learned-smc.h5" \
  "$D/dagger/backward-learned-smc.h5" "$D/dagger/forward-learned-smc-r2.h5" "$D/dagger/backward-learned-smc-r2.h5" \
  --out "$D/model-dagger2.pt" --init-from "$D/eval/dagger1.pt" --steps 45000 --eval-every 1000 --patience 10 \
  --precision bf16 --compile --seed 0
strip "$D/model-dagger2.pt" "$D/eval/dagger2.pt"

# 7. round 2's model (shipped): its errors, the two rounds' learned + SMC + pre-trained rows side by side, its Table 1
heldout_errors "$D/eval/dagger2.pt" results/table1-round3/model-eval
for dir in forward backward; do
  mbrl plan-eval --task ant-walk-$dir --planner smc --model "$D/eval/dagger1.pt,$D/eval/dagger2.pt" \
    --proposal checkpoints/ant-walk/proposal-$dir.pt --episodes 10 --episode-steps 100 --seed 0 --precision bf16 \
    --compile --workers 1 --out results/table1-round3/dagger2-vs-dagger1-$dir
done
table "$D/eval/dagger2.pt" results/table1-round3
mbrl plot results/table1-round3/forward/results.json --out docs/ant-walk-forward-table1.png --force
