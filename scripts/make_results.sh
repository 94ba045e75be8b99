#!/usr/bin/env bash
# Regenerate the results pages (about 45 min on 2 cores):
#   docs/results.md            all 101 eval episodes: expert, every model raw and refined with the
#                              `library` forecast, blending ablations (runs/results101/)
#   docs/results_forecasts.md  20 eval episodes: the forecast ablation (static, constant_velocity,
#                              library, oracle) for the baseline and the joint-space models (runs/results20f/)
# Figures go to docs/img/results_*.png and docs/img/forecasts_*.png.
#
#   bash scripts/make_results.sh               # run what is missing (run files that match are reused)
#   bash scripts/make_results.sh --no-resume   # re-run everything
#   bash scripts/make_results.sh --from-runs   # only rebuild pages and figures from the run files
#
# Extra arguments go to both runs of examples/compare_refinement.py.
set -euo pipefail
cd "$(dirname "$0")/.."
PY="${PYTHON:-.venv/bin/python}"
[ -x "$PY" ] || PY=python
export MPLBACKEND=Agg
"$PY" examples/compare_refinement.py --episodes 101 --forecasts library --out runs/results101 --figures docs/img \
    --prefix results_ --json runs/results101/rows.json --markdown docs/results.md "$@"
"$PY" examples/compare_refinement.py --episodes 20 --models joint-unet joint-transformer \
    --forecasts static constant_velocity library oracle --out runs/results20f --figures docs/img \
    --prefix forecasts_ --json runs/results20f/rows.json --markdown docs/results_forecasts.md "$@"
