#!/usr/bin/env bash
# Creates .venv (if missing) and installs hybrid_planner with everything the demo and tests need.
# Idempotent: a second run only checks. torch is pinned to the CPU build first, because an
# unpinned torch would pull a multi-GB CUDA build.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
  "$PY" -m venv .venv
fi
. .venv/bin/activate
python -m pip install -q --upgrade pip 2>&1 | grep -v '^WARNING: Location' || true
python -c "import torch" 2>/dev/null || python -m pip install -q torch==2.13.0 2>&1 | grep -v '^WARNING: Location' || true
python -m pip install -q -e ".[all]" 2>&1 | grep -v '^WARNING: Location' || true
python -c "import hybrid_planner, pinocchio, coal, osqp, pybullet, torch; print('hybrid_planner', hybrid_planner.__version__, 'ready; torch', torch.__version__)"
