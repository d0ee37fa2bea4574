"""The built-in procedural motion generator: the project's default motion data.

Seedable whole-body G1 reference motions, solved with mink differential IK on the G1
physics model (``procedural_ik``) from task-space targets built per motion kind
(``procedural_kinds``, ``procedural_gait``). A fresh machine has them without any download:
``generate_default_set`` writes the default set (120 clips, about 23 minutes) in a few
minutes on two cores.

Kinds (``MOTION_KINDS``):

==================  ======================================================================
``reach``           one or both hands to random reachable points; torso twists / leans
                    toward them, pelvis lowers for low targets
``wave``            one or both hands raised beside the head, waving in bouts
``hands_up``        overhead, V, T and forward arm poses with returns to rest
``cross_arms``      forearms crossed in front of the chest, then opened
``carry``           both hands in front, palms facing each other (an object), moved about
                    and sometimes lowered
``squat``           repeated squats to random depths, hips back and torso forward
``height_change``   slow pelvis height changes with weight shifts and relaxed arm poses
``torso_twist_lean`` waist twist, forward / side / back lean (waist and hips)
``turn_in_place``   stepping turn (feet lift and land; no pivoting on a planted foot)
``walk_straight``   forward walk from a footstep plan
``walk_curved``     forward walk along an arc (sometimes an S)
``walk_backward``   backward walk
``walk_sideways``   side steps (the leading foot first)
==================  ======================================================================

Every clip keeps the feet flat and planted while in stance (foot tasks with a high weight on
fixed footholds), respects the joint limits (``ConfigurationLimit``), bounds joint speeds
(``VelocityLimit``), keeps the arms off the body and each other and the legs apart
(``CollisionAvoidanceLimit``), and is checked with ``check_clip_plausibility``.

Clips are ``MotionClip`` s at 50 Hz, ``source = "procedural:<kind>"``, named
``<kind>_<index:03d>``; their metadata holds the kind, seed, duration and the generator's
parameters (JSON). The same (kind, seed, duration) always gives the same clip.
"""

from __future__ import annotations

import json
import os
import time
import zlib
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from mjx_async.errors import ConfigError, MotionError, MotionFormatError
from mjx_async.motion.clip import MotionClip, load_clip, save_clip
from mjx_async.motion.procedural_check import (
    PlausibilityLimits,
    PlausibilityStats,
    check_clip_plausibility,
    plausibility_stats,
    violations_from_stats,
)

__all__ = [
    "DEFAULT_DURATION_RANGE_S",
    "GENERATOR_VERSION",
    "MOTION_KINDS",
    "PlausibilityLimits",
    "PlausibilityStats",
    "check_clip_plausibility",
    "default_plan",
    "generate_clip",
    "generate_default_set",
    "plausibility_stats",
    "violations_from_stats",
]

#: Bumped whenever the generator's output for a given (kind, seed, duration) changes.
GENERATOR_VERSION = "1"

#: The motion kinds, in a fixed order.
MOTION_KINDS: tuple[str, ...] = (
    "reach",
    "wave",
    "hands_up",
    "cross_arms",
    "carry",
    "squat",
    "height_change",
    "torso_twist_lean",
    "turn_in_place",
    "walk_straight",
    "walk_curved",
    "walk_backward",
    "walk_sideways",
)

#: Relative frequency of each kind in ``default_plan`` (walking twice as common).
KIND_WEIGHTS: dict[str, int] = {
    **{k: 1 for k in MOTION_KINDS},
    "walk_straight": 2,
    "walk_curved": 2,
}

#: Clip duration range of ``default_plan`` and of ``generate_clip(duration_s=None)``.
DEFAULT_DURATION_RANGE_S: tuple[float, float] = (8.0, 15.0)
#: Shortest clip the generator accepts (walking kinds need room for two steps).
MIN_DURATION_S = 1.0
MIN_WALK_DURATION_S = 3.0
MANIFEST_NAME = "manifest.json"
#: Attempts (with derived seeds) before ``generate_default_set`` gives up on a clip.
MAX_ATTEMPTS = 4


def _check_kind(kind: str) -> None:
    if kind not in MOTION_KINDS:
        raise ConfigError(f"unknown procedural motion kind {kind!r}; choose from {MOTION_KINDS}")


def _rng(kind: str, seed: int) -> np.random.Generator:
    return np.random.default_rng([zlib.crc32(kind.encode()), int(seed) & 0xFFFFFFFF])


def generate_clip(
    kind: str,
    seed: int,
    duration_s: float | None = None,
    *,
    name: str | None = None,
) -> MotionClip:
    """One procedural clip of ``kind``, deterministic in (``kind``, ``seed``, ``duration_s``).

    Args:
      kind: one of ``MOTION_KINDS``.
      seed: any integer (its low 32 bits are used).
      duration_s: clip length; ``None`` draws it from ``DEFAULT_DURATION_RANGE_S`` with the
        seed. At least 1 s (3 s for the stepping kinds).
      name: clip name; default ``<kind>_<seed:03d>``.

    Returns:
      a 50 Hz ``MotionClip`` with ``source = "procedural:<kind>"`` and metadata ``kind``,
      ``seed``, ``duration_s``, ``generator_version`` and ``params`` (JSON).
    """
    from mjx_async.motion.procedural_ik import whole_body_ik
    from mjx_async.motion.procedural_kinds import FPS, STEPPING_KINDS, build_targets

    _check_kind(kind)
    rng = _rng(kind, seed)
    if duration_s is None:
        duration_s = float(np.round(rng.uniform(*DEFAULT_DURATION_RANGE_S), 2))
    duration_s = float(duration_s)
    shortest = MIN_WALK_DURATION_S if kind in STEPPING_KINDS else MIN_DURATION_S
    if not np.isfinite(duration_s) or duration_s < shortest:
        raise ConfigError(f"duration_s for kind {kind!r} must be >= {shortest} s, got {duration_s}")
    targets, params = build_targets(kind, rng, duration_s)
    ik = whole_body_ik()
    qpos = ik.solve(targets)
    g1 = ik.g1
    return MotionClip(
        name=name or f"{kind}_{seed:03d}",
        fps=FPS,
        root_pos_w=qpos[:, :3],
        root_quat_w=qpos[:, 3:7],
        joint_pos=qpos[:, g1.joint_qpos_adr],
        source=f"procedural:{kind}",
        metadata={
            "kind": kind,
            "seed": str(int(seed)),
            "duration_s": f"{duration_s:.2f}",
            "generator_version": GENERATOR_VERSION,
            "params": json.dumps(params, sort_keys=True),
        },
    )


def default_plan(num_clips: int = 120, seed: int = 0) -> list[tuple[str, int, float]]:
    """A mix of every kind: ``num_clips`` entries ``(kind, clip_seed, duration_s)``.

    Kinds come in shuffled cycles over ``KIND_WEIGHTS`` (every kind appears once per cycle,
    walking twice), durations are drawn from ``DEFAULT_DURATION_RANGE_S``. Entry ``i``
    depends only on (``seed``, ``i``), so a longer plan extends a shorter one.
    """
    if num_clips < 0:
        raise ConfigError(f"num_clips must be >= 0, got {num_clips}")
    cycle = [k for k in MOTION_KINDS for _ in range(KIND_WEIGHTS[k])]
    plan: list[tuple[str, int, float]] = []
    order: list[str] = []
    for i in range(num_clips):
        c, j = divmod(i, len(cycle))
        if j == 0:
            perm = np.random.default_rng([int(seed) & 0xFFFFFFFF, 7, c]).permutation(len(cycle))
            order = [cycle[p] for p in perm]
        rng = np.random.default_rng([int(seed) & 0xFFFFFFFF, 11, i])
        clip_seed = int(rng.integers(0, 2**31 - 1))
        duration = float(np.round(rng.uniform(*DEFAULT_DURATION_RANGE_S), 2))
        plan.append((order[j], clip_seed, duration))
    return plan


def _plan_names(plan: Sequence[tuple[str, int, float]]) -> list[str]:
    counts: dict[str, int] = {}
    names = []
    for kind, _, _ in plan:
        i = counts.get(kind, 0)
        counts[kind] = i + 1
        names.append(f"{kind}_{i:03d}")
    return names


def _generate_checked(job: tuple[str, str, int, float, str]) -> dict[str, object]:
    """Worker: generate, check (retrying with derived seeds), save; return a manifest row."""
    name, kind, seed, duration_s, out_dir = job
    path = Path(out_dir) / f"{name}.npz"
    t0 = time.perf_counter()
    problems: list[str] = []
    for attempt in range(MAX_ATTEMPTS):
        clip_seed = seed if attempt == 0 else (seed + 7919 * attempt) & 0x7FFFFFFF
        clip = generate_clip(kind, clip_seed, duration_s, name=name)
        stats = plausibility_stats(clip)
        problems = violations_from_stats(stats)
        if not problems:
            planned = {"plan_seed": str(int(seed)), "plan_duration_s": f"{duration_s:.2f}"}
            clip = clip.replace(metadata={**clip.metadata, **planned})
            save_clip(clip, path)
            return {
                **_manifest_row(name, kind, clip, path),
                "attempt": attempt,
                "wall_s": round(time.perf_counter() - t0, 3),
                "stats": _stats_row(stats),
            }
    raise MotionError(
        f"{name} ({kind}, seed {seed}): no plausible clip in {MAX_ATTEMPTS} attempts: {problems}"
    )


def _manifest_row(name: str, kind: str, clip: MotionClip, path: Path) -> dict[str, object]:
    return {
        "name": name,
        "kind": kind,
        "seed": int(clip.metadata.get("seed", -1)),
        "file": path.name,
        "duration_s": round(clip.duration_s, 3),
        "num_frames": clip.num_frames,
    }


def _stats_row(stats: PlausibilityStats) -> dict[str, float]:
    return {
        "max_slip_m": round(stats.max_slip_m, 5),
        "max_floor_penetration_m": round(
            max(stats.max_floor_penetration_m, -stats.min_foot_height_m), 5
        ),
        "max_self_penetration_m": round(stats.max_self_penetration_m, 5),
        "max_joint_excess_rad": round(stats.max_joint_excess_rad, 5),
        "max_joint_speed_rad_s": round(stats.max_joint_speed_rad_s, 3),
        "pelvis_min_m": round(stats.pelvis_height_range_m[0], 4),
        "pelvis_max_m": round(stats.pelvis_height_range_m[1], 4),
    }


def _existing(path: Path, kind: str, seed: int, duration_s: float) -> MotionClip | None:
    """The clip at ``path`` if it is readable and was generated by this generator version for
    this plan entry, else ``None`` (regenerate)."""
    if not path.is_file():
        return None
    try:
        clip = load_clip(path)
    except (MotionFormatError, MotionError):
        return None
    meta = clip.metadata
    same = (
        meta.get("kind") == kind
        and meta.get("generator_version") == GENERATOR_VERSION
        and meta.get("plan_seed") == str(int(seed))
        and meta.get("plan_duration_s") == f"{float(duration_s):.2f}"
    )
    return clip if same else None


def generate_default_set(
    out_dir: str | os.PathLike[str],
    num_clips: int = 120,
    seed: int = 0,
    workers: int | None = None,
    progress: bool = True,
    *,
    plan: Sequence[tuple[str, int, float]] | None = None,
) -> list[Path]:
    """Write the default procedural motion set to ``out_dir`` and return the clip paths.

    Clips of ``default_plan(num_clips, seed)`` (or ``plan``) are written as
    ``<kind>_<index:03d>.npz`` (``save_clip``), in parallel over ``workers`` processes
    (default: every core; 1 runs in this process), with a tqdm progress bar. Clips already
    present and readable are skipped, so an interrupted run resumes. Every generated clip
    passes ``check_clip_plausibility`` (a clip that does not is regenerated with a derived
    seed, recorded in the manifest). ``manifest.json`` lists every clip's name, kind, seed,
    file, duration and frame count, plus totals. A file is reused only if it was written by
    this generator version for the same plan entry (kind, seed, duration; kept in the clip
    metadata as ``plan_seed`` / ``plan_duration_s``).

    Workers are started with the ``spawn`` method: a script that calls this with
    ``workers > 1`` needs the usual ``if __name__ == "__main__":`` guard.

    Raises:
      MotionError: if a clip stays implausible after ``MAX_ATTEMPTS`` seeds.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    entries = list(plan) if plan is not None else default_plan(num_clips, seed)
    names = _plan_names(entries)
    for kind, _, _ in entries:
        _check_kind(kind)
    rows: dict[str, dict[str, object]] = {}
    manifest_path = out / MANIFEST_NAME
    old_rows: dict[str, dict[str, object]] = {}
    if manifest_path.is_file():
        try:
            old = json.loads(manifest_path.read_text())
            old_rows = {str(r["name"]): r for r in old.get("clips", [])}
        except (OSError, ValueError, KeyError, TypeError):
            old_rows = {}
    jobs = []
    for name, (kind, clip_seed, duration) in zip(names, entries, strict=True):
        path = out / f"{name}.npz"
        clip = _existing(path, kind, clip_seed, duration)
        if clip is not None:
            row = dict(old_rows.get(name, {}))
            row.update(_manifest_row(name, kind, clip, path))
            rows[name] = row
        else:
            jobs.append((name, kind, int(clip_seed), float(duration), str(out)))
    t0 = time.perf_counter()
    if jobs:
        workers = (os.cpu_count() or 1) if workers is None else max(1, int(workers))
        workers = min(workers, len(jobs))
        bar = None
        if progress:
            from tqdm import tqdm

            bar = tqdm(total=len(jobs), desc="procedural motions", unit="clip")
        try:
            if workers == 1:
                results = (_generate_checked(j) for j in jobs)
                for row in results:
                    rows[str(row["name"])] = row
                    if bar is not None:
                        bar.update(1)
            else:
                import multiprocessing

                ctx = multiprocessing.get_context("spawn")
                with ctx.Pool(workers) as pool:
                    for row in pool.imap_unordered(_generate_checked, jobs):
                        rows[str(row["name"])] = row
                        if bar is not None:
                            bar.update(1)
        finally:
            if bar is not None:
                bar.close()
    ordered = [rows[n] for n in names]
    total_s = float(sum(float(r["duration_s"]) for r in ordered))  # type: ignore[arg-type]
    manifest = {
        "generator": "mjx_async.motion.procedural",
        "generator_version": GENERATOR_VERSION,
        "seed": int(seed),
        "num_clips": len(ordered),
        "total_duration_s": round(total_s, 3),
        "total_minutes": round(total_s / 60.0, 3),
        "last_run_generated": len(jobs),
        "last_run_wall_s": round(time.perf_counter() - t0, 3),
        "kinds": {k: sum(1 for r in ordered if r["kind"] == k) for k in MOTION_KINDS},
        "clips": ordered,
    }
    tmp = manifest_path.with_name(manifest_path.name + ".tmp")
    tmp.write_text(json.dumps(manifest, indent=1))
    os.replace(tmp, manifest_path)
    return [out / str(r["file"]) for r in ordered]
