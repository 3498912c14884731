"""import-lerobot: a LeRobot v3 dataset written here (two episodes in one mp4 per camera) read back.

Truth is what was written: the joint states (float32 in the parquet: q must equal them exactly, mapped
by name), the timestamps, and the frames before encoding. H.264 / AV1 at crf 12 with 4:2:0 chroma keeps
these synthetic stripes within a mean absolute error of 6 and a maximum of 60 per channel (measured:
about 3 and 21); each imported frame must also be nearer to its own source frame than to either
neighbour, so a frame taken one off (a wrong from_timestamp or match) fails.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("pyarrow")
pytest.importorskip("av")

from kinedepth_viz.cli.main import run  # noqa: E402
from kinedepth_viz.core.camera import PinholeCamera  # noqa: E402
from kinedepth_viz.io.lerobot.dataset import LeRobotError, read_info  # noqa: E402
from kinedepth_viz.io.lerobot.importer import import_lerobot  # noqa: E402
from kinedepth_viz.io.lerobot.writer import LeRobotEpisode, write_lerobot_dataset  # noqa: E402
from kinedepth_viz.io.recording.reader import Recording  # noqa: E402
from kinedepth_viz.robot.model import PANDA_HOME_Q  # noqa: E402

W, H, FPS = 96, 72, 20.0
LENGTHS = (12, 15)
FRONT, WRIST = "observation.images.front", "observation.images.wrist"
ARM = [f"panda_joint{i}" for i in range(1, 8)]
STATE_NAMES = [*ARM, "gripper_width"]
JOINTS_ARG = [*ARM, "panda_finger_joint1"]
MEAN_TOL, MAX_TOL = 6.0, 60


def stripes(k: int, phase: float) -> np.ndarray:
    y, x = np.mgrid[0:H, 0:W].astype(np.float64)
    chans = [128 + 100 * np.sin(x / 7.0 + 0.35 * k + c + phase) * np.cos(y / 9.0 - 0.1 * k) for c in range(3)]
    return np.clip(np.stack(chans, -1), 0, 255).astype(np.uint8)


def episodes() -> list[LeRobotEpisode]:
    out, k0 = [], 0
    for e, n in enumerate(LENGTHS):
        k = np.arange(k0, k0 + n)
        state = np.zeros((n, 8))
        state[:, :7] = PANDA_HOME_Q[:7] + 0.1 * np.sin(0.3 * k[:, None] + np.arange(7))
        state[:, 7] = 0.02 + 0.01 * e
        images = {FRONT: np.stack([stripes(i, 0.0) for i in k]), WRIST: np.stack([stripes(i, 2.0)[::-1] for i in k])}
        out.append(LeRobotEpisode(images=images, state=state, task=f"task {e}"))
        k0 += n
    return out


def write_calib(path: Path, width: int = W, height: int = H) -> Path:
    cam = PinholeCamera.look_at([1.6, 0.6, 0.9], [0.3, 0.0, 0.35], width=width, height=height, fx=0.9 * width)
    path.write_text(
        json.dumps({"K": cam.K.tolist(), "width": width, "height": height, "T_cam_base": cam.T_cam_base.tolist()})
    )
    return path


@pytest.fixture(scope="module")
def data(tmp_path_factory: pytest.TempPathFactory) -> dict:
    d = tmp_path_factory.mktemp("lerobot")
    eps = episodes()
    root = write_lerobot_dataset(d / "ds", eps, fps=FPS, state_names=STATE_NAMES, codec="libx264")
    return {"dir": d, "root": root, "episodes": eps, "calib": write_calib(d / "calib.json")}


def check_import(rec: Recording, ep: LeRobotEpisode, key: str) -> None:
    n = len(ep.state)
    assert len(rec) == n and not rec.meta.has_rel and rec.meta.fps == FPS
    names = rec.meta.joint_names
    want_q = np.asarray(ep.state, dtype=np.float32).astype(np.float64)  # what the parquet holds
    np.testing.assert_array_equal(rec.joint_trajectory()[:, [names.index(j) for j in JOINTS_ARG]], want_q)
    np.testing.assert_allclose(rec.timestamps(), np.arange(n) / FPS, atol=1e-6)  # float32 timestamps
    src = ep.images[key].astype(np.int16)
    for i in range(n):
        rgb = rec[i].rgb.astype(np.int16)
        err = np.abs(rgb - src[i])
        assert err.mean() < MEAN_TOL and err.max() <= MAX_TOL, (i, err.mean(), err.max())
        for j in (i - 1, i + 1):  # nearer its own frame than a neighbour: the match is not one off
            if 0 <= j < n:
                assert err.mean() < np.abs(rgb - src[j]).mean(), (i, j)


def test_layout_is_lerobot_v3(data) -> None:
    import av
    import pyarrow.parquet as pq

    root = data["root"]
    info = read_info(root)
    assert info.version == "v3.0" and set(info.video_keys) == {FRONT, WRIST}
    ep = pq.read_table(root / "meta/episodes/chunk-000/file-000.parquet").to_pydict()
    assert ep["episode_index"] == [0, 1] and ep["length"] == list(LENGTHS)
    assert ep["dataset_from_index"] == [0, 12] and ep["dataset_to_index"] == [12, 27]
    assert ep[f"videos/{FRONT}/from_timestamp"] == [0.0, 12 / FPS] and ep[f"videos/{FRONT}/to_timestamp"][1] == 27 / FPS
    rows = pq.read_table(root / "data/chunk-000/file-000.parquet")
    assert rows.num_rows == 27 and rows.column("episode_index").to_pylist() == [0] * 12 + [1] * 15
    with av.open(str(root / f"videos/{FRONT}/chunk-000/file-000.mp4")) as c:  # both episodes in one file
        s = c.streams.video[0]
        assert s.codec_context.name == "h264" and sum(1 for _ in c.decode(s)) == 27


def test_second_episode_of_a_shared_h264_file(data, tmp_path, capsys) -> None:
    out = tmp_path / "rec"
    argv = ["import-lerobot", str(data["root"]), "--episode", "1", "--camera", FRONT, "--calib", str(data["calib"])]
    code = run([*argv, "--state-joints", ",".join(ARM) + ",panda_finger_joint1", "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 0, err
    assert f"wrote 15 frames (20 fps) of episode 1 from {data['root']}/videos/{FRONT}" in err, err
    rec = Recording.open(out)
    check_import(rec, data["episodes"][1], FRONT)
    np.testing.assert_array_equal(rec.meta.camera.K, json.loads(data["calib"].read_text())["K"])
    # the other camera, the first episode, names given one by one
    rep = import_lerobot(
        data["root"], tmp_path / "wrist", episode=0, camera_key=WRIST, state_joints=JOINTS_ARG, calib=data["calib"]
    )
    assert rep.max_time_offset_s < 1e-6
    check_import(Recording.open(rep.path), data["episodes"][0], WRIST)
    # no depth_rel: serving it asks for a model, as an imported ROS bag does
    assert run(["serve", "--data", str(out), "--port", "8349"]) == 1
    assert "recording has no relative depth: pass --mde hf:DIR or --mde onnx:FILE" in capsys.readouterr().err
    # an existing --out, and one inside the dataset: refused before anything is read
    assert run([*argv, "--state-joints", *JOINTS_ARG, "--out", str(out)]) == 2
    assert "--force" in capsys.readouterr().err
    assert run([*argv, "--state-joints", *JOINTS_ARG, "--out", str(data["root"] / "rec")]) == 2
    assert "inside the input DATASET_DIR" in capsys.readouterr().err


def test_av1_dataset(tmp_path) -> None:
    from av.codec.codec import Codec

    try:
        Codec("libsvtav1", "w")
    except Exception:
        pytest.skip("PyAV's FFmpeg has no AV1 encoder")
    eps = [LeRobotEpisode(images={FRONT: e.images[FRONT]}, state=e.state) for e in episodes()]
    root = write_lerobot_dataset(tmp_path / "av1", eps, fps=FPS, state_names=STATE_NAMES, codec="libsvtav1")
    assert read_info(root).features[FRONT]["info"]["video.codec"] == "av1"
    rep = import_lerobot(
        root,
        tmp_path / "rec",
        episode=1,
        camera_key=FRONT,
        state_joints=JOINTS_ARG,
        calib=write_calib(tmp_path / "c.json"),
    )
    check_import(Recording.open(rep.path), eps[1], FRONT)


def _one_error(capsys, argv: list[str]) -> str:
    assert run(argv) == 1
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("kinedepth-viz: error: "), lines
    return lines[0]


def test_bad_input_is_one_line_naming_the_file(data, tmp_path, capsys) -> None:
    root, calib = data["root"], data["calib"]

    def argv(ds: Path = root, episode: str = "0", c: Path = calib, joints: list[str] = JOINTS_ARG, key: str = FRONT):
        return [
            "import-lerobot",
            str(ds),
            "--episode",
            episode,
            "--camera",
            key,
            "--calib",
            str(c),
            "--state-joints",
            *joints,
            "--out",
            str(tmp_path / "out"),
        ]

    old = tmp_path / "v21"
    shutil.copytree(root, old)
    info = json.loads((old / "meta/info.json").read_text())
    (old / "meta/info.json").write_text(json.dumps(info | {"codebase_version": "v2.1"}))
    line = _one_error(capsys, argv(old))
    assert f"{old}/meta/info.json: codebase_version v2.1: only LeRobot v3" in line

    cut = tmp_path / "cut"
    shutil.copytree(root, cut)
    mp4 = cut / f"videos/{FRONT}/chunk-000/file-000.mp4"
    mp4.write_bytes(mp4.read_bytes()[: mp4.stat().st_size // 2])
    line = _one_error(capsys, argv(cut, episode="1"))
    assert str(mp4) in line, line

    line = _one_error(capsys, argv(episode="5"))
    assert f"{root}/meta/episodes: episode 5 not in the dataset (episodes 0..1)" in line

    line = _one_error(capsys, argv(c=write_calib(tmp_path / "big.json", 640, 480)))
    assert f"{tmp_path}/big.json: calibration is 640x480, the video {root}/videos/{FRONT}" in line and "96x72" in line

    line = _one_error(capsys, argv(joints=ARM))  # 7 names for 8 entries
    assert "observation.state has 8 entries (names: panda_joint1" in line and "--state-joints gives 7" in line

    line = _one_error(capsys, argv(key="observation.images.top"))
    assert "no video feature 'observation.images.top'" in line and FRONT in line

    pose = write_lerobot_dataset(
        tmp_path / "pose",
        [LeRobotEpisode(images={FRONT: e.images[FRONT]}, state=e.state[:, :7]) for e in data["episodes"]],
        fps=FPS,
        state_names=["x", "y", "z", "roll", "pitch", "yaw", "gripper"],
    )
    line = _one_error(capsys, argv(pose, joints=[*ARM[:6], "-"]))
    assert f"{pose}/data/chunk-000/file-000.parquet: observation.state (names: x, y, z, roll" in line
    assert "looks like an end-effector pose" in line and "--state-key" in line
    assert not (tmp_path / "out").exists()
    with pytest.raises(LeRobotError, match="not joint"):
        import_lerobot(root, tmp_path / "o2", episode=0, camera_key=FRONT, state_joints=[*ARM, "nope"], calib=calib)


def test_missing_extra_names_it(data, tmp_path, monkeypatch) -> None:
    import sys

    monkeypatch.setitem(sys.modules, "pyarrow.parquet", None)  # import fails as if pyarrow were not installed
    with pytest.raises(LeRobotError, match=r"needs the 'lerobot' extra: pip install 'kinedepth-viz\[lerobot\]'"):
        import_lerobot(
            data["root"], tmp_path / "r", episode=0, camera_key=FRONT, state_joints=JOINTS_ARG, calib=data["calib"]
        )
    monkeypatch.setitem(sys.modules, "av", None)
    from kinedepth_viz.io.lerobot.video import frame_times

    with pytest.raises(LeRobotError, match="needs the 'lerobot' extra"):
        frame_times(data["root"] / "x.mp4", 0.0, 1.0)
