"""Policy adapters for evaluation: anything that maps a batch of observations to actions.

An ``EvalPolicy`` is bound to an env (``policy.bind(env)``) to give a JAX-traceable
``act(obs [N, O]) -> action [N, A]`` that runs inside the jitted evaluation rollout
(``mjx_async.eval.rollout``). Sources (``load_policy_spec``):

* a JAX training run folder of ``mjx-async train`` (or one of its ``checkpoints/*.npz``):
  the latest checkpoint's deterministic action (the Gaussian mean). A PPO run (the
  teacher), a distillation run (the ASYNC-3PT student, or student-from-scratch) or a
  Decoupled run acts through ``train.inference.make_inference_fn`` (the one builder of
  a trained policy's action, on its normalised observation). The run's
  ``train.json`` / ``config.json`` give its env name, env config and task;
* an exported ``.npz`` policy, loaded with ``mjx_async.numpy_policy.load_policy`` and run
  on the host through ``jax.pure_callback`` (exactly the NumPy deployment code; slower),
  or with ``npz_forward="jax"`` the same arithmetic traced with ``jax.numpy`` into the
  jitted rollout (float32 matmuls at full precision; no host round trip per step; the
  export's arrays are an argument of the compiled program, ``EvalPolicy.bind_apply``, so
  exports of one architecture share a compile, also through JAX's persistent
  compilation cache; rounding differs from NumPy's in the last bits);
* ``hold``: a scripted policy that outputs zero actions, i.e. PD targets at the default
  pose (a standing robot that ignores the reference);
* ``replay``: not a policy but an evaluator mode: the robot is put on the reference every
  step (kinematic replay, no physics), so tracking errors are those of the reference
  itself (zero up to the metric's own time quantisation).

``kind`` says which experiment slot a policy fills (``teacher``, ``async3pt``,
``async3pt_scratch``, ...; ``None`` for scripted policies, which fill any slot).
"""

from __future__ import annotations

import dataclasses
import json
import os
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

from mjx_async.errors import ConfigError

ActFn = Callable[[Any], Any]
#: ``apply(params, obs [N, O]) -> action [N, A]``: a policy whose arrays enter the compiled
#: evaluation as an argument, so that policies of one architecture share one compile.
ApplyFn = Callable[[Any, Any], Any]
#: ``(apply, params, program)`` of ``EvalPolicy.bind_apply``: ``program`` names everything
#: of the compiled forward but the values in ``params`` (``None``: no sharing).
BoundApply = tuple[ApplyFn | None, Any, str | None]

#: Names of the scripted policies / modes.
SCRIPTED: tuple[str, ...] = ("hold", "replay")
#: ``train.json`` task -> policy kind.
TASK_KINDS: dict[str, str] = {
    "teacher": "teacher",
    "student": "async3pt",
    "student-scratch": "async3pt_scratch",
    "student-no-time-index": "async3pt_no_time_index",
    "student-sync": "sync",
    "student-ca": "async_ca",
    "student-ca-no-estimator": "async_ca_no_estimator",
    "student-decoupled": "decoupled",
}
TRAIN_RECORD = "train.json"
CONFIG_NAME = "config.json"


def post_trained_kind(env_name: Any) -> str:
    """The slot of a post-trained student (``train post``): its env's (``async_ca`` or
    ``async3pt``)."""
    return "async_ca" if env_name == "async_ca" else "async3pt"


class PolicyLoadError(ConfigError):
    """A policy that cannot be loaded or does not fit the env (names the file and why)."""


@dataclasses.dataclass(frozen=True)
class EvalPolicy:
    """A policy to evaluate.

    Attributes:
      name: a short name (shown in reports).
      source: where it came from (path or scripted name).
      kind: the experiment slot it fills (``TASK_KINDS`` values), ``None`` for any.
      env_name: the registry env it was trained on (``None`` if unknown / scripted).
      env_config: that env's saved ``EnvConfig`` (``None`` if unknown).
      mode: ``"act"`` (actions through physics) or ``"replay"`` (kinematic replay).
      make_act: ``env -> act``; ``act(obs [N, O]) -> [N, A]`` is JAX-traceable (its
        arrays, if any, are constants of the compiled program).
      make_apply: instead of ``make_act``, ``env -> (apply, params, program)``: the
        policy's arrays ``params`` are an argument of the compiled program, and two
        policies with the same ``program`` string share one compile (``Evaluator.run``
        takes the other policy).
    """

    name: str
    source: str
    kind: str | None = None
    env_name: str | None = None
    env_config: Any = None
    mode: str = "act"
    make_act: Callable[[Any], ActFn] | None = None
    make_apply: Callable[[Any], BoundApply] | None = None

    def bind(self, env: Any) -> ActFn | None:
        """The ``act`` function for ``env`` (``None`` in replay mode).

        Raises:
          PolicyLoadError: the policy's observation or action size does not match ``env``.
        """
        if self.mode == "replay":
            return None
        if self.make_apply is not None:
            apply, params, _ = self.make_apply(env)
            assert apply is not None
            return lambda obs: apply(params, obs)
        assert self.make_act is not None
        return self.make_act(env)

    def bind_apply(self, env: Any) -> BoundApply:
        """``(apply, params, program)`` for ``env``: ``(None, None, None)`` in replay mode;
        for a policy with only ``make_act``, its ``act`` taking no params, and ``program``
        ``None`` (it shares no compile).

        Raises:
          PolicyLoadError: the policy's observation or action size does not match ``env``.
        """
        if self.mode == "replay":
            return None, None, None
        if self.make_apply is not None:
            return self.make_apply(env)
        act = self.bind(env)
        assert act is not None
        return (lambda _params, obs: act(obs)), None, None


# ----------------------------------------------------------------------------- scripted


def hold_policy() -> EvalPolicy:
    """Zero actions: the PD targets stay at the default pose."""

    def make_act(env: Any) -> ActFn:
        import jax.numpy as jnp

        size = int(env.action_size)
        return lambda obs: jnp.zeros((*obs.shape[:-1], size), jnp.float32)

    return EvalPolicy(name="hold", source="hold", make_act=make_act)


def replay_policy() -> EvalPolicy:
    """The kinematic reference replay mode (see ``mjx_async.eval.rollout``)."""
    return EvalPolicy(name="replay", source="replay", mode="replay")


# ----------------------------------------------------------------------------- npz


#: How an exported npz policy runs in the evaluation (``npz_policy``).
NPZ_FORWARDS: tuple[str, ...] = ("numpy", "jax")


def npz_policy(path: str | os.PathLike[str], forward: str = "numpy") -> EvalPolicy:
    """An exported npz policy: ``forward="numpy"`` runs ``mjx_async.numpy_policy`` on the
    host (the deployment code itself), ``"jax"`` traces its forward with ``jax.numpy``."""
    from mjx_async.numpy_policy import load_policy

    if forward not in NPZ_FORWARDS:
        raise ConfigError(f"npz forward must be one of {NPZ_FORWARDS}, got {forward!r}")

    path = Path(path)
    try:
        pol = load_policy(path)
    except Exception as e:  # PolicyFormatError and friends: name the file
        raise PolicyLoadError(f"--policy {path}: {e}") from e
    meta = dict(getattr(pol, "metadata", {}) or {})
    task = meta.get("task")
    kind = TASK_KINDS.get(str(task)) if task is not None else None
    env_name = meta.get("env")
    if task == "post":  # a post-trained student (train/post.py) fills its env's slot
        kind = post_trained_kind(env_name)

    def check(env: Any) -> None:
        if int(pol.obs_size) != int(env.observation_size):
            raise PolicyLoadError(
                f"policy {path} takes {pol.obs_size} observation features, env "
                f"{type(env).__name__} gives {env.observation_size}"
            )
        if int(pol.action_size) != int(env.action_size):
            raise PolicyLoadError(
                f"policy {path} gives {pol.action_size} actions, the env takes {env.action_size}"
            )

    def make_apply(env: Any) -> BoundApply:
        import jax
        import jax.numpy as jnp

        check(env)

        def apply(params: Any, obs: Any) -> Any:
            with jax.default_matmul_precision("highest"):  # NumPy's float32, not TF32
                return _with_arrays(pol, params).forward(obs, xp=jnp).action.astype(jnp.float32)

        params = _policy_arrays(pol)
        return apply, params, _npz_program(pol, params)

    def make_act(env: Any) -> ActFn:
        import jax
        import jax.numpy as jnp
        import numpy as np

        check(env)
        size = int(pol.action_size)

        def host(obs: Any) -> Any:
            return np.asarray(pol.action(np.asarray(obs, np.float32)), np.float32)

        def act(obs: Any) -> Any:
            out = jax.ShapeDtypeStruct((*obs.shape[:-1], size), jnp.float32)
            return jax.pure_callback(host, out, obs)

        return act

    return EvalPolicy(
        name=path.stem,
        source=str(path),
        kind=kind,
        env_name=str(env_name) if env_name is not None else None,
        make_act=make_act if forward == "numpy" else None,
        make_apply=make_apply if forward == "jax" else None,
    )


#: The NumpyPolicy fields that the traced forward takes as arrays (``_policy_arrays``).
_POLICY_ARRAYS = ("weights", "biases", "obs_mean", "obs_var")
_STUDENT_ARRAYS = (
    "conv_weights",
    "conv_biases",
    "encoder_weights",
    "encoder_biases",
    "estimator_weights",
    "estimator_biases",
)


def _policy_arrays(pol: Any) -> dict[str, Any]:
    """The arrays of a ``NumpyPolicy`` that its forward reads, as a pytree (a
    ``decoupled`` policy's parts' under ``parts``)."""
    arrays: dict[str, Any] = {k: getattr(pol, k) for k in _POLICY_ARRAYS}
    if pol.student is not None:
        arrays["student"] = {k: getattr(pol.student, k) for k in _STUDENT_ARRAYS}
    if getattr(pol, "parts", ()):
        arrays["parts"] = [_policy_arrays(p.policy) for p in pol.parts]
    return arrays


def _with_arrays(pol: Any, arrays: Mapping[str, Any]) -> Any:
    """``pol`` with the arrays of ``_policy_arrays`` replaced (tracers, under jit)."""
    student = pol.student
    if student is not None:
        student = dataclasses.replace(student, **arrays["student"])
    changes: dict[str, Any] = {k: arrays[k] for k in _POLICY_ARRAYS}
    if "parts" in arrays:
        changes["parts"] = tuple(
            dataclasses.replace(p, policy=_with_arrays(p.policy, a))
            for p, a in zip(pol.parts, arrays["parts"], strict=True)
        )
    return dataclasses.replace(pol, **changes, student=student)


def _npz_program(pol: Any, arrays: Mapping[str, Any]) -> str:
    """What the traced forward of ``pol`` compiles to, apart from the array values: its
    static fields and the structure, shapes and dtypes of ``arrays``."""
    import jax
    import numpy as np

    leaves, treedef = jax.tree_util.tree_flatten(dict(arrays))
    student = pol.student
    static = (
        "npz-forward-jax",
        pol.kind,
        pol.activation,
        bool(pol.obs_normalize),
        float(pol.obs_clip),
        float(pol.obs_eps),
        None
        if student is None
        else (repr(student.layout), student.encoder_kind, int(student.conv_stride)),
        str(treedef),
        tuple((tuple(np.shape(x)), str(np.asarray(x).dtype)) for x in leaves),
        tuple(  # a decoupled policy's parts: their programs and (constant) index maps
            (
                p.name,
                _npz_program(p.policy, a),
                np.asarray(p.obs_index).tolist(),
                np.asarray(p.joint_index).tolist(),
            )
            for p, a in zip(getattr(pol, "parts", ()), arrays.get("parts", ()), strict=True)
        ),
    )
    return repr(static)


# ----------------------------------------------------------------------------- runs


def _fill(arrays: Mapping[str, Any], prefix: str, like: Any, where: Path) -> Any:
    """``like``'s tree with every leaf read from ``arrays[prefix + "." + path]``."""
    import jax
    import jax.numpy as jnp

    from mjx_async.train import checkpoint as ckpt

    leaves, treedef = jax.tree_util.tree_flatten_with_path(like)
    values = []
    for sub, leaf in leaves:
        key = f"{prefix}.{ckpt.leaf_key(sub)}"
        if key not in arrays:
            raise PolicyLoadError(f"checkpoint {where}: leaf {key!r} is missing")
        if tuple(arrays[key].shape) != tuple(leaf.shape):
            raise PolicyLoadError(
                f"checkpoint {where}: leaf {key!r} has shape {tuple(arrays[key].shape)}, "
                f"the evaluation env needs {tuple(leaf.shape)} (observation size mismatch?)"
            )
        values.append(jnp.asarray(arrays[key], leaf.dtype))
    return jax.tree_util.tree_unflatten(treedef, values)


def _checkpoint_of(path: Path) -> tuple[Path, Path]:
    """``(run_dir, checkpoint file)`` of a run folder or a checkpoint file."""
    from mjx_async.train import checkpoint as ckpt

    if path.is_file():
        run = path.parent.parent if path.parent.name == ckpt.CHECKPOINT_DIR else path.parent
        return run, path
    latest = ckpt.latest_checkpoint(path)
    if latest is None:
        raise PolicyLoadError(f"--policy {path}: no checkpoint in {ckpt.checkpoint_dir(path)}")
    return path, latest


def run_policy(path: str | os.PathLike[str]) -> EvalPolicy:
    """The latest checkpoint of a training run folder (or a given checkpoint file)."""
    from mjx_async.train import checkpoint as ckpt
    from mjx_async.train.presets import config_from_json

    run, file = _checkpoint_of(Path(path))
    try:
        arrays, info = ckpt.read_checkpoint(file)
    except ckpt.CheckpointError as e:
        raise PolicyLoadError(f"--policy {path}: {e}") from e
    record: dict[str, Any] = {}
    if (run / TRAIN_RECORD).is_file():
        try:
            record = json.loads((run / TRAIN_RECORD).read_text())
        except (OSError, ValueError) as e:
            raise PolicyLoadError(
                f"--policy {path}: {run / TRAIN_RECORD} is unreadable ({e})"
            ) from e
    env_cfg = None
    if "env" in info.config:
        try:
            env_cfg = config_from_json(info.config["env"], f"{file}: env")
        except ConfigError:
            env_cfg = None  # an env config this code cannot rebuild: use the registry's
    is_distill = "distill" in info.config
    if not is_distill and "ppo" not in info.config:
        raise PolicyLoadError(
            f"--policy {path}: {file.name} has neither a 'ppo' nor a 'distill' config "
            f"(parts {sorted(info.config)})"
        )
    task = record.get("task")
    if task in TASK_KINDS:
        kind = TASK_KINDS[task]
    elif task == "post":
        kind = post_trained_kind(record.get("env_name"))
    elif is_distill:
        d = info.config["distill"]
        scratch = float(d.get("lambda_act", 1.0) or 0.0) == 0.0 if isinstance(d, dict) else False
        kind = "async3pt_scratch" if scratch else "async3pt"
    else:
        kind = "teacher"
    env_name = record.get("env_name") or ("async3pt" if is_distill else "teacher")

    if is_distill:
        cfg = config_from_json(info.config["distill"], f"{file}: distill")

    if is_distill and _is_decoupled(cfg):

        def make_act(env: Any) -> ActFn:
            import jax

            from mjx_async.train import decoupled
            from mjx_async.train.inference import make_inference_fn
            from mjx_async.train.normalizer import normalizer_init

            try:
                networks = decoupled.network_config(cfg, env)
            except ConfigError as e:
                raise PolicyLoadError(f"--policy {path}: {e}") from e
            like = decoupled.init_params(jax.random.PRNGKey(0), networks)
            params = _fill(arrays, "params", like, file)
            norm = _fill(arrays, "normalizer", normalizer_init(env.observation_size), file)
            p = cfg.ppo
            return make_inference_fn(
                networks, params, norm, normalize_obs=p.normalize_obs, obs_clip=p.obs_clip
            )

    elif is_distill:

        def make_act(env: Any) -> ActFn:
            import jax

            from mjx_async.train import distill
            from mjx_async.train import networks as nets
            from mjx_async.train.inference import make_inference_fn
            from mjx_async.train.normalizer import normalizer_init

            try:
                net = distill.network_config(cfg, env)
            except ConfigError as e:
                raise PolicyLoadError(f"--policy {path}: {e}") from e
            params = _fill(
                arrays,
                "params.student",
                nets.student_init(jax.random.PRNGKey(0), net.student),
                file,
            )
            norm = _fill(arrays, "normalizer", normalizer_init(env.observation_size), file)
            p = cfg.ppo
            return make_inference_fn(
                net, params, norm, normalize_obs=p.normalize_obs, obs_clip=p.obs_clip
            )

    else:
        cfg = config_from_json(info.config["ppo"], f"{file}: ppo")

        def make_act(env: Any) -> ActFn:
            import jax

            from mjx_async.train import networks as nets
            from mjx_async.train import ppo
            from mjx_async.train.inference import make_inference_fn
            from mjx_async.train.normalizer import normalizer_init

            net = ppo.network_config(cfg, int(env.observation_size), int(env.action_size))
            params = _fill(
                arrays, "params.policy", nets.policy_init(jax.random.PRNGKey(0), net.policy), file
            )
            norm = _fill(arrays, "normalizer", normalizer_init(env.observation_size), file)
            return make_inference_fn(
                net.policy, params, norm, normalize_obs=cfg.normalize_obs, obs_clip=cfg.obs_clip
            )

    return EvalPolicy(
        name=run.name,
        source=str(file),
        kind=kind,
        env_name=str(env_name),
        env_config=env_cfg,
        make_act=make_act,
    )


def _is_decoupled(cfg: Any) -> bool:
    """A Decoupled (two-module) student's config (``train.decoupled.DecoupledConfig``)."""
    from mjx_async.train.decoupled import DecoupledConfig

    return isinstance(cfg, DecoupledConfig)


# ----------------------------------------------------------------------------- specs


def load_policy_spec(spec: str, npz_forward: str = "numpy") -> EvalPolicy:
    """``hold`` / ``replay`` / an ``.npz`` export (run as ``npz_forward`` says,
    ``npz_policy``) / a run folder or checkpoint file."""
    if spec in SCRIPTED:
        return hold_policy() if spec == "hold" else replay_policy()
    path = Path(spec)
    if not path.exists():
        raise PolicyLoadError(
            f"--policy {spec}: no such file or folder (and not one of {SCRIPTED})"
        )
    if path.is_file() and path.suffix == ".npz":
        from mjx_async.train.checkpoint import CHECKPOINT_DIR

        # A checkpoint file lives in checkpoints/; anything else is an exported policy.
        if path.parent.name != CHECKPOINT_DIR:
            return npz_policy(path, forward=npz_forward)
    return run_policy(path)


def parse_policy_args(specs: Sequence[str]) -> tuple[dict[str, str], str | None]:
    """``--policy`` values -> ``({slot: spec}, default spec)``.

    ``NAME=PATH`` names the slot (``teacher=runs/t``); a bare ``PATH`` is the default
    policy (at most one). A ``NAME`` is a plain identifier (letters, digits, ``_``, ``-``).

    Raises:
      ConfigError: two bare policies, a slot given twice, or an empty name / path.
    """
    named: dict[str, str] = {}
    default: str | None = None
    for spec in specs:
        name, sep, rest = spec.partition("=")
        if sep and name and name.replace("_", "").replace("-", "").isalnum():
            if not rest:
                raise ConfigError(f"--policy {spec!r}: empty path after '='")
            if name in named:
                raise ConfigError(f"--policy: slot {name!r} is given twice")
            named[name] = rest
        else:
            if not spec:
                raise ConfigError("--policy: empty value")
            if default is not None:
                raise ConfigError(
                    f"--policy: two policies without a slot name ({default!r}, {spec!r}); "
                    "name them as NAME=PATH"
                )
            default = spec
    return named, default
