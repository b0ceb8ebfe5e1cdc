#!/usr/bin/env bash
# The GPU check: MJX batched loop at 1,024 / 4,096 / 16,384 characters, the paper preset's training samples/s
# and its batch-1 latency, under 5 minutes on one GPU; writes a JSON (experiments/gpu_check.py has the details).
#   experiments/gpu_check.sh [OUT.json] [--smoke] [--budget-s S]
# PYTHON picks the interpreter (default .venv/bin/python; on a GPU machine it needs jax with CUDA).
set -euo pipefail
cd "$(dirname "$0")/.."
out="${1:-runs/gpu_check.json}"
shift || true
exec timeout 300 "${PYTHON:-.venv/bin/python}" experiments/gpu_check.py --json "$out" "$@"
