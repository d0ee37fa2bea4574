"""The suite's fast-compile XLA flags (tests/xla_flags.py): merged, never overriding."""

from __future__ import annotations

import os

import pytest
from xla_flags import (
    FAST_COMPILE_FLAGS,
    fast_compile_flags_apply,
    flag_names,
    with_fast_compile_flags,
)


def test_flags_are_added_to_an_empty_setting() -> None:
    assert with_fast_compile_flags("").split() == list(FAST_COMPILE_FLAGS)


def test_a_flag_the_user_set_is_kept_and_others_are_kept_too() -> None:
    user = "--xla_force_host_platform_device_count=4 --xla_backend_optimization_level=2"
    merged = with_fast_compile_flags(user).split()
    assert merged[:2] == user.split()
    assert "--xla_backend_optimization_level=0" not in merged
    assert set(FAST_COMPILE_FLAGS[:2]) <= set(merged)


def test_turned_off_by_the_environment(monkeypatch) -> None:
    monkeypatch.setenv("MJX_ASYNC_TEST_XLA_FLAGS", "0")
    assert not fast_compile_flags_apply()


def test_this_run_compiles_with_them() -> None:
    if not fast_compile_flags_apply():
        pytest.skip("fast-compile flags are off here (turned off, or another jaxlib)")
    assert flag_names(" ".join(FAST_COMPILE_FLAGS)) <= flag_names(os.environ["XLA_FLAGS"])
