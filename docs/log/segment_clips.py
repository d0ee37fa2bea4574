"""Cut long clips into consecutive segments of one length, each its own clip.

The ``ood`` suite runs each real clip once, from its first frame to its end, and the
evaluation is deterministic (no plan jitter, latency or noise: ``eval.rollout``), so a set
of 21 clips gives 21 outcomes however often it is run. Cut into 10 s segments (each
started on the reference at its first frame, as every evaluation clip is) the same motion
gives several outcomes per clip, at the 10 s horizon of Table I. Segments shorter than
``--seconds`` (a clip's tail) are dropped. A segment of clip ``NAME`` is ``NAME__sK``
(``K`` from 0). Usage, from the repository root::

    .venv/bin/python docs/log/segment_clips.py --out SEGMENTS --seconds 10 CLIPS_DIR_OR_NPZ...

It writes internal npz clips (``motion.clip.save_clip``) and changes no library code.
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

from mjx_async.motion.clip import MotionClip, load_clip, save_clip


def segments(clip: MotionClip, seconds: float) -> list[MotionClip]:
    """The whole ``seconds``-long segments of ``clip``, in order (``n + 1`` frames each,
    so that segment ``k`` spans clip time ``[k s, (k + 1) s]``)."""
    n = round(seconds * clip.fps)
    out = []
    for k in range((clip.joint_pos.shape[0] - 1) // n):
        sl = slice(k * n, (k + 1) * n + 1)
        out.append(
            dataclasses.replace(
                clip,
                name=f"{clip.name}__s{k}",
                root_pos_w=clip.root_pos_w[sl],
                root_quat_w=clip.root_quat_w[sl],
                joint_pos=clip.joint_pos[sl],
                metadata={
                    **clip.metadata,
                    "segment_of": clip.name,
                    "segment_start_s": f"{k * seconds:g}",
                },
            )
        )
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("clips", nargs="+", help="internal npz clips or folders of them")
    p.add_argument("--out", required=True)
    p.add_argument("--seconds", type=float, default=10.0)
    args = p.parse_args(argv)
    paths = []
    for c in map(Path, args.clips):
        paths += sorted(c.glob("*.npz")) if c.is_dir() else [c]
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    total = 0
    for path in paths:
        for seg in segments(load_clip(path), args.seconds):
            save_clip(seg, out / f"{seg.name}.npz")
            total += 1
    print(f"{total} segments of {args.seconds:g} s from {len(paths)} clips -> {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
