#!/usr/bin/env bash
# Polling under load, the API before and after the changes of 2026-12-23, one load generator
# (benchmarks/load.py of the "now" commit) for both.
#   bash benchmarks/results/2026-12-23-poll-latency/run.sh BEFORE_COMMIT
# Run from the repository root with .venv made. The "before" service runs from a worktree at
# BEFORE_COMMIT without uvloop and httptools (as it shipped); "now" from this checkout with them.
set -euo pipefail
before=${1:?before commit}
here=$(pwd)
out=$here/benchmarks/results/2026-12-23-poll-latency/output.txt
base=$(mktemp -d)/base
git worktree add --detach "$base" "$before" >/dev/null
cp benchmarks/load.py benchmarks/private_service.py "$base/benchmarks/"
loads=(
  "--rate-hz 4 --uploaders 0"
  "--rate-hz 4 --uploaders 2"
  "--rate-hz 4 --uploaders 0 --burst"
  "--rate-hz 0 --uploaders 0"
)
run() {  # label dir
  for l in "${loads[@]}"; do
    echo "== $1 ($(git -C "$2" rev-parse --short HEAD)): --pollers 50 --seconds 20 --no-big $l" | tee -a "$out"
    (cd "$2" && PYTHONPATH="$2" "$here/.venv/bin/python" benchmarks/load.py --pollers 50 --seconds 20 --no-big $l) 2>&1 | tee -a "$out"
  done
}
: > "$out"
"$here/.venv/bin/pip" uninstall -y -q uvloop httptools
run before "$base"
"$here/.venv/bin/pip" install -q "$(grep '^uvloop==' requirements.lock)" "$(grep '^httptools==' requirements.lock)"
run now "$here"
git worktree remove --force "$base"
