"""holosoma's MuJoCo npz, 23-DoF G1 pickles, and --fps over files with and without a rate.

Every file here is synthetic, written by the tests in the published layouts: body poses come
from the project's JAX forward kinematics (``save_mjlab_npz``), which the holosoma loader
checks against MuJoCo's own ``mj_kinematics``.
"""

from __future__ import annotations

import pickle
from pathlib import Path

import numpy as np
import pytest

from mjx_async.cli import main
from mjx_async.errors import MotionError, MotionFormatError
from mjx_async.motion.clip import MotionClip, load_clip
from mjx_async.motion.dof23 import G1_23DOF_JOINT_NAMES, HELD_JOINT_NAMES
from mjx_async.motion.holosoma import BODY_POS_TOL_M, load_holosoma_npz
from mjx_async.motion.io import (
    detect_format,
    import_motions,
    load_gmr_pickle,
    load_mjlab_npz,
    load_motion,
    quat_wxyz_to_xyzw,
    save_mjlab_npz,
)
from mjx_async.motion.summary import describe_paths
from mjx_async.robot import JOINT_NAMES

T = 12
FPS = 50.0


@pytest.fixture(scope="module")
def clip(g1) -> MotionClip:
    """Walking, turning and rolling a little; every joint moves differently inside its limits."""
    t = np.arange(T) / FPS
    yaw, roll = 0.4 + 0.8 * t, 0.1 + 0.2 * t
    # q = q_yaw * q_roll (w, x, y, z): not symmetric under a w <-> x, y, z reordering.
    cy, sy, cr, sr = np.cos(yaw / 2), np.sin(yaw / 2), np.cos(roll / 2), np.sin(roll / 2)
    quat = np.stack([cy * cr, cy * sr, sy * sr, sy * cr], axis=1)
    phase = np.arange(len(JOINT_NAMES)) * 0.37
    return MotionClip(
        name="walk",
        fps=FPS,
        root_pos_w=np.stack([0.3 * t, 0.1 * t, 0.78 + 0.01 * np.sin(t)], axis=1),
        root_quat_w=quat,
        joint_pos=g1.default_joint_pos_rad + 0.1 * np.sin(4 * t[:, None] + phase[None, :]),
    )


# --------------------------------------------------------------------------- holosoma npz

#: Bodies of holosoma's G1 model that this project's model lacks, each after the body it
#: follows in holosoma's body order (names as in its g1_29dof.xml).
_EXTRA_AFTER = {
    "pelvis": ["pelvis_contour_link"],
    "left_knee_link": ["left_ankle_intermediate_1_link"],
    "right_knee_link": ["right_ankle_intermediate_1_link"],
    "left_ankle_roll_link": [f"left_ankle_roll_sphere_{i}_link" for i in (3, 4, 5, 1, 2)],
    "right_ankle_roll_link": [f"right_ankle_roll_sphere_{i}_link" for i in (3, 4, 5, 1, 2)],
    "torso_link": ["waist_support_link"],
    "left_wrist_yaw_link": ["left_rubber_hand_link", "left_thumb_link", "left_pinky_link"],
    "right_wrist_yaw_link": ["right_rubber_hand_link", "right_thumb_link", "right_pinky_link"],
}


def _holosoma_body_names(model_names) -> list[str]:
    names = ["world"]
    for n in model_names:
        names += [n, *_EXTRA_AFTER.get(n, [])]
    return names


@pytest.fixture(scope="module")
def holosoma_arrays(tmp_path_factory, clip, g1) -> dict[str, np.ndarray]:
    """The clip in holosoma's layout: qpos / qvel, 51 bodies in its order, world first."""
    path = save_mjlab_npz(clip, tmp_path_factory.mktemp("holo") / "m.npz")
    with np.load(path) as z:
        mj = {k: z[k] for k in z.files}
    names = _holosoma_body_names(g1.body_names)
    assert len(names) == 51
    rng = np.random.default_rng(0)
    col = {n: i for i, n in enumerate(g1.body_names)}

    def bodies(key: str, width: int) -> np.ndarray:
        out = rng.normal(size=(T, len(names), width)).astype(np.float32)  # extras: anything
        out[:, 0] = [1, 0, 0, 0] if width == 4 else 0.0  # the world
        for i, n in enumerate(names):
            if n in col:
                out[:, i] = mj[key][:, col[n]]
        return out

    root_vel = np.concatenate([mj["body_lin_vel_w"][:, 0], mj["body_ang_vel_w"][:, 0]], axis=1)
    return {
        "fps": np.array([int(FPS)]),
        "joint_pos": clip.qpos.astype(np.float32),
        "joint_vel": np.concatenate([root_vel, mj["joint_vel"]], axis=1),
        "body_pos_w": bodies("body_pos_w", 3),
        "body_quat_w": bodies("body_quat_w", 4),
        "body_lin_vel_w": bodies("body_lin_vel_w", 3),
        "body_ang_vel_w": bodies("body_ang_vel_w", 3),
        "joint_names": np.array(JOINT_NAMES),
        "body_names": np.array(names),
    }


def _write_npz(path: Path, arrays: dict[str, np.ndarray]) -> Path:
    np.savez(path, **arrays)
    return path


def _assert_same_motion(loaded: MotionClip, clip: MotionClip, atol: float = 1e-6) -> None:
    np.testing.assert_allclose(loaded.root_pos_w, clip.root_pos_w, atol=atol)
    np.testing.assert_allclose(loaded.root_quat_w, clip.root_quat_w, atol=atol)
    for j, name in enumerate(JOINT_NAMES):
        np.testing.assert_allclose(
            loaded.joint_pos[:, j], clip.joint_pos[:, j], atol=atol, err_msg=name
        )


def test_holosoma_layout_loads_field_by_field(tmp_path, holosoma_arrays, clip):
    path = _write_npz(tmp_path / "box_carry.npz", holosoma_arrays)
    assert detect_format(path) == "holosoma"
    loaded = load_motion(path)
    assert loaded.name == "box_carry" and loaded.fps == FPS and loaded.num_frames == T
    # Root x, y, z from qpos[0:3]; the quaternion read as w, x, y, z from qpos[3:7]; every
    # joint from qpos[7:] by joint_names.
    _assert_same_motion(loaded, clip)
    assert loaded.metadata["format"] == "holosoma"
    ignored = loaded.metadata["ignored_bodies"].split(",")
    assert ignored[0] == "world" and len(ignored) == 51 - 30
    assert set(ignored) == {"world"} | {n for v in _EXTRA_AFTER.values() for n in v}
    assert float(loaded.metadata["body_pos_max_dev_m"]) < 1e-4  # float32 file, JAX vs C FK
    assert "ignored_keys" not in loaded.metadata
    # The same through load_holosoma_npz, and through import into the internal format.
    _assert_same_motion(load_holosoma_npz(path), clip)
    (written,) = import_motions([path], tmp_path / "out", fmt="holosoma")
    assert load_clip(written).metadata["ignored_bodies"] == loaded.metadata["ignored_bodies"]
    assert (
        "note: box_carry: 21 bodies of the file are not in the G1 model and were ignored "
        "(world, pelvis_contour_link," in describe_paths([path])
    )


def test_holosoma_joints_and_bodies_are_mapped_by_name(tmp_path, holosoma_arrays, clip):
    rng = np.random.default_rng(1)
    arrays = dict(holosoma_arrays)
    # Joint columns in another order, joint_names saying which is which.
    perm = rng.permutation(len(JOINT_NAMES))
    qpos = arrays["joint_pos"].copy()
    qpos[:, 7:] = holosoma_arrays["joint_pos"][:, 7 + perm]
    arrays["joint_pos"] = qpos
    arrays["joint_names"] = np.array(JOINT_NAMES)[perm]
    # Bodies in another order too (every body array and the names alike).
    order = rng.permutation(len(arrays["body_names"]))
    for key in ("body_pos_w", "body_quat_w", "body_lin_vel_w", "body_ang_vel_w"):
        arrays[key] = holosoma_arrays[key][:, order]
    arrays["body_names"] = holosoma_arrays["body_names"][order]
    loaded = load_motion(_write_npz(tmp_path / "shuffled.npz", arrays))
    _assert_same_motion(loaded, clip)
    assert float(loaded.metadata["body_pos_max_dev_m"]) < 1e-4


def test_holosoma_body_positions_are_checked_by_name(tmp_path, holosoma_arrays):
    names = list(holosoma_arrays["body_names"])
    left, right = names.index("left_elbow_link"), names.index("right_elbow_link")
    pos = holosoma_arrays["body_pos_w"].copy()
    pos[:, [left, right]] = pos[:, [right, left]]  # positions swapped, names not
    arrays = dict(holosoma_arrays, body_pos_w=pos)
    with pytest.raises(
        MotionError,
        match=r"swapped\.npz: body_pos_w of '(left|right)_elbow_link' .* m from where the G1 "
        r"model's forward kinematics",
    ):
        load_motion(_write_npz(tmp_path / "swapped.npz", arrays))
    # Columns of joints swapped while joint_names say otherwise: the bodies disagree.
    qpos = holosoma_arrays["joint_pos"].copy()
    i, j = 7 + JOINT_NAMES.index("left_elbow_joint"), 7 + JOINT_NAMES.index("left_knee_joint")
    qpos[:, [i, j]] = qpos[:, [j, i]]
    with pytest.raises(MotionError, match=r"joints\.npz: body_pos_w of '.*' \(column \d+\) is"):
        load_motion(_write_npz(tmp_path / "joints.npz", dict(holosoma_arrays, joint_pos=qpos)))
    # Within the tolerance (holosoma's model is not Menagerie's) the file is accepted.
    nudged = holosoma_arrays["body_pos_w"].copy()
    nudged[:, names.index("torso_link"), 2] += 0.5 * BODY_POS_TOL_M
    loaded = load_motion(
        _write_npz(tmp_path / "nudged.npz", dict(holosoma_arrays, body_pos_w=nudged))
    )
    assert 0.4 * BODY_POS_TOL_M < float(loaded.metadata["body_pos_max_dev_m"]) < BODY_POS_TOL_M


def test_holosoma_quaternion_order_is_checked(tmp_path, holosoma_arrays):
    qpos = holosoma_arrays["joint_pos"].copy()
    qpos[:, 3:7] = quat_wxyz_to_xyzw(qpos[:, 3:7])  # x, y, z, w where w, x, y, z belongs
    with pytest.raises(
        MotionFormatError, match=r"xyzw\.npz: the root quaternion joint_pos\[\d+, 3:7\]"
    ):
        load_motion(_write_npz(tmp_path / "xyzw.npz", dict(holosoma_arrays, joint_pos=qpos)))


def test_holosoma_object_keys_are_noted_not_imported(tmp_path, holosoma_arrays, clip):
    arrays = dict(
        holosoma_arrays,
        object_pos_w=np.zeros((T, 3), np.float32),
        object_quat_w=np.tile(np.float32([1, 0, 0, 0]), (T, 1)),
        object_lin_vel_w=np.zeros((T, 3), np.float32),
        object_ang_vel_w=np.zeros((T, 3), np.float32),
    )
    loaded = load_motion(_write_npz(tmp_path / "with_box.npz", arrays))
    _assert_same_motion(loaded, clip)
    assert loaded.metadata["ignored_keys"] == (
        "object_ang_vel_w,object_lin_vel_w,object_pos_w,object_quat_w"
    )
    assert "object" in loaded.metadata["note"]
    assert "note: with_box: not imported: object_ang_vel_w," in describe_paths(
        [tmp_path / "with_box.npz"]
    )


def test_holosoma_bad_files_are_refused(tmp_path, holosoma_arrays):
    def write(name: str, **changes) -> Path:
        arrays = {k: v for k, v in {**holosoma_arrays, **changes}.items() if v is not None}
        return _write_npz(tmp_path / name, arrays)

    with pytest.raises(
        MotionFormatError,
        match=r"nonames\.npz: not a holosoma motion file: missing keys "
        r"\['body_names'\]",
    ):
        load_holosoma_npz(write("nonames.npz", body_names=None))
    renamed = [
        ("left_wrist_yaw" if n == "left_wrist_yaw_link" else n)
        for n in holosoma_arrays["body_names"]
    ]
    with pytest.raises(
        MotionFormatError,
        match=r"renamed\.npz: body_names lacks bodies of the G1 model: \['left_wrist_yaw_link'\]",
    ):
        load_motion(write("renamed.npz", body_names=np.array(renamed)))
    with pytest.raises(MotionFormatError, match=r"short\.npz: body_names has 50 entries"):
        load_motion(write("short.npz", body_names=holosoma_arrays["body_names"][:-1]))
    joints = list(JOINT_NAMES)
    joints[3] = "left_knee"
    with pytest.raises(MotionFormatError, match=r"jnames\.npz: joint_names has joints the G1 "):
        load_motion(write("jnames.npz", joint_names=np.array(joints)))
    with pytest.raises(MotionFormatError, match=r"qvel\.npz: joint_vel must have shape \[12, 35\]"):
        load_motion(write("qvel.npz", joint_vel=holosoma_arrays["joint_vel"][:, :29]))
    # Read as mjlab (its joint_pos is [T, 29]), the error says what to pass.
    path = write("as_mjlab.npz")
    with pytest.raises(MotionFormatError, match=r"as_mjlab\.npz: .*--format holosoma"):
        load_mjlab_npz(path)
    with pytest.raises(MotionFormatError, match=r"as_mjlab\.npz: .*--format holosoma"):
        load_motion(path, fmt="mjlab")
    with pytest.raises(MotionFormatError, match=r"as_mjlab\.npz: dof=23 \(--dof 23\) applies"):
        load_motion(path, dof=23)


# --------------------------------------------------------------------------- 23-DoF pickles

#: The 23-DoF G1's hinge joints in its MJCF order (Unitree g1_23dof_rev_1_0), written out
#: here independently of motion.dof23: legs, waist yaw, left arm to wrist roll, right arm.
MJCF_23DOF_ORDER = [
    (0, "left_hip_pitch_joint"),
    (1, "left_hip_roll_joint"),
    (2, "left_hip_yaw_joint"),
    (3, "left_knee_joint"),
    (4, "left_ankle_pitch_joint"),
    (5, "left_ankle_roll_joint"),
    (6, "right_hip_pitch_joint"),
    (7, "right_hip_roll_joint"),
    (8, "right_hip_yaw_joint"),
    (9, "right_knee_joint"),
    (10, "right_ankle_pitch_joint"),
    (11, "right_ankle_roll_joint"),
    (12, "waist_yaw_joint"),
    (13, "left_shoulder_pitch_joint"),
    (14, "left_shoulder_roll_joint"),
    (15, "left_shoulder_yaw_joint"),
    (16, "left_elbow_joint"),
    (17, "left_wrist_roll_joint"),
    (18, "right_shoulder_pitch_joint"),
    (19, "right_shoulder_roll_joint"),
    (20, "right_shoulder_yaw_joint"),
    (21, "right_elbow_joint"),
    (22, "right_wrist_roll_joint"),
]


def test_23dof_table_matches_the_mjcf_order(g1):
    assert list(enumerate(G1_23DOF_JOINT_NAMES)) == MJCF_23DOF_ORDER
    held = [n for n in JOINT_NAMES if n not in G1_23DOF_JOINT_NAMES]
    assert tuple(held) == HELD_JOINT_NAMES
    assert set(held) == {
        "waist_roll_joint",
        "waist_pitch_joint",
        *(f"{s}_wrist_{a}_joint" for s in ("left", "right") for a in ("pitch", "yaw")),
    }
    # The 23-DoF order is the 29-DoF model's kinematic-tree order with the six removed.
    assert [n for n in g1.joint_names if n not in held] == list(G1_23DOF_JOINT_NAMES)
    assert np.all(g1.default_joint_pos_rad[[JOINT_NAMES.index(n) for n in held]] == 0.0)


def _gmr_23(clip: MotionClip) -> dict:
    """The clip as a 23-DoF GMR / TWIST pickle (columns in the 23-DoF MJCF order)."""
    cols = [JOINT_NAMES.index(n) for _, n in MJCF_23DOF_ORDER]
    return {
        "fps": np.float64(clip.fps),
        "root_pos": clip.root_pos_w.copy(),
        "root_rot": quat_wxyz_to_xyzw(clip.root_quat_w),
        "dof_pos": clip.joint_pos[:, cols].astype(np.float32),
        "local_body_pos": np.zeros((clip.num_frames, 3, 3), np.float32),
        "link_body_list": ["pelvis", "torso_link", "left_wrist_roll_rubber_hand"],
    }


def _write_pickle(path: Path, obj) -> Path:
    path.write_bytes(pickle.dumps(obj, protocol=4))
    return path


def _assert_23dof_import(loaded: MotionClip, clip: MotionClip, g1) -> None:
    np.testing.assert_allclose(loaded.root_pos_w, clip.root_pos_w, atol=1e-12)
    np.testing.assert_allclose(loaded.root_quat_w, clip.root_quat_w, atol=1e-12)
    for j, name in enumerate(JOINT_NAMES):
        want = g1.default_joint_pos_rad[j] if name in HELD_JOINT_NAMES else clip.joint_pos[:, j]
        got = loaded.joint_pos[:, j]
        np.testing.assert_allclose(got, np.broadcast_to(want, got.shape), atol=1e-6, err_msg=name)
    assert loaded.metadata["source_dof"] == "23"
    assert loaded.metadata["held_joints"].split(",") == list(HELD_JOINT_NAMES)


def test_23dof_pickle_with_dof_23_joint_by_joint(tmp_path, clip, g1):
    path = _write_pickle(tmp_path / "walk23.pkl", _gmr_23(clip))
    _assert_23dof_import(load_motion(path, dof=23), clip, g1)
    _assert_23dof_import(load_gmr_pickle(path, dof=23), clip, g1)
    # Each 23-DoF column k lands on the model joint named in row k of the table, alone.
    for k, name in MJCF_23DOF_ORDER:
        data = _gmr_23(clip)
        data["dof_pos"] = np.zeros((T, 23))
        data["dof_pos"][:, k] = 0.05
        one = load_motion(_write_pickle(tmp_path / f"col{k}.pkl", data), dof=23)
        want = g1.default_joint_pos_rad.copy()
        want[[JOINT_NAMES.index(n) for _, n in MJCF_23DOF_ORDER]] = 0.0
        want[JOINT_NAMES.index(name)] = 0.05
        np.testing.assert_allclose(one.joint_pos, np.tile(want, (T, 1)), atol=1e-7, err_msg=name)


def test_23dof_pickle_with_its_own_joint_list(tmp_path, clip, g1):
    data = _gmr_23(clip)
    perm = np.random.default_rng(2).permutation(23)
    data["dof_pos"] = data["dof_pos"][:, perm]
    data["joint_names"] = [G1_23DOF_JOINT_NAMES[i] for i in perm]
    _assert_23dof_import(load_motion(_write_pickle(tmp_path / "named.pkl", data)), clip, g1)
    # A 29-joint list maps the 29 columns by name (no 23-DoF handling).
    full = {**_gmr_23(clip), "dof_pos": clip.joint_pos[:, ::-1].copy()}
    full["dof_names"] = list(JOINT_NAMES[::-1])
    loaded = load_motion(_write_pickle(tmp_path / "named29.pkl", full))
    np.testing.assert_allclose(loaded.joint_pos, clip.joint_pos, atol=1e-12)
    assert "source_dof" not in loaded.metadata


def test_23dof_bad_cases_say_what_to_pass(tmp_path, clip):
    path = _write_pickle(tmp_path / "walk23.pkl", _gmr_23(clip))
    with pytest.raises(
        MotionFormatError,
        match=r"walk23\.pkl: dof_pos has 23 joints, .*23-DoF G1.*--dof 23",
    ):
        load_motion(path)
    with pytest.raises(MotionFormatError, match=r"walk23\.pkl: .*23 joints.*--dof 29.*--dof 23"):
        load_motion(path, dof=29)
    data29 = {**_gmr_23(clip), "dof_pos": clip.joint_pos.copy()}
    path29 = _write_pickle(tmp_path / "walk29.pkl", data29)
    with pytest.raises(
        MotionFormatError, match=r"walk29\.pkl: the file has the 29 joints .*drop --dof 23"
    ):
        load_motion(path29, dof=23)
    with pytest.raises(
        MotionFormatError, match=r"wide\.pkl: dof_pos must have shape \[T, 29\] \(or \[T, 23\]"
    ):
        load_motion(_write_pickle(tmp_path / "wide.pkl", {**data29, "dof_pos": np.zeros((T, 25))}))
    listed = {**_gmr_23(clip), "joint_names": [*G1_23DOF_JOINT_NAMES[:-1], "wrist"]}
    with pytest.raises(MotionFormatError, match=r"unknown\.pkl: joint_names has joints .*'wrist'"):
        load_motion(_write_pickle(tmp_path / "unknown.pkl", listed), dof=23)
    short = {**_gmr_23(clip), "joint_names": list(G1_23DOF_JOINT_NAMES[:-1])}
    with pytest.raises(MotionFormatError, match=r"count\.pkl: joint_names names 22 joints"):
        load_motion(_write_pickle(tmp_path / "count.pkl", short))
    with pytest.raises(MotionError, match=r"dof must be one of \[23, 29\], got 27"):
        load_motion(path, dof=27)
    csv = tmp_path / "a.csv"
    csv.write_text("\n".join(",".join(["0"] * 36) for _ in range(3)))
    with pytest.raises(MotionFormatError, match=r"a\.csv: dof=23 \(--dof 23\) applies"):
        load_motion(csv, fps=30.0, dof=23)


def test_cli_import_23dof(tmp_path, clip, g1, capsys):
    src = _write_pickle(tmp_path / "walk23.pkl", _gmr_23(clip))
    out = tmp_path / "out"
    assert main(["motions", "import", str(src), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "walk23.pkl" in err and "23 joints" in err and "--dof 23" in err
    assert not out.exists()
    assert main(["motions", "import", str(src), "--dof", "23", "--out", str(out)]) == 0
    _assert_23dof_import(load_clip(out / "walk23.npz"), clip, g1)
    capsys.readouterr()
    assert main(["motions", "info", str(out / "walk23.npz")]) == 0
    assert "note: walk23: a 23-DoF clip; held at the default pose: waist_roll_joint," in (
        capsys.readouterr().out
    )


# --------------------------------------------------------------------------- --fps


def _mixed_sources(tmp_path: Path, clip: MotionClip) -> tuple[Path, Path]:
    """A CSV (no rate) and a 29-DoF pickle that stores its rate, 50 Hz."""
    rows = np.concatenate(
        [clip.root_pos_w, quat_wxyz_to_xyzw(clip.root_quat_w), clip.joint_pos], axis=1
    )
    csv = tmp_path / "a_csv.csv"
    csv.write_text("\n".join(",".join(f"{v:.9f}" for v in r) for r in rows) + "\n")
    pkl = _write_pickle(tmp_path / "b_pkl.pkl", {**_gmr_23(clip), "dof_pos": clip.joint_pos})
    return csv, pkl


def test_default_fps_applies_only_to_files_without_a_rate(tmp_path, clip):
    csv, pkl = _mixed_sources(tmp_path, clip)
    assert load_motion(csv, default_fps=60.0).fps == 60.0
    assert load_motion(pkl, default_fps=60.0).fps == FPS
    assert load_motion(csv, fps=30.0, default_fps=60.0).fps == 30.0  # fps wins
    with pytest.raises(MotionError, match="frame rate is 50 Hz but fps=60"):
        load_motion(pkl, fps=60.0)  # a strict fps is still checked
    with pytest.raises(MotionError, match=r"a_csv\.csv: CSV motions store no frame rate"):
        load_motion(csv)
    text = describe_paths([csv, pkl], default_fps=60.0)
    assert " 60.0 Hz" in text and " 50.0 Hz" in text
    written = import_motions([csv, pkl], tmp_path / "out", default_fps=60.0)
    assert [load_clip(p).fps for p in written] == [60.0, FPS]


def test_cli_fps_over_a_mix_for_info_import_and_mpc_complete(tmp_path, clip, capsys):
    csv, pkl = _mixed_sources(tmp_path, clip)
    assert main(["motions", "info", str(csv), str(pkl), "--fps", "60"]) == 0
    out = capsys.readouterr().out
    assert " 60.0 Hz" in out and " 50.0 Hz" in out
    assert (
        main(
            [
                "motions",
                "import",
                str(csv),
                str(pkl),
                "--fps",
                "60",
                "--out",
                str(tmp_path / "clips"),
            ]
        )
        == 0
    )
    assert load_clip(tmp_path / "clips" / "a_csv.npz").fps == 60.0
    assert load_clip(tmp_path / "clips" / "b_pkl.npz").fps == FPS
    capsys.readouterr()
    args = ["mpc", "complete", "--motions", str(csv), str(pkl), "--update-rate", "5", "--fps", "60"]
    assert main([*args, "--out", str(tmp_path / "guid"), "--workers", "1"]) == 0
    assert "2 clip(s) completed" in capsys.readouterr().out
    assert (
        main(
            [
                "mpc",
                "complete",
                "--motions",
                str(csv),
                "--update-rate",
                "5",
                "--out",
                str(tmp_path / "g2"),
            ]
        )
        == 2
    )
    assert "a_csv.csv: CSV motions store no frame rate" in capsys.readouterr().err


@pytest.mark.parametrize(
    "command",
    [["motions", c] for c in ("import", "info", "plot", "render")] + [["mpc", "complete"]],
)
def test_cli_help_says_what_fps_and_dof_do(command, capsys):
    with pytest.raises(SystemExit):
        main([*command, "--help"])
    flat = " ".join(capsys.readouterr().out.split())
    assert "files that store their own rate (npz, pickles) keep it" in flat
    assert "--dof {23,29}" in flat and "holosoma" in flat
