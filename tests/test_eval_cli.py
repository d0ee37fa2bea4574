"""``mjx-async eval`` end to end on CPU: the default (procedural) data path, two envs, the
table2 suite with one slot filled by the scripted hold policy, MCAP logs; --help without
JAX or MuJoCo; bad arguments exit 2 with one clear line.

The env and settings are those of ``test_eval_rollout`` (``eval_common``), so the jitted
evaluation is a persistent compilation-cache hit when that module ran first.
"""

from __future__ import annotations

import csv
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import jax
import numpy as np
import pytest
from eval_common import ENV_SETS, NUM_ENVS, write_clips

from mjx_async import mcap_io
from mjx_async.cli import main
from mjx_async.errors import ConfigError


def test_eval_help_imports_neither_jax_nor_mujoco() -> None:
    code = (
        "import sys\nfrom mjx_async.cli import main\n"
        "try:\n    main(['eval', '--help'])\nexcept SystemExit:\n    pass\n"
        "assert 'jax' not in sys.modules and 'mujoco' not in sys.modules, 'heavy import'\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert "--suite" in out.stdout and "--policy" in out.stdout


@pytest.mark.parametrize(
    "extra, needle",
    [
        (["--policy", "no/such/run"], "no such file or folder"),
        (["--policy", "hold", "--set", "num_envs=2"], "env.FIELD=VALUE"),
        (["--policy", "a", "--policy", "b"], "two policies"),
        (["--policy", "bogus_slot=hold"], "unknown slot"),
        (["--policy", "hold", "--mcap", "--mcap-clips", "0"], "--mcap-clips must be >= 1"),
        (["--policy", "hold", "--mcap-clips", "2"], "--mcap-clips needs --mcap"),
    ],
)
def test_bad_arguments_exit_2(extra, needle, tmp_path: Path, capsys) -> None:
    motions = tmp_path / "m"
    motions.mkdir()
    argv = ["eval", "--suite", "table2", "--motions", str(motions), "--out", str(tmp_path / "r")]
    assert main(argv + extra) == 2
    err = capsys.readouterr().err
    assert needle in err and err.count("\n") == 1


def test_gpu_deterministic_sets_the_xla_flag_only_before_jax_starts(monkeypatch) -> None:
    """--gpu-deterministic (eval's default) adds XLA's flag to XLA_FLAGS (once, beside the
    user's flags) while JAX has no backend yet; once JAX runs on a GPU it refuses with a
    clear error, once JAX runs on CPU alone it leaves XLA_FLAGS be; a contradicting
    --xla_gpu_deterministic_ops in XLA_FLAGS is refused."""
    from mjx_async.eval import command

    monkeypatch.setattr(command, "_backends_started", lambda: False)
    monkeypatch.setenv("XLA_FLAGS", "--xla_cpu_enable_fast_math=false")
    flags = command.enable_gpu_determinism()
    assert flags.split() == ["--xla_cpu_enable_fast_math=false", command.GPU_DETERMINISM_FLAG]
    assert command.enable_gpu_determinism() == flags  # not added twice
    monkeypatch.delenv("XLA_FLAGS")
    assert command.enable_gpu_determinism() == command.GPU_DETERMINISM_FLAG
    monkeypatch.setenv("XLA_FLAGS", "--xla_gpu_deterministic_ops=false")
    with pytest.raises(ConfigError, match="--xla_gpu_deterministic_ops=false, which contra"):
        command.enable_gpu_determinism()
    assert os.environ["XLA_FLAGS"] == "--xla_gpu_deterministic_ops=false"
    # this test process has run JAX (on CPU): the flag could no longer take effect, and
    # need not, since XLA:CPU is deterministic; on a GPU that would be an error
    monkeypatch.undo()
    jax.numpy.zeros(1).block_until_ready()
    assert command._backends_started() and not command._gpu_present()
    monkeypatch.delenv("XLA_FLAGS", raising=False)
    assert command.enable_gpu_determinism() == ""
    assert "XLA_FLAGS" not in os.environ
    monkeypatch.setattr(command, "_gpu_present", lambda: True)
    with pytest.raises(ConfigError, match="already started its GPU backend"):
        command.enable_gpu_determinism()
    assert "XLA_FLAGS" not in os.environ


def test_row_resume_keys_carry_each_rows_policy_and_its_file_digest(tmp_path: Path) -> None:
    """A row's resume key is the report's shared fields and the platform plus its own
    policy spec and the SHA-256 of the file behind it (a run folder: its latest
    checkpoint), which changes when the file does; rows with no policy have no key; a bare
    policy fills every slot."""
    import hashlib

    from mjx_async.eval import command
    from mjx_async.eval.suites import get_suite

    npz = tmp_path / "p.npz"
    npz.write_bytes(b"one")
    assert command.policy_digest(str(npz)) == hashlib.sha256(b"one").hexdigest()
    assert command.policy_digest("hold") is None
    assert command.policy_digest(str(tmp_path / "gone.npz")) is None
    run = tmp_path / "run" / "checkpoints"
    run.mkdir(parents=True)
    (run / "ckpt_00000002.npz").write_bytes(b"two")
    (run / "ckpt_00000001.npz").write_bytes(b"first")
    assert command.policy_digest(str(tmp_path / "run")) == hashlib.sha256(b"two").hexdigest()
    key = {"suite": "table2", "policies": ["x"], "motion_sets": {}, "settings": {}}
    key["env_sets"] = []
    suite = get_suite("table2")
    keys = command.row_resume_keys(key, suite, {"async3pt": str(npz)}, None, platform="H100")
    (label,) = [r.label for r in suite.rows if r.slot == "async3pt"]
    assert list(keys) == [label]
    assert keys[label] == {
        "suite": "table2", "motion_sets": {}, "settings": {}, "env_sets": [],
        "npz_forward": "numpy", "platform": "H100", "policy": str(npz),
        "policy_sha256": hashlib.sha256(b"one").hexdigest(),
    }  # fmt: skip
    elsewhere = command.row_resume_keys(key, suite, {"async3pt": str(npz)}, None, platform="cpu")
    assert elsewhere[label] != keys[label]  # another platform: the row runs again
    npz.write_bytes(b"changed")
    again = command.row_resume_keys(key, suite, {"async3pt": str(npz)}, None, platform="H100")
    assert again[label]["policy_sha256"] != keys[label]["policy_sha256"]
    every = command.row_resume_keys(key, suite, {}, "hold")
    assert sorted(every) == sorted(r.label for r in suite.rows)
    assert all(k["policy"] == "hold" and k["policy_sha256"] is None for k in every.values())


def test_npz_forward_enters_the_resume_key_only_when_not_the_default(tmp_path: Path) -> None:
    """--npz-forward jax changes the evaluation (its rounding), so a report made with the
    host forward is not resumed with it (and back); the default leaves the key as it was
    before the option, so older reports stay resumable."""
    from mjx_async.cli import build_parser
    from mjx_async.eval import command
    from mjx_async.eval.rollout import EvalSettings

    base = ["eval", "--policy", "p.npz", "--suite", "table2", "--out", str(tmp_path)]
    host = build_parser().parse_args(base)
    traced = build_parser().parse_args([*base, "--npz-forward", "jax"])
    assert (host.npz_forward, traced.npz_forward) == ("numpy", "jax")
    key_host = command.resume_key(host, "table2", {"m": "/m"}, EvalSettings())
    key_traced = command.resume_key(traced, "table2", {"m": "/m"}, EvalSettings())
    assert "npz_forward" not in key_host and key_traced["npz_forward"] == "jax"
    (tmp_path / "results.json").write_text(json.dumps({"resume_key": key_host}))
    command._check_resumable(tmp_path, key_host)
    differ = r"npz_forward differ \(npz_forward: 'numpy' there, 'jax' now\)"
    with pytest.raises(ConfigError, match=differ):
        command._check_resumable(tmp_path, key_traced)
    with pytest.raises(SystemExit):
        build_parser().parse_args([*base, "--npz-forward", "torch"])


def test_a_setting_added_later_keeps_older_reports_resumable(tmp_path: Path) -> None:
    """A report made before ``EvalSettings.pace`` existed has no ``pace`` in its key: a
    resume at the default pace keeps it, a resume at another pace is refused by name."""
    from mjx_async.cli import build_parser
    from mjx_async.eval import command
    from mjx_async.eval.rollout import EvalSettings

    args = build_parser().parse_args(
        ["eval", "--policy", "p.npz", "--suite", "table2", "--out", str(tmp_path)]
    )
    key = command.resume_key(args, "table2", {"m": "/m"}, EvalSettings())
    assert "pace" not in key["settings"] and key["settings"]["max_steps"] is None
    assert "action_noise_std" not in key["settings"]  # at its default, as before it existed
    noisy = command.resume_key(args, "table2", {"m": "/m"}, EvalSettings(action_noise_std=0.3))
    assert noisy["settings"]["action_noise_std"] == 0.3
    old = json.loads(json.dumps(key))  # as written before the field existed
    (tmp_path / "results.json").write_text(json.dumps({"resume_key": old}))
    command._check_resumable(tmp_path, key)
    with_default = {**old, "settings": {**old["settings"], "pace": None}}  # written since
    (tmp_path / "results.json").write_text(json.dumps({"resume_key": with_default}))
    command._check_resumable(tmp_path, key)
    paced = command.resume_key(args, "table2", {"m": "/m"}, EvalSettings(pace=1.5))
    assert paced["settings"]["pace"] == 1.5
    with pytest.raises(ConfigError, match="settings differ"):
        command._check_resumable(tmp_path, paced)


def test_eval_gpu_deterministic_is_the_default_and_can_be_turned_off() -> None:
    """The parsed eval and repeat_check commands ask for deterministic GPU ops unless told
    --no-gpu-deterministic."""
    from mjx_async.bench.repeat_check import _parser
    from mjx_async.cli import build_parser

    base = ["eval", "--policy", "hold", "--suite", "table2", "--out", "r"]
    assert build_parser().parse_args(base).gpu_deterministic is True
    assert build_parser().parse_args([*base, "--no-gpu-deterministic"]).gpu_deterministic is False
    rc = ["--policy", "hold", "--motions", "m"]
    assert _parser().parse_args(rc).gpu_deterministic is True
    assert _parser().parse_args([*rc, "--no-gpu-deterministic"]).gpu_deterministic is False


def test_eval_end_to_end_on_the_default_data(tmp_path: Path, monkeypatch, capsys) -> None:
    clips = write_clips(tmp_path / "clips")
    asked: list[int] = []

    def fake_default_motions(folder, num_clips):  # the built-in set, made small and fast
        asked.append(num_clips)
        shutil.copytree(clips, folder)
        return Path(folder)

    monkeypatch.setattr("mjx_async.eval.suites.default_motions", fake_default_motions)
    out = tmp_path / "report"
    argv = ["eval", "--policy", "async3pt=hold", "--suite", "table2", "--out", str(out)]
    argv += ["--num-envs", str(NUM_ENVS), "--max-clips", "2", "--mcap"]
    for s in ENV_SETS:
        argv += ["--set", s]
    assert main(argv) == 0
    assert asked == [2]
    stdout = capsys.readouterr().out
    assert "not available" in stdout and str(out / "index.md") in stdout
    with (out / "aggregate.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert [(r["method"], r["status"]) for r in rows] == [
        ("w/o time index", "not available"),
        ("w/ time index", "ok"),
    ]
    assert float(rows[1]["success_rate"]) == 0.0 and rows[1]["num_rollouts"] == "2.0"
    index = (out / "index.md").read_text()
    assert "Command: `mjx-async eval --policy async3pt=hold --suite table2" in index
    assert "Partial report" not in index  # every row ran
    platform = next(line for line in index.splitlines() if line.startswith("Platform: "))
    assert "(cpu, " in platform and f"jax {jax.__version__}" in platform, platform
    assert json.loads((out / "results.json").read_text())["platform"] == platform[10:]
    for rel in (
        "aggregate.csv",
        "results.json",
        "table.md",
        "plots/interval_error.png",
        "plots/per_clip_success.png",
        "per_clip/procedural__w_time_index.csv",
        "mcap/procedural__w_time_index/reach_000.mcap",
        "mcap/procedural__w_time_index/walk_straight_001.mcap",
    ):
        assert rel in index, rel
        assert (out / rel).is_file(), rel
    with (out / "per_clip" / "procedural__w_time_index.csv").open() as f:
        clips_rows = list(csv.DictReader(f))
    assert [r["clip"] for r in clips_rows] == ["reach_000", "walk_straight_001"]
    assert all(int(r["fail_step"]) > 0 for r in clips_rows)
    log = mcap_io.read_mcap(out / "mcap" / "procedural__w_time_index" / "reach_000.mcap")
    assert mcap_io.TOPIC_PLAN in log.messages and mcap_io.TOPIC_METRICS in log.messages
    table = (out / "table.md").read_text()
    assert "| w/ time index | 0.00 | - |" in table and "no successful rollout" in table


def test_a_suite_that_stops_part_way_keeps_its_finished_rows(
    tmp_path: Path, monkeypatch, capsys
) -> None:
    """The ood suite on two motion sets, where the first evaluated row (ASYNC-3PT
    zero-shot, both sets at once) works and the next one's (the baseline) dies: the first
    five rows of each set (four not available, one evaluated) are on disk as a partial
    report, with the evaluated row's per-clip CSVs and MCAP logs (``--mcap-clips 1``: the
    first episode of each row), and its compiled code was released before the next
    evaluation."""
    import json

    import jax

    from mjx_async.eval import rollout

    clips = write_clips(tmp_path / "clips")
    real_run = rollout.Evaluator.run
    calls: list[int] = []

    def dies_the_second_time(self, **rates):
        calls.append(1)
        if len(calls) == 2:
            raise RuntimeError("simulated: LLVM ERROR: Unable to allocate section memory")
        return real_run(self, **rates)

    released: list[int] = []
    real_clear = jax.clear_caches

    def counted_clear() -> None:
        released.append(len(calls))
        real_clear()

    monkeypatch.setattr(rollout.Evaluator, "run", dies_the_second_time)
    monkeypatch.setattr(jax, "clear_caches", counted_clear)
    out = tmp_path / "report"
    # MPC guidance for the ASYNC-CA row (not available until its slot is filled below)
    guidance = tmp_path / "guidance"
    mpc = ["mpc", "complete", "--motions", str(clips), "--update-rate", "1", "--out", str(guidance)]
    assert (
        main([*mpc, "--horizon", "60", "--waypoint-rate", "50", "--workers", "1"]) == 0
    )  # ENV_SETS
    argv = ["eval", "--policy", "async3pt=hold", "--policy", "sync=hold", "--suite", "ood"]
    argv += ["--out", str(out)]
    argv += ["--motions", f"first={clips}", "--motions", f"second={clips}", "--mcap"]
    argv += ["--guidance", f"first={guidance}", "--guidance", f"second={guidance}"]
    argv += ["--mcap-clips", "1", "--num-envs", str(NUM_ENVS), "--max-clips", "2"]
    for s in ENV_SETS:
        argv += ["--set", s]
    with pytest.raises(RuntimeError, match="simulated"):
        main(argv)
    assert "stopped after 10 finished row(s)" in capsys.readouterr().err
    assert released == [1]  # after the one evaluated row, before the next evaluation
    with (out / "aggregate.csv").open() as f:
        rows = [(r["motion_set"], r["method"], r["status"]) for r in csv.DictReader(f)]
    na = "not available"
    assert rows == [
        (name, method, status)
        for name in ("first", "second")
        for method, status in (
            ("ASYNC-CA zero-shot", na),
            ("ASYNC-CA post-trained w. SG", na),
            ("ASYNC-CA post-trained w.o. SG", na),
            ("ASYNC-3PT zero-shot", "ok"),
            ("ASYNC-3PT post-trained", na),
        )
    ]
    index = (out / "index.md").read_text()
    assert "Partial report: 10 of 12 rows finished." in index
    assert "pass --policy async3pt_post=PATH" in index  # an empty post-trained slot
    results = json.loads((out / "results.json").read_text())
    assert (results["complete"], results["rows_done"], results["rows_total"]) == (False, 10, 12)
    assert results["rows"][3]["num_rollouts"] == 2.0
    assert results["rows"][8]["num_rollouts"] == 2.0
    pt = "async_3pt_zero_shot"
    for name in ("first", "second"):
        with (out / "per_clip" / f"{name}__{pt}.csv").open() as f:
            clips_rows = list(csv.DictReader(f))
        assert [r["clip"] for r in clips_rows] == ["reach_000", "walk_straight_001"]
        assert [r["clip_idx"] for r in clips_rows] == ["0", "1"]  # indices in its own set
        logs = sorted(p.name for p in (out / "mcap" / f"{name}__{pt}").iterdir())
        assert logs == ["reach_000.mcap"]  # the first of the row's two episodes
    # the same clips, keyed alike: the two sets' rollouts are the same
    with (out / "per_clip" / f"first__{pt}.csv").open() as f:
        first = list(csv.DictReader(f))
    with (out / "per_clip" / f"second__{pt}.csv").open() as f:
        assert list(csv.DictReader(f)) == first
    assert not (out / "per_clip" / "first__baseline_sync_w_asc.csv").exists()

    # --resume with another evaluation, or where no report is: one line, exit 2
    assert main([*argv, "--max-clips", "1", "--resume"]) == 2  # the last --max-clips wins
    err = capsys.readouterr().err
    assert "is of another evaluation: settings differ" in err and err.count("\n") == 1
    elsewhere = list(argv)
    elsewhere[argv.index("--out") + 1] = str(tmp_path / "none")
    assert main([*elsewhere, "--resume"]) == 2
    assert "holds no report (no results.json)" in capsys.readouterr().err
    # --resume continues it: the evaluated row is kept, only the last one runs
    calls.clear()
    monkeypatch.setattr(
        rollout.Evaluator, "run", lambda self, **r: (calls.append(1), real_run(self, **r))[1]
    )
    kept_csv = (out / "per_clip" / f"first__{pt}.csv").read_text()
    assert main([*argv, "--resume"]) == 0
    stdout = capsys.readouterr().out
    assert "resuming" in stdout and "2 finished row result(s) found" in stdout
    assert "[ood] ASYNC-3PT zero-shot: kept from the report being resumed" in stdout
    assert len(calls) == 1  # Baseline (Sync W.ASC) only
    with (out / "aggregate.csv").open() as f:
        rows = [(r["motion_set"], r["method"], r["status"]) for r in csv.DictReader(f)]
    assert [(m, s) for _, m, s in rows[:6]] == [
        ("ASYNC-CA zero-shot", na),
        ("ASYNC-CA post-trained w. SG", na),
        ("ASYNC-CA post-trained w.o. SG", na),
        ("ASYNC-3PT zero-shot", "ok"),
        ("ASYNC-3PT post-trained", na),
        ("Baseline (Sync W.ASC)", "ok"),
    ]
    assert rows[6:] == [("second", m, s) for _, m, s in rows[:6]]
    results = json.loads((out / "results.json").read_text())
    assert (results["complete"], results["rows_done"]) == (True, 12)
    assert "Partial report" not in (out / "index.md").read_text()
    assert (out / "per_clip" / f"first__{pt}.csv").read_text() == kept_csv
    assert (out / "mcap" / f"first__{pt}" / "reach_000.mcap").is_file()
    assert (out / "per_clip" / "second__baseline_sync_w_asc.csv").is_file()
    assert (out / "plots" / "ood_summary.png").is_file()
    # a resume may add a policy slot: only the new slot's row runs, the others are kept;
    # dropping a slot keeps the rest and runs nothing
    calls.clear()
    assert main([*argv, "--policy", "async_ca=hold", "--resume"]) == 0
    stdout = capsys.readouterr().out
    assert len(calls) == 1 and "3 finished row result(s) found" not in stdout
    assert "[ood] ASYNC-3PT zero-shot: kept" in stdout
    assert "[ood] Baseline (Sync W.ASC): kept" in stdout
    assert "[ood] ASYNC-CA zero-shot: kept" not in stdout
    with (out / "aggregate.csv").open() as f:
        got = [r["status"] for r in csv.DictReader(f)]
    assert got == ["ok", na, na, "ok", na, "ok"] * 2
    assert (out / "per_clip" / f"first__{pt}.csv").read_text() == kept_csv
    calls.clear()
    at = argv.index("sync=hold")
    fewer = argv[: at - 1] + argv[at + 1 :]  # without "--policy sync=hold"
    assert main([*fewer, "--policy", "async_ca=hold", "--resume"]) == 0
    assert calls == []
    with (out / "aggregate.csv").open() as f:
        got = [(r["method"], r["status"]) for r in csv.DictReader(f)][:6]
    assert [g for g in got if g[1] == "ok"] == [
        ("ASYNC-CA zero-shot", "ok"),
        ("ASYNC-3PT zero-shot", "ok"),
    ]
    assert got[-1] == ("Baseline (Sync W.ASC)", na)


def test_the_replan_sweep_compiles_one_evaluation_per_motion_set(
    tmp_path: Path, monkeypatch
) -> None:
    """The replan suite's five rates run on one Evaluator (the update rate is an argument
    of its compiled program), and each row's record plans at its own rate."""
    from mjx_async.eval import rollout
    from mjx_async.eval.rollout import EvalSettings
    from mjx_async.eval.suites import get_suite, run_suite

    built: list[int] = []
    real_init = rollout.Evaluator.__init__

    def counted_init(self, *args, **kwargs):
        built.append(1)
        real_init(self, *args, **kwargs)

    monkeypatch.setattr(rollout.Evaluator, "__init__", counted_init)
    clips = write_clips(tmp_path / "clips")
    result = run_suite(
        get_suite("replan"),
        {"async3pt": "hold"},
        None,
        {"procedural": str(clips)},
        EvalSettings(num_envs=NUM_ENVS, max_steps=60),
        env_sets=ENV_SETS,
        progress=None,
    )
    assert len(built) == 1
    assert [r.row.update_rate_hz for r in result.rows] == [0.5, 1.0, 2.0, 5.0, 10.0]
    for r in result.rows:
        assert r.available and r.record.settings.update_rate_hz == r.row.update_rate_hz
        counter = r.record.fields["steps_since_update"][0]
        period = round(50 / r.row.update_rate_hz)
        first_update = period if period < 20 else None  # hold falls after ~20 steps
        if first_update is not None:
            assert counter[first_update - 1] == period and counter[first_update] == 1
        else:
            np.testing.assert_array_equal(counter[:20], range(1, 21))


def test_eval_video_picks_egl_before_mujoco_loads(tmp_path: Path, egl) -> None:
    """`eval --video` with MUJOCO_GL unset renders through EGL: the backend is chosen before
    the evaluation imports mujoco (which reads MUJOCO_GL once; GLFW without a display
    would abort the process). Needs offscreen OpenGL (skipped without it)."""
    clips = write_clips(tmp_path / "clips")
    out = tmp_path / "report"
    cmd = [sys.executable, "-m", "mjx_async.cli", "eval", "--policy", "async3pt=hold"]
    cmd += ["--suite", "table2", "--motions", str(clips), "--out", str(out), "--video"]
    cmd += ["--max-clips", "1", "--max-seconds", "0.5", "--num-envs", "1"]
    for s in ENV_SETS:
        cmd += ["--set", s]
    env = {k: v for k, v in egl.items() if k not in ("MUJOCO_GL", "DISPLAY")}
    res = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr[-2000:]
    videos = sorted((out / "videos").rglob("*.mp4"))
    assert len(videos) == 1 and videos[0].stat().st_size > 1000
    assert "videos/" in (out / "index.md").read_text()


def test_render_refuses_glfw_without_a_display(monkeypatch) -> None:
    """A mujoco that settled on GLFW (MUJOCO_GL unset when it was imported) with no display
    gets a RenderUnavailableError that says what to set, not a process abort; EGL, OSMesa
    or a display pass."""
    import types

    from mjx_async import render

    def fake_mujoco(module: str) -> object:
        return types.SimpleNamespace(GLContext=type("GLContext", (), {"__module__": module}))

    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("MUJOCO_GL", raising=False)
    with pytest.raises(render.RenderUnavailableError, match=r"MUJOCO_GL=\(unset\).*GLFW"):
        render.check_gl_backend(fake_mujoco("mujoco.glfw"))
    render.check_gl_backend(fake_mujoco("mujoco.egl"))
    render.check_gl_backend(fake_mujoco("mujoco.osmesa"))
    monkeypatch.setenv("DISPLAY", ":0")
    render.check_gl_backend(fake_mujoco("mujoco.glfw"))
