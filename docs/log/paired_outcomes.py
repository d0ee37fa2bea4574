"""Paired success counts of eval reports that share clips and draws (lab script).

Reads the per-clip CSVs of several `mjx-async eval` reports made with the same motions,
`--num-envs`, seeds and machine (each clip then draws the same plan jitter and action
noise for every policy) and prints, per motion set, each policy's successes summed over
the reports, the clips it gains and loses against a base policy (with a two-sided sign
test) and its speed over the reference's on the clips every policy keeps.

    python docs/log/paired_outcomes.py --set ood1 --set ood2 \
        --base zs=async_ca_zero_shot \
        --policy l01=async_ca_post_trained_w_sg --policy l1=async_ca_post_trained_w_sg@L1 \
        REPORT_DIR ... [--alias L1=OTHER_REPORT_DIR ...]

A policy given as `FILE@ALIAS` is read from the report of the same position in the
`--alias ALIAS=DIR,DIR,...` list instead of the positional reports.
"""

from __future__ import annotations

import argparse
import csv
import math
from pathlib import Path

MOVING_REF_SPEED_MPS = 0.1


def sign_test_p(gained: int, lost: int) -> float:
    """Two-sided exact sign test of ``gained`` against ``lost`` discordant pairs."""
    n = gained + lost
    if n == 0:
        return 1.0
    k = min(gained, lost)
    return min(1.0, 2.0 * sum(math.comb(n, i) for i in range(k + 1)) / 2.0**n)


def load(path: Path) -> dict[str, dict[str, str]]:
    with path.open() as f:
        return {row["clip"]: row for row in csv.DictReader(f)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("reports", nargs="+", type=Path)
    ap.add_argument("--set", dest="sets", action="append", required=True)
    ap.add_argument("--base", required=True, help="NAME=per_clip file stem")
    ap.add_argument("--policy", action="append", default=[], help="NAME=stem[@ALIAS]")
    ap.add_argument("--alias", action="append", default=[], help="ALIAS=DIR,DIR,...")
    args = ap.parse_args()
    aliases = {a.split("=", 1)[0]: a.split("=", 1)[1].split(",") for a in args.alias}
    specs = [args.base, *args.policy]
    names = [s.split("=", 1)[0] for s in specs]

    def per_clip(spec: str, i: int, motion_set: str) -> dict[str, dict[str, str]]:
        stem = spec.split("=", 1)[1]
        folder = args.reports[i]
        if "@" in stem:
            stem, alias = stem.split("@")
            folder = Path(aliases[alias][i])
        return load(folder / "per_clip" / f"{motion_set}__{stem}.csv")

    for motion_set in args.sets:
        ok = {n: 0 for n in names}
        gained = {n: 0 for n in names}
        lost = {n: 0 for n in names}
        speeds: dict[str, list[tuple[float, float]]] = {n: [] for n in names}
        total = 0
        for i in range(len(args.reports)):
            rows = {n: per_clip(s, i, motion_set) for n, s in zip(names, specs, strict=True)}
            base = rows[names[0]]
            total += len(base)
            for clip in base:
                succ = {n: float(rows[n][clip]["success_rate"]) for n in names}
                for n in names:
                    ok[n] += int(succ[n])
                    gained[n] += int(succ[n] > succ[names[0]])
                    lost[n] += int(succ[n] < succ[names[0]])
                ref = float(base[clip]["ref_speed_mps"])
                if all(s == 1.0 for s in succ.values()) and ref >= MOVING_REF_SPEED_MPS:
                    for n in names:
                        speeds[n].append((float(rows[n][clip]["speed_mps"]), ref))
        print(f"{motion_set}: {total} rollouts, {len(speeds[names[0]])} kept by all and moving")
        for n in names:
            robot = sum(s for s, _ in speeds[n])
            ref = sum(r for _, r in speeds[n])
            ratio = robot / ref if ref else float("nan")
            pair = (
                ""
                if n == names[0]
                else (
                    f", gained / lost {gained[n]} / {lost[n]} "
                    f"(p = {sign_test_p(gained[n], lost[n]):.3f})"
                )
            )
            print(
                f"  {n}: {ok[n]} of {total} ({100 * ok[n] / total:.1f} %){pair}, "
                f"speed ratio {ratio:.2f}"
            )


if __name__ == "__main__":
    main()
