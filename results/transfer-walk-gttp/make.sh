#!/usr/bin/env bash
# Walk forward -> GTTP transfer table and curves from the committed runs (issue 27), launching nothing.
#   bash results/transfer-walk-gttp/make.sh
set -euo pipefail
cd "$(dirname "$0")/../.."
MBRL=${MBRL:-.venv/bin/mbrl}
"$MBRL" transfer-compare --task ant-gttp --out results/transfer-walk-gttp --steps 50000 --table-only
