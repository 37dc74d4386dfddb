#!/usr/bin/env bash
# GPU runtime rows for Table V / the runtime column of Table IV (docs/tables.md#runtime).
#
# Runs `luseg bench` on one CUDA GPU for the four methods at the paper's settings (profile `paper`:
# LuSeg Stage II with ResNet-152, InconSeg ResNet-152, PotCrackSeg-2B, CLFT-Base), all at 480x640,
# batch 1, random weights, and writes the rows to reports/bench/gpu-<gpu name>-<date>.json.
# Precisions: fp32 (TF32 off), tf32 (the reference protocol: PyTorch's default TF32 convolutions),
# bf16 (autocast), fast (BatchNorm folded, channels_last/NCHW picked by timing, bf16 weights) and
# cuda_graphs (fast replayed as one CUDA graph). fast_compile is left out by default (compile time);
# add it with PRECISIONS=...,fast_compile.
#
# Usage:  experiments/gpu_bench.sh [extra `luseg bench` arguments]
# Environment (all optional): PYTHON (default .venv/bin/python, else python), MODELS, PRECISIONS,
#   SIZE (480x640), RUNS (100), WARMUP (10), PROFILE (paper), DEVICE (cuda), OUT (the JSON path).
set -euo pipefail

cd "$(dirname "${BASH_SOURCE[0]}")/.."
PYTHON=${PYTHON:-.venv/bin/python}
[[ -x "$PYTHON" ]] || PYTHON=python

DEVICE=${DEVICE:-cuda}
MODELS=${MODELS:-luseg,inconseg,potcrackseg,clft}
PRECISIONS=${PRECISIONS:-fp32,tf32,bf16,fast,cuda_graphs}
SIZE=${SIZE:-480x640}
RUNS=${RUNS:-100}
WARMUP=${WARMUP:-10}
PROFILE=${PROFILE:-paper}

if [[ "$DEVICE" == cuda ]]; then
  if ! "$PYTHON" -c 'import sys, torch; sys.exit(0 if torch.cuda.is_available() else 1)'; then
    echo "gpu_bench.sh: no CUDA GPU visible to torch ($("$PYTHON" -c 'import torch; print(torch.__version__)')); nothing measured" >&2
    exit 1
  fi
  # The GPU's name as a file-name slug, e.g. "NVIDIA H100 80GB HBM3" -> nvidia-h100-80gb-hbm3.
  NAME=$("$PYTHON" -c 'import re, torch; print(re.sub(r"[^a-z0-9]+", "-", torch.cuda.get_device_name(0).lower()).strip("-"))')
else
  NAME=$DEVICE
fi
OUT=${OUT:-reports/bench/gpu-${NAME}-$(date +%Y-%m-%d).json}
mkdir -p "$(dirname "$OUT")"

echo "gpu_bench.sh: $MODELS at $SIZE on $NAME ($PRECISIONS, $RUNS runs after $WARMUP warm-up) -> $OUT"
"$PYTHON" -m luseg.cli bench \
  --model "$MODELS" --profile "$PROFILE" --size "$SIZE" --batch 1 \
  --precision "$PRECISIONS" --runs "$RUNS" --warmup "$WARMUP" \
  --device "$DEVICE" --json "$OUT" "$@"
