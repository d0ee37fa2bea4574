"""Exported policies that load but cannot work (NaN / Inf weights, a negative observation
variance, a non-positive control period, ...) are refused at load, naming the file and
the key; ``eval`` refuses them (exit 2) instead of reporting 0 % success (issue 55)."""

from __future__ import annotations

from pathlib import Path

import jax
import numpy as np
import pytest
from reliability_common import tree_digest

from mjx_async.cli import main
from mjx_async.export import ExportMetadata, export_policy
from mjx_async.numpy_policy import NumpyPolicy, PolicyFormatError
from mjx_async.train import ppo
from mjx_async.train.toy import PointMass, point_mass_ppo_config


@pytest.fixture(scope="module")
def good(tmp_path_factory: pytest.TempPathFactory) -> Path:
    cfg = point_mass_ppo_config(policy_hidden=(8,))
    state = ppo.init(cfg, PointMass(), jax.random.PRNGKey(0))
    metadata = ExportMetadata(
        joint_names=("force_x", "force_y"),
        default_pose=(0.0, 0.0),
        action_scale=(1.0, 1.0),
        kp=10.0,
        kd=1.0,
        obs_segments=(("obs", 6),),
        control_dt_s=0.1,
    )
    return export_policy(state, cfg, tmp_path_factory.mktemp("p") / "good.npz", metadata=metadata)


def _rewrite(src: Path, dst: Path, **changes: np.ndarray) -> Path:
    with np.load(src) as data:
        arrays = {k: data[k] for k in data.files}
    for key, value in changes.items():
        arrays[key] = value(arrays[key]) if callable(value) else value
    np.savez(dst, **arrays)
    return dst


def _with(a: np.ndarray, index: tuple[int, ...], value: float) -> np.ndarray:
    a = a.copy()
    a[index] = value
    return a


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"layer_0_w": lambda a: _with(a, (2, 3), np.nan)}, r"'layer_0_w' holds nan at \(2, 3\)"),
        ({"layer_1_b": lambda a: _with(a, (1,), np.inf)}, r"'layer_1_b' holds inf at \(1,\)"),
        ({"obs_mean": lambda a: _with(a, (0,), -np.inf)}, r"'obs_mean' holds -inf"),
        ({"obs_var": lambda a: _with(a, (4,), -0.5)}, r"obs_var\[4\] is -0.5; it must be >= 0"),
        ({"control_dt_s": np.asarray(0.0)}, r"control_dt_s is 0; it must be > 0"),
        ({"control_dt_s": np.asarray(-0.02)}, r"control_dt_s is -0.02; it must be > 0"),
        ({"control_dt_s": np.asarray(np.nan)}, r"'control_dt_s' holds nan"),
        ({"obs_clip": np.asarray(0.0, np.float32)}, r"obs_clip is 0; it must be > 0"),
        ({"kp": lambda a: -a}, r"kp\[0\] is -10; it must be >= 0"),
    ],
)
def test_unusable_values_are_refused_at_load(good, tmp_path, changes, message):
    bad = _rewrite(good, tmp_path / "bad.npz", **changes)
    with pytest.raises(PolicyFormatError, match=message) as e:
        NumpyPolicy.load(bad)
    assert str(bad) in str(e.value)


def test_the_good_export_loads(good):
    assert NumpyPolicy.load(good).control_dt_s == pytest.approx(0.1)


def test_eval_refuses_a_nan_policy_exit_2(good, tmp_path, capsys):
    bad = _rewrite(good, tmp_path / "nan.npz", layer_0_w=lambda a: _with(a, (0, 0), np.nan))
    motions = tmp_path / "m"
    motions.mkdir()
    out = tmp_path / "report"
    before = tree_digest(tmp_path)
    argv = ["eval", "--suite", "table2", "--motions", str(motions), "--out", str(out)]
    assert main([*argv, "--policy", str(bad)]) == 2
    err = capsys.readouterr().err
    assert str(bad) in err and "'layer_0_w' holds nan" in err and err.count("\n") == 1
    assert tree_digest(tmp_path) == before
