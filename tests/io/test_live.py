"""Live input: a video written here played through OpenCV's capture, joints from the hook, ONNX depth.

Truth is computed another way: the tiny ONNX model is the channel mean of the normalised image
(ReduceMean), so a flat-colour frame has the closed-form depth mean_c((v_c / 255 - mean_c) / std_c);
joint angles come from hooks whose values are known per call or per time.
"""

from __future__ import annotations

import logging
from pathlib import Path

import cv2
import numpy as np
import pytest

pytest.importorskip("onnx")
from support import build_mean_model  # noqa: E402

from kinedepth_viz.core.camera import PinholeCamera
from kinedepth_viz.io.calibration import CalibrationError, load_calibration
from kinedepth_viz.io.live import JointTrajectory, LiveSource, LiveSourceError
from kinedepth_viz.io.mde.onnx import OnnxDepthModel
from kinedepth_viz.robot.model import PANDA_HOME_Q

W, H, FPS, N = 64, 48, 10.0, 6
MEAN = np.array([0.485, 0.456, 0.406])
STD = np.array([0.229, 0.224, 0.225])


def colour(k: int) -> tuple[int, int, int]:
    """RGB of flat frame k."""
    return (40 + 20 * k, 120, 200 - 15 * k)


def expected_rel(rgb: tuple[float, float, float]) -> float:
    return float(np.mean((np.asarray(rgb) / 255.0 - MEAN) / STD))


def write_video(path: Path, n: int = N, size: tuple[int, int] = (W, H)) -> Path:
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), FPS, size)
    assert writer.isOpened()
    for k in range(n):
        rgb = np.empty((size[1], size[0], 3), np.uint8)
        rgb[:] = colour(k)
        writer.write(cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    writer.release()
    return path


def camera(width: int = W, height: int = H) -> PinholeCamera:
    return PinholeCamera.look_at([1.6, 0.6, 0.9], [0.3, 0.0, 0.35], width=width, height=height, fx=0.9 * width)


@pytest.fixture(scope="module")
def files(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("live")
    return {"model": build_mean_model(d / "mean.onnx"), "video": write_video(d / "video.avi"), "dir": d}


@pytest.fixture(scope="module")
def model(files: dict[str, Path]) -> OnnxDepthModel:
    return OnnxDepthModel(files["model"])


def test_video_through_capture_with_callable_hook(files, model) -> None:
    calls: list[int] = []

    def driver() -> np.ndarray:
        calls.append(len(calls))
        return PANDA_HOME_Q + 0.01 * len(calls)

    with LiveSource(str(files["video"]), camera(), driver, model=model) as src:
        assert src.kind == "file" and src.meta.has_rel and not src.meta.has_gt
        frames = list(src)
    assert len(frames) == N and len(calls) == N
    for k, f in enumerate(frames):
        assert f.index == k and f.t == pytest.approx(k / FPS)
        assert f.depth_rel.shape == (H, W) and f.depth_rel.dtype == np.float32
        np.testing.assert_allclose(f.q, PANDA_HOME_Q + 0.01 * (k + 1))
        # MJPG is lossy: compare with the closed form of the decoded pixels, and with the written colour.
        np.testing.assert_allclose(f.depth_rel, expected_rel(f.rgb.reshape(-1, 3).mean(0)), atol=0.03)
        assert float(f.depth_rel.mean()) == pytest.approx(expected_rel(colour(k)), abs=0.05)


def test_joint_file_interpolated_and_nan_frames_skipped(files, model, caplog) -> None:
    # Joint samples cover frames 1..4 only (t in [0.1, 0.4]); q linear in t, sampled at odd times.
    t = np.array([0.1, 0.25, 0.4])
    q = PANDA_HOME_Q[None] + np.outer(t, np.linspace(0.1, 0.8, 8))
    path = files["dir"] / "joints.csv"
    names = [f"j{i}" for i in range(8)]
    rows = ["t," + ",".join(names)] + [",".join(f"{x:.17g}" for x in (ti, *qi)) for ti, qi in zip(t, q)]
    path.write_text("\n".join(rows) + "\n")
    traj = JointTrajectory.load(path)
    assert traj.joint_names == tuple(names)
    with caplog.at_level(logging.WARNING, logger="kinedepth_viz.io.live"):
        with LiveSource(files["video"], camera(), traj, model=model) as src:
            frames = list(src)
    assert src.frames_grabbed == N and src.frames_skipped == 2
    assert sum("not finite" in r.message for r in caplog.records) == 2
    assert [f.index for f in frames] == [0, 1, 2, 3]
    for f, k in zip(frames, (1, 2, 3, 4)):
        assert f.t == pytest.approx(k / FPS)
        np.testing.assert_allclose(f.q, PANDA_HOME_Q + (k / FPS) * np.linspace(0.1, 0.8, 8), atol=1e-12)
        assert float(f.depth_rel.mean()) == pytest.approx(expected_rel(colour(k)), abs=0.05)


def test_joint_reader_protocol_and_npz(files, model) -> None:
    class Driver:
        def __init__(self) -> None:
            self.n = 0

        def read(self) -> tuple[float, np.ndarray]:
            self.n += 1
            return 100.0 + self.n, PANDA_HOME_Q

    drv = Driver()
    with LiveSource(files["video"], camera(), drv, model=model, joint_names=tuple("abcdefgh")) as src:
        f = src.read()
    assert f is not None and drv.n == 1 and src.last_joint_t == 101.0
    np.savez(files["dir"] / "j.npz", t=np.array([0.0, 1.0]), q=np.zeros((2, 3)))
    np.testing.assert_allclose(JointTrajectory.load(files["dir"] / "j.npz").at(0.5), np.zeros(3))


def test_wrong_joint_count_raises(files, model) -> None:
    with LiveSource(files["video"], camera(), lambda: np.zeros(3), model=model, joint_names=tuple("abcdefgh")) as src:
        with pytest.raises(LiveSourceError, match="3 values for 8 joints"):
            src.read()


def test_size_mismatch_error_or_resize(files, model) -> None:
    with LiveSource(files["video"], camera(32, 24), lambda: PANDA_HOME_Q, model=model) as src:
        with pytest.raises(LiveSourceError, match="64x48 frames, calibration is 32x24: pass resize=True"):
            src.read()
    with LiveSource(files["video"], camera(32, 24), lambda: PANDA_HOME_Q, model=model, resize=True) as src:
        f = src.read()
    assert f.rgb.shape == (24, 32, 3) and f.depth_rel.shape == (24, 32)
    with LiveSource(files["video"], camera(40, 40), lambda: PANDA_HOME_Q, model=model, resize=True) as src:
        with pytest.raises(LiveSourceError, match="recalibrate"):
            src.read()


def test_capture_that_does_not_open(tmp_path, model) -> None:
    with pytest.raises(LiveSourceError, match="cannot open stream"):
        LiveSource(str(tmp_path / "missing.avi"), camera(), lambda: PANDA_HOME_Q, model=model)
    with pytest.raises(LiveSourceError, match="cannot open camera device 97"):
        LiveSource("97", camera(), lambda: PANDA_HOME_Q, model=model)
    bad = tmp_path / "not_a_video.avi"
    bad.write_bytes(b"garbage" * 100)
    with pytest.raises(LiveSourceError, match="cannot open video file"):
        LiveSource(str(bad), camera(), lambda: PANDA_HOME_Q, model=model)


def test_load_calibration(tmp_path) -> None:
    cam = camera()
    path = tmp_path / "calib.toml"
    rows = lambda m: "[" + ", ".join("[" + ", ".join(repr(float(x)) for x in r) + "]" for r in m) + "]"  # noqa: E731
    path.write_text(f"K = {rows(cam.K)}\nwidth = {W}\nheight = {H}\nT_cam_base = {rows(cam.T_cam_base)}\n")
    got = load_calibration(path)
    np.testing.assert_array_equal(got.K, cam.K)
    np.testing.assert_allclose(got.T_cam_base, cam.T_cam_base, atol=1e-12)
    assert (got.width, got.height) == (W, H)
    path.write_text(f"T_cam_base = {rows(cam.T_cam_base)}\n")
    with pytest.raises(CalibrationError, match="needs K, width and height"):
        load_calibration(path)


def test_serve_live_headless_stops_cleanly(files, model) -> None:
    from kinedepth_viz.app.live import serve_live

    started = []
    src = LiveSource(files["video"], camera(), lambda: PANDA_HOME_Q, model=model)
    app = serve_live(src, method="kf", port=0, max_frames=4, on_start=started.append)
    assert started == [app]
    assert app.frames_shown == 4 and app.frames_failed == 0
    res = app.last_result
    assert res is not None and res.index == 3 and res.depth_gt_m is None
    assert res.estimate is not None and res.estimate.num_used > 0  # keypoints seen, estimator stepped
    assert res.depth_rel.shape[0] <= H and res.cloud_points.shape[1] == 3
    assert not app.controls.frame.visible and not app.controls.speed.visible
    assert not src._cap.isOpened()  # the source was closed


def test_serve_live_cli(files, capsys) -> None:
    from kinedepth_viz.cli.main import run

    cam = camera()
    calib = files["dir"] / "calib.json"
    import json

    calib.write_text(json.dumps({"K": cam.K.tolist(), "width": W, "height": H, "T_cam_base": cam.T_cam_base.tolist()}))
    joints = files["dir"] / "joints_all.npz"
    np.savez(joints, t=np.array([0.0, 10.0]), q=np.stack([PANDA_HOME_Q, PANDA_HOME_Q]))
    code = run(
        [
            "serve-live",
            str(files["video"]),
            "--calib",
            str(calib),
            "--mde-onnx",
            str(files["model"]),
            "--joints-from",
            str(joints),
            "--port",
            "0",
            "--max-frames",
            "3",
        ]
    )
    out = capsys.readouterr()
    assert code == 0, out.err
    assert "live file" in out.out and "showed 3 frames (0 failed, 0 skipped" in out.err
    code = run(
        [
            "serve-live",
            str(files["dir"] / "nope.avi"),
            "--calib",
            str(calib),
            "--mde-onnx",
            str(files["model"]),
            "--joints-from",
            str(joints),
            "--port",
            "0",
        ]
    )
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 1 and len(err) == 1 and "cannot open" in err[0]
