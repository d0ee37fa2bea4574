#!/usr/bin/env bash
# Run HERE before a call on a FRESH machine that should start with a saved XLA compilation
# cache (e.g. runs/device_caches/decoupled.tgz, one program's entries cut from a
# jax_cache.tgz that a call brought back): a call's size counts every file in blocks, and the
# cache's thousand tiny autotune entries would cost 4 MB of it, so the cache travels as one
# archive, .device_jax_cache/carried_cache.tgz, that device_snapshot_run.sh unpacks there.
#
#   bash tools/gpu_runs/device_stage_cache.sh CACHE.tgz   # then carry .device_jax_cache
#   bash tools/gpu_runs/device_stage_cache.sh --undo      # after the call (before unpacking)
#
# Staging moves this machine's own .device_jax_cache (all the entries merged from earlier
# calls) to .device_jax_cache.local and --undo moves it back; staging refuses while
# .device_jax_cache.local exists (a staging not undone), so nothing merged is lost.
set -euo pipefail
cd "$(dirname "$0")/../.."
held=.device_jax_cache.local
if [ "${1:-}" = "--undo" ]; then
  if [ ! -d "$held" ]; then echo "device_stage_cache: nothing staged ($held missing)"; exit 0; fi
  rm -rf .device_jax_cache && mv "$held" .device_jax_cache
  echo "device_stage_cache: .device_jax_cache restored"
  exit 0
fi
cache=${1:?usage: device_stage_cache.sh CACHE.tgz | --undo}
if [ ! -f "$cache" ] || ! tar tzf "$cache" >/dev/null 2>&1; then
  echo "device_stage_cache: $cache is not a readable .tgz" >&2; exit 2
fi
if [ -e "$held" ]; then
  echo "device_stage_cache: $held exists (staged before and not undone): run --undo first" >&2
  exit 3
fi
if [ -e .device_jax_cache ]; then mv .device_jax_cache "$held"; fi
mkdir .device_jax_cache && cp "$cache" .device_jax_cache/carried_cache.tgz
echo "device_stage_cache: .device_jax_cache holds $cache ($(stat -c %s "$cache") bytes," \
  "$(tar tzf "$cache" | grep -vc '/$') entries); carry .device_jax_cache"
