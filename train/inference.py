"""One builder of a trained policy's deterministic action, as brax's ``make_inference_fn``.

``make_inference_fn(network, params, normalizer, normalize_obs=..., obs_clip=...)`` gives
``act(obs [..., O]) -> mean action [..., A]`` (JAX-traceable) for each network this
package trains, chosen by the type of ``network``:

* ``networks.PolicyConfig`` with ``networks.PolicyParams``: a PPO policy (the teacher):
  ``networks.policy_apply``'s mean;
* ``distill.StudentNetworks`` with ``networks.StudentParams``: a distilled student
  (history encoder + estimator + policy): ``distill.student_forward``'s mean;
* ``decoupled.DecoupledNetworks`` with ``decoupled.DecoupledParams``: a Decoupled
  (two-module) student: ``decoupled.decoupled_mean``.

The raw observation is first normalised with the run's statistics
(``normalizer.normalize(normalizer, obs, clip=obs_clip)``) when ``normalize_obs`` is set,
as in training.

Which forward serves what. There are two, one per format of the weights:

* training-format parameters (the pytrees above, from a training state or checkpoint):
  this builder, whose means are the training forwards themselves. It serves eval's
  checkpoint policies (``eval.policies.run_policy``), the frozen teacher of distillation
  (``distill.teacher_action``) and the frozen ``pi_0`` of post-training
  (``post.frozen_action``). An exported npz that training reads back (a teacher npz,
  ``distill.teacher_from_export``; a student npz as ``pi_0``, ``post.load_pretrained``) is
  first converted into these pytrees and then acts through this builder too;
* the exported npz (``mjx_async.export``, the deployment format):
  ``mjx_async.numpy_policy.NumpyPolicy.forward``, one array-module-generic forward: NumPy
  on the robot-side runner and in sim2sim (no JAX), and in eval's ``--npz-forward numpy``
  (host callback); ``jax.numpy`` (``xp=jnp``) in eval's ``--npz-forward jax``
  (``eval.policies.npz_policy``, traced into the jitted rollout). It lives in the core and
  imports no JAX, so it cannot call this builder; the parity tests
  (``tests/test_export.py``, ``tests/test_export_student.py``, ``tests/test_inference.py``)
  hold the two to the same numbers.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Protocol

import jax
import jax.numpy as jnp

from mjx_async.errors import ConfigError
from mjx_async.train import decoupled, distill
from mjx_async.train import networks as nets
from mjx_async.train.normalizer import NormalizerState, normalize

InferenceFn = Callable[[jax.Array], jax.Array]
#: The network descriptions ``make_inference_fn`` takes.
PolicyNetwork = nets.PolicyConfig | distill.StudentNetworks | decoupled.DecoupledNetworks


def _mean_fn(network: PolicyNetwork, params: Any) -> InferenceFn:
    """``x [..., O] -> mean [..., A]`` of ``network`` on the (normalised) observation."""
    if isinstance(network, nets.PolicyConfig):
        return lambda x: nets.policy_apply(network, params, x)[0]
    if isinstance(network, distill.StudentNetworks):
        return lambda x: distill.student_forward(network, params, x).mean
    if isinstance(network, decoupled.DecoupledNetworks):
        return lambda x: decoupled.decoupled_mean(network, params, x)
    raise ConfigError(
        f"make_inference_fn: no inference for a {type(network).__name__} network "
        "(a PolicyConfig, StudentNetworks or DecoupledNetworks)"
    )


def make_inference_fn(
    network: PolicyNetwork,
    params: Any,
    normalizer: NormalizerState,
    *,
    normalize_obs: bool,
    obs_clip: float,
) -> InferenceFn:
    """``act(obs [..., O]) -> [..., A]``: the deterministic action (the Gaussian mean) of
    ``network`` with ``params``, on ``obs`` normalised by ``normalizer`` (clipped to
    ``obs_clip``) when ``normalize_obs`` is set.

    Raises:
      ConfigError: ``network`` is none of the kinds above.
    """
    mean = _mean_fn(network, params)

    def act(obs: jax.Array) -> jax.Array:
        x = normalize(normalizer, obs, clip=obs_clip) if normalize_obs else obs
        return mean(x)

    return act


class FrozenWeights(Protocol):
    """Frozen weights that act by their mean: ``distill.Teacher``, ``post.FrozenPolicy``."""

    config: Any
    params: Any
    normalizer: NormalizerState
    normalize_obs: bool
    obs_clip: float


def frozen_mean_action(frozen: FrozenWeights, raw_obs: jax.Array) -> jax.Array:
    """``[..., A]``: the mean action of ``frozen`` on raw observations, behind
    ``stop_gradient`` (the distillation teacher, the post-training ``pi_0``)."""
    act = make_inference_fn(
        frozen.config,
        frozen.params,
        frozen.normalizer,
        normalize_obs=frozen.normalize_obs,
        obs_clip=frozen.obs_clip,
    )
    return jax.lax.stop_gradient(act(raw_obs.astype(jnp.float32)))
