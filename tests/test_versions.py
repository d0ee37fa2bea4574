"""The quiet import of mujoco.mjx: no Warp-backend notices on stdout, nothing else lost."""

from __future__ import annotations

import subprocess
import sys
import types

from mjx_async import versions


def test_importing_the_env_prints_nothing_on_stdout() -> None:
    """The env module and ``mujoco.mjx`` import in a fresh process with a silent stdout.

    Without ``import_mjx`` the first ``from mujoco import mjx`` prints "Failed to import
    warp: ..." on stdout when the optional ``warp`` package is absent (as in CI), which
    lands in front of what CLI commands print for scripts.
    """
    code = "import mjx_async.envs.tracking, mujoco.mjx; print('done')"
    out = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        check=True,
        env={"JAX_PLATFORMS": "cpu", "PATH": ""},
    )
    assert out.stdout == "done\n"


def test_import_mjx_drops_only_the_warp_notices(monkeypatch, capsys) -> None:
    """Lines the import prints other than the two Warp notices still reach stdout."""
    fake = types.ModuleType("mujoco.mjx")

    class NoisyLoader:
        def find_spec(self, name, path=None, target=None):
            if name != "mujoco.mjx":
                return None
            import importlib.machinery

            return importlib.machinery.ModuleSpec(name, self)

        def create_module(self, spec):
            return fake

        def exec_module(self, module):
            print("Failed to import warp: No module named 'warp'")
            print("a real message")
            print("Failed to import mujoco_warp: No module named 'warp'")

    monkeypatch.delitem(sys.modules, "mujoco.mjx", raising=False)
    import mujoco

    monkeypatch.delattr(mujoco, "mjx", raising=False)
    monkeypatch.setattr(sys, "meta_path", [NoisyLoader(), *sys.meta_path])
    module = versions.import_mjx()
    assert module is fake
    assert capsys.readouterr().out == "a real message\n"
    assert versions.import_mjx() is fake  # cached: nothing printed the second time
    assert capsys.readouterr().out == ""
