#!/usr/bin/env bash
# GTTP -> walk backward transfer table and curves from the committed runs (issue 27), launching nothing.
#   bash results/transfer-gttp-walk-backward/make.sh
set -euo pipefail
cd "$(dirname "$0")/../.."
MBRL=${MBRL:-.venv/bin/mbrl}
"$MBRL" transfer-compare --task ant-walk-backward --out results/transfer-gttp-walk-backward --steps 50000 --table-only
