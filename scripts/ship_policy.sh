#!/usr/bin/env bash
# Ship a trained run folder as a package checkpoint and write its model card.
#   bash scripts/ship_policy.sh joint-transformer [runs/joint-transformer]
# Copies model.safetensors + config.json (+ history.json, the training curves' data) into
# hybrid_planner/checkpoints/<name>/, computes the offline metrics on the eval split and the
# inference speed, and writes docs/model_cards/<name>.md from them.
set -euo pipefail
cd "$(dirname "$0")/.."
name=${1:?usage: ship_policy.sh MODEL [RUN_DIR]}
run=${2:-runs/$name}
[ -f "$run/model.safetensors" ] || { echo "ship_policy: $run/model.safetensors not found" >&2; exit 2; }
. .venv/bin/activate
dst=hybrid_planner/checkpoints/$name
mkdir -p "$dst" docs/model_cards benchmarks/results
cp "$run/model.safetensors" "$run/config.json" "$run/history.json" "$dst/"
hybrid-planner policy-eval --models "$name" --threads 1 --max-phases "${MAX_PHASES:-60}" --json "benchmarks/results/policy_metrics_$name.json"
python benchmarks/bench_policy.py --threads 1 --models "$name" --json "benchmarks/results/policy_speed_$name.json"
python -m hybrid_planner.policies.cards "$dst" --metrics "benchmarks/results/policy_metrics_$name.json" \
    --speed "benchmarks/results/policy_speed_$name.json" --out "docs/model_cards/$name.md"
echo "shipped $name -> $dst; card docs/model_cards/$name.md"
