"""Mean of the `aggregate.csv` rows of several eval reports, per motion set and method (lab script).

Each report is one evaluation seed (or one call) of the same suite; a row missing from a
report (not available there) is left out of that method's mean, and the table says over
how many reports each mean is. Success is summed (successes of all reports over their
rollouts), the other columns are means of the reports' values.

    python docs/log/mean_over_reports.py REPORT_DIR ... [--columns pos_1s_cm,rot_1s_deg]
"""

from __future__ import annotations

import argparse
import csv
from collections import defaultdict
from pathlib import Path

DEFAULT_COLUMNS = (
    "pos_1s_cm,rot_1s_deg,joint_limit_margin,foot_roll_deg,knee_valgus_cm,foot_slip_mps,"
    "joint_margin_min_rad,speed_mps,ref_speed_mps"
)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("reports", nargs="+", type=Path)
    ap.add_argument("--columns", default=DEFAULT_COLUMNS)
    args = ap.parse_args()
    columns = args.columns.split(",")
    rows: dict[tuple[str, str], list[dict[str, str]]] = defaultdict(list)
    for report in args.reports:
        with (report / "aggregate.csv").open() as f:
            for row in csv.DictReader(f):
                if row["status"] == "ok":
                    rows[(row["motion_set"], row["method"])].append(row)
    head = ["Motion set", "Method", "reports", "Succ. (%)", "successes", *columns]
    print("| " + " | ".join(head) + " |")
    print("|" + "---|" * len(head))
    for (motion_set, method), group in rows.items():
        n_ok = sum(float(r["num_success"]) for r in group)
        n = sum(float(r["num_rollouts"]) for r in group)
        means = [sum(float(r[c]) for r in group) / len(group) for c in columns]
        cells = [motion_set, method, str(len(group)), f"{100 * n_ok / n:.1f}"]
        cells += [f"{n_ok:.0f} of {n:.0f}", *(f"{m:.3g}" for m in means)]
        print("| " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
