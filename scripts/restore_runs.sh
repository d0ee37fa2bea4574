#!/usr/bin/env bash
# Run HERE at the start of a session: a new checkout has none of the git-ignored run folders,
# so copy every committed slim run in docs/results/checkpoints/ (written by
# scripts/device_unpack_run.sh) back into .device_runs/ (the device carry) and runs/ (CPU
# eval), leaving folders that are already there alone.
set -euo pipefail
cd "$(dirname "$0")/.."
mkdir -p .device_runs runs
for src in docs/results/checkpoints/*/; do
  [ -d "$src" ] || continue
  run=$(basename "$src")
  for dst in .device_runs/"$run" runs/"$run"; do
    if [ -e "$dst" ]; then echo "restore_runs: $dst exists, kept"; continue; fi
    cp -a "$src" "$dst" && echo "restore_runs: $src -> $dst"
  done
done
