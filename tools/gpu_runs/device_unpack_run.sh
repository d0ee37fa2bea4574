#!/usr/bin/env bash
# Run HERE after a device training call: unpack RUN.tgz.part-* from the call's files
# folder into .device_runs/RUN (replacing the old copy), keep a copy of every checkpoint
# in runs/RUN (never lost), and leave in .device_runs/RUN only what a resume needs (the
# latest checkpoint, logs, config, with Adam's moments as bfloat16) so that the next call's
# carry stays under 64 MiB.
# That slim copy is also put in docs/results/checkpoints/RUN, which is committed: git-ignored
# folders do not survive into the next session's checkout (session 12 lost runs/ that way).
#
#   bash tools/gpu_runs/device_unpack_run.sh FILES_AT RUN
set -euo pipefail
files=$1; run=$2
cd "$(dirname "$0")/../.."
tmp=$(mktemp -d)
cat "$files/$run".tgz.part-* | tar xzf - -C "$tmp"
mkdir -p runs/"$run"
cp -a "$tmp/$run"/. runs/"$run"/          # the full copy (best.npz included)
rm -rf .device_runs/"$run" && mkdir -p .device_runs
mv "$tmp/$run" .device_runs/"$run" && rm -rf "$tmp"
rm -f .device_runs/"$run"/checkpoints/best.npz .device_runs/"$run"/checkpoints/best.json
# Adam's moments of the carried and committed copy as bfloat16 (tools/gpu_runs/compact_run.py):
# 12.5 MB instead of 18.7 MB for the teacher, still resumable; runs/ keeps float32.
JAX_PLATFORMS=cpu "${MJX_ASYNC_PYTHON:-.venv/bin/python}" tools/gpu_runs/compact_run.py \
  .device_runs/"$run"
# XLA's compilation cache, when the call brought it back (tools/gpu_runs/device_pack_cache.sh):
# merged into .device_jax_cache, carried by the next teacher chunk; into the held copy,
# .device_jax_cache.local, while device_stage_cache.sh has a carried cache staged.
if [ -e "$files/jax_cache.tgz" ]; then
  cache_dir=.device_jax_cache
  [ -d .device_jax_cache.local ] && cache_dir=.device_jax_cache.local
  mkdir -p "$cache_dir" && tar xzf "$files/jax_cache.tgz" -C "$cache_dir"
  du -sh "$cache_dir"
fi
rm -rf docs/results/checkpoints/"$run" && mkdir -p docs/results/checkpoints
cp -a .device_runs/"$run" docs/results/checkpoints/"$run"
du -sh .device_runs/"$run" runs/"$run" docs/results/checkpoints/"$run"
ls .device_runs/"$run"/checkpoints
