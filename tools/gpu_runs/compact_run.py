"""Store the Adam moments of a run folder's checkpoints as bfloat16, in place.

    python3 tools/gpu_runs/compact_run.py RUN_DIR

Every ``RUN_DIR/checkpoints/ckpt_*.npz`` is replaced by ``train.checkpoint.compact_copy``
of itself: ``opt_state`` leaves as bfloat16, everything else exact, still resumable (a
file compacted before comes out the same: bfloat16 -> float32 -> bfloat16 is exact). The
G1 teacher's learner goes from 18.7 MB to 12.5 MB. ``tools/gpu_runs/device_unpack_run.sh`` runs
it on the copies that are carried to the device and committed (the 64 MiB limit of a
device call counts the tracked tree too); the full copy stays in ``runs/``.
"""

from __future__ import annotations

import os
import sys
import tempfile
from pathlib import Path

from mjx_async.train import checkpoint as ckpt


def compact_run(run_dir: Path) -> list[Path]:
    """Compact every checkpoint of ``run_dir`` in place; returns the rewritten files."""
    done = []
    for path in ckpt.list_checkpoints(run_dir):
        with tempfile.TemporaryDirectory(dir=path.parent.parent) as tmp:
            out = ckpt.compact_copy(path, tmp)
            os.replace(out.with_suffix(".json"), path.with_suffix(".json"))
            os.replace(out, path)
        done.append(path)
    return done


if __name__ == "__main__":
    if len(sys.argv) != 2:
        raise SystemExit(__doc__)
    for p in compact_run(Path(sys.argv[1])):
        print(f"compact_run: {p} ({p.stat().st_size / 1e6:.1f} MB)")
