#!/usr/bin/env bash
# The tables and curves of results/gttp-runs from the committed metrics (issue 24).
#   bash results/gttp-runs/make.sh CUT      CUT: env steps that every MPC+MPO+BC seed reached
set -euo pipefail
cd "$(dirname "$0")/../.."
MBRL=${MBRL:-.venv/bin/mbrl}
cut=${1:?give the env steps every run reached}
R=results/gttp-runs
"$MBRL" runs-table $R/ant-gttp-mpo-bc-s0 $R/ant-gttp-mpo-bc-s1 --max-env-steps 200000 \
    --title "ant-gttp (curriculum offset 1, 500 steps), MPO+BC, 200000 env steps" --out $R/table-mpo-bc-200k --force
"$MBRL" runs-table $R/ant-gttp-mpo-bc-s0 $R/ant-gttp-mpo-bc-s1 $R/ant-gttp-mpc-mpo-bc-s0 $R/ant-gttp-mpc-mpo-bc-s1 \
    --max-env-steps "$cut" --title "ant-gttp (curriculum offset 1, 500 steps), MPO+BC vs MPC+MPO+BC, $cut env steps" \
    --out $R/table-$((cut / 1000))k --force
"$MBRL" plot $R/ant-gttp-mpo-bc-s0 $R/ant-gttp-mpo-bc-s1 $R/ant-gttp-mpc-mpo-bc-s0 $R/ant-gttp-mpc-mpo-bc-s1 \
    --title "ant-gttp (offset 1, 500 steps): mean ± s.e. over 2 seeds" --out $R/curves.png --force
