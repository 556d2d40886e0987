#!/bin/bash
# The Ant walking model's training data at full size from the committed walking policies
# (results/*/ant-walk-{forward,backward}-*/policy.pt and their snapshots/policy-*.pt): 300,000
# transitions per direction, 1,000-step episodes, 10 % gaussian:1.0, 2 % ground-truth SMC with
# each policy as its proposal, the rest each policy's mean and samples. README.md says what each
# part is, the counts and the times; make_data.py --help lists the options.
#
#   results/table1-data/make_data.sh OUT [make_data.py options, e.g. --workers 16 --resume]
#
# Later options win (e.g. --transitions 20000 for a small run). OUT is refused if it holds the
# recipe's files already, unless --resume or --force. Logs go to OUT only: never commit them.
set -euo pipefail
out=${1:?usage: make_data.sh OUT [make_data.py options]}
shift
exec "${PYTHON:-python}" "$(dirname "$0")/make_data.py" --out "$out" --transitions 300000 --episode-steps 1000 \
    --gaussian-share 0.1 --smc-share 0.02 --smc-samples 250 --smc-horizon 10 "$@"
