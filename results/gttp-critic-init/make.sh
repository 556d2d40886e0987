#!/usr/bin/env bash
# The ant-gttp MPO+BC table of the critic-init arm (issue 24), from the committed metrics.
#   bash results/gttp-critic-init/make.sh
set -euo pipefail
cd "$(dirname "$0")/../.."
MBRL=${MBRL:-.venv/bin/mbrl}
R=results/gttp-critic-init
"$MBRL" runs-table $R/ant-gttp-mpo-bc-ci0-s0 $R/ant-gttp-mpo-bc-ci0-s1 --max-env-steps 200000 \
    --title "ant-gttp (offset 1, 500 steps), MPO+BC, critic from Q = 0 and on clipped actions, 200000 env steps" \
    --out $R/table-200k --force
"$MBRL" plot $R/ant-gttp-mpo-bc-ci0-s0 $R/ant-gttp-mpo-bc-ci0-s1 \
    --title "ant-gttp MPO+BC, critic from Q = 0 on clipped actions: mean ± s.e. over 2 seeds" \
    --out $R/curves.png --force
