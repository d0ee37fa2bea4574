"""Pure-function networks: Gaussian math vs scipy, MLP by hand, init, student shapes/conv."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.stats

from mjx_async.errors import ConfigError
from mjx_async.train import networks as nets


def test_gaussian_log_prob_matches_scipy() -> None:
    rng = np.random.default_rng(0)
    mean = rng.normal(size=(5, 3)).astype(np.float32)
    log_std = rng.normal(scale=0.5, size=(3,)).astype(np.float32)
    x = rng.normal(size=(5, 3)).astype(np.float32)
    ours = nets.gaussian_log_prob(jnp.asarray(mean), jnp.asarray(log_std), jnp.asarray(x))
    ref = scipy.stats.norm.logpdf(x, loc=mean, scale=np.exp(log_std)).sum(-1)
    np.testing.assert_allclose(np.asarray(ours), ref, rtol=1e-5, atol=1e-5)
    ref_jax = jax.scipy.stats.norm.logpdf(x, mean, jnp.exp(log_std)).sum(-1)
    np.testing.assert_allclose(np.asarray(ours), np.asarray(ref_jax), rtol=1e-5, atol=1e-5)
    # A hand value: standard normal at 0 in 2-D is -log(2 pi).
    assert float(nets.gaussian_log_prob(jnp.zeros(2), jnp.zeros(2), jnp.zeros(2))) == (
        pytest.approx(-math.log(2 * math.pi), rel=1e-6)
    )


def test_gaussian_entropy_matches_scipy() -> None:
    log_std = np.array([[0.0, math.log(2.0), -1.0]], np.float32)
    ours = float(nets.gaussian_entropy(jnp.asarray(log_std))[0])
    ref = scipy.stats.norm(scale=np.exp(log_std)).entropy().sum()
    assert ours == pytest.approx(ref, rel=1e-6)


def test_gaussian_sample_statistics() -> None:
    mean = jnp.array([1.0, -2.0])
    log_std = jnp.log(jnp.array([0.5, 2.0]))
    keys = jax.random.split(jax.random.PRNGKey(3), 20000)
    x = jax.vmap(lambda k: nets.gaussian_sample(k, mean, log_std))(keys)
    np.testing.assert_allclose(np.asarray(x.mean(0)), [1.0, -2.0], atol=0.05)
    np.testing.assert_allclose(np.asarray(x.std(0)), [0.5, 2.0], rtol=0.03)


def test_mlp_apply_by_hand() -> None:
    cfg = nets.MLPConfig(2, (2,), 1, activation="tanh")
    params = (
        nets.DenseParams(w=jnp.array([[1.0, 0.0], [2.0, -1.0]]), b=jnp.array([0.5, 0.0])),
        nets.DenseParams(w=jnp.array([[2.0], [3.0]]), b=jnp.array([-1.0])),
    )
    x = jnp.array([1.0, 1.0])
    # hidden = tanh([1 + 2 + 0.5, 0 - 1 + 0]) = tanh([3.5, -1])
    expected = 2 * math.tanh(3.5) + 3 * math.tanh(-1.0) - 1.0
    assert float(nets.mlp_apply(cfg, params, x)[0]) == pytest.approx(expected, rel=1e-6)
    elu = nets.MLPConfig(2, (2,), 1, activation="elu")
    expected_elu = 2 * 3.5 + 3 * (math.exp(-1.0) - 1.0) - 1.0
    assert float(nets.mlp_apply(elu, params, x)[0]) == pytest.approx(expected_elu, rel=1e-6)
    # Batch axes pass through.
    assert nets.mlp_apply(cfg, params, jnp.ones((4, 5, 2))).shape == (4, 5, 1)


def test_mlp_init_orthogonal_and_lecun() -> None:
    cfg = nets.MLPConfig(16, (16, 8), 4, init="orthogonal", final_scale=0.01)
    params = nets.mlp_init(jax.random.PRNGKey(0), cfg)
    assert [p.w.shape for p in params] == [(16, 16), (16, 8), (8, 4)]
    assert all(float(jnp.abs(p.b).max()) == 0.0 for p in params)
    w0 = np.asarray(params[0].w)
    np.testing.assert_allclose(w0.T @ w0, 2.0 * np.eye(16), atol=1e-4)  # gain sqrt(2)
    w2 = np.asarray(params[2].w)
    np.testing.assert_allclose(w2.T @ w2, 1e-4 * np.eye(4), atol=1e-8)  # final scale 0.01
    lecun = nets.mlp_init(jax.random.PRNGKey(1), nets.MLPConfig(400, (300,), 1, init="lecun"))
    assert float(jnp.var(lecun[0].w)) == pytest.approx(1.0 / 400, rel=0.05)


def test_policy_and_value_shapes() -> None:
    pcfg = nets.PolicyConfig(obs_size=6, action_size=2, hidden=(8, 8), init_log_std=-0.5)
    params = nets.policy_init(jax.random.PRNGKey(0), pcfg)
    mean, log_std = nets.policy_apply(pcfg, params, jnp.ones((3, 6)))
    assert mean.shape == (3, 2) and log_std.shape == (3, 2)
    np.testing.assert_allclose(np.asarray(log_std), -0.5)
    # Small output layer: initial means are near zero.
    assert float(jnp.abs(mean).max()) < 0.1
    vcfg = nets.ValueConfig(obs_size=6, hidden=(8,))
    vparams = nets.value_init(jax.random.PRNGKey(1), vcfg)
    assert nets.value_apply(vcfg, vparams, jnp.ones((3, 4, 6))).shape == (3, 4)


@pytest.mark.parametrize("encoder", ["mlp", "conv"])
def test_student_shapes_and_jit(encoder: str) -> None:
    cfg = nets.StudentConfig(
        current_size=7,
        history_len=25,
        frame_size=5,
        action_size=29,
        estimate_size=10,
        encoder=encoder,  # type: ignore[arg-type]
        encoder_hidden=(16,),
        conv_channels=(8, 8),
        latent_size=12,
        estimator_hidden=(16,),
        policy_hidden=(16,),
    )
    params = nets.student_init(jax.random.PRNGKey(0), cfg)
    out = jax.jit(lambda p, c, h: nets.student_apply(cfg, p, c, h))(
        params, jnp.ones((4, 7)), jnp.ones((4, 25, 5))
    )
    assert out.mean.shape == (4, 29) and out.log_std.shape == (4, 29)
    assert out.latent.shape == (4, 12) and out.estimate.shape == (4, 10)
    assert bool(jnp.all(jnp.isfinite(out.mean)))
    # Unbatched input works too.
    single = nets.student_apply(cfg, params, jnp.ones(7), jnp.ones((25, 5)))
    np.testing.assert_allclose(np.asarray(single.estimate), np.asarray(out.estimate[0]), atol=1e-5)
    # The history matters.
    other = nets.student_apply(cfg, params, jnp.ones(7), jnp.zeros((25, 5)))
    assert float(jnp.abs(other.latent - single.latent).max()) > 1e-4
    if encoder == "conv":
        assert cfg.conv_out_len == 4  # 25 -> (25-5)//2+1 = 11 -> (11-5)//2+1 = 4


def test_student_conv_matches_numpy() -> None:
    cfg = nets.StudentConfig(
        current_size=1,
        history_len=6,
        frame_size=2,
        action_size=1,
        encoder="conv",
        conv_channels=(3,),
        conv_kernel=3,
        conv_stride=2,
        encoder_hidden=(),
        latent_size=4,
        estimator_hidden=(),
        policy_hidden=(),
    )
    params = nets.student_init(jax.random.PRNGKey(2), cfg)
    h = np.asarray(jax.random.normal(jax.random.PRNGKey(3), (6, 2)))
    w = np.asarray(params.conv[0].w)  # [k, in, out]
    b = np.asarray(params.conv[0].b)
    starts = range(0, 6 - 3 + 1, 2)  # 0, 2
    conv = np.stack([np.einsum("ki,kio->o", h[s : s + 3], w) + b for s in starts])
    act = np.where(conv > 0, conv, np.expm1(conv))  # elu
    enc = params.encoder[0]
    expected = act.reshape(-1) @ np.asarray(enc.w) + np.asarray(enc.b)
    latent = nets.student_encode(cfg, params, jnp.asarray(h))
    np.testing.assert_allclose(np.asarray(latent), expected, rtol=1e-5, atol=1e-5)


def test_network_configs_reject_bad_values() -> None:
    with pytest.raises(ConfigError, match=r"MLPConfig\.activation"):
        nets.MLPConfig(2, (2,), 1, activation="gelu")  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match=r"MLPConfig\.hidden"):
        nets.MLPConfig(2, (0,), 1)
    with pytest.raises(ConfigError, match=r"StudentConfig\.conv_kernel"):
        nets.StudentConfig(1, 4, 2, 1, encoder="conv", conv_kernel=5)
    with pytest.raises(ConfigError, match=r"StudentConfig\.encoder"):
        nets.StudentConfig(1, 4, 2, 1, encoder="gru")  # type: ignore[arg-type]
