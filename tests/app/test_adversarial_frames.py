"""A bad frame is skipped alone in serve (its replay, the live estimator's catch-up, the whole-recording
re-run), with one log line per bad frame and no traceback (``tests/eval/test_adversarial_eval.py``: eval).

The truth each case is held to: the same recording with that frame removed (``support.copy_recording``).
Its β after every other frame, in the re-run and in the live estimator, is the same; the bad frame's row
of the re-run is NaN (nothing stepped, nothing scored).
"""

from __future__ import annotations

import logging
import threading
from pathlib import Path

import numpy as np
import pytest
from support import CORRUPTIONS, assert_one_bad_frame_line, copy_recording, damaged_copy, make_recording

N, K = 8, 3
"""Frames of the test recording, and the one damaged."""


@pytest.fixture(scope="module")
def intact(tmp_path_factory) -> Path:
    return make_recording(tmp_path_factory.mktemp("adv") / "intact", frames=N, width=64, height=48)


@pytest.fixture(scope="module")
def without_k(intact, tmp_path_factory) -> Path:
    return copy_recording(intact, tmp_path_factory.mktemp("adv") / "without_k", drop=(K,))


@pytest.fixture(scope="module")
def reference(without_k):
    """The recording without frame K: its re-run's β and the live β after its last frame."""
    from kinedepth_viz.app.session import ReplaySession
    from kinedepth_viz.app.tuning import Tuner

    s = ReplaySession.open(without_k, mesh_kind="collision")
    tuner = Tuner(s)
    try:
        res = tuner.wait(tuner.submit(s.config), timeout=120)
        live = s.result(N - 2).estimate.mean
    finally:
        tuner.stop()
        s.close()
    return res.beta, live


def damaged(intact: Path, tmp_path: Path, kind: str, frames: tuple[int, ...] = (K,)) -> Path:
    return damaged_copy(intact, tmp_path / "rec", kind, frames)


def run_app(app, frames: int) -> None:
    t = threading.Thread(target=app.run, kwargs={"max_frames": frames}, daemon=True)
    t.start()
    t.join(timeout=120)
    assert not t.is_alive(), "loop did not finish"


# ----------------------------------------------------------------------------- serve
@pytest.mark.parametrize("kind", CORRUPTIONS)
def test_serve_skips_a_bad_frame_alone(kind, intact, reference, tmp_path, caplog, monkeypatch):
    from kinedepth_viz.app.server import App
    from kinedepth_viz.app.session import ReplaySession
    from kinedepth_viz.io.recording.meta import FrameError

    monkeypatch.delenv("KINEDEPTH_VIZ_DEBUG", raising=False)
    ref_beta, ref_live = reference
    caplog.set_level(logging.WARNING)
    s = ReplaySession.open(damaged(intact, tmp_path, kind), mesh_kind="collision")
    try:
        # The live estimator's catch-up from a reset over frames 0..N-2 steps over frame K.
        np.testing.assert_allclose(s.result(N - 1).estimate.mean, ref_live, rtol=1e-12, atol=1e-12)
        with pytest.raises(FrameError):
            s.result(K)
        app = App(s, port=0, robot_meshes="collision")
        try:
            app.state.set_loop(False)
            run_app(app, N)
            assert (app.frames_shown, app.frames_skipped, app.frames_failed) == (N - 1, 1, 0)
            assert "**skipped** 1 unreadable frame" in app.controls.numbers.content
            res = app.tuner.wait(1, timeout=120)  # the opening re-run over the whole recording
            assert res is not None and res.skipped == (K,)
            keep = np.arange(N) != K
            np.testing.assert_allclose(res.beta[keep], ref_beta, rtol=1e-12, atol=1e-12)
            assert np.isnan(res.beta[K]).all() and np.isnan(res.scene_error_m[K])
            assert np.isfinite(res.scene_error_m[keep]).all()
        finally:
            app.stop()
    finally:
        s.close()
    assert_one_bad_frame_line(caplog.records, K, kind)
    assert len(s.bad_frames) == 1


def test_debug_env_logs_the_traceback(intact, tmp_path, caplog, monkeypatch):
    from kinedepth_viz.app.session import ReplaySession
    from kinedepth_viz.io.recording.meta import FrameError

    monkeypatch.setenv("KINEDEPTH_VIZ_DEBUG", "1")
    caplog.set_level(logging.WARNING)
    s = ReplaySession.open(damaged(intact, tmp_path, "truncated_png"), mesh_kind="collision")
    try:
        with pytest.raises(FrameError):
            s.result(K)
    finally:
        s.close()
    (record,) = [r for r in caplog.records if r.name.startswith("kinedepth_viz")]
    assert record.exc_info is not None and isinstance(record.exc_info[1], FrameError)


def test_serve_refuses_a_recording_without_one_good_frame(intact, tmp_path, capsys):
    from kinedepth_viz.cli.main import run

    rec = damaged(intact, tmp_path, "empty_file", frames=tuple(range(N)))
    assert run(["serve", "--data", str(rec), "--port", "0"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"kinedepth-viz: error: {rec}: none of its {N} frames can be read"], err


def test_export_skips_a_bad_frame_alone(intact, tmp_path, caplog):
    from kinedepth_viz.app.export import export_static

    caplog.set_level(logging.WARNING)
    rec = damaged(intact, tmp_path, "wrong_size")
    out = export_static(rec, tmp_path / "demo.viser", max_points=500)
    assert out.stat().st_size > 1000
    assert_one_bad_frame_line(caplog.records, K, "wrong_size")
