"""Study: how much of ASYNC-CA's loss on real motion is the MPC guidance's error?

``make ORACLE_DIR GUIDANCE_DIR...`` writes, for every ``mpc complete`` file, a copy whose
completed guidance (``base_pose_bk``, ``q_up``) is replaced by the clip's own values that
the same file carries for evaluation (``ref_base_pose_bk``, ``ref_q_up``). Evaluating an
ASYNC-CA policy with ``--guidance SET=ORACLE_DIR`` then gives it a perfect completion: the
gap to the row with the real guidance is what the completion's error costs.

``make --mode hold`` writes the opposite: guidance that holds the base and the upper-body
joints where they were at the planning time (every waypoint the base at ``b_tk``, the joints
of the first waypoint), carrying no information about the plan's future; the gap to the
real guidance is how much the policy uses it. ``hold_base`` / ``hold_joints`` hold only
the base or only the joints and keep the other half of the completion.

This is a lab tool (an oracle no deployed controller has), not part of the product.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from mjx_async.fileio import atomic_savez

ORACLE_KEYS = {"base_pose_bk": "ref_base_pose_bk", "q_up": "ref_q_up"}


def _hold(data: dict[str, np.ndarray], base: bool = True, joints: bool = True) -> None:
    if base:
        pose = np.zeros_like(data["base_pose_bk"])
        pose[..., 3] = 1.0  # the identity pose: the base at b_tk, in b_tk
        data["base_pose_bk"] = pose
    if joints:
        q = data["q_up"]
        data["q_up"] = np.broadcast_to(q[:, :1], q.shape).copy()


def make_oracle(out_dir: Path, guidance_dirs: list[Path], mode: str = "oracle") -> int:
    out_dir.mkdir(parents=True, exist_ok=True)
    n = 0
    for folder in guidance_dirs:
        for src in sorted(folder.glob("*.npz")):
            with np.load(src, allow_pickle=False) as z:
                if "ref_q_up" not in z.files:
                    continue  # mpc_complete.json's companions, motions
                data = {k: z[k] for k in z.files}
            if mode.startswith("hold"):
                _hold(data, base=mode != "hold_joints", joints=mode != "hold_base")
            else:
                for key, ref in ORACLE_KEYS.items():
                    data[key] = data[ref].copy()
            atomic_savez(out_dir / src.name, data)
            n += 1
    return n


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    sub = ap.add_subparsers(dest="cmd", required=True)
    mk = sub.add_parser("make", help="oracle copies of guidance files")
    mk.add_argument("out", type=Path)
    mk.add_argument("guidance", type=Path, nargs="+")
    mk.add_argument(
        "--mode", choices=("oracle", "hold", "hold_base", "hold_joints"), default="oracle"
    )
    args = ap.parse_args()
    n = make_oracle(args.out, args.guidance, args.mode)
    print(f"guidance_oracle: {n} file(s) -> {args.out}")


if __name__ == "__main__":
    main()
