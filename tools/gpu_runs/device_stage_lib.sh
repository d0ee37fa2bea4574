# Sourced from the repository root by device_stage_resume.sh and device_stage_eval.sh: the
# parts both use to shrink what a device call sends (the working tree plus the carry,
# 64 MiB in all) by deleting committed results that the call does not read.

# Restore every tracked file under docs/results that is deleted from the working tree
# (only those: other uncommitted changes there are left alone).
stage_restore_results() {
  git ls-files -z --deleted -- docs/results | xargs -0 -r git checkout -q HEAD --
}

# Refuse (status 3) while a tracked file under docs/results differs from HEAD: shedding it
# and restoring from HEAD afterwards would lose that change (e.g. a report unpacked but
# not committed yet).
stage_require_clean_results() {
  local changed
  changed=$(git diff --name-only --diff-filter=M HEAD -- docs/results)
  if [ -n "$changed" ]; then
    echo "device_stage: uncommitted changes under docs/results; commit them first:" >&2
    echo "$changed" >&2
    return 3
  fi
}

# Delete every tracked file under docs/results but those at or below one of the given
# paths (relative to docs/results, e.g. `checkpoints` or `policies/teacher.npz`).
stage_shed_results() {
  git ls-files -z -- docs/results | while IFS= read -r -d '' f; do
    local keep=0 p
    for p in "$@"; do
      case "$f" in "docs/results/$p" | "docs/results/$p"/*) keep=1;; esac
    done
    [ "$keep" = 1 ] || rm -f "$f"
  done
  find docs/results -mindepth 1 -type d -empty -delete  # git recreates them on restore
}

# Bytes a call would send: the working tree's files that git tracks or does not ignore
# (deleted ones are gone from disk) and every file under the given carry paths, each
# rounded up to a 4 KiB block. The device counts more than the files' bytes: a tree of
# 66.9 MB of bytes (1,300 small files) was refused against 64 MiB, and one of 66.6 MB in
# blocks was taken, so blocks are the safe count (a folder of a thousand tiny files costs
# 4 MB: pack it into one archive).
stage_sent_bytes() {
  (git ls-files -z --cached --others --exclude-standard | while IFS= read -r -d '' f; do
    [ -f "$f" ] && printf '%s\0' "$f"; done; for c in "$@"; do
    find "$c" -type f -print0; done) | xargs -0 -r stat -c %s |
    awk '{s += int(($1 + 4095) / 4096) * 4096} END {print s + 0}'
}

# Say what the call would send (``stage_sent_bytes`` of the carry paths) against
# DEVICE_CALL_MAX_BYTES (default 64 MiB), as NAME; status 1 when it is over.
stage_within_limit() {
  local name=$1 sent limit
  shift
  sent=$(stage_sent_bytes "$@")
  limit=${DEVICE_CALL_MAX_BYTES:-67108864}
  echo "$name: the call sends $sent bytes of $limit"
  [ "$sent" -le "$limit" ]
}
