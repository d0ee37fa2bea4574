"""Evaluation at a pace (``EvalSettings.pace``, the ``speed`` suite): one compile serves
every pace, a rollout plays its clip to the end at the pace, and the recorded reference is
the clip at the paced clock."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from eval_common import NUM_ENVS, write_clips

from mjx_async.envs.config import PaceConfig
from mjx_async.errors import ConfigError
from mjx_async.eval.policies import hold_policy, replay_policy
from mjx_async.eval.rollout import EvalSettings, Evaluator
from mjx_async.eval.suites import SPEED_RATES, SUITES, row_env_config
from mjx_async.motion.bank import bank_frame_at_time

DT = 0.02


@pytest.fixture(scope="module")
def bank(tmp_path_factory):
    from mjx_async.motion.bank import MotionBank
    from mjx_async.motion.io import load_motion_dir

    return MotionBank.from_clips(load_motion_dir(write_clips(tmp_path_factory.mktemp("clips"))))


@pytest.fixture(scope="module")
def paced(bank):
    """The speed suite's ASYNC-3PT env (one paced config for every row) and an evaluator
    of the hold policy, run at paces 0.5 and 1.5."""
    from mjx_async.envs.registry import make_env

    row = SUITES["speed"].rows[0]
    cfg = row_env_config(row, hold_policy())
    assert cfg.pace == PaceConfig(low=min(SPEED_RATES), high=max(SPEED_RATES))
    env = make_env(row.env, bank, cfg)
    ev = Evaluator(env, hold_policy(), EvalSettings(num_envs=NUM_ENVS, max_steps=60))
    return env, ev, ev.run(pace=0.5), ev.run(pace=1.5)


def test_one_compile_serves_every_pace(paced) -> None:
    _, ev, slow, fast = paced
    assert ev._chunk_fn._cache_size() == 1 and ev._reset_fn._cache_size() == 1
    assert slow.settings.pace == 0.5 and fast.settings.pace == 1.5


def test_the_recorded_reference_runs_at_the_pace(bank, paced) -> None:
    _, _, slow, fast = paced
    for rec, pace in ((slow, 0.5), (fast, 1.5)):
        ref = rec.fields["ref.root_pos_w"][0]  # clip 0, steps 1..T
        for n in (1, 10, 30):
            want = bank_frame_at_time(bank, 0, pace * n * DT).root_pos_w
            np.testing.assert_allclose(ref[n - 1], np.asarray(want), atol=1e-5)


def test_a_rollout_lasts_its_clip_at_the_pace(bank) -> None:
    """``ceil((length - 1) / pace)`` steps: a 3 s clip (150 steps) lasts 300 at 0.5, 100
    at 1.5."""
    from mjx_async.envs.registry import make_env

    row = SUITES["speed"].rows[0]
    env = make_env(row.env, bank, row_env_config(row, hold_policy()))
    ev = Evaluator(env, hold_policy(), EvalSettings(num_envs=NUM_ENVS))
    lengths = np.asarray(bank.lengths)
    assert list(ev._steps_at(0.5)) == list(np.ceil((lengths - 1) / 0.5).astype(int))
    assert list(ev._steps_at(1.5)) == list(np.ceil((lengths - 1) / 1.5).astype(int))
    assert list(ev._steps_at(None)) == list(lengths - 1)


def test_a_pace_is_refused_where_it_cannot_apply(bank) -> None:
    from mjx_async.envs.registry import make_env
    from mjx_async.eval.suites import SuiteRow

    row = SuiteRow("plain", "async3pt", "async3pt")
    env = make_env(row.env, bank, row_env_config(row, hold_policy()))
    with pytest.raises(ConfigError, match="has no pace"):
        Evaluator(env, hold_policy(), EvalSettings(num_envs=NUM_ENVS, pace=0.5))
    with pytest.raises(ConfigError, match=r"EvalSettings\.pace"):
        EvalSettings(pace=3.0)
    paced_row = dataclasses.replace(row, pace=0.5)
    paced_env = make_env(row.env, bank, row_env_config(paced_row, hold_policy()))
    with pytest.raises(ConfigError, match="replay"):
        Evaluator(paced_env, replay_policy(), EvalSettings(num_envs=NUM_ENVS, pace=0.5))
