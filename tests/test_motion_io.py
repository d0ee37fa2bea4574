"""Motion loaders: CSV, mjlab npz, GMR pickle (restricted), dispatch, all-or-nothing import."""

from __future__ import annotations

import os
import pickle
from pathlib import Path

import numpy as np
import pytest

from mjx_async.errors import MotionError, MotionFormatError
from mjx_async.motion.clip import MotionClip, load_clip, save_clip
from mjx_async.motion.io import (
    detect_format,
    import_motions,
    load_g1_csv,
    load_gmr_pickle,
    load_mjlab_npz,
    load_motion,
    load_motion_dir,
    quat_wxyz_to_xyzw,
    quat_xyzw_to_wxyz,
    save_mjlab_npz,
)

T = 12
FPS = 60.0


@pytest.fixture(scope="module")
def clip(g1) -> MotionClip:
    """A small valid clip: walking forward, turning, joints swinging inside their limits."""
    t = np.arange(T) / FPS
    yaw = 0.3 + 0.8 * t
    z = np.zeros_like(t)
    return MotionClip(
        name="small",
        fps=FPS,
        root_pos_w=np.stack([0.3 * t, 0.1 * t, 0.78 + 0.01 * np.sin(t)], axis=1),
        root_quat_w=np.stack([np.cos(yaw / 2), z, z, np.sin(yaw / 2)], axis=1),
        joint_pos=g1.default_joint_pos_rad + 0.1 * np.sin(4 * t)[:, None],
    )


def _csv_rows(clip: MotionClip) -> np.ndarray:
    return np.concatenate(
        [clip.root_pos_w, quat_wxyz_to_xyzw(clip.root_quat_w), clip.joint_pos], axis=1
    )


def _write_csv(path: Path, rows) -> Path:
    lines = [",".join(c if isinstance(c, str) else f"{c:.9f}" for c in row) for row in rows]
    path.write_text("\n".join(lines) + "\n")
    return path


def _cells(clip: MotionClip) -> list[list]:
    return [list(r) for r in _csv_rows(clip)]


# --------------------------------------------------------------------------- CSV


def test_quaternion_converters():
    q_xyzw = np.array([0.1, 0.2, 0.3, 0.9])
    np.testing.assert_array_equal(quat_xyzw_to_wxyz(q_xyzw), [0.9, 0.1, 0.2, 0.3])
    batch = np.random.default_rng(0).normal(size=(5, 4))
    np.testing.assert_array_equal(quat_wxyz_to_xyzw(quat_xyzw_to_wxyz(batch)), batch)


def test_load_csv(tmp_path, clip):
    path = _write_csv(tmp_path / "walk.csv", _cells(clip))
    loaded = load_g1_csv(path, fps=FPS)
    assert loaded.name == "walk" and loaded.fps == FPS and loaded.source == str(path)
    assert loaded.num_frames == T
    np.testing.assert_allclose(loaded.root_pos_w, clip.root_pos_w, atol=1e-8)
    np.testing.assert_allclose(loaded.root_quat_w, clip.root_quat_w, atol=1e-8)  # now wxyz
    np.testing.assert_allclose(loaded.joint_pos, clip.joint_pos, atol=1e-8)


def test_csv_wrong_column_count(tmp_path, clip):
    rows = _cells(clip)
    rows[2] = rows[2][:-1]
    path = _write_csv(tmp_path / "short.csv", rows)
    with pytest.raises(MotionFormatError, match=r"short\.csv: row 3 has 35 columns, expected 36"):
        load_g1_csv(path, fps=FPS)


def test_csv_text_cell(tmp_path, clip):
    rows = _cells(clip)
    rows[1][9] = "abc"
    path = _write_csv(tmp_path / "text.csv", rows)
    with pytest.raises(MotionFormatError, match=r"text\.csv: row 2, column 10 .* 'abc'"):
        load_g1_csv(path, fps=FPS)


def test_csv_header_is_rejected(tmp_path, clip):
    names = ["x", "y", "z", "qx", "qy", "qz", "qw", *[f"j{i}" for i in range(29)]]
    path = _write_csv(tmp_path / "header.csv", [names, *_cells(clip)])
    with pytest.raises(MotionFormatError, match=r"row 1, column 1 \(root_x\)"):
        load_g1_csv(path, fps=FPS)


@pytest.mark.parametrize("bad", ["nan", "inf", "-inf"])
def test_csv_non_finite(tmp_path, clip, bad):
    rows = _cells(clip)
    rows[3][4] = bad
    path = _write_csv(tmp_path / "nonfinite.csv", rows)
    with pytest.raises(MotionFormatError, match=r"row 4, column 5 \(root_qy\) is -?(nan|inf)"):
        load_g1_csv(path, fps=FPS)


def test_csv_quaternion_norm(tmp_path, clip):
    rows = _csv_rows(clip)
    rows[5, 3:7] *= 1.005  # within QUAT_NORM_TOL: renormalized
    ok = load_g1_csv(_write_csv(tmp_path / "near.csv", rows), fps=FPS)
    np.testing.assert_allclose(np.linalg.norm(ok.root_quat_w, axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(ok.root_quat_w[5], clip.root_quat_w[5], atol=1e-8)
    rows[5, 3:7] *= 1.05 / 1.005  # beyond it
    with pytest.raises(
        MotionError, match=r"far\.csv: root_quat_w is not a unit quaternion at frame 5"
    ):
        load_g1_csv(_write_csv(tmp_path / "far.csv", rows), fps=FPS)


@pytest.mark.parametrize("num_rows", [0, 1])
def test_csv_fewer_than_two_frames(tmp_path, clip, num_rows):
    path = _write_csv(tmp_path / "one.csv", _cells(clip)[:num_rows])
    with pytest.raises(MotionError, match=r"one\.csv: .*at least 2 frames"):
        load_g1_csv(path, fps=FPS)


@pytest.mark.parametrize("fps", [0.0, -30.0, float("nan"), None, "fast"])
def test_csv_bad_fps(tmp_path, clip, fps):
    path = _write_csv(tmp_path / "rate.csv", _cells(clip))
    with pytest.raises(MotionError, match=r"rate\.csv: fps"):
        load_g1_csv(path, fps=fps)


def test_csv_joint_far_outside_limits(tmp_path, clip, g1):
    rows = _csv_rows(clip)
    knee = g1.joint_names.index("left_knee_joint")
    rows[7, 7 + knee] = g1.joint_range_rad[knee, 1] + 0.5
    path = _write_csv(tmp_path / "limits.csv", rows)
    with pytest.raises(MotionError, match=r"limits\.csv: joint_pos\[7, 3\] \(left_knee_joint\)"):
        load_g1_csv(path, fps=FPS)


def test_csv_missing_file(tmp_path):
    with pytest.raises(MotionFormatError, match="no such motion file"):
        load_g1_csv(tmp_path / "absent.csv", fps=FPS)


# --------------------------------------------------------------------------- mjlab npz

MJLAB_KEYS = {
    "fps",
    "joint_pos",
    "joint_vel",
    "body_pos_w",
    "body_quat_w",
    "body_lin_vel_w",
    "body_ang_vel_w",
}


@pytest.fixture(scope="module")
def mjlab_arrays(tmp_path_factory, clip) -> dict[str, np.ndarray]:
    path = save_mjlab_npz(clip, tmp_path_factory.mktemp("mjlab") / "m.npz")
    with np.load(path) as z:
        return {k: z[k] for k in z.files}


def _write_npz(path: Path, arrays: dict[str, np.ndarray]) -> Path:
    np.savez(path, **arrays)
    return path


def test_save_mjlab_layout(mjlab_arrays, g1):
    assert set(mjlab_arrays) == MJLAB_KEYS | {"body_names"}
    nb = len(g1.body_names)
    assert mjlab_arrays["fps"].shape == (1,) and mjlab_arrays["fps"][0] == FPS
    assert mjlab_arrays["joint_pos"].shape == (T, 29)
    assert mjlab_arrays["joint_vel"].shape == (T, 29)
    assert mjlab_arrays["body_pos_w"].shape == (T, nb, 3)
    assert mjlab_arrays["body_quat_w"].shape == (T, nb, 4)
    assert mjlab_arrays["body_lin_vel_w"].shape == (T, nb, 3)
    assert mjlab_arrays["body_ang_vel_w"].shape == (T, nb, 3)
    assert tuple(mjlab_arrays["body_names"]) == g1.body_names


def test_mjlab_round_trip(tmp_path, clip, mjlab_arrays):
    loaded = load_mjlab_npz(_write_npz(tmp_path / "round.npz", mjlab_arrays))
    assert loaded.name == "round" and loaded.fps == FPS and loaded.num_frames == T
    np.testing.assert_allclose(loaded.root_pos_w, clip.root_pos_w, atol=1e-6)
    np.testing.assert_allclose(loaded.root_quat_w, clip.root_quat_w, atol=1e-6)
    np.testing.assert_allclose(loaded.joint_pos, clip.joint_pos, atol=1e-6)
    # Without body_names (as mjlab writes them) the body count is checked instead.
    plain = {k: v for k, v in mjlab_arrays.items() if k != "body_names"}
    plain["fps"] = np.array(FPS)  # a scalar rate is accepted too
    assert load_mjlab_npz(_write_npz(tmp_path / "plain.npz", plain)).num_frames == T


def test_mjlab_body_order_mismatch(tmp_path, mjlab_arrays, g1):
    arrays = dict(mjlab_arrays)
    names = list(g1.body_names)
    names[4], names[5] = names[5], names[4]
    arrays["body_names"] = np.array(names)
    path = _write_npz(tmp_path / "order.npz", arrays)
    with pytest.raises(
        MotionFormatError, match=rf"order\.npz: body_names\[4\] is '{names[4]}' .* '{names[5]}'"
    ):
        load_mjlab_npz(path)


def test_mjlab_body_name_mismatch(tmp_path, mjlab_arrays, g1):
    arrays = dict(mjlab_arrays)
    names = list(g1.body_names)
    names[0] = "base_link"
    arrays["body_names"] = np.array(names)
    with pytest.raises(MotionFormatError, match=r"body_names\[0\] is 'base_link' .* 'pelvis'"):
        load_mjlab_npz(_write_npz(tmp_path / "names.npz", arrays))


def test_mjlab_body_count_mismatch(tmp_path, mjlab_arrays):
    arrays = {k: v for k, v in mjlab_arrays.items() if k != "body_names"}
    for key in ("body_pos_w", "body_quat_w", "body_lin_vel_w", "body_ang_vel_w"):
        arrays[key] = arrays[key][:, :-2]
    with pytest.raises(MotionFormatError, match=r"count\.npz: body_pos_w has 28 bodies.* 30"):
        load_mjlab_npz(_write_npz(tmp_path / "count.npz", arrays))


def test_mjlab_bad_arrays(tmp_path, mjlab_arrays):
    missing = {k: v for k, v in mjlab_arrays.items() if k != "body_quat_w"}
    with pytest.raises(MotionFormatError, match=r"missing keys \['body_quat_w'\]"):
        load_mjlab_npz(_write_npz(tmp_path / "missing.npz", missing))
    wide = dict(mjlab_arrays, joint_pos=np.zeros((T, 23), np.float32))
    with pytest.raises(
        MotionFormatError, match=r"joint_pos must have shape \[T, 29\], got \[12, 23\]"
    ):
        load_mjlab_npz(_write_npz(tmp_path / "wide.npz", wide))
    short = dict(mjlab_arrays, body_pos_w=mjlab_arrays["body_pos_w"][:-1])
    with pytest.raises(MotionFormatError, match="body_pos_w must have shape"):
        load_mjlab_npz(_write_npz(tmp_path / "short.npz", short))
    nan = {k: v.copy() for k, v in mjlab_arrays.items()}
    nan["body_pos_w"][3, 0, 2] = np.nan
    with pytest.raises(MotionError, match=r"root_pos_w\[3, 2\] is nan"):
        load_mjlab_npz(_write_npz(tmp_path / "nan.npz", nan))
    (tmp_path / "junk.npz").write_bytes(b"not a zip file")
    with pytest.raises(MotionFormatError, match=r"junk\.npz: not a readable npz"):
        load_mjlab_npz(tmp_path / "junk.npz")


# --------------------------------------------------------------------------- GMR pickle


def _gmr_dict(clip: MotionClip) -> dict:
    links = ["pelvis", "left_hip_pitch_link", "torso_link"]
    return {
        "fps": np.float64(clip.fps),
        "root_pos": clip.root_pos_w.copy(),
        "root_rot": quat_wxyz_to_xyzw(clip.root_quat_w),
        "dof_pos": clip.joint_pos.copy(),
        "local_body_pos": np.zeros((clip.num_frames, len(links), 3), np.float32),
        "link_body_list": links,
    }


def _write_pickle(path: Path, obj, protocol: int = pickle.DEFAULT_PROTOCOL) -> Path:
    path.write_bytes(pickle.dumps(obj, protocol=protocol))
    return path


@pytest.mark.parametrize("protocol", [2, 4, 5])
def test_load_gmr_pickle(tmp_path, clip, protocol):
    path = _write_pickle(tmp_path / "gmr.pkl", _gmr_dict(clip), protocol)
    loaded = load_gmr_pickle(path)
    assert loaded.name == "gmr" and loaded.fps == FPS
    np.testing.assert_allclose(loaded.root_quat_w, clip.root_quat_w, atol=1e-12)
    np.testing.assert_allclose(loaded.root_pos_w, clip.root_pos_w, atol=1e-12)
    np.testing.assert_allclose(loaded.joint_pos, clip.joint_pos, atol=1e-12)
    assert loaded.metadata["num_links"] == "3"


class _RunsCode:
    """Unpickling this calls os.system (it would create the marker file)."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


class _CallsEval:
    def __reduce__(self):
        return (eval, ("1 + 1",))


def test_malicious_pickle_is_refused_without_running(tmp_path, clip):
    marker = tmp_path / "pwned"
    path = _write_pickle(tmp_path / "evil.pkl", _RunsCode(marker))
    with pytest.raises(
        MotionFormatError,
        match=r"evil\.pkl: refusing to unpickle the global '(posix|os|nt)\.system'",
    ):
        load_gmr_pickle(path)
    assert not marker.exists()
    # Hidden inside an otherwise valid motion dict, too.
    data = _gmr_dict(clip)
    data["extra"] = _RunsCode(marker)
    with pytest.raises(MotionFormatError, match=r"\.system'"):
        load_gmr_pickle(_write_pickle(tmp_path / "nested.pkl", data))
    assert not marker.exists()
    with pytest.raises(MotionFormatError, match=r"'builtins\.eval'"):
        load_gmr_pickle(_write_pickle(tmp_path / "eval.pkl", {"fps": _CallsEval()}))


def test_gmr_pickle_bad_content(tmp_path, clip):
    data = _gmr_dict(clip)
    with pytest.raises(MotionFormatError, match=r"missing keys \['dof_pos'\]"):
        load_gmr_pickle(
            _write_pickle(tmp_path / "keys.pkl", {k: v for k, v in data.items() if k != "dof_pos"})
        )
    with pytest.raises(MotionFormatError, match=r"dof\.pkl: dof_pos has 23 joints.*--dof 23"):
        load_gmr_pickle(_write_pickle(tmp_path / "dof.pkl", dict(data, dof_pos=np.zeros((T, 23)))))
    with pytest.raises(MotionFormatError, match=r"root_rot must have shape \[12, 4\]"):
        load_gmr_pickle(_write_pickle(tmp_path / "rot.pkl", dict(data, root_rot=np.zeros((T, 3)))))
    with pytest.raises(MotionFormatError, match="holds a list, not a dict"):
        load_gmr_pickle(_write_pickle(tmp_path / "list.pkl", [1, 2]))
    with pytest.raises(MotionError, match=r"fps must be a positive"):
        load_gmr_pickle(_write_pickle(tmp_path / "fps.pkl", dict(data, fps=-1.0)))
    (tmp_path / "trunc.pkl").write_bytes(pickle.dumps(data)[:200])
    with pytest.raises(MotionFormatError, match=r"trunc\.pkl: not a readable pickle"):
        load_gmr_pickle(tmp_path / "trunc.pkl")


# --------------------------------------------------------------------------- dispatch


@pytest.fixture()
def sources(tmp_path, clip, mjlab_arrays) -> dict[str, Path]:
    src = tmp_path / "src"
    src.mkdir()
    return {
        "csv": _write_csv(src / "a_csv.csv", _cells(clip)),
        "npz": save_clip(clip.replace(name="b_internal"), src / "b_internal.npz"),
        "mjlab": _write_npz(src / "c_mjlab.npz", mjlab_arrays),
        "pkl": _write_pickle(src / "d_gmr.pkl", _gmr_dict(clip)),
    }


def test_detect_format_and_load_motion(tmp_path, sources, clip):
    for fmt, path in sources.items():
        assert detect_format(path) == fmt
        loaded = load_motion(path, fps=FPS)
        np.testing.assert_allclose(loaded.joint_pos, clip.joint_pos, atol=1e-6)
        assert load_motion(path, fmt=fmt, fps=FPS).num_frames == T
    with pytest.raises(MotionError, match="CSV motions store no frame rate"):
        load_motion(sources["csv"])
    with pytest.raises(MotionError, match="frame rate is 60 Hz but fps=30"):
        load_motion(sources["pkl"], fps=30.0)
    with pytest.raises(MotionFormatError, match="unknown motion format 'bvh'"):
        load_motion(sources["pkl"], fmt="bvh")
    other = _write_npz(tmp_path / "other.npz", {"a": np.zeros(3)})
    with pytest.raises(MotionFormatError, match=r"neither an internal clip .* found keys \['a'\]"):
        load_motion(other)
    (tmp_path / "x.bvh").write_text("HIERARCHY")
    with pytest.raises(MotionFormatError, match=r"unknown motion file extension '\.bvh'"):
        load_motion(tmp_path / "x.bvh")


def test_import_motions_writes_everything(tmp_path, sources):
    out = tmp_path / "out"
    written = import_motions(list(sources.values()), out, fps=FPS)
    assert [p.name for p in written] == ["a_csv.npz", "b_internal.npz", "c_mjlab.npz", "d_gmr.npz"]
    clips = load_motion_dir(out)
    assert [c.name for c in clips] == ["a_csv", "b_internal", "c_mjlab", "d_gmr"]
    assert load_clip(written[0]).source == str(sources["csv"])
    # A folder as a source expands to its motion files.
    again = import_motions([sources["csv"].parent], tmp_path / "out2", fps=FPS)
    assert len(again) == 4


def test_import_motions_writes_nothing_on_a_bad_file(tmp_path, sources, clip):
    bad = _cells(clip)
    bad[4][20] = "oops"
    bad_path = _write_csv(sources["csv"].parent / "e_bad.csv", bad)
    out = tmp_path / "out"
    with pytest.raises(MotionFormatError, match=r"e_bad\.csv: row 5, column 21"):
        import_motions([*sources.values(), bad_path], out, fps=FPS)
    assert not out.exists() or not any(out.iterdir())
    bad_path.unlink()
    evil = _write_pickle(sources["csv"].parent / "f_evil.pkl", _RunsCode(tmp_path / "pwned"))
    with pytest.raises(MotionFormatError, match="refusing"):
        import_motions([sources["csv"].parent], out, fps=FPS)
    assert not out.exists() or not any(out.iterdir())
    assert not (tmp_path / "pwned").exists()
    evil.unlink()


def test_import_motions_rejects_duplicate_names(tmp_path, sources, clip):
    other = tmp_path / "other"
    other.mkdir()
    dup = _write_pickle(other / "a_csv.pkl", _gmr_dict(clip))
    out = tmp_path / "out"
    with pytest.raises(MotionError, match="clip name 'a_csv'"):
        import_motions([sources["csv"], dup], out, fps=FPS)
    assert not out.exists()


def test_load_motion_dir_errors(tmp_path):
    with pytest.raises(MotionError, match="no such motion folder"):
        load_motion_dir(tmp_path / "absent")
    (tmp_path / "empty").mkdir()
    with pytest.raises(MotionError, match=r"no \.npz motion clips"):
        load_motion_dir(tmp_path / "empty")


# --------------------------------------------------------------------------- real clips


@pytest.mark.real_data
def test_real_g1_csv_clips(shared_motions):
    paths = sorted((shared_motions / "g1_moves").glob("*.csv"))
    assert paths, "no CSV clips found"
    for path in paths:
        c = load_motion(path, fps=60.0)
        assert c.fps == 60.0 and c.num_frames > 100, path
        assert 0.4 < np.median(c.root_pos_w[:, 2]) < 1.0, path  # pelvis height, metres


@pytest.mark.real_data
def test_real_twist2_pickles(shared_motions):
    paths = sorted((shared_motions / "twist2_walk").glob("*.pkl"))
    assert paths, "no pickles found"
    for path in paths:
        c = load_motion(path)
        assert 29.0 < c.fps < 31.0 and c.num_frames > 100, path
        assert int(c.metadata["num_links"]) > 29


@pytest.mark.real_data
def test_real_hands_up_feet_stay_on_the_floor(shared_motions):
    from mjx_async.motion.quality import clip_quality

    q = clip_quality(load_motion(shared_motions / "g1_moves" / "B_HandsUp.csv", fps=60.0))
    assert -0.02 <= q.lowest_foot_height_min_m <= q.lowest_foot_height_max_m <= 0.02
    assert q.foot_penetration_m < 0.02
