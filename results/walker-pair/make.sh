#!/usr/bin/env bash
# The walker-walk tables and curves from the committed metrics (issue 24, item 4).
#   bash results/walker-pair/make.sh CUT      CUT: env steps that every run reached
set -euo pipefail
cd "$(dirname "$0")/../.."
MBRL=${MBRL:-.venv/bin/mbrl}
cut=${1:?give the env steps every run reached}
R=results/walker-pair
# the pair, with the critic valuing unclipped policy samples (before b2369b4)
"$MBRL" runs-table $R/walker-walk-mpo-s0 $R/walker-walk-mpo-bc-s0 --max-env-steps "$cut" \
    --title "walker-walk, MPO vs MPO+BC (std fixed, epsilon_std 1e-4), $cut env steps" \
    --out $R/table-$((cut / 1000))k --force
"$MBRL" plot $R/walker-walk-mpo-s0 $R/walker-walk-mpo-bc-s0 --title "walker-walk (std fixed): MPO vs MPO+BC" \
    --out $R/curves.png --force
# the pair again, the critic valuing clip(a) (b2369b4)
"$MBRL" runs-table $R/walker-walk-mpo-clip-s{0,1} $R/walker-walk-mpo-bc-clip-s{0,1} --max-env-steps "$cut" \
    --title "walker-walk, MPO vs MPO+BC, critic on clipped actions (std fixed, epsilon_std 1e-4), $cut env steps" \
    --out $R/table-clip-$((cut / 1000))k --force
"$MBRL" plot $R/walker-walk-mpo-clip-s{0,1} $R/walker-walk-mpo-bc-clip-s{0,1} \
    --title "walker-walk, critic on clipped actions: MPO vs MPO+BC" --out $R/curves-clip.png --force
