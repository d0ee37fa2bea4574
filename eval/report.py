"""The evaluation report folder: CSV, markdown tables in the paper's units, plots, logs.

``write_report(result, out_dir, mcap=..., video=...)`` writes the folder below in one go;
``ReportWriter`` writes it row by row as a suite runs (``mjx-async eval`` uses it), so a
suite that stops part-way keeps its finished rows, marked as a partial report::

    index.md                  the table, the plots and links to everything below
    table.md                  the markdown table alone
    aggregate.csv             one line per row and motion set (every metric, SI + paper units)
    results.json              the same, machine-readable, plus the settings
    per_clip/<set>__<row>.csv per-clip metrics of each evaluated row
    plots/*.png               interval error vs time since the update, per-clip success,
                              the sweep (replan / speed) or the per-set bars (ood)
    mcap/<set>__<row>/<clip>.mcap   one Foxglove-ready log per episode (with --mcap; the
                              first N of each row with --mcap-clips N)
    videos/<set>__<row>/<clip>.mp4  rendered episodes (with --video, where EGL/OSMesa work)
    rows/<set>__<row>.json    each finished row's results, written after its files, from
                              which ``eval --resume`` reports it again without rerunning it

Units in the tables follow the paper: success in percent, positions in centimetres,
rotations in degrees, linear velocities in m/s, angular velocities in rad/s, the joint-limit
margin as a fraction of the joint range. Rows that could not run show "not available"
and the reason; the interval (``*_1s``) columns of reference-only rows (TEACHER, Sync W.SC)
show "/" as in the paper.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import os
import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from mjx_async.errors import ConfigError
from mjx_async.eval import metrics as mt
from mjx_async.eval import plots
from mjx_async.eval.rollout import METRIC_KEYS, canonical_settings
from mjx_async.readers import read_json_object

#: column key -> (header, scale, decimals) (``metrics.METRIC_COLUMNS``).
COLUMNS: dict[str, tuple[str, float, int]] = {
    c.key: (c.header, c.scale, c.decimals) for c in mt.METRIC_COLUMNS
}
#: Columns measured over planning intervals (blank for a reference-only row).
INTERVAL_KEYS: tuple[str, ...] = (*mt.INTERVAL_FIELDS, *mt.RATIO_FIELDS)
#: Columns of the aggregate and per-clip CSVs.
CSV_KEYS: tuple[str, ...] = (*mt.COUNT_FIELDS, *(c.key for c in mt.METRIC_COLUMNS))


def slug(text: str) -> str:
    """A file-name-safe version of ``text`` (``"Sync W.SC"`` -> ``"sync_w_sc"``)."""
    s = re.sub(r"[^a-z0-9]+", "_", text.lower()).strip("_")
    return s or "row"


def row_slug(r: Any) -> str:
    return set_row_slug(r.motion_set, r.label)


def set_row_slug(motion_set: str, label: str) -> str:
    """``<set>__<row>``: how a row's per-clip CSV, logs and saved row are named."""
    return f"{slug(motion_set)}__{slug(label)}"


def format_value(key: str, value: Any) -> str:
    """A metric in the paper's unit and precision (``"nan"`` for NaN)."""
    _, scale, dec = COLUMNS[key]
    try:
        v = float(value)
    except (TypeError, ValueError):
        return str(value)
    if not math.isfinite(v):
        return "nan"
    return f"{scale * v:.{dec}f}"


def markdown_table(result: Any) -> str:
    """The suite's table (one line per row and motion set)."""
    cols = result.suite.columns
    multi = len(result.motion_sets) > 1
    head = (["Motion set"] if multi else []) + ["Method"] + [COLUMNS[c][0] for c in cols]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    notes: list[str] = []
    no_success_rows = False
    slash_rows = False
    for r in result.rows:
        cells = ([r.motion_set] if multi else []) + [r.label]
        if not r.available:
            notes.append(f"{r.label}" + (f" ({r.motion_set})" if multi else "") + f": {r.reason}")
            cells += ["not available"] + [""] * (len(cols) - 1)
        else:
            no_success = r.aggregate.get("success_rate") == 0.0
            for c in cols:
                cell = format_value(c, r.aggregate.get(c, float("nan")))
                if r.row.reference_only and c in INTERVAL_KEYS:
                    cell = "/"
                    slash_rows = True
                elif no_success and cell == "nan":
                    cell = "-"  # errors average over successful rollouts: none here
                    no_success_rows = True
                cells.append(cell)
        lines.append("| " + " | ".join(cells) + " |")
    text = "\n".join(lines) + "\n"
    if slash_rows:
        text += (
            "\n/: not applicable, as in the paper: this row sees the dense reference at every "
            "control step (no sparse plan held between updates), so the errors over the "
            "interval since the last plan (the *_1s columns) do not exist for it.\n"
        )
    if no_success_rows:
        text += (
            "\n-: no successful rollout in that row; errors and margins are means over "
            "successful rollouts only.\n"
        )
    refs = {
        r.motion_set: str(r.aggregate["ratio_reference"])
        for r in result.rows
        if r.available and r.aggregate.get("ratio_reference")
    }
    if refs and set(mt.RATIO_FIELDS) & set(cols):
        if len(set(refs.values())) == 1:
            where = f"{next(iter(refs.values()))} on every set"
        else:
            where = "; ".join(f"{ref} on {name}" for name, ref in refs.items())
        text += (
            f"\nRatios: Pos_1s and Rot_1s over those of the reference row of the same motion "
            f"set ({where}).\n"
        )
    if "success_rate" in cols:
        text += success_interval_note(result.rows, multi)
    if notes:
        text += "\nNot available:\n\n" + "\n".join(f"- {n}" for n in notes) + "\n"
    return text


def success_interval_note(rows: Any, multi: bool) -> str:
    """A note under a table: each evaluated row's successes of its rollouts with their
    95 % Wilson interval (``metrics.wilson_interval``), so that a difference between rows
    can be read against the number of clips ("" when no row has counts)."""
    parts = []
    for r in rows:
        if not r.available:
            continue
        try:
            n = int(r.aggregate["num_rollouts"])
            k = int(r.aggregate["num_success"])
        except (KeyError, TypeError, ValueError):
            continue
        lo, hi = mt.wilson_interval(k, n)
        where = f"{r.motion_set} / " if multi else ""
        parts.append(f"{where}{r.label} {k} of {n} ({100 * lo:.0f}-{100 * hi:.0f} %)")
    if not parts:
        return ""
    return "\nSuccesses with 95 % Wilson intervals: " + "; ".join(parts) + ".\n"


#: Clips whose reference pelvis moves at least this fast (m/s) count as locomotion.
MOVING_REF_SPEED_MPS = 0.1
#: Robot / reference speed under which a policy is flagged as falling behind.
BEHIND_SPEED_RATIO = 0.5


def locomotion_table(result: Any) -> str:
    """Robot against reference pelvis speed on the successful clips that move.

    Success only asks that the robot does not fall, so a policy that stands while the
    reference walks away passes it (an early teacher did, at a quarter of the
    reference's speed). Per row: the successful clips whose reference moves at least
    ``MOVING_REF_SPEED_MPS``, their mean robot and reference speeds, and the ratio, flagged
    under ``BEHIND_SPEED_RATIO``. Empty when no such clip exists.
    """
    lines: list[str] = []
    flagged = False
    for r in result.rows:
        if not r.available:
            continue
        moving = []
        for c in r.per_clip:
            try:
                ok = float(c.get("num_success", 0.0)) > 0
                robot, ref = float(c["speed_mps"]), float(c["ref_speed_mps"])
            except (KeyError, TypeError, ValueError):
                continue
            if ok and math.isfinite(robot) and math.isfinite(ref) and ref >= MOVING_REF_SPEED_MPS:
                moving.append((robot, ref))
        if not moving:
            continue
        robot_mps = float(np.mean([m[0] for m in moving]))
        ref_mps = float(np.mean([m[1] for m in moving]))
        ratio = robot_mps / ref_mps
        flag = ratio < BEHIND_SPEED_RATIO
        flagged |= flag
        lines.append(
            f"| {r.motion_set} | {r.label} | {len(moving)} | {robot_mps:.3f} | {ref_mps:.3f} | "
            f"{ratio:.2f}{' **behind**' if flag else ''} |"
        )
    if not lines:
        return ""
    head = [
        "| Motion set | Method | moving clips | robot speed (m/s) | ref. speed (m/s) | ratio |",
        "|---|---|---|---|---|---|",
    ]
    text = "\n".join(head + lines) + "\n"
    if flagged:
        text += (
            f"\n**behind**: the policy moves at under {BEHIND_SPEED_RATIO:g}x the reference's "
            "speed on clips it completes; it stays upright without following the motion.\n"
        )
    return text


def _write_csv(path: Path, rows: Sequence[dict[str, Any]]) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    keys: list[str] = []
    for r in rows:
        keys.extend(k for k in r if k not in keys)
    tmp = path.with_name(path.name + ".tmp")
    with tmp.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=keys)
        w.writeheader()
        for r in rows:
            w.writerow({k: r.get(k, "") for k in keys})
    os.replace(tmp, path)
    return path


def aggregate_rows(result: Any) -> list[dict[str, Any]]:
    """One dict per row and motion set (what ``aggregate.csv`` holds)."""
    out = []
    for r in result.rows:
        d: dict[str, Any] = {
            "suite": result.suite.name,
            "motion_set": r.motion_set,
            "method": r.label,
            "slot": r.row.slot,
            "env": r.env_name,
            "x": "" if r.row.x is None else r.row.x,
            "policy": r.policy,
            "status": "ok" if r.available else "not available",
            "reason": r.reason,
        }
        for k in CSV_KEYS:
            d[k] = r.aggregate.get(k, "") if r.available else ""
        out.append(d)
    return out


# --------------------------------------------------------------------------- logs


def episode_of(record: Any, i: int, name: str) -> Any:
    """The ``McapEpisode`` of rollout ``i`` (needs ``record_plans``); steps up to the last
    finite robot state."""
    from mjx_async.mcap_io import McapEpisode

    f = record.episode_fields(i)
    if "cache.plan_bk" not in f:
        raise ValueError("the record has no plans: evaluate with EvalSettings(record_plans=True)")
    finite = np.ones(f["robot.joint_pos"].shape[0], bool)
    for key in ("robot.joint_pos", "robot.root_pose_w", "robot.keypoint_pose_w", "cache.plan_bk"):
        a = f[key]
        finite &= np.all(np.isfinite(a.reshape(a.shape[0], -1)), axis=1)
    n = int(np.argmin(finite)) if not finite.all() else finite.size
    metrics = {key.split(".")[-1]: f[key][:n].astype(np.float64) for key in METRIC_KEYS}
    return McapEpisode(
        time_s=record.control_dt_s * (1.0 + np.arange(n)),
        joint_pos_rad=f["robot.joint_pos"][:n],
        root_pose_w=f["robot.root_pose_w"][:n],
        keypoint_pose_w=f["robot.keypoint_pose_w"][:n],
        plan_bk=f["cache.plan_bk"][:n],
        plan_base_pose_w=f["cache.base_pose_w"][:n],
        metrics=metrics,
        joint_names=record.joint_names,
        keypoint_names=record.keypoint_names,
        name=name,
    )


def write_episode_logs(
    record: Any,
    out_dir: str | os.PathLike[str],
    prefix: str = "",
    max_episodes: int | None = None,
) -> list[Path]:
    """One MCAP per rollout of ``record`` in ``out_dir`` (``<clip>.mcap``): every rollout,
    or the first ``max_episodes``."""
    from mjx_async.mcap_io import write_episode_mcap

    if max_episodes is not None and max_episodes < 1:
        raise ValueError(f"max_episodes must be >= 1 or None, got {max_episodes}")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for i, clip in enumerate(record.clip_names[:max_episodes]):
        ep = episode_of(record, i, f"{prefix}{clip}")
        if ep.num_steps == 0:
            continue
        paths.append(write_episode_mcap(out / f"{slug(clip)}.mcap", ep))
    return paths


def episode_qpos(record: Any, i: int, fps: float = 25.0) -> tuple[np.ndarray, np.ndarray, float]:
    """``(qpos [F, nq], reference keypoints [F, 3, 3], frame rate)`` of rollout ``i`` of a
    record, one frame every ``round(1 / (fps dt))`` control steps, up to its last finite
    robot state (a rollout that falls ends there)."""
    from mjx_async.robot import load_g1

    g1 = load_g1()
    f = record.episode_fields(i)
    stride = max(1, round(1.0 / (fps * record.control_dt_s)))
    root = f["robot.root_pose_w"][::stride]
    ok = np.all(np.isfinite(root), axis=1) & np.all(
        np.isfinite(f["robot.joint_pos"][::stride]), axis=1
    )
    n = int(np.argmin(ok)) if not ok.all() else ok.size
    qpos = np.tile(np.asarray(g1.default_qpos, np.float64), (n, 1))
    qpos[:, :7] = root[:n]
    qpos[:, np.asarray(g1.joint_qpos_adr)] = f["robot.joint_pos"][::stride][:n]
    markers = f["ref.keypoint_pose_w"][::stride][:n, :, :3]
    return qpos, markers, 1.0 / (stride * record.control_dt_s)


def render_episode(record: Any, i: int, path: str | os.PathLike[str], fps: float = 25.0) -> Path:
    """An mp4 of rollout ``i`` (the reference keypoints as red markers)."""
    from mjx_async.render import render_qpos_frames, select_gl_backend, write_video

    select_gl_backend()
    qpos, markers, rate = episode_qpos(record, i, fps)
    frames = render_qpos_frames(qpos, markers_w=markers)
    return write_video(frames, path, fps=rate)


# --------------------------------------------------------------------------- report


def _success(r: Any) -> np.ndarray:
    return np.asarray(r.per_rollout.success if r.success is None else r.success, bool)


def _clip_names(r: Any) -> tuple[str, ...]:
    return tuple(r.clip_names) if r.clip_names else tuple(r.record.clip_names)


def _interval_curve(r: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    if r.interval_curve is not None:
        return tuple(np.asarray(a, np.float64) for a in r.interval_curve)  # type: ignore[return-value]
    return plots.interval_error_curve(r.record, _success(r))


# --------------------------------------------------------------------------- resuming

#: Folder of a report that holds one JSON file per finished row and motion set.
ROWS_DIR = "rows"


def _json_default(o: Any) -> Any:
    """JSON for NumPy arrays and scalars; anything else as its ``str``."""
    if isinstance(o, np.ndarray):
        return o.tolist()
    return o.item() if hasattr(o, "item") else str(o)


def row_record(r: Any, files: _RowFiles, out: Path) -> dict[str, Any]:
    """What ``load_finished`` needs to report the finished row ``r`` again: its results,
    its clips' names and outcomes, its interval-error curve and the files written for it
    (relative to the report folder ``out``)."""
    rel = lambda p: Path(p).relative_to(out).as_posix()  # noqa: E731
    return {
        "label": r.label,
        "motion_set": r.motion_set,
        "policy": r.policy,
        "env_name": r.env_name,
        "seconds": r.seconds,
        "aggregate": r.aggregate,
        "per_clip": r.per_clip,
        "clip_names": list(_clip_names(r)),
        "success": _success(r).tolist(),
        "interval_curve": [np.asarray(a).tolist() for a in _interval_curve(r)],
        "interval_errors": pack_samples(getattr(r, "interval_errors", None)),
        "files": {
            "per_clip": rel(files.per_clip) if files.per_clip is not None else None,
            "mcap": None if files.mcap is None else [rel(p) for p in files.mcap],
            "videos": None if files.videos is None else [rel(p) for p in files.videos],
            "video_note": files.video_note,
        },
    }


def _plots(result: Any, out: Path) -> list[tuple[str, Path, str]]:
    """The report's plots: ``(title, file, note)`` each (``note`` may be empty)."""
    done = [r for r in result.rows if r.available]
    if not done:
        return []
    multi = len(result.motion_sets) > 1
    name = (lambda r: f"{r.label} [{r.motion_set}]") if multi else (lambda r: r.label)
    made: list[tuple[str, Path, str]] = []
    # Rows whose interval columns the table shows as "/" (they see the dense reference)
    # have no interval error to plot either.
    interval_rows = [r for r in done if not r.row.reference_only]
    if interval_rows:
        made.append(
            (
                "Planning-frame error vs time since the plan update",
                plots.plot_interval_errors(
                    [(r.label, *_interval_curve(r)) for r in interval_rows],
                    out / "plots" / "interval_error.png",
                    panels=[r.motion_set for r in interval_rows] if multi else None,
                ),
                "",
            )
        )
    made.append(
        (
            "Per-clip success",
            plots.plot_per_clip_success(
                [(name(r), _clip_names(r), _success(r)) for r in done],
                out / "plots" / "per_clip_success.png",
            ),
            "",
        )
    )
    suite = result.suite
    if suite.x_label is not None:
        for set_name in result.motion_sets:
            rows = [r for r in done if r.motion_set == set_name and r.row.x is not None]
            if not rows:
                continue
            keys = [c for c in suite.columns if c in COLUMNS]
            series = {
                COLUMNS[k][0]: [COLUMNS[k][1] * float(r.aggregate.get(k, np.nan)) for r in rows]
                for k in keys
            }
            slots = [r.row.slot for r in rows]
            p = plots.plot_sweep(
                [r.row.x for r in rows],
                series,
                out / "plots" / f"sweep_{slug(set_name)}.png",
                suite.x_label,
                suite.title,
                groups=slots if len(set(slots)) > 1 else None,
            )
            made.append((f"Sweep ({set_name})", p, ""))
    if suite.name == "ood":
        made.extend(_ood_plots(result, done, out))
    return made


def ood_style(row: Any, suite: Any) -> str:
    """How the ``ood`` figures draw a suite row (``plots.OOD_STYLES``): ``"post"`` for a
    post-trained row, ``"zero_shot"`` for a row some post-trained row started from,
    ``"baseline"`` for the others."""
    if getattr(row, "post_from", None):
        return "post"
    if row.slot in {r.post_from for r in suite.rows if getattr(r, "post_from", None)}:
        return "zero_shot"
    return "baseline"


def _group(row: Any) -> str:
    return getattr(row, "group", None) or row.label


def _float(d: Mapping[str, Any], key: str) -> float:
    try:
        return float(d.get(key, np.nan))
    except (TypeError, ValueError):
        return float("nan")


def _ood_plots(result: Any, done: Sequence[Any], out: Path) -> list[tuple[str, Path, str]]:
    """The ``ood`` suite's figures: the Fig. 5 summary and, per motion set, the Fig. 7
    error distributions of each family with a zero-shot and a post-trained row."""
    from mjx_async.eval.suites import OOD_REFERENCE_SLOT

    suite = result.suite
    sets = list(result.motion_sets)
    by_key = {(r.motion_set, r.label): r for r in done}
    rows = [row for row in suite.rows if any(r.label == row.label for r in done)]
    refs = {
        s: next((r for r in done if r.motion_set == s and r.row.slot == OOD_REFERENCE_SLOT), None)
        for s in sets
    }
    ref_label = next((r.label for r in refs.values() if r is not None), None)
    entries = []
    for row in rows:
        vals: dict[str, list[float]] = {k: [] for k, _, _ in plots.OOD_PANELS}
        for s in sets:
            r = by_key.get((s, row.label))
            a = r.aggregate if r is not None else {}
            ref = refs[s]
            vals["success"].append(100.0 * _float(a, "success_rate"))
            for key, metric in (("pos_ratio", "pos_1s_cm"), ("rot_ratio", "rot_1s_deg")):
                vals[key].append(
                    _float(a, metric) / _float(ref.aggregate, metric)
                    if ref is not None and _float(ref.aggregate, metric) > 0
                    else float("nan")
                )
            vals["margin"].append(_float(a, "joint_limit_margin"))
        entries.append(plots.OodEntry(row.label, _group(row), ood_style(row, suite), vals))
    wanted = next((r.label for r in suite.rows if r.slot == OOD_REFERENCE_SLOT), "the reference")
    if ref_label is None:
        note = (
            f"Pos_1s / Rot_1s ratios not drawn: no '{wanted}' row was evaluated (pass "
            f"--policy {OOD_REFERENCE_SLOT}=PATH); the table's ratio columns use "
            "another reference row"
        )
    else:
        missing = [s for s in sets if refs[s] is None]
        note = f"ratios over '{ref_label}'" + (
            f"; not drawn on {', '.join(missing)} (no such row there)" if missing else ""
        )
    panel_notes = {} if ref_label is not None else {"pos_ratio": f"no '{wanted}' row"}
    panel_notes.setdefault("rot_ratio", panel_notes.get("pos_ratio", ""))
    made = [
        (
            "OOD summary (paper Fig. 5): success, normalised interval errors, joint margin",
            plots.plot_ood_summary(
                sets,
                entries,
                out / "plots" / "ood_summary.png",
                reference=ref_label,
                notes={k: v for k, v in panel_notes.items() if v},
                title=suite.title,
            ),
            note,
        )
    ]
    for s in sets:
        families, unit, how = _error_families(suite, [r for r in done if r.motion_set == s])
        if not families:
            continue
        p = plots.plot_error_distributions(
            families,
            out / "plots" / f"ood_errors_{slug(s)}.png",
            unit=unit,
            title=f"{s}: interval errors before / after post-training",
        )
        made.append((f"Error distributions before / after post-training ({s}, Fig. 7)", p, how))
    return made


def _error_families(
    suite: Any, rows: Sequence[Any]
) -> tuple[list[tuple[str, str, list[plots.ErrorSamples]]], str, str]:
    """The families of one motion set's evaluated rows with a zero-shot row and at least
    one post-trained row: ``(families, unit, note)``. Each family's samples are taken on
    the clips every one of its rows completed (else, when there is none, each row's own
    successful clips, said in its note): one per asynchronous interval when every row
    kept them (``RowResult.interval_errors``), else one per clip."""
    by_slot = {r.row.slot: r for r in rows}
    picked: list[tuple[str, list[Any]]] = []
    for base in dict.fromkeys(r.post_from for r in suite.rows if r.post_from):
        zero = by_slot.get(base)
        posts = [by_slot[r.slot] for r in suite.rows if r.post_from == base and r.slot in by_slot]
        if zero is not None and posts:
            picked.append((_group(zero.row), [zero, *posts]))
    if not picked:
        return [], "interval", ""
    per_interval = all(r.interval_errors is not None for _, fam in picked for r in fam)
    unit = "interval" if per_interval else "clip"
    families = []
    for group, fam in picked:
        ok = [{c for c, s in zip(_clip_names(r), _success(r), strict=True) if s} for r in fam]
        common = set.intersection(*ok)
        clip_sets = [common] * len(fam) if common else ok
        note = (
            f"{len(common)} clip(s) every row completes"
            if common
            else "no clip every row completes: each row's own"
        )
        samples = [
            plots.ErrorSamples(
                r.label.removeprefix(f"{group} ") or r.label,
                ood_style(r.row, suite),
                *_samples(r, c, per_interval),
            )
            for r, c in zip(fam, clip_sets, strict=True)
        ]
        families.append((group, note, samples))
    how = (
        f"one sample per {unit} of the successful rollouts (errors of a fall are not "
        "defined), on the clips every row of the family completes (each family's title "
        "says how many)"
    )
    return families, unit, how


def _samples(r: Any, clips: set[str], per_interval: bool) -> tuple[list[float], list[float]]:
    """``(pos_cm, rot_deg)`` of row ``r`` on ``clips``: per interval or per clip."""
    if per_interval:
        d = r.interval_errors
        keep = [i for i, c in enumerate(d["clip"]) if c in clips]
        return [d["pos_1s_cm"][i] for i in keep], [d["rot_1s_deg"][i] for i in keep]
    keep_rows = [c for c in r.per_clip if str(c.get("clip")) in clips]
    return (
        [_float(c, "pos_1s_cm") for c in keep_rows],
        [_float(c, "rot_1s_deg") for c in keep_rows],
    )


def post_training_table(result: Any) -> str:
    """Before / after post-training: for each motion set and post-trained row that ran,
    its zero-shot row's value, its own and the change, for success, ``Pos_1s``, ``Rot_1s``,
    the joint-limit margin and the lower-body metrics. On the OOD sets this is the gain;
    on the original (procedural) set, forgetting. Empty when no pair ran."""
    keys = ("success_rate", "pos_1s_cm", "rot_1s_deg", "joint_limit_margin")
    keys += tuple(k for k in mt.LOWER_BODY_FIELDS if k in COLUMNS)
    lines = []
    for r in result.rows:
        base = getattr(r.row, "post_from", None)
        if not base or not r.available:
            continue
        zero = next(
            (z for z in result.rows if z.motion_set == r.motion_set and z.row.slot == base), None
        )
        if zero is None or not zero.available:
            continue
        cells = [r.motion_set, r.label, zero.label]
        for k in keys:
            before, after = _float(zero.aggregate, k), _float(r.aggregate, k)
            scale, dec = COLUMNS[k][1], COLUMNS[k][2]
            if math.isfinite(before) and math.isfinite(after):
                cells.append(
                    f"{scale * before:.{dec}f} -> {scale * after:.{dec}f} "
                    f"({scale * (after - before):+.{dec}f})"
                )
            else:
                cells.append(f"{format_value(k, before)} -> {format_value(k, after)}")
        lines.append("| " + " | ".join(cells) + " |")
    if not lines:
        return ""
    head = ["Motion set", "Post-trained", "from (zero-shot)", *(COLUMNS[k][0] for k in keys)]
    return "\n".join(["| " + " | ".join(head) + " |", "|" + "---|" * len(head), *lines]) + "\n"


@dataclasses.dataclass
class _RowFiles:
    """What ``ReportWriter`` wrote for one finished row."""

    per_clip: Path | None = None
    mcap: list[Path] | None = None
    videos: list[Path] | None = None
    video_note: str = ""


def _saved_row(d: Mapping[str, Any], row: Any, out: Path) -> tuple[Any, _RowFiles]:
    """The finished row saved as ``d`` (a ``rows/*.json`` of the report folder ``out``,
    as ``row_record`` writes it) for the suite row ``row``: a ``suites.RowResult``
    without a record, and the files written for it."""
    from mjx_async.eval.suites import RowResult

    f = d["files"]
    files = _RowFiles(
        per_clip=None if f["per_clip"] is None else out / f["per_clip"],
        mcap=None if f["mcap"] is None else [out / p for p in f["mcap"]],
        videos=None if f["videos"] is None else [out / p for p in f["videos"]],
        video_note=f["video_note"],
    )
    res = RowResult(
        row=row,
        motion_set=d["motion_set"],
        available=True,
        policy=d["policy"],
        env_name=d["env_name"],
        aggregate=dict(d["aggregate"]),
        per_clip=list(d["per_clip"]),
        seconds=float(d["seconds"]),
        clip_names=tuple(d["clip_names"]),
        success=np.asarray(d["success"], bool),
        interval_curve=tuple(np.asarray(a, np.float64) for a in d["interval_curve"]),
        interval_errors=_saved_samples(d.get("interval_errors")),
    )
    return res, files


def pack_samples(d: Mapping[str, Sequence[Any]] | None) -> dict[str, list[Any]] | None:
    """``RowResult.interval_errors`` as a saved row keeps them: each sample's clip as an
    index into ``clips`` (the distinct names), the errors as they are."""
    if d is None:
        return None
    names = list(dict.fromkeys(str(c) for c in d["clip"]))
    at = {n: i for i, n in enumerate(names)}
    return {
        "clips": names,
        "clip": [at[str(c)] for c in d["clip"]],
        "pos_1s_cm": [float(v) for v in d["pos_1s_cm"]],
        "rot_1s_deg": [float(v) for v in d["rot_1s_deg"]],
    }


def row_json(saved: Mapping[str, Any]) -> str:
    """A saved row as JSON text: one item a line (``indent=1``), except its
    ``interval_errors``, written on one line (thousands of numbers in a GPU report)."""
    rest = {k: v for k, v in saved.items() if k != "interval_errors"}
    text = json.dumps(rest, indent=1, default=_json_default)
    samples = saved.get("interval_errors")
    if samples is None or not rest:
        return json.dumps(dict(saved), indent=1, default=_json_default)
    one_line = json.dumps(samples, separators=(",", ":"), default=_json_default)
    assert text.endswith("\n}")
    return f'{text[:-2]},\n "interval_errors": {one_line}\n}}'


def _saved_samples(d: Any) -> dict[str, list[Any]] | None:
    """A saved row's ``interval_errors`` (``pack_samples``) as ``RowResult`` holds them;
    ``None`` when it has none or they are malformed: the error distributions then fall
    back to the row's per-clip errors."""
    keys = ("clip", "pos_1s_cm", "rot_1s_deg")
    if not isinstance(d, Mapping) or not all(isinstance(d.get(k), list) for k in keys):
        return None
    if len({len(d[k]) for k in keys}) != 1:
        return None
    names = d.get("clips")
    try:
        clips = [str(c) if names is None else str(names[int(c)]) for c in d["clip"]]
    except (TypeError, ValueError, IndexError):
        return None
    nan = float("nan")
    return {
        "clip": clips,
        "pos_1s_cm": [nan if v is None else float(v) for v in d["pos_1s_cm"]],
        "rot_1s_deg": [nan if v is None else float(v) for v in d["rot_1s_deg"]],
    }


def _canonical_key(key: Any) -> Any:
    if isinstance(key, dict) and isinstance(key.get("settings"), dict):
        return {**key, "settings": canonical_settings(key["settings"])}
    return key


class ReportWriter:
    """Writes the report folder row by row, so that a suite that stops part-way (an
    error, a kill, a device's time limit) leaves the rows it finished.

    ``update(result)`` writes the per-clip CSV, MCAP logs and videos of rows it has not
    written yet, then rewrites the summary (``index.md``, ``table.md``, ``aggregate.csv``,
    ``results.json``, plots) over the rows so far; a result with fewer rows than its
    ``rows_total`` is marked partial in ``index.md`` and ``results.json``.
    """

    def __init__(
        self,
        out_dir: str | os.PathLike[str],
        *,
        mcap: bool = False,
        mcap_clips: int | None = None,
        video: bool = False,
        video_clips: int = 1,
        command: str = "",
        platform: str = "",
    ) -> None:
        self.out = Path(out_dir)
        self.mcap, self.mcap_clips = mcap, mcap_clips
        self.video, self.video_clips = video, video_clips
        self.command, self.platform = command, platform
        self.resume_key: dict[str, Any] | None = None
        #: row label -> the key a finished row is saved and kept under (``eval.command.
        #: row_resume_keys``); a label without one uses ``resume_key``.
        self.row_keys: dict[str, dict[str, Any]] = {}
        #: set by ``load_finished``: finished rows it did not keep because this run gives
        #: their slot no policy (``"LABEL (SET): POLICY"``), so that the caller can say so
        self.not_kept: list[str] = []
        self._files: dict[tuple[str, str], _RowFiles] = {}  # (motion set, row label)

    def load_finished(self, suite: Any) -> dict[str, list[Any]]:
        """The rows of ``suite`` that an earlier run finished in this report folder
        (``rows/*.json``) under the key this run gives their label (``row_keys``, else
        ``resume_key``; a row saved before row keys existed, under the whole evaluation's
        ``resume_key``, is kept when that matches), as ``suites.RowResult`` without a
        record, by row label; their files are kept, not written again. Rows of another
        evaluation or policy, or whose files are gone, are left out (they run again).
        Raises ``ConfigError`` naming the file when one cannot be read."""
        by_label = {row.label: row for row in suite.rows}
        found: dict[str, list[Any]] = {}
        self.not_kept = []
        folder = self.out / ROWS_DIR
        for path in sorted(folder.glob("*.json")) if folder.is_dir() else []:
            try:
                d = read_json_object(path, error=ConfigError, what="finished row")
                row = by_label.get(d["label"])
                if row is None:
                    continue
                saved_key = _canonical_key(d.get("resume_key"))
                wanted_key = _canonical_key(self.row_keys.get(row.label, self.resume_key))
                if saved_key != wanted_key and saved_key != _canonical_key(self.resume_key):
                    if (
                        self.row_keys
                        and row.label not in self.row_keys
                        and isinstance(saved_key, dict)
                        and "policy" in saved_key
                    ):
                        self.not_kept.append(
                            f"{row.label} ({d.get('motion_set', '?')}): {saved_key['policy']}"
                        )
                    continue
                res, files = _saved_row(d, row, self.out)
            except (OSError, ValueError, KeyError, TypeError) as e:
                raise ConfigError(f"--resume: cannot read the finished row {path}: {e}") from e
            wanted = [files.per_clip, *(files.mcap or []), *(files.videos or [])]
            if any(p is not None and not Path(p).is_file() for p in wanted):
                continue
            self._files[(res.motion_set, res.label)] = files
            found.setdefault(res.label, []).append(res)
        return found

    def _row_files(self, r: Any) -> _RowFiles:
        files = _RowFiles()
        if not r.available:
            return files
        s = row_slug(r)
        files.per_clip = _write_csv(self.out / "per_clip" / f"{s}.csv", r.per_clip)
        if self.mcap:
            files.mcap = write_episode_logs(
                r.record, self.out / "mcap" / s, f"{r.label} / ", self.mcap_clips
            )
        if self.video:
            from mjx_async.render import RenderUnavailableError

            files.videos = []
            for i in range(min(self.video_clips, r.record.num_rollouts)):
                name = f"{slug(r.record.clip_names[i])}.mp4"
                try:
                    files.videos.append(render_episode(r.record, i, self.out / "videos" / s / name))
                except RenderUnavailableError as e:
                    files.video_note = f"{r.label}: {e}"
                    break
        # last: its presence says the row's files are all written (``load_finished``)
        (self.out / ROWS_DIR).mkdir(parents=True, exist_ok=True)
        key = self.row_keys.get(r.label, self.resume_key)
        saved = {**row_record(r, files, self.out), "resume_key": key}
        _write_text(self.out / ROWS_DIR / f"{s}.json", row_json(saved))
        return files

    def update(self, result: Any) -> Path:
        """Write what is new in ``result``; returns ``index.md``."""
        self.out.mkdir(parents=True, exist_ok=True)
        for r in result.rows:
            if (r.motion_set, r.label) not in self._files:
                self._files[(r.motion_set, r.label)] = self._row_files(r)
        return self._write_summary(result)

    def _write_summary(self, result: Any) -> Path:
        out = self.out
        total = getattr(result, "rows_total", None) or len(result.rows)
        complete = len(result.rows) >= total
        table = markdown_table(result)
        _write_text(out / "table.md", f"# {result.suite.title}\n\n{table}")
        _write_csv(out / "aggregate.csv", aggregate_rows(result))
        labels = [
            (f"{r.label} [{r.motion_set}]", self._files[(r.motion_set, r.label)])
            for r in result.rows
        ]
        per_clip_links = [(lab, f.per_clip) for lab, f in labels if f.per_clip is not None]
        mcap_links = [(lab, f.mcap) for lab, f in labels if f.mcap is not None]
        video_links = [(lab, f.videos) for lab, f in labels if f.videos is not None]
        video_notes = [f.video_note for _, f in labels if f.video_note]
        made = _plots(result, out)
        json_rows = aggregate_rows(result)
        for d, r in zip(json_rows, result.rows, strict=True):
            d["per_clip"] = r.per_clip
            d["seconds"] = r.seconds
        _write_text(
            out / "results.json",
            json.dumps(
                {
                    "suite": result.suite.name,
                    "title": result.suite.title,
                    "complete": complete,
                    "rows_done": len(result.rows),
                    "rows_total": total,
                    "motion_sets": result.motion_sets,
                    "settings": {k: getattr(result.settings, k) for k in vars(result.settings)}
                    if hasattr(result.settings, "__dict__")
                    else str(result.settings),
                    "command": self.command,
                    "platform": self.platform,
                    "resume_key": self.resume_key,
                    "rows": json_rows,
                },
                indent=1,
                default=_json_default,
            ),
        )
        rel = lambda p: Path(p).relative_to(out).as_posix()  # noqa: E731
        lines = [f"# Evaluation: {result.suite.title}", ""]
        if not complete:
            lines += [
                f"**Partial report: {len(result.rows)} of {total} rows finished.** The suite "
                "is still running, or it stopped before the other rows (see its output).",
                "",
            ]
        if self.command:
            lines += [f"Command: `{self.command}`", ""]
        if self.platform:
            lines += [f"Platform: {self.platform}", ""]
        lines += [
            "Motion sets: " + ", ".join(f"`{k}` ({v})" for k, v in result.motion_sets.items())
        ]
        s = result.settings
        lines += [
            "",
            f"Settings: seed {s.seed}, {s.num_envs} envs per batch, max clips "
            f"{s.max_clips or 'all'}, max steps per clip {s.max_steps or 'whole clip'}"
            + (
                f", action noise std {s.action_noise_std:g}."
                if getattr(s, "action_noise_std", 0.0)
                else "."
            ),
            "",
            "Units: success in %, positions in cm, rotations in degrees, linear velocities in "
            "m/s, angular velocities in rad/s, joint margin as a fraction of the joint range; "
            "errors and margins are means over successful rollouts (see docs/evaluation.md).",
            "",
            "## Results",
            "",
            table,
            "Files: [aggregate.csv](aggregate.csv), [results.json](results.json), "
            "[table.md](table.md)",
            "",
        ]
        loco = locomotion_table(result)
        if loco:
            lines += [
                "## Locomotion check",
                "",
                "Pelvis path length over time on the successful clips whose reference moves "
                f"(>= {MOVING_REF_SPEED_MPS:g} m/s): success alone is met by standing still.",
                "",
                loco,
            ]
        post = post_training_table(result)
        if post:
            lines += [
                "## Before / after post-training",
                "",
                "Each post-trained row against the zero-shot row it was post-trained from, on "
                "the same motion set (zero-shot -> post-trained (change)). On the OOD sets "
                "this is what post-training gained; on the original training set (e.g. "
                "`procedural`) it is what it forgot.",
                "",
                post,
            ]
        if made:
            lines += ["## Plots", ""]
            for title, p, note in made:
                lines += [f"### {title}", ""]
                lines += [note, ""] if note else []
                lines += [f"![{title}]({rel(p)})", ""]
        if per_clip_links:
            lines += ["## Per-clip results", ""]
            lines += [f"- {label}: [{rel(p)}]({rel(p)})" for label, p in per_clip_links]
            lines += [""]
        if mcap_links:
            lines += [
                "## Episode logs (MCAP)",
                "",
                "Open in Foxglove Studio: robot state on `/tf`, `/robot/root_pose`, "
                "`/robot/joint_state`, `/robot/keypoints`; the cached plan on `/plan`; "
                "per-step metrics on `/metrics`.",
                "",
            ]
            for label, paths in mcap_links:
                links = ", ".join(f"[{p.stem}]({rel(p)})" for p in paths)
                lines += [f"- {label}: {links}"]
            lines += [""]
        if self.video:
            lines += ["## Videos", ""]
            for label, paths in video_links:
                if paths:
                    lines += [f"- {label}: " + ", ".join(f"[{p.stem}]({rel(p)})" for p in paths)]
            for note in video_notes:
                lines += [f"- not rendered: {note}"]
            lines += [""]
        return _write_text(out / "index.md", "\n".join(lines))


def _write_text(path: Path, text: str) -> Path:
    """Write ``text`` through a temp file and a rename (a reader never sees half a file)."""
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)
    return path


def write_report(
    result: Any,
    out_dir: str | os.PathLike[str],
    *,
    mcap: bool = False,
    mcap_clips: int | None = None,
    video: bool = False,
    video_clips: int = 1,
    command: str = "",
    platform: str = "",
) -> Path:
    """Write the report folder (see the module docstring) in one go; returns ``index.md``."""
    writer = ReportWriter(
        out_dir,
        mcap=mcap,
        mcap_clips=mcap_clips,
        video=video,
        video_clips=video_clips,
        command=command,
        platform=platform,
    )
    return writer.update(result)


def rewrite_report(report_dir: str | os.PathLike[str]) -> Path:
    """Write a report folder's summary again (``index.md``, ``table.md``,
    ``aggregate.csv``, ``results.json`` and the plots) from what it saved: its
    ``results.json`` and ``rows/*.json``, with no evaluation. Used when the plots or
    tables are drawn differently (``mjx-async replot``); the per-clip CSVs, MCAP logs and
    videos are left as they are, and a report rewritten under unchanged code is unchanged
    except for its PNG files. Returns ``index.md``.

    Raises ``ConfigError`` naming the file when the folder has no readable report, or an
    evaluated row's saved file is missing or cannot be read."""
    from mjx_async.eval.rollout import EvalSettings
    from mjx_async.eval.suites import RowResult, SuiteResult, add_drift_ratios, get_suite

    out = Path(report_dir)
    summary = out / "results.json"
    try:
        d = read_json_object(summary, error=ConfigError, what="report summary")
        suite = get_suite(d["suite"])
        settings = EvalSettings(**d["settings"])
        saved_rows = list(d["rows"])
        motion_sets = dict(d["motion_sets"])
        rows_total = int(d.get("rows_total", len(saved_rows)))
    except (OSError, ValueError, KeyError, TypeError, ConfigError) as e:
        raise ConfigError(f"replot: {summary} is not a readable report summary: {e}") from e
    if any(e.get("status") == "ok" for e in saved_rows) and not (out / ROWS_DIR).is_dir():
        raise ConfigError(
            f"replot: {out} has no {ROWS_DIR}/ folder (a report written before rows were "
            "saved one by one): it can only be made again by evaluating"
        )
    by_label = {row.label: row for row in suite.rows}
    rows: list[Any] = []
    files: dict[tuple[str, str], _RowFiles] = {}
    for entry in saved_rows:
        label, motion_set = entry.get("method"), entry.get("motion_set")
        row = by_label.get(label)
        if row is None:
            raise ConfigError(
                f"replot: {summary} names a row {label!r} that suite {suite.name!r} does not have"
            )
        if entry.get("status") != "ok":
            rows.append(
                RowResult(
                    row=row,
                    motion_set=motion_set,
                    available=False,
                    reason=str(entry.get("reason", "")),
                    policy=str(entry.get("policy", "")),
                    env_name=str(entry.get("env", "")),
                )
            )
            files[(motion_set, label)] = _RowFiles()
            continue
        path = out / ROWS_DIR / f"{set_row_slug(motion_set, label)}.json"
        try:
            d_row = read_json_object(path, error=ConfigError, what="finished row")
            res, row_files = _saved_row(d_row, row, out)
        except (OSError, ValueError, KeyError, TypeError) as e:
            raise ConfigError(f"replot: cannot read the finished row {path}: {e}") from e
        rows.append(res)
        files[(motion_set, label)] = row_files
    writer = ReportWriter(
        out, command=str(d.get("command", "")), platform=str(d.get("platform", ""))
    )
    writer.resume_key = d.get("resume_key")
    writer.video = any(f.videos is not None or f.video_note for f in files.values())
    writer._files = files
    add_drift_ratios(rows, suite.ratio_slots)  # saved rows may predate their reference
    result = SuiteResult(suite, rows, motion_sets, settings, rows_total=rows_total)
    return writer._write_summary(result)
