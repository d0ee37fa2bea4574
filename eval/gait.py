"""Locomotion statistics of recorded rollouts (the ``speed`` suite) and drift ratios (``ood``).

NumPy only. Shapes: ``N`` rollouts, ``T`` steps, ``valid [N, T]`` as in
``mjx_async.eval.metrics`` (each rollout's valid steps are a prefix).

* **Speed** (m/s): horizontal (x, y) path length of the pelvis over the valid steps,
  divided by their duration ``(n_valid - 1) dt``; NaN with fewer than two valid steps.
* **Stride** (m): per foot, a touchdown is a step where the sole, after having been
  higher than ``swing_m`` above its lowest valid height, comes back within
  ``contact_m`` of it (hysteresis); a stride is the horizontal distance between two
  consecutive touchdowns of the same foot. The rollout's stride is the mean over the
  strides of both feet; NaN when there is none (standing clips).
* **Drift ratio** (the paper's Fig. "ood" (b)): ``Pos_1s`` or ``Rot_1s`` of a policy over
  the same metric of the reference policy on the same motion set (the reference is 1).
"""

from __future__ import annotations

import numpy as np

#: Hysteresis of the touchdown detector (m above the lowest sole height of the rollout).
CONTACT_HEIGHT_M = 0.02
SWING_HEIGHT_M = 0.04


def _prefix_lengths(valid: np.ndarray) -> np.ndarray:
    return np.asarray(valid, bool).sum(axis=1)


def horizontal_speed(root_pos_w: np.ndarray, valid: np.ndarray, dt_s: float) -> np.ndarray:
    """``[N, T, 3]`` pelvis positions -> ``[N]`` mean horizontal speed (m/s).

    Example: x = 0, 0.1, 0.2 at dt = 0.1 s -> path 0.2 m over 0.2 s = 1 m/s.
    """
    p = np.asarray(root_pos_w, np.float64)[..., :2]
    n = _prefix_lengths(valid)
    out = np.full(p.shape[0], np.nan)
    for i in range(p.shape[0]):
        if n[i] >= 2:
            seg = np.linalg.norm(np.diff(p[i, : n[i]], axis=0), axis=-1)
            out[i] = seg.sum() / ((n[i] - 1) * dt_s)
    return out


def touchdowns(
    height_m: np.ndarray, contact_m: float = CONTACT_HEIGHT_M, swing_m: float = SWING_HEIGHT_M
) -> np.ndarray:
    """Indices of touchdowns in one foot's ``[T]`` sole heights (see the module docstring).

    Example: heights ``[0, 0, .05, .08, .01, 0, .06, 0]`` -> ``[4, 7]``.
    """
    h = np.asarray(height_m, np.float64)
    if h.size == 0:
        return np.zeros(0, np.int64)
    rel = h - h.min()
    out = []
    swinging = False
    for t, z in enumerate(rel):
        if z > swing_m:
            swinging = True
        elif z < contact_m and swinging:
            out.append(t)
            swinging = False
    return np.asarray(out, np.int64)


def stride_length(
    foot_pos_w: np.ndarray,
    valid: np.ndarray,
    contact_m: float = CONTACT_HEIGHT_M,
    swing_m: float = SWING_HEIGHT_M,
) -> np.ndarray:
    """``[N, T, F, 3]`` sole positions -> ``[N]`` mean stride (m), NaN without strides."""
    f = np.asarray(foot_pos_w, np.float64)
    n = _prefix_lengths(valid)
    out = np.full(f.shape[0], np.nan)
    for i in range(f.shape[0]):
        strides: list[float] = []
        for k in range(f.shape[2]):
            traj = f[i, : n[i], k]
            td = touchdowns(traj[:, 2], contact_m, swing_m)
            if td.size >= 2:
                strides.extend(np.linalg.norm(np.diff(traj[td, :2], axis=0), axis=-1).tolist())
        if strides:
            out[i] = float(np.mean(strides))
    return out


def drift_ratio(value: float, reference: float) -> float:
    """``value / reference`` (NaN when either is NaN or the reference is 0)."""
    if not (np.isfinite(value) and np.isfinite(reference)) or reference == 0:
        return float("nan")
    return float(value / reference)
