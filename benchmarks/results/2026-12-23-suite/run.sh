#!/usr/bin/env bash
# The suite as measured here: every scenario, one prior seed, the cpu preset.
# Usage: run.sh OUT   (from the repository root; ../shared/data/kitti360-sample beside it)
set -eu
out=$1; soac=${SOAC:-.venv/bin/soac}
"$soac" bench --suite --seeds 1 --preset cpu --device cpu \
  --kitti360 ../shared/data/kitti360-sample --out "$out"
