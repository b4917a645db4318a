#!/usr/bin/env bash
# GPU path check for the learner: rollout inference and one PPO update of the full
# llava-ov-0.5b config at batch 24 on CUDA. Needs a CUDA libtorch 2.15 (LIBTORCH
# pointing at it) and the Qwen2 tokenizer from setup. Meant to finish well under
# 10 minutes on one H100/A100; fails if the run did not happen on CUDA.
set -euo pipefail
cd "$(dirname "$0")/.."
out="${OUT:-/tmp}/gpu_check.json"
timeout 600 cargo run --release -- bench-learner \
  --config llava-ov-0.5b --batch 24 --rollout-len 2 --cuda --threads 4 --json "$out"
grep -q '"device": "Cuda' "$out" || { echo "gpu_check: not on CUDA" >&2; exit 1; }
echo "gpu_check: ok"
