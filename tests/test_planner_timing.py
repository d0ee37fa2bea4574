"""The planner's timing has one definition (``mjx_async.planner_timing``): every config,
function and flag that takes the update rate, the waypoint rate / spacing or the horizon
defaults to its constants, and the old flag names parse to the same values."""

from __future__ import annotations

import dataclasses
import inspect
import subprocess
import sys

import pytest

from mjx_async import planner, planner_timing
from mjx_async.cli import build_parser
from mjx_async.planner_timing import (
    HORIZON,
    TAU_S,
    UPDATE_RATE_HZ,
    WAYPOINT_RATE_HZ,
    tau_s_from_waypoint_rate,
    waypoint_rate_from_tau_s,
)

MPC = ["mpc", "complete", "--motions", "clips", "--out", "guidance"]


def _default(fn, name: str):
    return inspect.signature(fn).parameters[name].default


def _field_default(cls, name: str):
    return {f.name: f.default for f in dataclasses.fields(cls)}[name]


def test_one_definition_re_exported_by_the_planner() -> None:
    assert (HORIZON, WAYPOINT_RATE_HZ, UPDATE_RATE_HZ) == (20, 20.0, 1.0)  # the paper's
    assert TAU_S == 0.05 == tau_s_from_waypoint_rate(WAYPOINT_RATE_HZ)
    assert waypoint_rate_from_tau_s(TAU_S) == WAYPOINT_RATE_HZ
    for name in ("HORIZON", "WAYPOINT_RATE_HZ", "UPDATE_RATE_HZ", "TAU_S"):
        assert getattr(planner, name) is getattr(planner_timing, name)


def test_the_module_imports_neither_jax_nor_numpy() -> None:
    # the command line, the robot-side runner and the MPC workers import it
    code = (
        "import sys; import mjx_async.planner_timing;"
        "print(sorted(m for m in ('jax', 'numpy', 'mujoco') if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def test_env_defaults_are_the_planners() -> None:
    from mjx_async.envs.config import PlannerConfig
    from mjx_async.envs.guidance import GuidanceBank
    from mjx_async.envs.state import EnvConstants

    p = PlannerConfig()
    assert (p.update_rate_hz, p.waypoint_rate_hz, p.horizon) == (
        UPDATE_RATE_HZ,
        WAYPOINT_RATE_HZ,
        HORIZON,
    )
    assert p.tau_s == TAU_S
    assert _field_default(EnvConstants, "waypoint_rate_hz") == WAYPOINT_RATE_HZ
    assert _field_default(EnvConstants, "horizon") == HORIZON
    assert _field_default(GuidanceBank, "update_rate_hz") == UPDATE_RATE_HZ
    assert _field_default(GuidanceBank, "tau_s") == TAU_S
    assert _field_default(GuidanceBank, "horizon") == HORIZON


def test_mpc_defaults_are_the_planners() -> None:
    from mjx_async.mpc.batches import BatchSettings
    from mjx_async.mpc.completion import PlanCompleter
    from mjx_async.mpc.config import MpcConfig
    from mjx_async.mpc.plot import plot_completion
    from mjx_async.mpc.synthetic import synthetic_plan

    s = BatchSettings(MpcConfig(), UPDATE_RATE_HZ)
    assert (s.horizon, s.tau_s) == (HORIZON, TAU_S)
    assert _default(PlanCompleter.complete, "tau_s") == TAU_S
    assert _default(synthetic_plan, "tau_s") == TAU_S
    assert _default(synthetic_plan, "horizon") == HORIZON
    assert _default(plot_completion, "tau_s") == TAU_S


def test_eval_and_deploy_defaults_are_the_planners() -> None:
    from mjx_async.deploy.sim2sim import SimSettings
    from mjx_async.deploy.sources import PlannerSimulator
    from mjx_async.eval.guidance_lookup import lookup_error

    assert SimSettings().update_rate_hz == UPDATE_RATE_HZ
    assert _default(PlannerSimulator.__init__, "update_rate_hz") == UPDATE_RATE_HZ
    assert _default(lookup_error, "coarse_rate_hz") == UPDATE_RATE_HZ


def test_cli_defaults_are_the_planners() -> None:
    parser = build_parser()
    args = parser.parse_args([*MPC, "--update-rate", "10"])
    assert (args.update_rate_hz, args.horizon) == (10.0, HORIZON)
    assert args.waypoint_rate_hz == WAYPOINT_RATE_HZ
    assert tau_s_from_waypoint_rate(args.waypoint_rate_hz) == TAU_S
    look = parser.parse_args(["mpc", "lookup-error", "coarse", "fine"])
    assert look.coarse_rate == UPDATE_RATE_HZ
    assert parser.parse_args(["deploy", "robot"]).update_rate_hz == UPDATE_RATE_HZ
    # no --update-rate: cmd_sim2sim runs the one rate UPDATE_RATE_HZ
    assert parser.parse_args(["deploy", "sim2sim"]).update_rate_hz is None


@pytest.mark.parametrize(
    ("old", "new"),
    [
        (["--plan-rate", "2"], ["--update-rate", "2"]),
        (["--update-rate", "1", "--tau", "0.02"], ["--update-rate", "1", "--waypoint-rate", "50"]),
        (["--update-rate", "1", "--tau", "0.05"], ["--update-rate", "1"]),
    ],
)
def test_mpc_complete_aliases_parse_to_the_same_arguments(old, new) -> None:
    parser = build_parser()
    assert vars(parser.parse_args([*MPC, *old])) == vars(parser.parse_args([*MPC, *new]))


def test_tau_is_a_spacing_and_excludes_the_waypoint_rate(capsys) -> None:
    parser = build_parser()
    args = parser.parse_args([*MPC, "--update-rate", "1", "--tau", "0.025"])
    assert tau_s_from_waypoint_rate(args.waypoint_rate_hz) == 0.025
    for bad in (
        ["--tau", "0"],
        ["--waypoint-rate", "-20"],
        ["--tau", "0.05", "--waypoint-rate", "20"],
    ):
        with pytest.raises(SystemExit) as exc:
            parser.parse_args([*MPC, "--update-rate", "1", *bad])
        assert exc.value.code == 2
    assert "not allowed with" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("command", "old", "new", "value"),
    [
        (["deploy", "robot"], ["--rate", "2"], ["--update-rate", "2"], 2.0),
        (
            ["deploy", "sim2sim"],
            ["--rate", "2", "--rate", "5"],
            ["--update-rate", "2", "--update-rate", "5"],
            [2.0, 5.0],
        ),
        (
            ["deploy", "sim2sim"],
            ["--rate", "2", "--update-rate", "5"],
            ["--update-rate", "2", "--update-rate", "5"],
            [2.0, 5.0],
        ),
    ],
)
def test_deploy_rate_alias_parses_to_the_same_value(command, old, new, value) -> None:
    parser = build_parser()
    assert parser.parse_args([*command, *old]).update_rate_hz == value
    assert parser.parse_args([*command, *new]).update_rate_hz == value


def test_help_names_the_aliases(capsys) -> None:
    parser = build_parser()
    for cmd in (["mpc", "complete"], ["deploy", "robot"], ["deploy", "sim2sim"]):
        with pytest.raises(SystemExit):
            parser.parse_args([*cmd, "--help"])
        out = " ".join(capsys.readouterr().out.split())
        assert "--update-rate HZ" in out and "kept as an alias" in out, cmd
        if cmd[0] == "mpc":
            assert "--plan-rate HZ" in out and "--tau S" in out and "--waypoint-rate HZ" in out
        else:
            assert "--rate HZ" in out
