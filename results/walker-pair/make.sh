#!/usr/bin/env bash
# The walker-walk MPO vs MPO+BC table and curves from the committed metrics (issue 24, item 4).
#   bash results/walker-pair/make.sh CUT      CUT: env steps that every run reached
set -euo pipefail
cd "$(dirname "$0")/../.."
MBRL=${MBRL:-.venv/bin/mbrl}
cut=${1:?give the env steps every run reached}
R=results/walker-pair
runs=$(ls -d $R/walker-walk-*-s* | sort)
"$MBRL" runs-table $runs --max-env-steps "$cut" \
    --title "walker-walk, MPO vs MPO+BC (std fixed, epsilon_std 1e-4), $cut env steps" \
    --out $R/table-$((cut / 1000))k --force
"$MBRL" plot $runs --title "walker-walk (std fixed): MPO vs MPO+BC" --out $R/curves.png --force
