"""Summary table of docs/results/speed_cpu_pace: speed and stride per rate for each case.

Reads the per-clip CSVs of the report folders (``per_clip/*.csv``) and prints, per rate,
the means over the clips that succeeded at every rate of that case (paired clips, so that
a clip falling at one rate does not move the means): robot and reference speed, their
ratio, the robot's speed over its own speed at rate 1, robot and reference stride and
their ratio. Usage, from the repository root::

    .venv/bin/python docs/log/phase_cue_summary.py \\
        "whole loop at pace s=docs/results/speed_cpu_pace" \\
        "index alone at rate s=docs/results/speed_cpu_pace/index_only" \\
        "no-time-index student, pace s=docs/results/speed_cpu_pace/no_time_index"
"""

from __future__ import annotations

import csv
import math
import re
import sys
from pathlib import Path


def _rate(name: str) -> float:
    m = re.search(r"_(\d+(?:_\d+)?)x\.csv$", name)
    if m is None:
        raise SystemExit(f"no rate in {name}")
    return float(m.group(1).replace("_", "."))


def _mean(xs: list[float]) -> float:
    xs = [x for x in xs if math.isfinite(x)]
    return sum(xs) / len(xs) if xs else float("nan")


def summarize(folder: Path) -> tuple[list[str], int, int]:
    """Markdown rows, the number of paired clips and of clips in all."""
    by_rate: dict[float, dict[str, dict[str, float]]] = {}
    for f in sorted((folder / "per_clip").glob("*.csv")):
        with f.open() as fh:
            by_rate[_rate(f.name)] = {
                r["clip"]: {k: float(v) for k, v in r.items() if k not in ("clip",)}
                for r in csv.DictReader(fh)
            }
    rates = sorted(by_rate)
    clips = set.intersection(*(set(v) for v in by_rate.values()))
    paired = sorted(c for c in clips if all(by_rate[r][c]["success_rate"] == 1.0 for r in rates))
    v1 = _mean([by_rate[1.0][c]["speed_mps"] for c in paired])
    rows = []
    for r in rates:
        d = [by_rate[r][c] for c in paired]
        v, vr = _mean([x["speed_mps"] for x in d]), _mean([x["ref_speed_mps"] for x in d])
        s, sr = _mean([x["stride_m"] for x in d]), _mean([x["ref_stride_m"] for x in d])
        ok = sum(by_rate[r][c]["success_rate"] == 1.0 for c in clips)
        rows.append(
            f"| {r:g} | {ok}/{len(clips)} | {v:.3f} | {vr:.3f} | {v / vr:.2f} | {v / v1:.2f} "
            f"| {s:.3f} | {sr:.3f} | {s / sr:.2f} |"
        )
    return rows, len(paired), len(clips)


#: What each window of ``clip_window.csv`` is (``phase_cue_eval._windows``).
WINDOWS = {
    "clip_2_4": "clip time 2-4 s",
    "steady": "wall time >= 3 s, clip time 2 s to length - 2.5 s",
}


def summarize_window(path: Path, label: str) -> list[str]:
    """Markdown lines of one ``clip_window.csv`` (``phase_cue_eval.py``), per window, over
    the clips that succeed at every rate and have a window of >= 2 steps at every rate."""
    with path.open() as fh:
        all_rows = list(csv.DictReader(fh))
    out: list[str] = []
    for window, what in WINDOWS.items():
        rows = [r for r in all_rows if r["window"] == window]
        rates = sorted({float(r["rate"]) for r in rows})
        by = {(float(r["rate"]), r["clip"]): r for r in rows}
        clips = sorted({r["clip"] for r in rows})
        paired = [
            c
            for c in clips
            if all(
                by[(x, c)]["success"] == "1" and int(by[(x, c)]["steps_in_window"]) >= 2
                for x in rates
            )
        ]
        keys = ("robot_speed_mps", "ref_speed_mps", "robot_cadence_hz", "ref_cadence_hz")
        mean = {x: {k: _mean([float(by[(x, c)][k]) for c in paired]) for k in keys} for x in rates}
        v1, c1 = mean[1.0]["robot_speed_mps"], mean[1.0]["robot_cadence_hz"]
        out += [
            f"**{label}**, {what} ({len(paired)} of {len(clips)} clips succeed at every rate; "
            "means over those)\n",
            "| rate s | robot speed (m/s) | ref. speed (m/s) | speed ratio | robot speed / its "
            "1x | robot cadence (touchdowns/s) | ref. cadence | cadence ratio | robot cadence / "
            "its 1x |",
            "|---|---|---|---|---|---|---|---|---|",
        ]
        for x in rates:
            m = mean[x]
            v, vr = m["robot_speed_mps"], m["ref_speed_mps"]
            c, cr = m["robot_cadence_hz"], m["ref_cadence_hz"]
            out.append(
                f"| {x:g} | {v:.3f} | {vr:.3f} | {v / vr:.2f} | {v / v1:.2f} | {c:.2f} "
                f"| {cr:.2f} | {c / cr:.2f} | {c / c1:.2f} |"
            )
        out.append("")
    return out


def main(argv: list[str]) -> int:
    for spec in argv:
        label, _, folder = spec.rpartition("=")
        window = Path(folder) / "clip_window.csv"
        if Path(folder).is_file():  # a clip_window.csv alone
            print("\n".join(summarize_window(Path(folder), label)))
            continue
        rows, n, total = summarize(Path(folder))
        print(f"**{label}** ({n} of {total} clips succeed at every rate; means over those)\n")
        print(
            "| rate s | success | robot speed (m/s) | ref. speed (m/s) | speed ratio "
            "| robot speed / its 1x | robot stride (m) | ref. stride (m) | stride ratio |"
        )
        print("|---|---|---|---|---|---|---|---|---|")
        print("\n".join(rows) + "\n")
        if window.is_file():
            print("\n".join(summarize_window(window, label)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
