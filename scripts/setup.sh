#!/usr/bin/env bash
# Creates .venv (if missing) and installs hybrid_planner with everything the demo and tests need,
# then the system packages the tests need (scripts/system_deps.sh: headless Chromium, as root).
# The extras: all of them (`all`) and Ray (`cluster`, for the scale-out tests; docs/scale.md).
# Quiet: pip's output is shown only when a step fails (HP_VERBOSE=1 shows it always).
# A second run only checks: it reinstalls when pyproject.toml, the extras, the torch pin or the torch index
# changed since the last install (recorded in .venv/.hybrid_planner-installed), or with HP_REINSTALL=1.
# torch is installed first, pinned, because an unpinned torch would pull a multi-GB CUDA build:
#   HP_TORCH_INDEX_URL  the index torch comes from (default: pip's own configuration). On a plain PyPI
#                       setup use https://download.pytorch.org/whl/cpu for the CPU build.
#   HP_NO_SYSTEM_DEPS=1 skip scripts/system_deps.sh.   PYTHON: the interpreter for .venv (python3).
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
TORCH_VERSION=2.13.0
STAMP=.venv/.hybrid_planner-installed
EXTRAS=all,cluster

quiet() {  # run "$@"; print its output only if it fails
  if [ "${HP_VERBOSE:-0}" = 1 ]; then "$@"; return; fi
  local log rc=0
  log=$(mktemp)
  "$@" >"$log" 2>&1 || rc=$?
  if [ "$rc" != 0 ]; then echo "setup: failed: $*" >&2; cat "$log" >&2; fi
  rm -f "$log"
  return "$rc"
}

if [ ! -x .venv/bin/python ]; then
  "$PY" -m venv .venv
fi
. .venv/bin/activate
want="pyproject $(sha256sum pyproject.toml | cut -d' ' -f1); extras $EXTRAS; torch $TORCH_VERSION; index ${HP_TORCH_INDEX_URL:-pip config}; $(python -V 2>&1)"
if [ "${HP_REINSTALL:-0}" != 1 ] && [ -f "$STAMP" ] && [ "$(cat "$STAMP")" = "$want" ] \
    && python -I -c "import hybrid_planner, torch" 2>/dev/null; then
  echo "setup: already installed (pyproject.toml unchanged; HP_REINSTALL=1 reinstalls)"
else
  rm -f "$STAMP"
  echo "setup: installing into .venv (a few minutes the first time)"
  quiet python -m pip install --upgrade pip
  if ! python -I -c "import torch" 2>/dev/null; then
    quiet python -m pip install "torch==$TORCH_VERSION" ${HP_TORCH_INDEX_URL:+--index-url "$HP_TORCH_INDEX_URL"}
  fi
  quiet python -m pip install -e ".[$EXTRAS]"
  echo "$want" > "$STAMP"
fi
if [ "${HP_NO_SYSTEM_DEPS:-0}" != 1 ]; then
  bash scripts/system_deps.sh
fi
# the check (pybullet prints its build time on import: shown only if the check fails)
out=$(python -I -c "import hybrid_planner, pinocchio, coal, osqp, pybullet, torch; print('hybrid_planner', hybrid_planner.__version__, 'ready; torch', torch.__version__)" 2>&1) \
  || { echo "$out" >&2; exit 1; }
echo "$out" | tail -n 1
