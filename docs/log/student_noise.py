"""Exploration noise and episode length of the distilled students over training (lab script).

Reads the `metrics.csv` of student runs and writes one figure with three panels against the
iteration: the policy entropy summed over the actions (a Decoupled run's two modules added),
the mean action std it implies, and the mean length of the training episodes that ended;
then prints the values at a few iterations. The std is `exp((H - A * c) / A)` with
`c = 0.5 log(2 pi e)`: the geometric mean std over the `A` actions, exact for a state-free
log-std.

    python docs/log/student_noise.py --out docs/results/student_noise/noise.png \
        3pt=docs/results/checkpoints/student ca=docs/results/checkpoints/student_ca ...
"""

from __future__ import annotations

import argparse
import csv
import math
from pathlib import Path

ACTIONS = 29
HALF_LOG_2PI_E = 0.5 * math.log(2.0 * math.pi * math.e)


def read_run(run: Path) -> dict[str, list[float]]:
    """Columns `iteration`, `entropy` (summed over modules) and `episode_length` of a run."""
    path = run / "metrics.csv"
    if not path.is_file():
        raise SystemExit(f"student_noise: {path} does not exist")
    out: dict[str, list[float]] = {"iteration": [], "entropy": [], "episode_length": []}
    with path.open() as f:
        for row in csv.DictReader(f):
            if "entropy" in row and row["entropy"] != "":
                ent = float(row["entropy"])
            else:
                parts = [k for k in row if k.startswith("update/") and k.endswith("/entropy")]
                if not parts:
                    raise SystemExit(f"student_noise: {path} has no entropy column")
                ent = sum(float(row[k]) for k in parts)
            out["iteration"].append(float(row["iteration"]))
            out["entropy"].append(ent)
            out["episode_length"].append(float(row["episode_length"] or "nan"))
    return out


def mean_std(entropy: float, actions: int = ACTIONS) -> float:
    """Geometric-mean action std of a diagonal Gaussian whose summed entropy is ``entropy``."""
    return math.exp((entropy - actions * HALF_LOG_2PI_E) / actions)


def smooth(xs: list[float], width: int) -> list[float]:
    """Trailing mean over ``width`` values (NaN ignored)."""
    out = []
    for i in range(len(xs)):
        win = [x for x in xs[max(0, i - width + 1) : i + 1] if x == x]
        out.append(sum(win) / len(win) if win else float("nan"))
    return out


def at(run: dict[str, list[float]], key: str, iteration: int, width: int = 10) -> float:
    """Mean of ``key`` over the ``width`` iterations ending at ``iteration`` (NaN past the end)."""
    its = run["iteration"]
    vals = [v for i, v in zip(its, run[key], strict=True) if iteration - width < i <= iteration]
    vals = [v for v in vals if v == v]
    return sum(vals) / len(vals) if vals else float("nan")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", help="NAME=RUN_DIR")
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--at", default="1,100,300,600,900", help="iterations to print")
    args = ap.parse_args()
    runs = {}
    for spec in args.runs:
        name, sep, path = spec.partition("=")
        if not sep:
            raise SystemExit(f"student_noise: {spec!r} is not NAME=RUN_DIR")
        runs[name] = read_run(Path(path))

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(15, 4.2))
    for name, run in runs.items():
        its = run["iteration"]
        axes[0].plot(its, run["entropy"], label=name)
        axes[1].plot(its, [mean_std(h) for h in run["entropy"]], label=name)
        axes[2].plot(its, smooth(run["episode_length"], 10), label=name)
    axes[0].set_ylabel("policy entropy, summed over 29 actions")
    axes[1].set_ylabel("geometric-mean action std")
    axes[2].set_ylabel("training episode length (steps, 10-it. mean)")
    for ax in axes:
        ax.set_xlabel("iteration")
        ax.grid(alpha=0.3)
    axes[0].legend()
    fig.tight_layout()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=110)

    points = [int(x) for x in args.at.split(",")]
    print("| run | " + " | ".join(f"it. {p}: H / std / ep. len" for p in points) + " |")
    print("|---|" + "---|" * len(points))
    for name, run in runs.items():
        cells = []
        for p in points:
            h = at(run, "entropy", p, 1)
            if h != h:
                cells.append("-")
                continue
            cells.append(f"{h:.1f} / {mean_std(h):.3f} / {at(run, 'episode_length', p):.0f}")
        print(f"| {name} | " + " | ".join(cells) + " |")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
