#!/usr/bin/env bash
# The Ant walking agents' table and curves from the committed metrics (issues 26 and 27: the
# committed walking policies that the data recipe and the transfer sources start from: forward
# and backward).
#   bash results/ant-walk-agents/make.sh
set -euo pipefail
cd "$(dirname "$0")/../.."
MBRL=${MBRL:-.venv/bin/mbrl}
R=results/ant-walk-agents
"$MBRL" runs-table $R/ant-walk-forward-mpo-bc-s0 --max-env-steps 350000 \
    --title "ant-walk-forward, MPO+BC, seed 0, 350000 env steps" --out $R/table-350k --force
"$MBRL" plot $R/ant-walk-forward-mpo-bc-s0 --title "ant-walk-forward MPO+BC, seed 0" --out $R/curves.png --force
"$MBRL" runs-table $R/ant-walk-backward-mpo-bc-s0 --max-env-steps 400000 \
    --title "ant-walk-backward, MPO+BC, seed 0, 400000 env steps" --out $R/table-backward-400k --force
"$MBRL" plot $R/ant-walk-backward-mpo-bc-s0 --title "ant-walk-backward MPO+BC, seed 0" --out $R/curves-backward.png --force
