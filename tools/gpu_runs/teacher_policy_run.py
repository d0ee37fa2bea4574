"""Write the frozen-teacher part of a teacher run's latest checkpoint to another run folder.

    python3 tools/gpu_runs/teacher_policy_run.py TEACHER_RUN OUT_RUN

``OUT_RUN/checkpoints/ckpt_<iteration>.npz`` then holds only ``params.policy`` and
``normalizer`` (3 MB of the G1 teacher's 19 MB) and works as ``train student --teacher
OUT_RUN``: the device carry of a student chunk (the student's own 43 MB learner, the
wheels and the clips) has no room for the whole teacher checkpoint.
"""

from __future__ import annotations

import sys
from pathlib import Path

from mjx_async.train import checkpoint as ckpt

if __name__ == "__main__":
    if len(sys.argv) != 3:
        raise SystemExit(__doc__)
    src = ckpt.latest_checkpoint(sys.argv[1])
    if src is None:
        raise SystemExit(f"teacher_policy_run: no checkpoint in {sys.argv[1]}")
    out = ckpt.save_subset(src, Path(sys.argv[2]), ("params.policy", "normalizer"))
    print(f"teacher_policy_run: {src} -> {out} ({out.stat().st_size / 1e6:.1f} MB)")
