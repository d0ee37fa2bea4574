#!/usr/bin/env bash
# Run HERE before a device call that resumes a run whose checkpoint has left the tree
# (docs/results/checkpoints/RUN/checkpoint_commit names the commit that holds it) on a
# fresh machine. A call sends the working tree plus the carry, 64 MiB in all, and a
# student's slim checkpoint (28.5 MB) does not fit beside every committed export. So:
#
#   bash tools/gpu_runs/device_stage_resume.sh RUN [CARRY ...]   # stage, then check the size
#   bash tools/gpu_runs/device_stage_resume.sh --undo RUN        # after the call
#
# Staging writes the run's checkpoints/ back into docs/results/checkpoints/RUN (untracked,
# so the call sends it and tools/gpu_runs/device_snapshot_run.sh seeds .device_runs/RUN from it)
# and deletes from the working tree every docs/results/policies/*.npz but the ones named in
# STAGE_KEEP (default: teacher.npz, the students' teacher), and every other file under
# docs/results but checkpoints/ (the reports, which no training call reads; 8.7 MB in
# session 40). Nothing is committed; all of it
# is in git. It then adds up what the call would send (tracked and untracked files that git
# does not ignore, and the CARRY paths) and, when that is over DEVICE_CALL_MAX_BYTES
# (default 64 MiB), undoes the staging and exits 1. --undo restores the deleted tracked
# files under docs/results from HEAD (only those: other changes there are left alone) and
# removes the staged checkpoints/. It refuses (exit 3), writing nothing, while a committed
# file under docs/results has uncommitted changes: commit them first.
set -euo pipefail
cd "$(dirname "$0")/../.."
source tools/gpu_runs/device_stage_lib.sh
undo=0
if [ "${1:-}" = "--undo" ]; then undo=1; shift; fi
run=${1:?usage: device_stage_resume.sh [--undo] RUN [CARRY ...]}; shift
dir=docs/results/checkpoints/$run
if [ ! -f "$dir/checkpoint_commit" ]; then
  echo "device_stage_resume: $dir has no checkpoint_commit (nothing to stage)" >&2; exit 2
fi
if git ls-files --error-unmatch "$dir/checkpoints" >/dev/null 2>&1; then
  echo "device_stage_resume: $dir/checkpoints is committed in HEAD; nothing to stage" >&2
  exit 2
fi

restore() {
  stage_restore_results
  rm -rf "$dir/checkpoints"
}
if [ "$undo" = 1 ]; then
  restore
  echo "device_stage_resume: exports and reports restored, $dir/checkpoints removed"
  exit 0
fi

stage_require_clean_results || exit 3
commit=$(tr -d '[:space:]' < "$dir/checkpoint_commit")
files=$(git ls-tree -r --name-only "$commit" -- "$dir/checkpoints" 2>/dev/null || true)
if [ -z "$files" ]; then
  echo "device_stage_resume: commit $commit has no $dir/checkpoints" >&2; exit 1
fi
rm -rf "$dir/checkpoints.part" && mkdir -p "$dir/checkpoints.part"
for f in $files; do git show "$commit:$f" > "$dir/checkpoints.part/$(basename "$f")"; done
rm -rf "$dir/checkpoints" && mv "$dir/checkpoints.part" "$dir/checkpoints"
keep=" ${STAGE_KEEP:-teacher.npz} "
kept=()
for name in $keep; do kept+=("policies/$name"); done
stage_shed_results checkpoints "${kept[@]}"
echo "device_stage_resume: $dir/checkpoints from commit $commit; exports kept:$keep"
if ! stage_within_limit device_stage_resume "$@"; then
  restore
  echo "device_stage_resume: over the limit; staging undone" >&2
  exit 1
fi
