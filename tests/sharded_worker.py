"""Checks of data-parallel training that need several (fake CPU) devices.

Run by ``tests/test_train_sharded.py`` in a fresh process whose ``XLA_FLAGS`` holds
``--xla_force_host_platform_device_count=4`` (the device count is fixed when JAX starts,
so it cannot be changed inside a pytest worker that has imported JAX already)::

    python tests/sharded_worker.py CHECK OUT_JSON [RUN_DIR]

Each check writes a JSON object of plain numbers / strings to ``OUT_JSON``; the test
asserts on it.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import sys
from pathlib import Path
from typing import Any

import jax
import numpy as np

from mjx_async.errors import ConfigError
from mjx_async.train import distill, ppo, runner, sharding, toy

NUM_DEVICES = 4


def _max_abs_diff(a: Any, b: Any) -> float:
    la = jax.tree_util.tree_leaves(sharding.to_host(a))
    lb = jax.tree_util.tree_leaves(sharding.to_host(b))
    assert len(la) == len(lb)
    return max(
        float(np.max(np.abs(np.asarray(x, np.float64) - np.asarray(y))))
        for x, y in zip(la, lb, strict=True)
    )


def _max_abs(a: Any) -> float:
    return max(
        float(np.max(np.abs(np.asarray(x)))) for x in jax.tree_util.tree_leaves(sharding.to_host(a))
    )


def _spec(x: jax.Array) -> str:
    return str(getattr(x.sharding, "spec", None))


def _compare(state1: Any, metrics1: Any, state4: Any, metrics4: Any) -> dict[str, Any]:
    env_leaf = jax.tree_util.tree_leaves(state4.env_state)[0]
    param_leaf = jax.tree_util.tree_leaves(state4.params)[0]
    return {
        "devices": len(env_leaf.sharding.device_set),
        "env_spec": _spec(env_leaf),
        "param_spec": _spec(param_leaf),
        "param_scale": _max_abs(state1.params),
        "param_diff": _max_abs_diff(state1.params, state4.params),
        "opt_diff": _max_abs_diff(state1.opt_state, state4.opt_state),
        "normalizer_diff": _max_abs_diff(state1.normalizer, state4.normalizer),
        "env_diff": _max_abs_diff(state1.env_state, state4.env_state),
        "metrics_diff": _max_abs_diff(metrics1, metrics4),
        "key_equal": bool(
            np.array_equal(sharding.to_host(state1.key), sharding.to_host(state4.key))
        ),
    }


def check_ppo(out: dict[str, Any], _: Path) -> None:
    """One PPO iteration on 4 devices vs on one (same total batch)."""
    env = toy.PointMass()
    cfg = toy.point_mass_ppo_config(num_envs=32, num_steps=8, num_epochs=2, num_minibatches=4)
    state1 = jax.jit(functools.partial(ppo.init, cfg, env))(jax.random.PRNGKey(3))
    mesh = sharding.data_mesh(NUM_DEVICES)
    state4 = sharding.put_state(sharding.to_host(state1), mesh)
    state1, metrics1 = ppo.make_iteration(cfg, env)(state1)
    state4, metrics4 = ppo.make_iteration(cfg, env, mesh)(state4)
    out.update(_compare(state1, metrics1, state4, metrics4))


def check_ppo_sampled(out: dict[str, Any], _: Path) -> None:
    """One PPO iteration of an env with a reset sampler (replicated; fed by a global
    scatter-add over all envs) on 4 devices vs on one."""
    from sampled_toy import SampledPointMass

    env = SampledPointMass()
    cfg = toy.point_mass_ppo_config(num_envs=32, num_steps=16, num_epochs=2, num_minibatches=4)
    state1 = jax.jit(functools.partial(ppo.init, cfg, env))(jax.random.PRNGKey(3))
    mesh = sharding.data_mesh(NUM_DEVICES)
    state4 = sharding.put_state(sharding.to_host(state1), mesh)
    state1, metrics1 = ppo.make_iteration(cfg, env)(state1)
    state4, metrics4 = ppo.make_iteration(cfg, env, mesh)(state4)
    out.update(_compare(state1, metrics1, state4, metrics4))
    out["sampler_spec"] = _spec(state4.reset_sampler.failures)
    out["sampler_failures"] = float(np.sum(sharding.to_host(state1.reset_sampler.failures)))
    out["sampler_diff"] = _max_abs_diff(state1.reset_sampler, state4.reset_sampler)


def check_distill(out: dict[str, Any], _: Path) -> None:
    """One distillation iteration (toy student env, random teacher) on 4 devices vs one."""
    env = toy.HistoryPointMass(history_len=3)
    base = toy.point_mass_ppo_config(num_envs=16, num_steps=8, num_epochs=2, num_minibatches=2)
    cfg = distill.distill_config(
        ppo=base,
        student=distill.StudentArch(
            encoder_hidden=(16,), latent_size=8, estimator_hidden=(8,), policy_hidden=(16,)
        ),
    )
    teacher = distill.random_teacher(jax.random.PRNGKey(5), 6, 2, hidden=(8,))
    init_fn = functools.partial(distill.init, cfg, env, teacher)
    state1 = jax.jit(init_fn)(jax.random.PRNGKey(4))
    mesh = sharding.data_mesh(NUM_DEVICES)
    state4 = sharding.put_state(sharding.to_host(state1), mesh)
    state1, metrics1 = distill.make_distill_iteration(cfg, env, teacher)(state1)
    state4, metrics4 = distill.make_distill_iteration(cfg, env, teacher, mesh)(state4)
    out.update(_compare(state1, metrics1, state4, metrics4))
    out["action_loss"] = float(metrics1.update.parts.action_loss)


def check_post(out: dict[str, Any], _: Path) -> None:
    """Two post-training iterations (the G1-sized synthetic env of test_train_post): the
    critic warm-up, whose per-leaf Adam step scale holds the actor, then an actor step;
    on 4 devices vs one."""
    from test_train_post import _frozen, _synth_env, _synth_post_cfg

    from mjx_async.robot import load_g1
    from mjx_async.train import post

    env = _synth_env(load_g1())
    base = _synth_post_cfg()
    cfg = _synth_post_cfg(
        ppo=dataclasses.replace(base.ppo, num_envs=8, num_steps=4, num_minibatches=2),
        critic_warmup_iterations=1,
    )
    frozen = _frozen(cfg, env)
    state1 = jax.jit(functools.partial(post.init, cfg, env, frozen))(jax.random.PRNGKey(4))
    start = sharding.to_host(state1.params.student)
    mesh = sharding.data_mesh(NUM_DEVICES)
    state4 = sharding.put_state(sharding.to_host(state1), mesh)
    one, four = (
        post.make_post_iteration(cfg, env, frozen),
        post.make_post_iteration(cfg, env, frozen, mesh),
    )
    state1, _ = one(state1)
    state4, _ = four(state4)
    out["warm_actor_diff"] = max(
        _max_abs_diff(start, state1.params.student), _max_abs_diff(start, state4.params.student)
    )
    state1, metrics1 = one(state1)
    state4, metrics4 = four(state4)
    out.update(_compare(state1, metrics1, state4, metrics4))
    out["actor_moved"] = _max_abs_diff(start, state1.params.student)


def _run(run_dir: Path, devices: Any, total: int, resume: bool = False) -> runner.RunResult:
    cfg = toy.point_mass_ppo_config(
        num_envs=16, num_steps=8, num_epochs=2, num_minibatches=4, num_iterations=4
    )
    return runner.run_training(
        cfg,
        toy.PointMass(),
        run_dir,
        resume=resume,
        num_iterations=total,
        seed=1,
        progress=False,
        checkpoint_every=2,
        tensorboard=False,
        plots=False,
        devices=devices,
        checkpoint_env_state=True,
    )


def check_resume(out: dict[str, Any], tmp: Path) -> None:
    """4 iterations straight on one device vs 2 on 4 devices + 2 resumed on one, and vice
    versa; and 4 straight on 4 devices."""
    straight = _run(tmp / "straight1", 1, 4).state
    straight4 = _run(tmp / "straight4", NUM_DEVICES, 4)
    a = _run(tmp / "four_then_one", NUM_DEVICES, 2)
    out["first_part_devices"] = len(
        jax.tree_util.tree_leaves(a.state.env_state)[0].sharding.device_set
    )
    four_then_one = _run(tmp / "four_then_one", 1, 4, resume=True).state
    _run(tmp / "one_then_four", 1, 2)
    one_then_four = _run(tmp / "one_then_four", NUM_DEVICES, 4, resume=True)
    out["resumed_devices"] = len(
        jax.tree_util.tree_leaves(one_then_four.state.env_state)[0].sharding.device_set
    )
    out["param_scale"] = _max_abs(straight.params)
    out["straight4_diff"] = _max_abs_diff(straight.params, straight4.state.params)
    out["four_then_one_diff"] = _max_abs_diff(straight.params, four_then_one.params)
    out["one_then_four_diff"] = _max_abs_diff(straight.params, one_then_four.state.params)
    out["iterations"] = [
        int(sharding.to_host(s.iteration)) for s in (four_then_one, one_then_four.state)
    ]
    config = json.loads((tmp / "one_then_four" / runner.CONFIG_NAME).read_text())
    out["recorded_devices"] = config["run"]["devices"]
    out["history_rows"] = len(one_then_four.history)


def check_divisibility(out: dict[str, Any], tmp: Path) -> None:
    """num_envs that does not split over the devices: a ConfigError naming both."""
    cfg = toy.point_mass_ppo_config(num_envs=6, num_steps=4, num_minibatches=2)
    try:
        runner.run_training(cfg, toy.PointMass(), tmp / "bad", progress=False, devices=4)
    except ConfigError as e:
        out["ppo_error"] = str(e)
    try:
        ppo.make_iteration(cfg, toy.PointMass(), sharding.data_mesh(4))
    except ConfigError as e:
        out["make_iteration_error"] = str(e)
    try:
        sharding.resolve_devices(NUM_DEVICES + 1)
    except ConfigError as e:
        out["too_many_error"] = str(e)
    out["all_devices"] = len(sharding.resolve_devices("all"))


CHECKS = {
    "ppo": check_ppo,
    "ppo_sampled": check_ppo_sampled,
    "distill": check_distill,
    "post": check_post,
    "resume": check_resume,
    "divisibility": check_divisibility,
}


def main(argv: list[str]) -> int:
    name, out_path = argv[0], Path(argv[1])
    tmp = Path(argv[2]) if len(argv) > 2 else out_path.parent
    out: dict[str, Any] = {"device_count": jax.device_count()}
    CHECKS[name](out, tmp)
    out_path.write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
