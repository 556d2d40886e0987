#!/usr/bin/env bash
# The OP3 walking agent's table and curves from its committed metrics (issue 26, item 5).
#   bash results/op3-walk-agents/make.sh
set -euo pipefail
cd "$(dirname "$0")/../.."
MBRL=${MBRL:-.venv/bin/mbrl}
R=results/op3-walk-agents
"$MBRL" runs-table $R/op3-walk-forward-mpo-bc-s0 --max-env-steps 1000000 \
    --title "op3-walk-forward, MPO+BC, seed 0, 1000000 env steps" --out $R/table-1m --force
"$MBRL" plot $R/op3-walk-forward-mpo-bc-s0 --title "op3-walk-forward MPO+BC, seed 0" --out $R/curves.png --force
