#!/usr/bin/env bash
# Run HERE at the start of a session: a new checkout has none of the git-ignored run folders,
# so copy every committed slim run in docs/results/checkpoints/ (written by
# tools/gpu_runs/device_unpack_run.sh) back into .device_runs/ (the device carry) and runs/ (CPU
# eval), leaving folders that are already there alone.
#
# A finished run whose checkpoint has left the tree (to keep the device call's tree under
# 64 MiB; its exported npz in docs/results/policies/ stands in) keeps a file
# `checkpoint_commit` naming the commit that still holds its checkpoints/ folder: runs/RUN
# gets that folder back from git history, so the run stays resumable here. .device_runs/RUN
# gets no checkpoint (the device distils from the npz).
set -euo pipefail
cd "$(dirname "$0")/../.."
mkdir -p .device_runs runs
for src in docs/results/checkpoints/*/; do
  [ -d "$src" ] || continue
  run=$(basename "$src")
  for dst in .device_runs/"$run" runs/"$run"; do
    if [ -e "$dst" ]; then echo "restore_runs: $dst exists, kept"; continue; fi
    cp -a "$src" "$dst" && echo "restore_runs: $src -> $dst"
    if [ "$dst" = runs/"$run" ] && [ -f "$src/checkpoint_commit" ] && \
       [ ! -d "$src/checkpoints" ]; then
      commit=$(tr -d '[:space:]' < "$src/checkpoint_commit")
      folder="${src%/}/checkpoints"
      # git show, not git archive: .gitattributes export-ignores docs/results/checkpoints/
      files=$(git ls-tree -r --name-only "$commit" -- "$folder" 2>/dev/null || true)
      if [ -z "$files" ]; then
        echo "restore_runs: commit $commit has no $folder; $dst has no checkpoint" >&2
        continue
      fi
      mkdir -p "$dst/checkpoints.part"
      for f in $files; do git show "$commit:$f" > "$dst/checkpoints.part/$(basename "$f")"; done
      mv "$dst/checkpoints.part" "$dst/checkpoints"
      echo "restore_runs: $dst/checkpoints from commit $commit"
    fi
  done
done
