"""Named training presets per task, and ``--set field=value`` overrides.

A task names what is trained and on which env (``TASKS``):

* ``teacher``: PPO (``ppo.PPOConfig``) on the privileged ``teacher`` env;
* ``student``: distillation (``distill.DistillConfig``) on ``async3pt`` from a teacher run;
* ``student-scratch``: the same student by PPO alone (``distill.student_scratch_config``)
  on ``async3pt``, no teacher (Table I's "ASYNC-3PT from scratch");
* ``student-no-time-index``, ``student-sync``, ``student-ca``: distillation as ``student``
  on ``async3pt_no_time_index`` (Table II), ``sync_wsc`` (the synchronous tracker of
  Table I's Sync W.SC / W.ASC rows) and ``async_ca`` (ASYNC-CA pre-training);
* ``student-ca-no-estimator``: ``student-ca`` without the estimator head and its loss
  (``StudentArch.estimator = False``; Table I's "ASYNC-CA w.o. estimator");
* ``student-decoupled``: Table I's "Decoupled" baseline on the ``decoupled`` env: two
  modules (legs, waist + arms), each a student of ``student-ca``'s architecture with its own
  observation, critic and reward, distilled as ``student-ca`` with the same preset
  (``decoupled.DecoupledConfig``).

A preset (``PRESETS``) sizes the run: ``quick`` (a CPU smoke run of about a minute) or
``paper`` (one H100). ``preset(task, name)`` returns a fresh algorithm config;
``env_config(task)`` a fresh env config. Overrides are ``path=value`` strings whose dotted
path walks the frozen dataclasses (``num_envs=8`` for the teacher, ``ppo.num_envs=8`` or
``student.encoder=conv`` for a student, ``env.planner.update_rate_hz=2`` for the env);
each is applied with ``dataclasses.replace`` so the dataclasses' own ``__post_init__``
validates it. The physics group also takes a preset name (``env.physics=faithful``).
Unknown fields and bad values raise ``ConfigError`` naming the field.

``config_from_json`` rebuilds a config from its ``checkpoint.config_to_json`` view (the
``config.json`` of a run), for export and for loading a teacher run.
"""

from __future__ import annotations

import ast
import dataclasses
import importlib
from collections.abc import Sequence
from typing import Any, NamedTuple

from mjx_async.errors import ConfigError
from mjx_async.train import distill, ppo


class Task(NamedTuple):
    """What a task trains: its env name (``envs.registry``) and whether it needs a teacher."""

    env_name: str
    needs_teacher: bool
    algorithm: str  # "ppo" | "distill"


TASKS: dict[str, Task] = {
    "teacher": Task("teacher", False, "ppo"),
    "student": Task("async3pt", True, "distill"),
    "student-scratch": Task("async3pt", False, "distill"),
    "student-no-time-index": Task("async3pt_no_time_index", True, "distill"),
    "student-sync": Task("sync_wsc", True, "distill"),
    "student-ca": Task("async_ca", True, "distill"),
    "student-ca-no-estimator": Task("async_ca", True, "distill"),
    "student-decoupled": Task("decoupled", True, "distill"),
}
PRESETS: tuple[str, ...] = ("quick", "paper")
#: The prefix of overrides that go to the env config rather than the algorithm config.
ENV_PREFIX = "env."

TrainConfig = ppo.PPOConfig | distill.DistillConfig


def _check_task(task: str) -> Task:
    if task not in TASKS:
        raise ConfigError(f"unknown task {task!r}; choose from {tuple(TASKS)}")
    return TASKS[task]


# ----------------------------------------------------------------------------- PPO parts


def _quick_ppo() -> ppo.PPOConfig:
    """8 envs x 16 steps, 10 iterations (1,280 env steps), 2 epochs of 2 minibatches,
    64-64 networks, constant learning rate 3e-4."""
    return ppo.PPOConfig(
        num_envs=8,
        num_steps=16,
        num_iterations=10,
        num_epochs=2,
        num_minibatches=2,
        learning_rate=3e-4,
        policy_hidden=(64, 64),
        value_hidden=(64, 64),
    )


def _paper_ppo() -> ppo.PPOConfig:
    """8,192 envs x 24 steps (196,608 samples per iteration), 1,000 iterations (~197 M env
    steps), 5 epochs of 4 minibatches (49,152 samples each), 512-256-128 networks,
    adaptive-KL learning rate from 1e-3 (target KL 0.01), entropy 0.005, gamma 0.99,
    lambda 0.95."""
    return ppo.PPOConfig(
        num_envs=8192,
        num_steps=24,
        num_iterations=1000,
        num_epochs=5,
        num_minibatches=4,
        gamma=0.99,
        gae_lambda=0.95,
        ent_coef=0.005,
        learning_rate=1e-3,
        lr_schedule="adaptive_kl",
        target_kl=0.01,
        policy_hidden=(512, 256, 128),
        value_hidden=(512, 256, 128),
    )


def _paper_distill_ppo() -> ppo.PPOConfig:
    """``_paper_ppo`` with a constant learning rate of 5e-4 and no entropy bonus, for a
    student that imitates.

    The adaptive-KL schedule reads the imitation term's move of the mean as a too-large
    policy step: in the first G1 student run it cut the rate to 1-9e-5
    within two iterations, and the action error to the teacher stalled at 4.9 from
    iteration 250 to 537. With the mean moved that far, PPO's surrogate is clipped on ~90 %
    of the samples, so nothing opposes the entropy bonus and the std climbs; the student
    starts at the teacher's std instead (``log_std_from_teacher``). docs/log/benchmarks_2026-12.md
    ("Student learning rate and exploration noise") has the CPU comparison that chose
    these."""
    return dataclasses.replace(
        _paper_ppo(), lr_schedule="constant", learning_rate=5e-4, ent_coef=0.0
    )


def _quick_student() -> distill.StudentArch:
    """History MLP encoder 64 -> latent 16, estimator 32, policy 64-64."""
    return distill.StudentArch(
        encoder_hidden=(64,), latent_size=16, estimator_hidden=(32,), policy_hidden=(64, 64)
    )


def _paper_student() -> distill.StudentArch:
    """History MLP encoder 512-256 -> latent 64, estimator 128-64, policy 512-256-128."""
    return distill.StudentArch(
        encoder_hidden=(512, 256),
        latent_size=64,
        estimator_hidden=(128, 64),
        policy_hidden=(512, 256, 128),
    )


def preset(task: str, name: str) -> TrainConfig:
    """A fresh algorithm config of ``task`` sized by preset ``name``.

    ``teacher`` (a ``PPOConfig``):

    * ``quick``: 8 envs x 16 steps, 10 iterations (1,280 env steps), 2 epochs x 2
      minibatches, policy / value 64-64, lr 3e-4 constant. About a minute on a CPU, most
      of it the MJX compile.
    * ``paper``: 8,192 envs x 24 steps, 1,000 iterations (~197 M env steps), 5 epochs x 4
      minibatches, policy / value 512-256-128, adaptive-KL lr from 1e-3 (target 0.01),
      entropy 0.005, gamma 0.99, GAE lambda 0.95. Sized for one H100.

    ``student`` and ``student-scratch`` (a ``DistillConfig``): ``ppo`` as above (its
    ``value_hidden`` sizes the critic; ``policy_hidden`` is unused), except that the
    ``paper`` students that imitate (every student task but ``student-scratch``) use a
    constant learning rate of 5e-4 and no entropy bonus; every imitating student starts at
    the teacher's action log-std (``log_std_from_teacher``); and the student network

    * ``quick``: history MLP encoder 64 -> latent 16, estimator 32, policy 64-64;
    * ``paper``: history MLP encoder 512-256 -> latent 64, estimator 128-64, policy
      512-256-128.

    ``student`` keeps ``distill_config``'s imitation weights (``lambda_act = lambda_se = 1``);
    ``student-scratch`` is ``student_scratch_config`` (``lambda_act = lambda_se = 0``);
    ``student-decoupled`` is a ``decoupled.DecoupledConfig`` of the same sizes (each of its
    two modules has that student network and a critic of ``ppo.value_hidden``).

    Raises:
      ConfigError: unknown task or preset name.
    """
    spec = _check_task(task)
    if name not in PRESETS:
        raise ConfigError(f"unknown preset {name!r} for task {task!r}; choose from {PRESETS}")
    ppo_cfg = _quick_ppo() if name == "quick" else _paper_ppo()
    if spec.algorithm == "ppo":
        return ppo_cfg
    imitates = task != "student-scratch"
    if name == "paper" and imitates:
        ppo_cfg = _paper_distill_ppo()
    student = _quick_student() if name == "quick" else _paper_student()
    if task == "student-ca-no-estimator":
        student = dataclasses.replace(student, estimator=False)
    if task == "student-decoupled":
        from mjx_async.train import decoupled

        # each module gets the student network; the lower one the estimator head
        return decoupled.decoupled_config(ppo=ppo_cfg, student=student, log_std_from_teacher=True)
    factory = (
        distill.student_scratch_config if task == "student-scratch" else distill.distill_config
    )
    # an imitating student explores with the teacher's noise (off by default: older runs')
    return factory(ppo=ppo_cfg, student=student, log_std_from_teacher=imitates)


def env_config(task: str) -> Any:
    """A fresh ``EnvConfig`` of ``task``'s env (the registry default; same for every
    preset)."""
    from mjx_async.envs.registry import get_config

    return get_config(_check_task(task).env_name)


# ----------------------------------------------------------------------------- overrides


def _parse_value(raw: str, current: Any, where: str) -> Any:
    """``raw`` as the type of ``current`` (the field's present value)."""
    text = raw.strip()
    if text.lower() in ("none", "null"):
        return None
    if isinstance(current, bool):
        if text.lower() in ("true", "1", "yes", "on"):
            return True
        if text.lower() in ("false", "0", "no", "off"):
            return False
        raise ConfigError(f"{where}: expected true or false, got {raw!r}")
    try:
        value = ast.literal_eval(text)
    except (ValueError, SyntaxError):
        value = text  # a bare word: a string (e.g. lr_schedule=linear)
    if isinstance(current, tuple):
        if isinstance(value, int | float) and not isinstance(value, bool):
            value = (value,)
        elif isinstance(value, list):
            value = tuple(value)
        elif isinstance(value, str) and all(isinstance(c, str) for c in current):
            # names: a,b,c (a tuple of strings, e.g. env.termination.terms)
            value = tuple(w.strip() for w in value.split(",") if w.strip())
        if not isinstance(value, tuple):
            raise ConfigError(f"{where}: expected a tuple like 256,128, got {raw!r}")
    elif isinstance(current, float) and isinstance(value, int) and not isinstance(value, bool):
        value = float(value)
    elif isinstance(current, int) and not isinstance(current, bool):
        if not isinstance(value, int) or isinstance(value, bool):
            raise ConfigError(f"{where}: expected an integer, got {raw!r}")
    elif isinstance(current, str) and not isinstance(value, str):
        value = text
    return value


def _is_physics(obj: Any) -> bool:
    from mjx_async.envs.physics import PhysicsConfig

    return isinstance(obj, PhysicsConfig)


def _is_reward(obj: Any) -> bool:
    from mjx_async.envs.config import RewardConfig

    return isinstance(obj, RewardConfig)


def _replace_reward_term(reward: Any, path: Sequence[str], raw: str, full: str) -> Any:
    """``reward`` with term ``path[0]``'s ``weight`` or one of its params set from ``raw``:
    ``env.reward.keypoint_ori.weight=0.5``, ``env.reward.body_ori.sigma=0.3``.

    Setting the weight of a registered term the reward lacks adds it with its default
    params (not to a ``GroupedRewardConfig``: a new term would have no group).
    """
    from mjx_async.envs.config import GroupedRewardConfig, RewardTerm, reward_term
    from mjx_async.envs.rewards import REWARD_SPECS

    name = path[0]
    terms = {t.name: t for t in reward.terms}
    if name not in REWARD_SPECS:
        raise ConfigError(
            f"--set {full}: {name!r} is neither a field of {type(reward).__name__} nor a reward "
            f"term; its terms: {', '.join(terms)}; registered: {', '.join(sorted(REWARD_SPECS))}"
        )
    if len(path) != 2:
        raise ConfigError(
            f"--set {full}: name a field of the term, e.g. env.reward.{name}.weight=... or "
            f"env.reward.{name}.<param>=..."
        )
    field = path[1]
    if name not in terms:
        if field != "weight":
            raise ConfigError(
                f"--set {full}: the reward has no term {name!r}; add it by setting its "
                f"weight first (env.reward.{name}.weight=...)"
            )
        if isinstance(reward, GroupedRewardConfig):
            raise ConfigError(
                f"--set {full}: the reward is grouped ({type(reward).__name__}); a new term "
                f"{name!r} would belong to no group"
            )
        term = reward_term(name, 0.0)
    else:
        term = terms[name]
    weight, params = float(term.weight), dict(term.params)
    if field == "weight":
        weight = _parse_value(raw, weight, f"--set {full}")
    elif field in params:
        params[field] = _parse_value(raw, params[field], f"--set {full}")
    else:
        raise ConfigError(
            f"--set {full}: reward term {name!r} has no field {field!r}; it has: weight"
            f"{''.join(', ' + k for k in params)}"
        )
    try:
        new_term = RewardTerm(term.name, weight, tuple(params.items()))
    except ConfigError as e:
        raise ConfigError(f"--set {full}: {e}") from e
    if name in terms:
        new_terms = tuple(new_term if t.name == name else t for t in reward.terms)
    else:
        new_terms = (*reward.terms, new_term)
    return dataclasses.replace(reward, terms=new_terms)


def _replace_path(obj: Any, path: Sequence[str], raw: str, full: str) -> Any:
    """``obj`` with the field at ``path`` set from ``raw`` (validated by each dataclass).

    Inside a ``RewardConfig`` a reward term is addressed by its name (see
    ``_replace_reward_term``).
    """
    if _is_reward(obj) and path[0] not in {f.name for f in dataclasses.fields(obj)}:
        return _replace_reward_term(obj, path, raw, full)
    if not dataclasses.is_dataclass(obj) or isinstance(obj, type):
        raise ConfigError(f"--set {full}: {'.'.join(path)} is not inside a config dataclass")
    names = [f.name for f in dataclasses.fields(obj)]
    head = path[0]
    if head not in names:
        raise ConfigError(
            f"--set {full}: unknown field {head!r} of {type(obj).__name__}; fields: "
            f"{', '.join(names)}"
        )
    current = getattr(obj, head)
    if len(path) > 1:
        value = _replace_path(current, path[1:], raw, full)
    elif dataclasses.is_dataclass(current) and _is_physics(current):
        from mjx_async.envs.physics import physics_preset

        try:
            value = physics_preset(raw.strip())  # a named preset: --set env.physics=faithful
        except ConfigError as e:
            raise ConfigError(f"--set {full}: {e}") from e
    elif dataclasses.is_dataclass(current):
        raise ConfigError(
            f"--set {full}: {head!r} is a group ({type(current).__name__}); set one of its "
            f"fields, e.g. {head}.{dataclasses.fields(current)[0].name}=..."
        )
    else:
        value = _parse_value(raw, current, f"--set {full}")
    try:
        return dataclasses.replace(obj, **{head: value})
    except ConfigError as e:
        raise ConfigError(f"--set {full}: {e}") from e
    except TypeError as e:
        raise ConfigError(f"--set {full}: {e}") from e


def parse_assignment(text: str) -> tuple[list[str], str]:
    """``"a.b=v"`` -> ``(["a", "b"], "v")``."""
    name, sep, raw = text.partition("=")
    parts = name.strip().split(".")
    if not sep or not all(parts):
        raise ConfigError(f"--set {text!r}: expected field=value (e.g. num_envs=8)")
    return parts, raw


def apply_overrides(cfg: TrainConfig, env_cfg: Any, assignments: Sequence[str]) -> tuple[Any, Any]:
    """Apply ``path=value`` overrides in order; paths starting ``env.`` go to ``env_cfg``.

    Returns:
      ``(cfg, env_cfg)``: new frozen objects (the inputs are not changed).

    Raises:
      ConfigError: a malformed assignment, an unknown field (named), or a value the
        dataclass rejects.
    """
    for text in assignments:
        path, raw = parse_assignment(text)
        if path[0] == ENV_PREFIX[:-1] and len(path) > 1:
            env_cfg = _replace_path(env_cfg, path[1:], raw, text)
        else:
            cfg = _replace_path(cfg, path, raw, text)
    return cfg, env_cfg


# ----------------------------------------------------------------------------- from JSON


def _from_json(data: Any, where: str) -> Any:
    if isinstance(data, dict) and "__class__" in data:
        module_name, _, qualname = str(data["__class__"]).rpartition(".")
        if not module_name.startswith("mjx_async."):
            raise ConfigError(f"{where}: refusing to build class {data['__class__']!r}")
        try:
            cls = getattr(importlib.import_module(module_name), qualname)
        except (ImportError, AttributeError) as e:
            raise ConfigError(f"{where}: unknown config class {data['__class__']!r}") from e
        if not (dataclasses.is_dataclass(cls) and isinstance(cls, type)):
            raise ConfigError(f"{where}: {data['__class__']!r} is not a config dataclass")
        names = {f.name for f in dataclasses.fields(cls)}
        kwargs = {k: _from_json(v, f"{where}.{k}") for k, v in data.items() if k != "__class__"}
        unknown = sorted(set(kwargs) - names)
        if unknown:
            raise ConfigError(f"{where}: {cls.__name__} has no field(s) {unknown}")
        try:
            return cls(**kwargs)
        except TypeError as e:  # a field without a default is missing
            raise ConfigError(f"{where}: cannot build {cls.__name__}: {e}") from e
    if isinstance(data, dict):
        return {k: _from_json(v, f"{where}.{k}") for k, v in data.items()}
    if isinstance(data, list):
        return tuple(_from_json(v, f"{where}[{i}]") for i, v in enumerate(data))
    return data


def _added_fields(data: Any, obj: Any, where: str) -> set[str]:
    """Paths of the fields that ``data`` lacks (``_from_json`` gave them their defaults):
    fields added to a config class after the run was saved, whose default keeps the old
    behaviour."""
    out: set[str] = set()
    if isinstance(data, dict) and "__class__" in data and dataclasses.is_dataclass(obj):
        for field in dataclasses.fields(obj):
            path = f"{where}.{field.name}"
            if field.name not in data:
                out.add(path)
            else:
                out |= _added_fields(data[field.name], getattr(obj, field.name), path)
    elif isinstance(data, dict) and isinstance(obj, dict):  # e.g. a run's {distill, env}
        for k in data.keys() & obj.keys():
            out |= _added_fields(data[k], obj[k], f"{where}.{k}")
    return out


def config_from_json(data: Any, where: str = "config") -> Any:
    """Rebuild a config dataclass from its ``checkpoint.config_to_json`` view.

    Classes are looked up from the ``__class__`` entries (only inside ``mjx_async``);
    lists become tuples. The result is checked to give back the same JSON view, except for
    fields the view lacks that take their default (fields added after the run was saved,
    e.g. ``DistillConfig.log_std_from_teacher``: their default is the old behaviour).

    Raises:
      ConfigError: an unknown class or field, or a view that does not round-trip.
    """
    from mjx_async.train.checkpoint import config_diff, config_to_json

    obj = _from_json(data, where)
    added = _added_fields(data, obj, where)
    diff = [d for d in config_diff(data, config_to_json(obj), where) if d not in added]
    if diff:
        raise ConfigError(f"{where}: could not rebuild the config exactly ({', '.join(diff)})")
    return obj
