"""Failure-weighted adaptive sampling: hand-checked probabilities, updates, sampling."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_async.envs import sampling
from mjx_async.errors import ConfigError


def _sampler(uniform_ratio: float = 0.5, decay: float = 1.0) -> sampling.SamplerState:
    # lengths 22 and 32, min_steps_left 1 -> last_start 20 and 30; bins of 10 frames:
    # clip 0 has bins {0, 1, 2} (starts 0, 10, 20), clip 1 has bins {0, 1, 2, 3}.
    return sampling.init(np.array([22, 32]), bin_steps=10, uniform_ratio=uniform_ratio, decay=decay)


def test_init_marks_valid_bins() -> None:
    s = _sampler()
    np.testing.assert_array_equal(s.valid, [[1, 1, 1, 0], [1, 1, 1, 1]])
    np.testing.assert_array_equal(s.last_start, [20, 30])
    np.testing.assert_allclose(sampling.probabilities(s), np.asarray(s.valid) / 7.0)


def test_probabilities_by_hand() -> None:
    s = _sampler(uniform_ratio=0.5)
    # failures: clip 0 bin 1 twice, clip 1 bin 3 once, a truncation (not counted)
    s = sampling.update(
        s,
        clip_idx=jnp.array([0, 0, 1, 1]),
        frame_idx=jnp.array([12, 19, 35, 5]),
        terminated=jnp.array([True, True, True, False]),
    )
    np.testing.assert_allclose(s.failures, [[0, 2, 0, 0], [0, 0, 0, 1]])
    p = np.asarray(sampling.probabilities(s))
    expected = 0.5 * np.array([[1, 1, 1, 0], [1, 1, 1, 1]]) / 7 + 0.5 * np.array(
        [[0, 2 / 3, 0, 0], [0, 0, 0, 1 / 3]]
    )
    np.testing.assert_allclose(p, expected, rtol=1e-6)
    assert p.sum() == pytest.approx(1.0)


def test_decay_scales_old_counts() -> None:
    s = _sampler(decay=0.5)
    one = dict(clip_idx=jnp.array([1]), frame_idx=jnp.array([0]), terminated=jnp.array([True]))
    s = sampling.update(sampling.update(s, **one), **one)
    assert float(s.failures[1, 0]) == pytest.approx(1.5)


def test_a_bin_that_fails_more_is_sampled_more() -> None:
    s = _sampler(uniform_ratio=0.2)
    s = sampling.update(s, jnp.array([1, 1, 1, 0]), jnp.array([21, 22, 29, 0]), jnp.ones(4, bool))
    clip, frame = jax.jit(sampling.sample, static_argnums=2)(s, jax.random.PRNGKey(0), 20000)
    clip, frame = np.asarray(clip), np.asarray(frame)
    hot = np.mean((clip == 1) & (frame // 10 == 2))
    cold = np.mean((clip == 1) & (frame // 10 == 0))
    p = np.asarray(sampling.probabilities(s))
    assert hot == pytest.approx(p[1, 2], abs=0.015)
    assert cold == pytest.approx(p[1, 0], abs=0.015)
    assert hot > 5 * cold


def test_samples_stay_inside_bins_and_valid_starts() -> None:
    s = _sampler()
    clip, frame = sampling.sample(s, jax.random.PRNGKey(1), 5000)
    clip, frame = np.asarray(clip), np.asarray(frame)
    last = np.array([20, 30])[clip]
    assert (frame >= 0).all() and (frame <= last).all()
    assert set(np.unique(frame[clip == 0])) == set(range(21))
    assert set(np.unique(frame[clip == 1])) == set(range(31))


def test_bad_arguments_are_rejected() -> None:
    with pytest.raises(ConfigError, match="bin_steps"):
        sampling.init(np.array([10]), bin_steps=0)
    with pytest.raises(ConfigError, match="uniform_ratio"):
        sampling.init(np.array([10]), uniform_ratio=1.5)


def _brute_capped(share: np.ndarray, cap: float) -> np.ndarray:
    """Water-filling by bisection on lam: sum(min(cap, lam * share)) = 1."""
    lo, hi = 1.0, 1e9
    if np.minimum(cap, hi * share).sum() < 1.0:
        return np.where(share > 0, cap, 0.0)
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if np.minimum(cap, mid * share).sum() < 1.0 else (lo, mid)
    return np.minimum(cap, hi * share)


def test_capped_shares_match_water_filling_by_bisection() -> None:
    rng = np.random.default_rng(0)
    for trial in range(40):
        c = int(rng.integers(2, 60))
        raw = rng.exponential(size=c) ** 3 * (rng.random(c) < 0.7)
        if raw.sum() == 0:
            raw[0] = 1.0
        share = (raw / raw.sum()).astype(np.float32)
        cap = float(rng.choice([0.02, 0.05, 0.1, 0.25, 0.5, 0.9]))
        got = np.asarray(sampling.capped_shares(jnp.asarray(share), cap))
        want = _brute_capped(share.astype(np.float64), cap)
        np.testing.assert_allclose(got, want, atol=2e-6, err_msg=f"trial {trial}, cap {cap}")
        assert got.max() <= cap * (1 + 1e-5)
        if (share > 0).sum() * cap >= 1.0:
            assert got.sum() == pytest.approx(1.0, abs=1e-5)
        else:  # too few failing clips: each gets the cap, the rest is left over
            np.testing.assert_allclose(got[share > 0], cap, rtol=1e-6)


def test_max_clip_share_by_hand() -> None:
    # four clips of one 10-frame bin each; failures 8 : 1 : 1 : 0
    s = sampling.init(np.array([10, 10, 10, 10]), bin_steps=10, uniform_ratio=0.2, decay=1.0)
    s = sampling.update(
        s, jnp.array([0] * 8 + [1, 2]), jnp.zeros(10, jnp.int32), jnp.ones(10, bool)
    )
    uncapped = np.asarray(sampling.probabilities(s))[:, 0]
    np.testing.assert_allclose(uncapped, 0.2 / 4 + 0.8 * np.array([0.8, 0.1, 0.1, 0]), rtol=1e-6)
    capped = sampling.probabilities(s.replace(max_clip_share=0.5))
    # clip 0 held to 0.5; its excess 0.3 goes to clips 1 and 2 (0.1 each -> 0.25 each)
    want = 0.2 / 4 + 0.8 * np.array([0.5, 0.25, 0.25, 0.0])
    np.testing.assert_allclose(np.asarray(capped)[:, 0], want, rtol=1e-6)
    # only clip 0 fails, cap 0.25: it keeps 0.25, the other 0.75 is spread uniformly
    one = sampling.init(np.array([10, 10, 10, 10]), bin_steps=10, uniform_ratio=0.2)
    one = sampling.update(one, jnp.array([0]), jnp.array([0]), jnp.array([True]))
    p = np.asarray(sampling.probabilities(one.replace(max_clip_share=0.25)))[:, 0]
    np.testing.assert_allclose(p, 0.2 / 4 + 0.8 * (0.25 * np.eye(4)[0] + 0.75 / 4), rtol=1e-6)
    assert p.sum() == pytest.approx(1.0)


def test_max_clip_share_keeps_each_clips_bins_in_proportion_and_draws_follow() -> None:
    s = sampling.init(np.array([40, 40, 40]), bin_steps=10, uniform_ratio=0.0, decay=1.0)
    clips = jnp.array([0, 0, 0, 0, 0, 0, 1, 2])
    frames = jnp.array([0, 0, 15, 15, 15, 15, 5, 35])
    s = sampling.update(s, clips, frames, jnp.ones(8, bool)).replace(max_clip_share=0.4)
    p = np.asarray(sampling.probabilities(s))
    np.testing.assert_allclose(p.sum(axis=1), [0.4, 0.3, 0.3], rtol=1e-6)
    np.testing.assert_allclose(p[0, :2], [0.4 / 3, 0.8 / 3], rtol=1e-6)  # 2 : 4 as before
    u = jax.random.uniform(jax.random.PRNGKey(0), (2, 20000))
    clip, _ = sampling.sample_at(s, u[0], u[1])
    freq = np.bincount(np.asarray(clip), minlength=3) / 20000
    np.testing.assert_allclose(freq, [0.4, 0.3, 0.3], atol=0.015)


def test_no_cap_is_the_uncapped_distribution_exactly() -> None:
    s = _sampler(uniform_ratio=0.3)
    s = sampling.update(s, jnp.array([0, 1, 1]), jnp.array([3, 12, 31]), jnp.ones(3, bool))
    assert s.max_clip_share == 1.0
    p = np.asarray(sampling.probabilities(s))
    # the formula before the cap existed, in the same jnp operations: bit for bit
    valid = s.valid.astype(jnp.float32)
    f = s.failures * valid
    want = 0.3 * (valid / valid.sum()) + (1.0 - 0.3) * (f / f.sum())
    np.testing.assert_array_equal(p, np.asarray(want))


def test_max_clip_share_is_validated_and_reaches_the_sampler() -> None:
    from types import SimpleNamespace

    from mjx_async.envs import batched
    from mjx_async.envs.config import ResetSamplingConfig

    for bad in (0.0, -0.1, 1.5, float("nan")):
        with pytest.raises(ConfigError, match="max_clip_share"):
            ResetSamplingConfig(mode="adaptive", max_clip_share=bad)
        with pytest.raises(ConfigError, match="max_clip_share"):
            sampling.init(np.array([10]), max_clip_share=bad)
    cfg = ResetSamplingConfig(mode="adaptive", max_clip_share=0.2)
    env = SimpleNamespace(
        config=SimpleNamespace(reset_sampling=cfg, min_steps_left=1),
        bank=SimpleNamespace(lengths=np.array([30, 40])),
    )
    assert batched.init_sampler(env).max_clip_share == 0.2  # type: ignore[arg-type]
