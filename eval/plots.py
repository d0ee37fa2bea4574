"""Evaluation plots as PNG files (matplotlib, Agg backend; nothing is shown on screen).

* ``interval_error_curve`` / ``plot_interval_errors``: the planning-frame error within the
  asynchronous interval against the time since the last plan update (mean over the valid
  steps of successful rollouts with that counter), one line per row, one column per
  motion set;
* ``plot_per_clip_success``: a rows x clips map of success (green) / fall (red);
* ``plot_sweep``: metrics against a swept value (plan update rate, time-index rate);
* ``plot_bars``: grouped bars per motion set;
* ``plot_ood_summary``: the ``ood`` suite as the paper's Fig. 5: success per motion set
  (zero-shot hollow, post-trained filled), ``Pos_1s`` / ``Rot_1s`` over a reference row's
  and the joint-limit margin;
* ``plot_error_distributions``: the paper's Fig. 7a: the interval errors of zero-shot and
  post-trained policies as box plots, one column per policy family.
"""

from __future__ import annotations

import dataclasses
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


#: How an ``ood`` row is drawn: ``"zero_shot"`` hollow, ``"post"`` filled, ``"baseline"``
#: filled grey (its own family).
OOD_STYLES: tuple[str, ...] = ("zero_shot", "post", "baseline")


@dataclasses.dataclass(frozen=True)
class OodEntry:
    """One row of the OOD summary.

    Attributes:
      label: the row's name. group: its family (one colour). style: ``OOD_STYLES``.
      values: panel key (``OOD_PANELS``) -> one value per motion set (NaN: none).
    """

    label: str
    group: str
    style: str
    values: Mapping[str, Sequence[float]]


#: The panels of ``plot_ood_summary``: key, y label, the value drawn as a reference line.
OOD_PANELS: tuple[tuple[str, str, float | None], ...] = (
    ("success", "success (%)", None),
    ("pos_ratio", "Pos_1s / reference", 1.0),
    ("rot_ratio", "Rot_1s / reference", 1.0),
    ("margin", "joint-limit margin (fraction of range)", 0.0),
)


def _family_colors(groups: Sequence[str]) -> dict[str, Any]:
    colors = label_colors([g for g in groups if g != "Baseline"])
    colors["Baseline"] = (0.45, 0.45, 0.45, 1.0)
    return colors


def _lighter(color: Any, amount: float = 0.55) -> tuple[float, float, float, float]:
    """``color`` mixed with white (``amount`` of white)."""
    r, g, b = (float(v) for v in tuple(color)[:3])
    return (r + (1 - r) * amount, g + (1 - g) * amount, b + (1 - b) * amount, 1.0)


def _face(style: str, rank: int, color: Any) -> Any:
    """The fill of an ``ood`` mark: white for zero-shot, the family colour for the first
    post-trained row, a lighter one (hatched) for the family's later ones."""
    if style == "zero_shot":
        return "white"
    return _lighter(color) if style == "post" and rank else color


def _post_rank(entries: Sequence[Any]) -> list[int]:
    """For each entry, how many post-trained entries of its family (``group``, if it has
    one) come before it: the second post-trained row of a family is drawn hatched."""
    seen: dict[str, int] = {}
    out = []
    for e in entries:
        group = str(getattr(e, "group", ""))
        out.append(seen.get(group, 0))
        if e.style == "post":
            seen[group] = seen.get(group, 0) + 1
    return out


def plot_ood_summary(
    sets: Sequence[str],
    entries: Sequence[OodEntry],
    path: str | os.PathLike[str],
    *,
    reference: str | None,
    notes: Mapping[str, str] | None = None,
    title: str = "",
) -> Path:
    """The ``ood`` suite as Fig. 5: success markers per motion set, then bars of
    ``Pos_1s`` and ``Rot_1s`` over the ``reference`` row's (``None``: those panels say
    why they are empty) and of the joint-limit margin. Zero-shot rows are hollow,
    post-trained rows filled (a family's second one hatched), the baseline grey; one
    colour per family. ``notes``: panel key -> a line written in that panel."""
    plt = _pyplot()
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    colors = _family_colors([e.group for e in entries])
    rank = _post_rank(entries)
    fig, axes = plt.subplots(1, len(OOD_PANELS), figsize=(4.1 * len(OOD_PANELS), 3.9))
    xs = np.arange(len(sets), dtype=float)
    width = 0.8 / max(len(entries), 1)
    for ax, (key, ylabel, line) in zip(axes, OOD_PANELS, strict=True):
        ax.set_xticks(xs, list(sets))
        ax.set_xlim(-0.5, len(sets) - 0.5)
        ax.set_ylabel(ylabel, fontsize=9)
        ax.grid(alpha=0.3, axis="y")
        if line is not None:
            ax.axhline(line, color="k", lw=0.7, ls="--" if line else "-")
        note = (notes or {}).get(key, "")
        empty = key in ("pos_ratio", "rot_ratio") and reference is None
        if empty:
            note = f"not drawn: {note or 'no reference row'}"
        if note:
            ax.text(
                0.5,
                0.5 if empty else 0.97,
                note,
                transform=ax.transAxes,
                ha="center",
                va="center" if empty else "top",
                fontsize=7,
                wrap=True,
            )
        if empty:
            continue
        for j, e in enumerate(entries):
            vals = np.asarray(e.values.get(key, [np.nan] * len(sets)), float)
            off = xs + (j - (len(entries) - 1) / 2) * width
            ok = np.isfinite(vals)
            c = colors[e.group]
            hollow = e.style == "zero_shot"
            face = _face(e.style, rank[j], c)
            if key == "success":
                marker = "D" if e.style == "post" and rank[j] else "o"
                ax.scatter(
                    off[ok],
                    vals[ok],
                    s=55,
                    marker=marker,
                    edgecolors=[c],
                    facecolors="none" if hollow else [face],
                    linewidths=1.6,
                    zorder=3,
                )
            else:
                ax.bar(
                    off[ok],
                    vals[ok],
                    width,
                    edgecolor=c,
                    linewidth=1.4,
                    facecolor=face,
                    hatch="//" if e.style == "post" and rank[j] else None,
                )
        if key == "success":
            ax.set_ylim(-5, 105)
    handles: list[Any] = []
    for j, e in enumerate(entries):
        c = colors[e.group]
        handles.append(
            Patch(
                facecolor=_face(e.style, rank[j], c),
                edgecolor=c,
                linewidth=1.4,
                hatch="//" if e.style == "post" and rank[j] else None,
                label=e.label,
            )
        )
    handles.append(Line2D([], [], ls="none", label="hollow: zero-shot, filled: post-trained"))
    if reference is not None:
        handles.append(Line2D([], [], ls="none", label=f"ratios over {reference} (= 1)"))
    fig.legend(handles=handles, loc="center left", bbox_to_anchor=(0.995, 0.5), fontsize=8)
    if title:
        fig.suptitle(title)
    return _save(fig, path, bbox_inches="tight")


@dataclasses.dataclass(frozen=True)
class ErrorSamples:
    """The interval (or per-clip) errors of one row: ``pos_cm`` and ``rot_deg`` samples."""

    label: str
    style: str
    pos_cm: Sequence[float]
    rot_deg: Sequence[float]


def plot_error_distributions(
    families: Sequence[tuple[str, str, Sequence[ErrorSamples]]],
    path: str | os.PathLike[str],
    *,
    unit: str = "interval",
    title: str = "",
) -> Path:
    """Fig. 7a: one column per ``(family, note, rows)``, ``Pos_1s`` on top, ``Rot_1s``
    below, a box per row (whiskers at 1.5 IQR, every outlier drawn, the mean as a white
    dot; zero-shot hollow, post-trained filled). ``unit`` names what one sample is
    (``"interval"``, ``"clip"``); ``note`` is written under the family's name."""
    plt = _pyplot()
    n = max(len(families), 1)
    colors = _family_colors([f[0] for f in families])
    boxes = max((len(f[2]) for f in families), default=1)
    fig, axes = plt.subplots(2, n, figsize=(1.2 + 1.5 * boxes * n, 6.6), squeeze=False)
    for col, (family, note, rows) in enumerate(families):
        c = colors[family]
        for r, (attr, ylabel) in enumerate(
            (("pos_cm", f"Pos_1s per {unit} (cm)"), ("rot_deg", f"Rot_1s per {unit} (deg)"))
        ):
            ax = axes[r, col]
            data, ticks = [], []
            for e in rows:
                v = np.asarray(getattr(e, attr), float)
                v = v[np.isfinite(v)]
                data.append(v if v.size else np.array([np.nan]))
                ticks.append(f"{e.label}\n(n={v.size})")
            box = ax.boxplot(
                data,
                patch_artist=True,
                widths=0.6,
                showmeans=True,
                meanprops={
                    "marker": "o",
                    "markerfacecolor": "white",
                    "markeredgecolor": "k",
                    "markersize": 4,
                },
                flierprops={"markersize": 2.5, "alpha": 0.6},
            )
            for patch, e, k in zip(box["boxes"], rows, _post_rank(rows), strict=True):
                patch.set_edgecolor(c)
                patch.set_linewidth(1.4)
                patch.set_facecolor(_face(e.style, k, c))
                if e.style == "post" and k:
                    patch.set_hatch("//")
            for med in box["medians"]:
                med.set_color("k")
            ax.set_xticks(range(1, len(rows) + 1), ticks, fontsize=7)
            ax.set_ylabel(ylabel, fontsize=9)
            ax.grid(alpha=0.3, axis="y")
            if r == 0:
                ax.set_title(f"{family}\n{note}" if note else family, fontsize=9)
    if not families:
        axes[0, 0].text(0.5, 0.5, "no zero-shot / post-trained pair", ha="center")
    if title:
        fig.suptitle(title)
    return _save(fig, path)
