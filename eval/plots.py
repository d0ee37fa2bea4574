"""Evaluation plots as PNG files (matplotlib, Agg backend; nothing is shown on screen).

* ``interval_error_curve`` / ``plot_interval_errors``: the planning-frame error within the
  asynchronous interval against the time since the last plan update (mean over the valid
  steps of successful rollouts with that counter), one line per row, one column per
  motion set;
* ``plot_per_clip_success``: a rows x clips map of success (green) / fall (red);
* ``plot_sweep``: metrics against a swept value (plan update rate, time-index rate);
* ``plot_bars``: grouped bars per motion set (the ``ood`` suite).
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig: Any, path: str | os.PathLike[str], **savefig_kw: Any) -> Path:
    plt = _pyplot()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, dpi=110, **savefig_kw)
    plt.close(fig)
    return path


def interval_error_curve(
    record: Any, success: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(t_s [S], pos_cm [S], rot_deg [S])``: mean planning-frame error per
    ``steps_since_update`` value over valid steps of successful rollouts."""
    valid = record.valid & np.asarray(success, bool)[:, None]
    n = record.fields["steps_since_update"][valid].astype(np.int64)
    if n.size == 0:
        return np.zeros(0), np.zeros(0), np.zeros(0)
    pos = record.fields["metrics.planning_pos_err_m"][valid].astype(np.float64)
    rot = record.fields["metrics.planning_rot_err_rad"][valid].astype(np.float64)
    counts = np.bincount(n)
    keep = counts > 0
    t = np.flatnonzero(keep) * record.control_dt_s
    pos_m = np.bincount(n, weights=pos)[keep] / counts[keep]
    rot_m = np.bincount(n, weights=rot)[keep] / counts[keep]
    return t, 100.0 * pos_m, np.degrees(rot_m)


def label_colors(labels: Sequence[str]) -> dict[str, Any]:
    """One colour per distinct label, in order of first appearance (tab10, or tab20 past
    ten labels), so that a label keeps its colour in every panel of a figure."""
    plt = _pyplot()
    names = list(dict.fromkeys(labels))
    cmap = plt.get_cmap("tab10" if len(names) <= 10 else "tab20")
    return {name: cmap(i % cmap.N) for i, name in enumerate(names)}


def plot_interval_errors(
    curves: Sequence[tuple[str, np.ndarray, np.ndarray, np.ndarray]],
    path: str | os.PathLike[str],
    title: str = "",
    panels: Sequence[str] | None = None,
) -> Path:
    """One line per ``(label, t_s, pos_cm, rot_deg)``: position error on top, rotation
    error below. With ``panels`` (one name per curve, such as its motion set) each panel
    name gets its own column and a label the same colour in every column; the legend is
    drawn once. An empty curve (no successful rollout) draws no line and its legend entry
    says so."""
    plt = _pyplot()
    if panels is not None and len(panels) != len(curves):
        raise ValueError(f"{len(panels)} panel names for {len(curves)} curves")
    groups = [""] * len(curves) if panels is None else [str(p) for p in panels]
    columns = list(dict.fromkeys(groups)) or [""]
    colors = label_colors([c[0] for c in curves])
    fig, axes = plt.subplots(
        2, len(columns), figsize=(4.2 * len(columns) + 2.6, 6.2), squeeze=False, sharex=True
    )
    drawn: dict[str, Any] = {}
    empty: list[str] = []
    for (label, t, pos, rot), group in zip(curves, groups, strict=True):
        col = columns.index(group)
        if len(t) == 0:
            empty.append(label)
            continue
        (line,) = axes[0, col].plot(t, pos, color=colors[label], label=label)
        axes[1, col].plot(t, rot, color=colors[label], label=label)
        drawn.setdefault(label, line)
    for col, name in enumerate(columns):
        if name:
            axes[0, col].set_title(name)
        axes[1, col].set_xlabel("time since the plan update (s)")
        for ax in axes[:, col]:
            ax.grid(alpha=0.3)
    axes[0, 0].set_ylabel("planning-frame position error (cm)")
    axes[1, 0].set_ylabel("planning-frame rotation error (deg)")
    handles = list(drawn.values())
    names = list(drawn)
    from matplotlib.lines import Line2D

    for label in dict.fromkeys(empty):
        if label not in drawn:  # a legend entry only, drawn on no axes
            handles.append(Line2D([], [], color=colors[label], ls=":"))
            names.append(f"{label} (no successful rollout)")
    if handles:
        fig.legend(handles, names, loc="center left", bbox_to_anchor=(0.995, 0.5), fontsize=8)
    if title:
        fig.suptitle(title)
    return _save(fig, path, bbox_inches="tight")  # the legend is outside the axes


def plot_per_clip_success(
    rows: Sequence[tuple[str, Sequence[str], np.ndarray]],
    path: str | os.PathLike[str],
    title: str = "",
) -> Path:
    """``(label, clip names, success [C] bool)`` per row -> a rows x clips map."""
    plt = _pyplot()
    clips: list[str] = []
    for _, names, _ in rows:
        clips.extend(n for n in names if n not in clips)
    grid = np.full((max(len(rows), 1), max(len(clips), 1)), np.nan)
    for i, (_, names, ok) in enumerate(rows):
        for name, s in zip(names, np.asarray(ok, bool), strict=True):
            grid[i, clips.index(name)] = float(s)
    fig, ax = plt.subplots(figsize=(max(4.0, 0.35 * len(clips) + 2), 0.45 * len(rows) + 1.8))
    from matplotlib.colors import ListedColormap

    ax.imshow(grid, cmap=ListedColormap(["#d9534f", "#5cb85c"]), vmin=0, vmax=1, aspect="auto")
    ax.set_yticks(range(len(rows)), [r[0] for r in rows], fontsize=8)
    ax.set_xticks(range(len(clips)), clips, rotation=90, fontsize=7)
    ax.set_title(title or "per-clip success (green) / fall (red)")
    return _save(fig, path)


def plot_sweep(
    x: Sequence[float],
    series: Mapping[str, Sequence[float]],
    path: str | os.PathLike[str],
    x_label: str,
    title: str = "",
    groups: Sequence[str] | None = None,
) -> Path:
    """One panel per series name, ``y`` against ``x`` (NaN points are skipped); with
    ``groups`` (a label per point), the points of each group are one line, with a legend."""
    plt = _pyplot()
    n = max(len(series), 1)
    fig, axes = plt.subplots(1, n, figsize=(3.6 * n, 3.4), squeeze=False)
    xs = np.asarray(x, float)
    labels = [""] * len(xs) if groups is None else list(groups)
    order = list(dict.fromkeys(labels))
    for ax, (name, y) in zip(axes[0], series.items(), strict=False):
        ys = np.asarray(y, float)
        for label in order:
            sel = np.asarray([g == label for g in labels])
            ax.plot(xs[sel], ys[sel], "o-", label=label or None)
        if groups is not None:
            ax.legend(fontsize=7)
        ax.set_xlabel(x_label)
        ax.set_ylabel(name)
        ax.grid(alpha=0.3)
    if title:
        fig.suptitle(title)
    return _save(fig, path)


def plot_bars(
    groups: Sequence[str],
    series: Mapping[str, Mapping[str, Sequence[float]]],
    path: str | os.PathLike[str],
    title: str = "",
) -> Path:
    """``series[panel][label] = values per group``: one panel per metric, grouped bars."""
    plt = _pyplot()
    n = max(len(series), 1)
    fig, axes = plt.subplots(1, n, figsize=(4.0 * n, 3.6), squeeze=False)
    for ax, (panel, by_label) in zip(axes[0], series.items(), strict=False):
        labels = list(by_label)
        width = 0.8 / max(len(labels), 1)
        for j, label in enumerate(labels):
            xs = np.arange(len(groups)) + (j - (len(labels) - 1) / 2) * width
            ax.bar(xs, np.nan_to_num(np.asarray(by_label[label], float)), width, label=label)
        ax.set_xticks(range(len(groups)), groups)
        ax.set_title(panel)
        ax.axhline(0.0, color="k", lw=0.5)
        ax.grid(alpha=0.3, axis="y")
        if labels:
            ax.legend(fontsize=7)
    if title:
        fig.suptitle(title)
    return _save(fig, path)
