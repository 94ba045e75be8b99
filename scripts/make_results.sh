#!/usr/bin/env bash
# Regenerate the results page: run the closed-loop comparison and write docs/results.md,
# docs/img/results_*.png and runs/results/rows.json (run files in runs/results/).
#
#   bash scripts/make_results.sh            # the default comparison (5 eval episodes, every row)
#   bash scripts/make_results.sh --full     # all 101 eval episodes
#   bash scripts/make_results.sh --no-resume  # re-run configurations whose run files already match
#   bash scripts/make_results.sh --full --from-runs  # only rebuild page and figures from runs/results
#
# Extra arguments go to examples/compare_refinement.py.
set -euo pipefail
cd "$(dirname "$0")/.."
PY="${PYTHON:-.venv/bin/python}"
[ -x "$PY" ] || PY=python
export MPLBACKEND=Agg
exec "$PY" examples/compare_refinement.py --out runs/results --figures docs/img --prefix results_ \
    --json runs/results/rows.json --markdown docs/results.md "$@"
