"""serve-live --record: a 60-frame live session from a video file, written as it runs, replayed exactly.

Truth is what the live session itself used, captured at its source: the depth model's output array
for each frame (a wrapper around the real ONNX model), the frame's RGB, q and t (``on_frame``), and the
β the live estimator produced. The replay (``ReplaySession``, the core of ``serve --data``) must give
the same β sequence, exactly (same float64 inputs through the same code), and the recording must hold
depth_rel bit for bit. The crash path kills a real ``serve-live --record`` process mid-run.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

pytest.importorskip("onnx")
from support import REPO_ROOT, build_mean_model  # noqa: E402

from kinedepth_viz.core.camera import PinholeCamera
from kinedepth_viz.io.live import JointTrajectory, LiveSource
from kinedepth_viz.io.mde.onnx import OnnxDepthModel
from kinedepth_viz.io.outputs import OutputError
from kinedepth_viz.io.recording.journal import JOURNAL, recover_partial
from kinedepth_viz.io.recording.meta import RecordingError
from kinedepth_viz.io.recording.reader import Recording
from kinedepth_viz.robot.model import PANDA_HOME_Q

W, H, FPS, N = 96, 72, 20.0, 60
PORTS = iter(range(8300, 8350))


def synthetic_rgb(k: int) -> np.ndarray:
    """Frame k: smooth stripes drifting over time (relative depth varies over the image and the frames)."""
    y, x = np.mgrid[0:H, 0:W].astype(np.float64)
    chans = [128 + 100 * np.sin(x / 7.0 + 0.15 * k + c) * np.cos(y / 9.0 - 0.05 * k) for c in range(3)]
    return np.clip(np.stack(chans, -1), 0, 255).astype(np.uint8)


def joint_q(t: np.ndarray) -> np.ndarray:
    """(T, 8) joint angles: the home pose with a slow sinusoid per joint."""
    t = np.asarray(t, dtype=np.float64)[:, None]
    return PANDA_HOME_Q[None] + 0.15 * np.sin(2 * np.pi * 0.3 * t + np.arange(8)[None])


def camera() -> PinholeCamera:
    return PinholeCamera.look_at([1.6, 0.6, 0.9], [0.3, 0.0, 0.35], width=W, height=H, fx=0.9 * W)


class RecordingModel:
    """The real ONNX model, keeping a copy of every map it hands out (what the estimator got)."""

    def __init__(self, model: OnnxDepthModel) -> None:
        self.model, self.outputs = model, []
        self.cache_key = model.cache_key

    def predict(self, rgb: np.ndarray) -> np.ndarray:
        out = self.model.predict(rgb)
        self.outputs.append(np.array(out, dtype=np.float32, copy=True))
        return out


@pytest.fixture(scope="module")
def files(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("live_record")
    video = d / "video.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), FPS, (W, H))
    assert writer.isOpened()
    for k in range(N):
        writer.write(cv2.cvtColor(synthetic_rgb(k), cv2.COLOR_RGB2BGR))
    writer.release()
    t = np.linspace(0.0, N / FPS, 4 * N + 1)
    np.savez(d / "joints.npz", t=t, q=joint_q(t))
    cam = camera()
    (d / "calib.json").write_text(
        json.dumps({"K": cam.K.tolist(), "width": W, "height": H, "T_cam_base": cam.T_cam_base.tolist()})
    )
    return {
        "dir": d,
        "video": video,
        "joints": d / "joints.npz",
        "calib": d / "calib.json",
        "model": build_mean_model(d / "m.onnx"),
    }


@pytest.fixture(scope="module")
def session(files) -> dict:
    """One recorded 60-frame live session: what it showed, and the recording it left."""
    from kinedepth_viz.app.live import serve_live

    model = RecordingModel(OnnxDepthModel(files["model"]))
    src = LiveSource(files["video"], camera(), JointTrajectory.load(files["joints"]), model=model)
    shown: list = []
    out = files["dir"] / "rec"
    app = serve_live(src, method="kf", port=next(PORTS), record=out, on_frame=shown.append, record_source="test")
    return {"app": app, "shown": shown, "model": model, "out": out}


def test_sixty_live_frames_replay_with_identical_beta_and_depth(session) -> None:
    from kinedepth_viz.app.config import EstimatorConfig
    from kinedepth_viz.app.session import ReplaySession

    app, shown, model, out = session["app"], session["shown"], session["model"], session["out"]
    assert app.frames_shown == N and app.frames_failed == 0 and len(model.outputs) == N
    assert out.is_dir() and not (out.parent / "rec.partial").exists() and not (out / JOURNAL).exists()
    rec = Recording.open(out)
    assert len(rec) == N and rec.meta.has_rel and rec.meta.source == "test"
    for i, res in enumerate(shown):
        f = rec[i]
        # bit for bit: the model's float32 map as the estimator got it, the decoded RGB, q and t
        assert f.depth_rel.dtype == np.float32 and f.depth_rel.tobytes() == model.outputs[i].tobytes()
        assert np.array_equal(f.rgb, res.rgb) and f.q.tobytes() == np.asarray(res.q, np.float64).tobytes()
        assert f.t == res.t == pytest.approx(i / FPS)
    np.testing.assert_array_equal(rec.meta.camera.K, camera().K)
    np.testing.assert_array_equal(rec.meta.camera.T_cam_base, camera().T_cam_base)

    live_beta = [r.estimate for r in shown]
    assert all(e is not None and e.num_used > 0 for e in live_beta)  # keypoints seen, the filter stepped
    assert np.ptp([e.mean for e in live_beta], axis=0).max() > 0  # β moves: the comparison can fail
    replay = ReplaySession.open(out, config=EstimatorConfig(method="kf"))
    try:
        for i, live in enumerate(live_beta):
            est = replay.result(i).estimate
            assert np.array_equal(est.mean, live.mean), (i, est.mean, live.mean)  # exact, not approx
            assert np.array_equal(est.cov, live.cov), i
    finally:
        replay.close()


def test_existing_output_is_refused_before_the_camera_opens(files, session, capsys) -> None:
    from kinedepth_viz.cli.main import run

    base = [
        "serve-live",
        str(files["video"]),
        "--calib",
        str(files["calib"]),
        "--mde-onnx",
        str(files["model"]),
        "--joints-from",
        str(files["joints"]),
        "--port",
        str(next(PORTS)),
    ]
    before = sorted(p.name for p in session["out"].iterdir())
    assert run([*base, "--record", str(session["out"])]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--record" in err[0] and "--force" in err[0], err
    assert sorted(p.name for p in session["out"].iterdir()) == before  # untouched
    assert run([*base, "--record", str(files["video"])]) == 2  # an input
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "input" in err[0], err
    partial = files["dir"] / "other.partial"
    partial.mkdir()
    (partial / "meta.json").write_text("{}")
    assert run([*base, "--record", str(files["dir"] / "other")]) == 2  # a crashed session's frames are kept
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--recover" in err[0] and (partial / "meta.json").exists(), err


def test_killed_session_recovers_its_complete_frames(files, session, tmp_path, capsys, monkeypatch) -> None:
    """A real serve-live --record process killed mid-run; then a half-written frame and a damaged one."""
    out = tmp_path / "crash"
    partial = tmp_path / "crash.partial"
    argv = [
        sys.executable,
        "-m",
        "kinedepth_viz.cli.main",
        "serve-live",
        str(files["video"]),
        "--calib",
        str(files["calib"]),
        "--mde-onnx",
        str(files["model"]),
        "--joints-from",
        str(files["joints"]),
        "--port",
        str(next(PORTS)),
        "--fps",
        "10",
        "--record",
        str(out),
    ]
    env = {**os.environ, "PYTHONPATH": str(REPO_ROOT)}
    proc = subprocess.Popen(argv, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and proc.poll() is None:
            j = partial / JOURNAL
            if j.exists() and j.read_text().count("\n") >= 8:
                break
            time.sleep(0.05)
        assert proc.poll() is None, proc.stderr.read().decode()
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        proc.stderr.close()
    assert not out.exists() and partial.is_dir()
    n = (partial / JOURNAL).read_text().count("\n")
    assert 8 <= n < N
    # The frame after the last journal line, cut short; and a damaged depth map in the middle.
    (partial / "rgb" / f"{n:06d}.png").write_bytes(b"\x89PNG\r\n\x1a\n half")
    with open(partial / JOURNAL, "a") as f:
        f.write(f'{{"k": {n}, "t": 0.')
    (partial / "depth_rel" / "000003.npz").write_bytes(b"PK\x03\x04 damaged")
    with pytest.raises(RecordingError, match="partial"):
        Recording.open(partial)

    from kinedepth_viz.cli.main import run

    served = []
    monkeypatch.setattr("kinedepth_viz.app.serve.serve", lambda data, **kw: served.append(data))
    assert run(["serve", "--data", str(partial), "--recover", "--port", str(next(PORTS))]) == 0
    err = capsys.readouterr().err
    assert f"recovered {n - 1} frames into {out} (2 dropped)" in err, err
    assert "frame 3: depth_rel/000003.npz" in err and f"frame {n}: no journal line" in err
    assert served == [str(out)] and not partial.exists()

    rec, ref = Recording.open(out), Recording.open(session["out"])
    keep = [k for k in range(n) if k != 3]
    assert len(rec) == len(keep)
    for new, old in enumerate(keep):  # the same frames as the clean session's, bit for bit, renumbered
        a, b = rec[new], ref[old]
        assert a.t == b.t and a.q.tobytes() == b.q.tobytes() and np.array_equal(a.rgb, b.rgb)
        assert a.depth_rel.tobytes() == b.depth_rel.tobytes()

    with pytest.raises(RecordingError, match="no partial recording"):
        recover_partial(partial)
    partial.mkdir()
    (partial / "meta.json").write_text((out / "meta.json").read_text())
    with pytest.raises(OutputError, match="force"):
        recover_partial(partial)  # the recording is there: only with force


def test_clean_close_drops_a_frame_cut_short(tmp_path) -> None:
    """Ctrl-C inside a frame's write: close keeps the frames written whole, the files of the cut one go."""
    from kinedepth_viz.core.types import Frame
    from kinedepth_viz.io.recording.journal import JournaledWriter
    from kinedepth_viz.io.recording.meta import RecordingMeta

    cam = camera()
    meta = RecordingMeta(cam, FPS, tuple("abcdefgh"), "panda", "", {}, has_rel=True, has_gt=False, has_seg=False)
    w = JournaledWriter(tmp_path / "r", meta)
    rel = np.random.default_rng(0).random((H, W), dtype=np.float32)
    for k in range(3):
        w.append(Frame(index=k, t=k / FPS, rgb=synthetic_rgb(k), q=np.full(8, 0.1 * k), camera=cam, depth_rel=rel + k))
    (w.partial_path / "rgb" / "000003.png").write_bytes(b"\x89PNG cut")  # frame 3: only part of it written
    w.close()
    rec = Recording.open(tmp_path / "r")
    assert len(rec) == 3 and sorted(os.listdir(tmp_path / "r" / "rgb")) == [f"00000{k}.png" for k in range(3)]
    assert rec[2].depth_rel.tobytes() == (rel + 2).tobytes() and rec[2].q.tolist() == [0.2] * 8
