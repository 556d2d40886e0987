#!/usr/bin/env bash
# The GTTP transfer source's table and curves from its committed metrics (issue 27): the
# mpc-mpo-bc --train-proposal run whose 100k snapshots are checkpoints/ant-gttp/.
#   bash results/gttp-transfer-source/make.sh
set -euo pipefail
cd "$(dirname "$0")/../.."
MBRL=${MBRL:-.venv/bin/mbrl}
R=results/gttp-transfer-source
"$MBRL" runs-table $R/ant-gttp-mpc-mpo-bc-from1m-s0 --max-env-steps 100000 \
    --title "ant-gttp MPC+MPO+BC from the 1M MPO+BC policy, seed 0, 100000 env steps" --out $R/table-100k --force
"$MBRL" plot $R/ant-gttp-mpc-mpo-bc-from1m-s0 --title "ant-gttp MPC+MPO+BC from the 1M MPO+BC policy, seed 0" \
    --out $R/curves.png --force
