#!/usr/bin/env bash
# Run HERE before resuming, on a FRESH machine, a run whose slim copy does not fit one call
# beside the wheels, clips and source (a call sends the working tree plus the carry, 64 MiB
# in all): the Decoupled student's slim checkpoint is 56 MB. The run goes up in two calls
# on one warm machine instead. This packs .device_runs/RUN (the slim copy that
# device_unpack_run.sh / restore_runs.sh leave there) into 15 MiB parts and shares them
# between two git-ignored folders of at most UPLOAD_FOLDER_BYTES (default 40 MiB) each:
#
#   bash tools/gpu_runs/device_stage_upload.sh RUN
#   call 1: carry [.device_upload_a]            command: bash tools/gpu_runs/device_join_upload.sh --check RUN
#   call 2 (at once, the same warm machine): carry [.device_upload_b, .device_src.tar, ...]
#           command: bash tools/gpu_runs/device_join_upload.sh RUN && bash tools/gpu_runs/device_snapshot_run.sh '...'
#
# The machine keeps call 1's carry (an ignored path call 2 does not name) while it stays
# warm; device_join_upload.sh joins both halves into .device_runs/RUN after checking the
# stream's sha256 (written into .device_upload_b). Stage the tree of call 2 as usual
# (device_stage_eval.sh KEEP ...), without the run's committed checkpoint. Exit 1 when the
# run needs more than two folders, 2 when it packs to one part (it fits one call).
set -euo pipefail
cd "$(dirname "$0")/../.."
run=${1:?usage: device_stage_upload.sh RUN}
src=.device_runs/$run
if ! ls "$src"/checkpoints/ckpt_*.npz >/dev/null 2>&1; then
  echo "device_stage_upload: $src has no checkpoint (run restore_runs.sh or device_unpack_run.sh first)" >&2
  exit 2
fi
limit=${UPLOAD_FOLDER_BYTES:-$((40 * 1024 * 1024))}
rm -rf .device_upload_a .device_upload_b
mkdir -p .device_upload_a .device_upload_b
tmp=$(mktemp -d)
tar czf - -C .device_runs "$run" | split -b "${UPLOAD_PART_BYTES:-15m}" - "$tmp/$run.tgz.part-"
parts=("$tmp/$run".tgz.part-*)
if [ ${#parts[@]} -lt 2 ]; then
  rm -rf "$tmp" .device_upload_a .device_upload_b
  echo "device_stage_upload: $run packs to one part: it fits one call (device_stage_resume.sh)" >&2
  exit 2
fi
sum=0; folder=.device_upload_a; last=$(( ${#parts[@]} - 1 ))
for i in "${!parts[@]}"; do
  part=${parts[$i]}
  size=$(stat -c %s "$part")
  # the first folder takes what fits, the second at least the last part
  if [ "$folder" = .device_upload_a ] && { [ $((sum + size)) -gt "$limit" ] || [ "$i" = "$last" ]; }; then
    folder=.device_upload_b; sum=0
  fi
  if [ $((sum + size)) -gt "$limit" ]; then
    rm -rf "$tmp" .device_upload_a .device_upload_b
    echo "device_stage_upload: $run needs more than two folders of $limit bytes" >&2
    exit 1
  fi
  mv "$part" "$folder"/
  sum=$((sum + size))
done
cat .device_upload_a/"$run".tgz.part-* .device_upload_b/"$run".tgz.part-* \
  | sha256sum | cut -d' ' -f1 > .device_upload_b/"$run".sha256
rm -rf "$tmp"
for f in .device_upload_a .device_upload_b; do
  echo "device_stage_upload: $f holds $(du -sb "$f" | cut -f1) bytes:" $(ls "$f")
done
