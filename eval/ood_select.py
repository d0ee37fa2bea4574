"""OOD motion sets (paper Sec. V-D): clips a pretrained controller fails zero-shot.

``mjx-async select-ood --policy P --motions DIR... --out LISTDIR`` evaluates ``P``
zero-shot on every clip of the pool (one deterministic rollout per clip, as ``mjx-async
eval``) and selects the clips where it **fails** (falls) or tracks with an interval error
``Pos_1s`` above ``--pos-1s-cm`` (default ``DEFAULT_POS_1S_CM`` = 10 cm; the procedural set's
ASYNC-3PT figure is 5.9 cm). The selected clips are split into ``ood1`` (post-training)
and ``ood2`` (held out, evaluation only), about 2:1 as in the paper's 80 / 40
(``--ood2-fraction``, default 1/3): the clips are ranked by ``sha256(f"{seed}:{name}")``
and the first ``round(n * fraction)`` go to ``ood2``, so the split depends on the seed and
the clip names only (not on the order of the files or folders).

``LISTDIR`` gets::

    selection.json      settings, the policy, and every pool clip's metrics and verdict
    pool.csv            the same per clip (clip, source, success, fail_step, pos_1s_cm, ...)
    ood1.csv / .json    the ood1 clips with their selection metrics
    ood2.csv / .json    the ood2 clips
    ood1/  ood2/        the clips themselves (internal npz), so that
                        `mjx-async eval --suite ood --motions ood1=LISTDIR/ood1
                        --motions ood2=LISTDIR/ood2` and `train post --motions
                        LISTDIR/ood1` run on exactly these sets

Nothing is written before the evaluation has finished; an existing selection in
``LISTDIR`` is refused (never overwritten).
"""

from __future__ import annotations

import csv
import dataclasses
import hashlib
import io
import json
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from mjx_async.errors import ConfigError

DEFAULT_POS_1S_CM = 10.0
DEFAULT_OOD2_FRACTION = 1.0 / 3.0
#: Per-clip columns of the lists (``pool.csv``, ``ood1.csv``, ``ood2.csv``).
LIST_COLUMNS: tuple[str, ...] = (
    "clip",
    "source",
    "selected",
    "set",
    "reason",
    "success",
    "fail_step",
    "steps",
    "pos_1s_cm",
    "rot_1s_deg",
    "pos_loc_cm",
    "joint_limit_margin",
)
OUTPUT_NAMES: tuple[str, ...] = (
    "selection.json",
    "pool.csv",
    "ood1.csv",
    "ood1.json",
    "ood2.csv",
    "ood2.json",
    "ood1",
    "ood2",
)


@dataclasses.dataclass(frozen=True)
class SelectionConfig:
    """How clips are selected and split.

    Attributes:
      pos_1s_cm: select a successful clip whose ``Pos_1s`` exceeds this (cm).
      ood2_fraction: share of the selected clips held out as ``ood2`` (0 < f < 1).
      seed: seed of the split.
    """

    pos_1s_cm: float = DEFAULT_POS_1S_CM
    ood2_fraction: float = DEFAULT_OOD2_FRACTION
    seed: int = 0

    def __post_init__(self) -> None:
        t = self.pos_1s_cm
        if not (
            isinstance(t, int | float) and not isinstance(t, bool) and t >= 0 and math.isfinite(t)
        ):
            raise ConfigError(f"--pos-1s-cm must be a finite number >= 0, got {t!r}")
        f = self.ood2_fraction
        if not (isinstance(f, int | float) and 0.0 < f < 1.0):
            raise ConfigError(f"--ood2-fraction must be in (0, 1), got {f!r}")
        if not isinstance(self.seed, int) or isinstance(self.seed, bool) or self.seed < 0:
            raise ConfigError(f"--seed must be an integer >= 0, got {self.seed!r}")


@dataclasses.dataclass(frozen=True)
class Selection:
    """The verdict on every pool clip (rows sorted by clip name) and the two sets."""

    rows: tuple[dict[str, Any], ...]
    ood1: tuple[str, ...]
    ood2: tuple[str, ...]
    config: SelectionConfig


def split_rank(seed: int, clip: str) -> str:
    """The split's ranking key of a clip: ``sha256(f"{seed}:{clip}")`` hex."""
    return hashlib.sha256(f"{seed}:{clip}".encode()).hexdigest()


def select_ood(clips: Sequence[Mapping[str, Any]], cfg: SelectionConfig) -> Selection:
    """Select and split (module docstring) from per-clip metrics.

    Args:
      clips: one mapping per pool clip with ``clip`` (unique name), ``success`` (bool) and
        ``pos_1s_cm`` (NaN for a failed rollout is fine), plus anything else to keep.
      cfg: thresholds and split.

    Raises:
      ConfigError: a clip name given twice, or a row without the needed keys.
    """
    seen: set[str] = set()
    rows = []
    for c in clips:
        for key in ("clip", "success", "pos_1s_cm"):
            if key not in c:
                raise ConfigError(f"select_ood: a pool row lacks {key!r}: {dict(c)!r}")
        name = str(c["clip"])
        if name in seen:
            raise ConfigError(f"select_ood: clip {name!r} is in the pool twice")
        seen.add(name)
        ok = bool(c["success"])
        pos = float(c["pos_1s_cm"])
        if not ok:
            reason = "failed"
        elif math.isfinite(pos) and pos > cfg.pos_1s_cm:
            reason = f"pos_1s_cm > {cfg.pos_1s_cm:g}"
        else:
            reason = ""
        rows.append({**dict(c), "clip": name, "selected": bool(reason), "reason": reason})
    rows.sort(key=lambda r: r["clip"])
    chosen = sorted(
        (r["clip"] for r in rows if r["selected"]), key=lambda n: split_rank(cfg.seed, n)
    )
    n2 = round(len(chosen) * cfg.ood2_fraction)
    ood2 = tuple(sorted(chosen[:n2]))
    ood1 = tuple(sorted(chosen[n2:]))
    for r in rows:
        r["set"] = "ood1" if r["clip"] in ood1 else "ood2" if r["clip"] in ood2 else ""
    return Selection(tuple(rows), ood1, ood2, cfg)


def _csv_text(rows: Sequence[Mapping[str, Any]]) -> str:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(LIST_COLUMNS), extrasaction="ignore")
    w.writeheader()
    for r in rows:
        w.writerow({k: r.get(k, "") for k in LIST_COLUMNS})
    return buf.getvalue()


def _json_value(x: Any) -> Any:
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if hasattr(x, "item"):
        return _json_value(x.item())
    return x


def check_output(out: Path) -> None:
    """Refuse an ``out`` that already holds a selection (names the first file found)."""
    from mjx_async.outputs import check_output_dir

    check_output_dir(out, "--out")
    for name in OUTPUT_NAMES:
        if (out / name).exists():
            raise ConfigError(
                f"--out {out}: {out / name} exists (an earlier selection); choose a new --out"
            )


def write_selection(
    out: Path, selection: Selection, clip_files: Mapping[str, Any], meta: Mapping[str, Any]
) -> None:
    """Write ``LISTDIR`` (module docstring). ``clip_files``: clip name -> ``MotionClip``."""
    from mjx_async.motion.clip import save_clip

    check_output(out)
    out.mkdir(parents=True, exist_ok=True)
    for set_name, names in (("ood1", selection.ood1), ("ood2", selection.ood2)):
        folder = out / set_name
        folder.mkdir()
        for name in names:
            save_clip(clip_files[name], folder / f"{name}.npz")
        rows = [r for r in selection.rows if r["set"] == set_name]
        (out / f"{set_name}.csv").write_text(_csv_text(rows))
        (out / f"{set_name}.json").write_text(
            json.dumps(
                {
                    "set": set_name,
                    "clips": [{k: _json_value(v) for k, v in r.items()} for r in rows],
                },
                indent=1,
            )
        )
    (out / "pool.csv").write_text(_csv_text(selection.rows))
    doc = {
        **{k: _json_value(v) for k, v in meta.items()},
        "config": dataclasses.asdict(selection.config),
        "ood1": list(selection.ood1),
        "ood2": list(selection.ood2),
        "pool": [{k: _json_value(v) for k, v in r.items()} for r in selection.rows],
    }
    (out / "selection.json").write_text(json.dumps(doc, indent=1))


def evaluate_pool(
    policy_spec: str,
    motion_dirs: Sequence[Path],
    guidance: Sequence[Path] | None,
    env_name: str | None,
    num_envs: int,
    max_seconds: float | None,
    seed: int,
) -> tuple[list[dict[str, Any]], dict[str, Any], dict[str, Any]]:
    """Zero-shot per-clip metrics of ``policy_spec`` on the pool.

    Returns ``(rows, clips by name, meta)``. Clip names must be unique across the folders.
    An env that reads guidance needs ``guidance`` (never the clips' own base and joints).
    """
    import numpy as np

    from mjx_async.envs.guidance import config_uses_guidance, load_guidance_for
    from mjx_async.envs.registry import get_config, make_env
    from mjx_async.eval.policies import load_policy_spec
    from mjx_async.eval.rollout import EvalSettings, Evaluator
    from mjx_async.eval.suites import summarize_record
    from mjx_async.motion.bank import MotionBank
    from mjx_async.motion.io import load_motion_dir

    policy = load_policy_spec(policy_spec)
    name = env_name or policy.env_name
    if name is None:
        raise ConfigError(f"--policy {policy_spec}: names no env; pass --env NAME")
    cfg = (
        policy.env_config
        if (policy.env_config is not None and name == policy.env_name)
        else (get_config(name))
    )
    if getattr(cfg, "domain_rand", None) is not None and cfg.domain_rand.enabled:
        cfg = dataclasses.replace(
            cfg, domain_rand=dataclasses.replace(cfg.domain_rand, enabled=False)
        )
    clips, source = [], {}
    for folder in motion_dirs:
        for clip in load_motion_dir(folder):
            if clip.name in source:
                raise ConfigError(
                    f"motion clip name {clip.name!r} is in both {source[clip.name]} and {folder}"
                )
            source[clip.name] = str(folder)
            clips.append(clip)
    if not clips:
        raise ConfigError(f"--motions {[str(m) for m in motion_dirs]}: no clips")
    bank = MotionBank.from_clips(clips)
    guide = None
    if config_uses_guidance(cfg):
        if not guidance:
            raise ConfigError(
                f"env {name!r} reads MPC guidance: pass --guidance DIR (`mjx-async mpc "
                "complete` files of every pool clip)"
            )
        guide = load_guidance_for(list(guidance), bank, cfg)
    elif guidance:
        raise ConfigError(f"env {name!r} reads no guidance; drop --guidance")
    env = make_env(name, bank, cfg, guidance=guide)
    max_steps = None if max_seconds is None else max(1, round(max_seconds / cfg.control_dt_s))
    settings = EvalSettings(seed=seed, num_envs=num_envs, max_steps=max_steps)
    record = Evaluator(env, policy, settings).run()
    _, _, per_clip = summarize_record(record)
    rows = []
    for r in per_clip:
        nm = str(r["clip"])
        rows.append(
            {
                "clip": nm,
                "source": source.get(nm, ""),
                "success": bool(r["num_success"] > 0),
                "fail_step": int(r["fail_step"]),
                "steps": int(r["steps"]),
                **{
                    k: float(r.get(k, np.nan))
                    for k in ("pos_1s_cm", "rot_1s_deg", "pos_loc_cm", "joint_limit_margin")
                },
            }
        )
    # a failed rollout's errors are NaN (metrics over successes): keep them as NaN
    meta = {
        "policy": policy.source,
        "env": name,
        "motions": [str(m) for m in motion_dirs],
        "guidance": [str(g) for g in guidance or ()],
        "eval_seed": seed,
        "num_envs": num_envs,
        "max_seconds": max_seconds,
    }
    return rows, {c.name: c for c in clips}, meta


def run(args: Any) -> int:
    """``mjx-async select-ood`` (its argparse namespace)."""
    cfg = SelectionConfig(
        pos_1s_cm=args.pos_1s_cm, ood2_fraction=args.ood2_fraction, seed=args.split_seed
    )
    out = Path(args.out)
    check_output(out)  # before the (long) evaluation
    rows, clips, meta = evaluate_pool(
        args.policy,
        [Path(m) for m in args.motions],
        [Path(g) for g in args.guidance] if args.guidance else None,
        args.env,
        args.num_envs,
        args.max_seconds,
        args.seed,
    )
    sel = select_ood(rows, cfg)
    write_selection(out, sel, clips, meta)
    print(
        f"select-ood: {sum(r['selected'] for r in sel.rows)} of {len(sel.rows)} clips selected "
        f"-> ood1 {len(sel.ood1)}, ood2 {len(sel.ood2)} ({out})"
    )
    return 0


def add_arguments(p: Any) -> None:
    """The ``select-ood`` sub-command's arguments (no heavy imports)."""
    p.add_argument(
        "--policy", required=True, help="the pretrained controller (run, checkpoint or export)"
    )
    p.add_argument(
        "--motions",
        type=Path,
        nargs="+",
        required=True,
        metavar="DIR",
        help="pool folder(s) of internal npz clips",
    )
    p.add_argument(
        "--guidance",
        type=Path,
        nargs="+",
        default=None,
        metavar="DIR",
        help="MPC guidance of the pool clips (an ASYNC-CA policy)",
    )
    p.add_argument("--out", type=Path, required=True, help="folder LISTDIR for the lists and sets")
    p.add_argument("--env", default=None, help="env to evaluate in (default: the policy's)")
    p.add_argument(
        "--pos-1s-cm",
        type=float,
        default=DEFAULT_POS_1S_CM,
        help="select a successful clip whose Pos_1s exceeds this "
        f"(default {DEFAULT_POS_1S_CM:g} cm)",
    )
    p.add_argument(
        "--ood2-fraction",
        type=float,
        default=DEFAULT_OOD2_FRACTION,
        help="share of the selected clips held out as ood2 (default 1/3: ood1:ood2 about 2:1)",
    )
    p.add_argument(
        "--split-seed", type=int, default=0, help="seed of the ood1/ood2 split (default 0)"
    )
    p.add_argument("--seed", type=int, default=0, help="evaluation PRNG seed")
    p.add_argument("--num-envs", type=int, default=16, help="rollouts per batch")
    p.add_argument(
        "--max-seconds", type=float, default=None, help="evaluate at most this long per clip"
    )
