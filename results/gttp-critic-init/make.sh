#!/usr/bin/env bash
# The ant-gttp MPO+BC tables of the critic-init arm (issue 24), from the committed metrics.
#   bash results/gttp-critic-init/make.sh
set -euo pipefail
cd "$(dirname "$0")/../.."
MBRL=${MBRL:-.venv/bin/mbrl}
R=results/gttp-critic-init
RUNS="$R/ant-gttp-mpo-bc-ci0-s0 $R/ant-gttp-mpo-bc-ci0-s1"
for cut_name in 200000:200k 1000000:1m; do
    cut=${cut_name%%:*} name=${cut_name##*:}
    "$MBRL" runs-table $RUNS --max-env-steps $cut \
        --title "ant-gttp (offset 1, 500 steps), MPO+BC, critic from Q = 0 and on clipped actions, $cut env steps" \
        --out $R/table-$name --force
done
"$MBRL" plot $RUNS \
    --title "ant-gttp MPO+BC, critic from Q = 0 on clipped actions: mean ± s.e. over 2 seeds" \
    --out $R/curves.png --force
