"""A recording's ``meta.json`` against an adversary: impossible or non-finite values are refused in one
line naming the recording and the field; ``joint_names`` are honoured (q matched by name)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from support import PANDA_JOINTS, make_recording

from kinedepth_viz.io.recording.meta import RecordingError
from kinedepth_viz.io.recording.reader import Recording

N = 6


@pytest.fixture(scope="module")
def intact(tmp_path_factory) -> Path:
    return make_recording(tmp_path_factory.mktemp("meta") / "intact", frames=N, width=64, height=48)


def edited(intact: Path, dst: Path, edit) -> Path:
    shutil.copytree(intact, dst)
    meta = json.loads((dst / "meta.json").read_text())
    edit(meta)
    (dst / "meta.json").write_text(json.dumps(meta))  # allow_nan: writes Infinity / NaN as JSON5 does
    return dst


def set_joints(rec: Path, *, names: list[str] | None = None, columns: list[int] | None = None) -> None:
    """Replace ``joint_names`` and / or reorder the columns of q in ``joints.npz``."""
    if names is not None:
        meta = json.loads((rec / "meta.json").read_text())
        meta["joint_names"] = names
        (rec / "meta.json").write_text(json.dumps(meta))
    if columns is not None:
        with np.load(rec / "joints.npz") as z:
            t, q = z["t"], z["q"]
        np.savez(rec / "joints.npz", t=t, q=q[:, columns])


def eval_json(rec: Path, out: Path) -> tuple[int, dict | None]:
    from kinedepth_viz.cli.main import run

    code = run(["eval", "--data", str(rec), "--json", str(out), "--method", "kf", "--no-progress"])
    return code, json.loads(out.read_text()) if out.exists() else None


def one_error_line(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("kinedepth-viz: error: "), err
    return err[0][len("kinedepth-viz: error: ") :]


# ----------------------------------------------------------------------------- impossible values
def _cam(key, value):
    def edit(m):
        m["camera"][key] = value

    return edit


def _enc(key, value):
    def edit(m):
        m["encoding"][key] = value

    return edit


def _top(key, value):
    def edit(m):
        m[key] = value

    return edit


def _K(i, j, value):
    def edit(m):
        m["camera"]["K"][i][j] = value

    return edit


@pytest.mark.parametrize(
    "case, edit, message",
    [
        ("depth_gt_unit_m Infinity", _enc("depth_gt_unit_m", float("inf")), "encoding.depth_gt_unit_m: inf outside"),
        ("depth_gt_unit_m 0", _enc("depth_gt_unit_m", 0), "encoding.depth_gt_unit_m: expected a positive number"),
        ("depth_gt_unit_m < 0", _enc("depth_gt_unit_m", -1e-4), "encoding.depth_gt_unit_m: expected a positive"),
        ("depth_gt_unit_m 1e9", _enc("depth_gt_unit_m", 1e9), "encoding.depth_gt_unit_m: 1000000000.0 outside"),
        ("fps Infinity", _top("fps", float("inf")), "fps: must be finite and > 0"),
        ("fps 1e9", _top("fps", 1e9), "fps: 1000000000.0 outside 0.001..1000 Hz"),
        ("fps negative", _top("fps", -30), "fps: must be finite and > 0"),
        ("K NaN", _K(0, 0, float("nan")), "camera.K: not finite (nan)"),
        ("K Infinity", _K(1, 2, float("inf")), "camera.K: not finite (inf)"),
        ("K last row", _K(2, 2, 0.0), "camera.K: not a pinhole matrix"),
        ("T_cam_base NaN", lambda m: m["camera"]["T_cam_base"][0].__setitem__(3, float("nan")), "camera.T_cam_base"),
        ("width 100000", _cam("width", 100_000), "meta.json: camera: image size 100000x48 px outside the limits"),
        ("num_frames 1e12", _top("num_frames", 10**12), "num_frames: 1000000000000 beyond the limit of 100000"),
        ("joint_names twice", _top("joint_names", [*PANDA_JOINTS[:-1], PANDA_JOINTS[0]]), "'panda_joint1' given more"),
    ],
)
def test_impossible_metadata_is_refused_in_one_line(case, edit, message, intact, tmp_path, capsys):
    rec = edited(intact, tmp_path / "rec", edit)
    with pytest.raises(RecordingError) as e:
        Recording.open(rec)
    text = str(e.value)
    assert "\n" not in text and text.startswith(f"{rec}: meta.json: ") and message in text, text
    code, out = eval_json(rec, tmp_path / "e.json")  # the CLI: one line, no JSON written
    assert code == 1 and out is None
    assert message in one_error_line(capsys)


# ----------------------------------------------------------------------------- joint_names
@pytest.fixture(scope="module")
def intact_eval(intact, tmp_path_factory) -> dict:
    code, d = eval_json(intact, tmp_path_factory.mktemp("meta") / "intact.json")
    assert code == 0
    return d


def numbers(d: dict) -> dict:
    return {m: (v["final_beta"], v["scene_error_m"], v["keypoint_error_m"]) for m, v in d["methods"].items()}


def test_joints_in_another_order_give_the_same_numbers(intact, intact_eval, tmp_path):
    """Names and q columns permuted together: q is matched by name, every number is unchanged."""
    perm = [3, 0, 7, 1, 5, 2, 6, 4]
    rec = shutil.copytree(intact, tmp_path / "rec")
    set_joints(rec, names=[PANDA_JOINTS[k] for k in perm], columns=perm)
    r = Recording.open(rec)
    r.use_joint_order(PANDA_JOINTS)
    np.testing.assert_array_equal(r.joint_trajectory(), Recording.open(intact).joint_trajectory())
    np.testing.assert_array_equal(r[2].q, Recording.open(intact)[2].q)
    code, d = eval_json(rec, tmp_path / "e.json")
    assert code == 0 and numbers(d) == numbers(intact_eval)


def test_swapped_names_are_read_by_name_not_position(intact, intact_eval, tmp_path):
    """joint_names 1 and 2 swapped over the same q: the result is that of q's columns swapped."""
    names = list(PANDA_JOINTS)
    names[0], names[1] = names[1], names[0]
    renamed = shutil.copytree(intact, tmp_path / "renamed")
    set_joints(renamed, names=names)
    moved = shutil.copytree(intact, tmp_path / "moved")
    set_joints(moved, columns=[1, 0, 2, 3, 4, 5, 6, 7])
    code_a, a = eval_json(renamed, tmp_path / "a.json")
    code_b, b = eval_json(moved, tmp_path / "b.json")
    assert code_a == code_b == 0
    assert numbers(a) == numbers(b) and numbers(a) != numbers(intact_eval)


@pytest.mark.parametrize(
    "case, names, columns, message",
    [
        (
            "unknown joint",
            [*PANDA_JOINTS[:-1], "gripper_joint"],
            None,
            "'gripper_joint' not actuated joint(s) of the robot; the robot's joint(s) 'panda_finger_joint1' missing",
        ),
        (
            "missing joint",
            list(PANDA_JOINTS[:-1]),
            list(range(7)),
            "the robot's joint(s) 'panda_finger_joint1' missing",
        ),
    ],
)
def test_unknown_or_missing_joint_names_fail_in_one_line(case, names, columns, message, intact, tmp_path, capsys):
    from kinedepth_viz.app.session import ReplaySession, SessionError

    rec = shutil.copytree(intact, tmp_path / "rec")
    set_joints(rec, names=names, columns=columns)
    code, out = eval_json(rec, tmp_path / "e.json")
    assert code == 1 and out is None
    line = one_error_line(capsys)
    assert line.startswith(f"{rec}: meta.json joint_names: ") and message in line, line
    with pytest.raises(SessionError) as e:
        ReplaySession.open(rec, mesh_kind="collision")
    assert str(e.value) == line
