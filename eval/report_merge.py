"""One report from several evaluation reports of the same suite (``mjx-async merge-reports``).

An evaluation that does not fit one run (a job's time or memory limit, policies
arriving one by one) is made as several reports with the same motion sets, settings and
platform, each evaluating some of the suite's rows. ``merge_reports(sources, out)`` writes
them as one report folder, as if one ``eval`` had made every row: the finished rows'
files (``rows/*.json``, the per-clip CSVs, MCAP logs, videos) are copied, and the summary
(``index.md``, tables, ``results.json``, plots with every row, drift ratios against the
suite's reference row) is drawn from them as ``mjx-async replot`` draws it. The merged
report can be resumed (``eval --resume``) by a command that gives every source's
``--policy`` slots.

Refused, before anything is written, with an error naming the file and what differs:
a source that is not a readable report (no ``results.json``, no ``rows/``, no
``resume_key``), sources of other suites, motion sets, settings, env overrides or
platforms, guidance of one motion set from other folders, a row finished in two sources,
and an ``--out`` that already holds files.
"""

from __future__ import annotations

import json
import os
import shutil
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from mjx_async.errors import ConfigError
from mjx_async.eval.command import SHARED_KEY_FIELDS, shared_key
from mjx_async.eval.report import ROWS_DIR, rewrite_report, set_row_slug
from mjx_async.readers import read_json_object


def _summary(source: Path) -> dict[str, Any]:
    path = source / "results.json"
    if not path.is_file():
        raise ConfigError(f"merge-reports: {source} holds no report (no results.json)")
    d = read_json_object(path, error=ConfigError, what="report summary")
    if not isinstance(d.get("resume_key"), dict) or not isinstance(d.get("rows"), list):
        raise ConfigError(
            f"merge-reports: {path} has no resume_key or rows (a report written before "
            "reports could be resumed): evaluate it again"
        )
    return d


def _guidance_by_set(d: dict[str, Any], path: Path) -> dict[str, str]:
    found: dict[str, str] = {}
    for spec in d["resume_key"].get("guidance", []):
        name, sep, folder = str(spec).partition("=")
        if not sep:
            raise ConfigError(
                f"merge-reports: {path} gives guidance {spec!r} without its motion set; "
                "only reports made with --guidance NAME=DIR can be merged"
            )
        found[name] = folder
    return found


def _row_files(saved: dict[str, Any]) -> list[str]:
    f = saved.get("files") or {}
    paths = [f.get("per_clip"), *(f.get("mcap") or []), *(f.get("videos") or [])]
    return [p for p in paths if p]


def merge_reports(sources: Sequence[str | os.PathLike[str]], out: str | os.PathLike[str]) -> Path:
    """Write the report folder ``out`` holding every finished row of the ``sources``
    (report folders of one ``eval`` suite); returns its ``index.md``.

    Raises ``ConfigError`` (nothing written) when the sources cannot share one report:
    see the module docstring."""
    sources = [Path(s) for s in sources]
    out = Path(out)
    if len(sources) < 2:
        raise ConfigError("merge-reports: give at least two report folders to merge")
    if len({s.resolve() for s in sources}) != len(sources):
        raise ConfigError("merge-reports: a report folder is given twice")
    if out.resolve() in {s.resolve() for s in sources}:
        raise ConfigError(f"merge-reports: --out {out} is one of the reports to merge")
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise ConfigError(f"merge-reports: --out {out} already holds files; give a new folder")

    from mjx_async.eval.suites import get_suite

    summaries = [_summary(s) for s in sources]
    first, first_path = summaries[0], sources[0] / "results.json"
    base = shared_key(first["resume_key"])
    try:
        suite = get_suite(str(base["suite"]))
    except ConfigError as e:
        raise ConfigError(f"merge-reports: {first_path}: {e}") from e
    row_order = {row.label: i for i, row in enumerate(suite.rows)}
    guidance = _guidance_by_set(first, first_path)
    rows: dict[tuple[str, str], tuple[Path, dict[str, Any]]] = {}  # finished rows
    missing: dict[tuple[str, str], dict[str, Any]] = {}  # not available in a source
    for source, d in zip(sources, summaries, strict=True):
        path = source / "results.json"
        key = shared_key(d["resume_key"])
        for field in SHARED_KEY_FIELDS:
            if key[field] != base[field]:
                raise ConfigError(
                    f"merge-reports: {path} is of another evaluation than {first_path}: "
                    f"{field} differs ({key[field]!r} against {base[field]!r})"
                )
        if d.get("platform", "") != first.get("platform", ""):
            raise ConfigError(
                f"merge-reports: {path} was made on another platform than {first_path} "
                f"({d.get('platform')!r} against {first.get('platform')!r}); one report's "
                "Platform line must hold for all its rows"
            )
        for name, folder in _guidance_by_set(d, path).items():
            if guidance.setdefault(name, folder) != folder:
                raise ConfigError(
                    f"merge-reports: {path} read the guidance of motion set {name!r} from "
                    f"{folder}, another report from {guidance[name]}"
                )
        for entry in d["rows"]:
            at = (str(entry.get("motion_set")), str(entry.get("method")))
            if at[1] not in row_order:
                raise ConfigError(
                    f"merge-reports: {path} names a row {at[1]!r} that suite "
                    f"{suite.name!r} does not have"
                )
            if entry.get("status") != "ok":
                missing.setdefault(at, entry)
                continue
            if at in rows:
                raise ConfigError(
                    f"merge-reports: the row {at[1]!r} on {at[0]!r} was evaluated in both "
                    f"{rows[at][0]} and {source}; merge reports of disjoint rows"
                )
            saved_path = source / ROWS_DIR / f"{set_row_slug(*at)}.json"
            saved = read_json_object(saved_path, error=ConfigError, what="finished row")
            for rel in _row_files(saved):
                if not (source / rel).is_file():
                    raise ConfigError(
                        f"merge-reports: {saved_path} names {rel}, which is not in {source}"
                    )
            rows[at] = (source, saved)

    set_order = {name: i for i, name in enumerate(first["motion_sets"])}
    entries: list[dict[str, Any]] = []
    for at in sorted(
        {*rows, *missing}, key=lambda a: (set_order.get(a[0], len(set_order)), row_order[a[1]])
    ):
        if at in rows:
            source, saved = rows[at]
            for rel in (*_row_files(saved), f"{ROWS_DIR}/{set_row_slug(*at)}.json"):
                (out / rel).parent.mkdir(parents=True, exist_ok=True)
                shutil.copy2(source / rel, out / rel)
            entries.append({"method": at[1], "motion_set": at[0], "status": "ok"})
        else:
            entries.append(missing[at])
    commands = list(dict.fromkeys(str(d.get("command", "")) for d in summaries))
    policies = sorted({str(p) for d in summaries for p in d["resume_key"].get("policies", [])})
    resume_key = {**first["resume_key"], "policies": policies}
    if guidance:
        resume_key["guidance"] = sorted(f"{k}={v}" for k, v in guidance.items())
    merged = {
        "suite": base["suite"],
        "settings": first["settings"],
        "motion_sets": first["motion_sets"],
        "rows_total": max(int(d.get("rows_total", len(d["rows"]))) for d in summaries),
        "command": " ; ".join(c for c in commands if c),
        "platform": first.get("platform", ""),
        "resume_key": resume_key,
        "rows": entries,
    }
    out.mkdir(parents=True, exist_ok=True)
    (out / "results.json").write_text(json.dumps(merged, indent=1))
    return rewrite_report(out)
