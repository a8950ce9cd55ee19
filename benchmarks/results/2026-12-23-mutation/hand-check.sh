#!/usr/bin/env bash
# Runs each mutant in hand-targets.txt (name|test file|-k expression) against the current
# tests, in the mutants/ folder a finished `make mutation` left; exit code 1 = killed.
set -u
root=$(git rev-parse --show-toplevel)
rm -rf "$root/mutants/tests" && cp -r "$root/tests" "$root/mutants/tests"
cd "$root/mutants"
while IFS='|' read -r name file k; do
  MUTANT_UNDER_TEST="$name" timeout 120 "$root/.venv-mutation/bin/python" -m pytest -x -q -n 0 \
    -p no:randomly "$file" -k "$k" > /tmp/hand-one.log 2>&1
  echo "$? $name $(grep -E '[0-9]+ (passed|failed)' /tmp/hand-one.log | tail -1)"
done < "$root/benchmarks/results/2026-12-23-mutation/hand-targets.txt"
