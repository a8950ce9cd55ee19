#!/usr/bin/env bash
# The real KITTI-360 sample under the paper's Tab. 3 protocol (LiDAR 5° / 0.5 m per axis off,
# no time error), three prior seeds, the cpu preset, one run at a time.
# Usage: run.sh LOG OUT   (LOG from `soac convert kitti360 ... --cameras image_00`)
set -eu
log=$1; out=$2; soac=${SOAC:-.venv/bin/soac}
mkdir -p "$out"
for s in 0 1 2; do
  "$soac" perturb "$log" --rotation-deg 5 --translation-m 0.5 --time-ms 0 --seed "$s" --out "$out/p$s" > /dev/null
  /usr/bin/time -v "$soac" calibrate "$out/p$s" --preset cpu --device cpu --out "$out/result_seed$s.json" \
    > "$out/calibrate_seed$s.log" 2> "$out/time_seed$s.log"
done
