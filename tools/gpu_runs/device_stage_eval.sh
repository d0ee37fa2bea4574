#!/usr/bin/env bash
# Run HERE before a device evaluation call (tools/gpu_runs/device_eval.sh) when the tree no longer
# fits beside the carry: a call sends the working tree plus the carry, 64 MiB in all, and
# the committed exports alone are 37 MB since the scratch student (session 41). An
# evaluation reads only the exports its --policy flags name and the partial report it
# resumes, so:
#
#   bash tools/gpu_runs/device_stage_eval.sh KEEP ... [-- CARRY ...]   # stage, then check the size
#   bash tools/gpu_runs/device_stage_eval.sh --undo                    # after the call
#
#   e.g. bash tools/gpu_runs/device_stage_eval.sh policies/teacher_2571.npz policies/student.npz \
#          table1 -- .device_src.tar .whl_train .device_assets .train_motions
#
# KEEP are paths under docs/results (an export, a report folder); each must exist. Staging
# deletes from the working tree every other committed file under docs/results (nothing is
# committed; all of it is in git: never `git add -A` while staged), then adds up what the
# call would send (tracked and untracked files that git does not ignore, and the CARRY
# paths) and, when that is over DEVICE_CALL_MAX_BYTES (default 64 MiB), undoes the staging
# and exits 1. --undo restores the deleted tracked files under docs/results from HEAD
# (only those: other changes there are left alone). It refuses (exit 3), deleting nothing,
# while a committed file under docs/results has uncommitted changes: commit them first.
set -euo pipefail
cd "$(dirname "$0")/../.."
source tools/gpu_runs/device_stage_lib.sh
if [ "${1:-}" = "--undo" ]; then
  stage_restore_results
  echo "device_stage_eval: docs/results restored"
  exit 0
fi
keep=()
while [ $# -gt 0 ] && [ "$1" != "--" ]; do keep+=("${1%/}"); shift; done
[ "${1:-}" = "--" ] && shift
if [ ${#keep[@]} -eq 0 ]; then
  echo "usage: device_stage_eval.sh KEEP ... [-- CARRY ...] | --undo" >&2; exit 2
fi
for k in "${keep[@]}"; do
  if [ ! -e "docs/results/$k" ]; then
    echo "device_stage_eval: docs/results/$k does not exist (KEEP names paths there)" >&2
    exit 2
  fi
done
for c in "$@"; do
  if [ ! -e "$c" ]; then echo "device_stage_eval: carry path $c does not exist" >&2; exit 2; fi
done
stage_require_clean_results || exit 3
stage_shed_results "${keep[@]}"
echo "device_stage_eval: kept ${keep[*]} under docs/results"
if ! stage_within_limit device_stage_eval "$@"; then
  stage_restore_results
  echo "device_stage_eval: over the limit; staging undone" >&2
  exit 1
fi
