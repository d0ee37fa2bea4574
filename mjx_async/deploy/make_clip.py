"""``python -m mjx_async.deploy.make_clip KIND SEED DURATION OUT.npz``: one built-in
procedural clip, written in its own process (the generator's QP solver stack imports JAX,
which the runner's process must not)."""

from __future__ import annotations

import sys


def main(argv: list[str]) -> int:
    from mjx_async.motion.clip import save_clip
    from mjx_async.motion.procedural import generate_clip

    kind, seed, duration, out = argv
    save_clip(generate_clip(kind, int(seed), float(duration)), out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
