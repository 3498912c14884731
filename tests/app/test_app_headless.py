"""The app without a browser: the replay core against independent geometry, the loop, robustness.

Recordings are written with ``support.make_recording`` (``RecordingWriter``): the Panda at known
joint angles, a camera looking at it and, as ground truth, the table plane z = 0 (closed-form depth
per pixel), with relative depth = 1 / GT (exact disparity) so the regressor has something to fit.
"""

from __future__ import annotations

import threading
import time
from pathlib import Path

import numpy as np
import pytest
from support import DEMO, decode_viser_window, make_recording, plane_depth

from kinedepth_viz.io.recording.writer import RecordingWriter


@pytest.fixture(scope="module")
def rec(tmp_path_factory) -> Path:
    return make_recording(tmp_path_factory.mktemp("app") / "rec", frames=8)


@pytest.fixture(scope="module")
def rec_nogt(tmp_path_factory) -> Path:
    return make_recording(tmp_path_factory.mktemp("app") / "rec_nogt", frames=4, gt=False)


@pytest.fixture(scope="module")
def session(rec):
    from kinedepth_viz.app.session import ReplaySession

    s = ReplaySession.open(str(rec))  # the CLI passes the path as typed: a str
    yield s
    s.close()


def run_app(app, frames: int) -> None:
    t = threading.Thread(target=app.run, kwargs={"max_frames": frames}, daemon=True)
    t.start()
    t.join(timeout=60)
    assert not t.is_alive(), "loop did not finish"


# ----------------------------------------------------------------------------- opening
def test_missing_or_invalid_recording_fails_before_server(tmp_path, capsys):
    from kinedepth_viz.app.session import ReplaySession, SessionError
    from kinedepth_viz.cli.main import run

    with pytest.raises(SessionError) as e:
        ReplaySession.open(tmp_path / "nope")
    assert "\n" not in str(e.value)
    (tmp_path / "bad").mkdir()
    (tmp_path / "bad" / "meta.json").write_text("{not json")
    for target in (tmp_path / "nope", tmp_path / "bad"):
        code = run(["serve", "--data", str(target), "--port", "0"])
        err = capsys.readouterr().err.strip().splitlines()
        assert code != 0 and len(err) == 1 and err[0].startswith("kinedepth-viz: error:"), err
    assert run(["serve", "--data", str(tmp_path / "nope"), "--method", "bogus"]) == 2


# ----------------------------------------------------------------------------- geometry of one frame
def test_cloud_matches_camera_backprojection_of_pipeline_depth(session):
    """The cloud equals PinholeCamera.depth_to_points of pipeline.metric_depth on the full image."""
    from kinedepth_viz.app.config import DisplayConfig
    from kinedepth_viz.core.pipeline import metric_depth

    session.reset()
    res = session.result(0, DisplayConfig(max_points=5_000, max_depth_m=20.0, hide_rel_floor=False))
    frame = session.frame(0)
    full, _ = metric_depth(frame.depth_rel, res.estimate)
    p_ref, idx = session.camera.depth_to_points(full, stride=res.stride)
    assert len(res.cloud_points) <= 5_000 and res.cloud_points.dtype == np.float32
    np.testing.assert_allclose(res.cloud_points, p_ref, atol=1e-4)
    np.testing.assert_array_equal(res.cloud_colors, frame.rgb[idx[:, 0], idx[:, 1]])


def test_light_read_skips_ground_truth_but_matches_the_full_frame(session):
    light, full = session.reader.frame_light(2), session.frame(2)
    assert light.depth_gt_m is None and full.depth_gt_m is not None  # the light path, not a fallback
    assert np.array_equal(light.rgb, full.rgb) and np.array_equal(light.depth_rel, full.depth_rel)


def test_max_depth_drops_far_points_from_every_cloud(session):
    """Points deeper than max_depth_m (camera z) are dropped; the rest equal the unfiltered cloud's."""
    from kinedepth_viz.app.config import DisplayConfig

    kw = dict(max_points=5_000, show_gt_cloud=True, show_baseline_cloud=True, hide_rel_floor=False)
    session.reset()
    full = session.result(0, DisplayConfig(max_depth_m=20.0, **kw))
    cut = session.result(0, DisplayConfig(max_depth_m=2.0, **kw))
    R, t = session.camera.T_cam_base[:3, :3], session.camera.T_cam_base[:3, 3]
    for a, b in (
        (full.cloud_points, cut.cloud_points),
        (full.gt_points, cut.gt_points),
        (full.baseline_points, cut.baseline_points),
    ):
        z_a = a @ R[2] + t[2]
        assert (z_a > 2.0 + 1e-3).any(), "the test scene has nothing beyond 2.0 m"
        np.testing.assert_allclose(b, a[z_a <= 2.0 + 1e-4][: len(b)], atol=1e-5)
        assert abs(len(b) - int((z_a <= 2.0).sum())) <= 2  # float32 rounding at the boundary
        assert (b @ R[2] + t[2] <= 2.0 + 1e-4).all()
    assert cut.estimate is full.estimate  # same frame again: no second estimator step


def test_no_surface_pixels_are_hidden(session):
    """The test scene clips the plane at 4 m (rel = 1/4, its minimum): exactly those pixels go."""
    from kinedepth_viz.app.config import DisplayConfig
    from kinedepth_viz.app.pixels import REL_FLOOR_FRACTION

    session.reset()
    res = session.result(0, DisplayConfig(max_points=5_000, max_depth_m=20.0, show_baseline_cloud=True))
    plane = plane_depth(session.camera)[:: res.stride, :: res.stride]
    rel = 1.0 / np.minimum(plane, 4.0)  # the recording's relative depth, in closed form
    surface = rel > 0.25 + REL_FLOOR_FRACTION * (rel.max() - 0.25) + 1e-6
    assert 0 < surface.sum() < surface.size
    assert len(res.cloud_points) == surface.sum()
    assert 0 < len(res.baseline_points) <= surface.sum()  # the affine fit may also give Z <= 0 (dropped)


def test_estimated_keypoints_lie_on_their_pixel_rays(session):
    session.reset()
    res = session.result(0)
    ok = np.isfinite(res.kp_estimated).all(axis=1)
    assert ok.any()
    uv, z = session.camera.project(res.kp_estimated[ok])
    np.testing.assert_allclose(uv, res.obs.uv_px[ok], atol=1e-6)
    assert np.all(z > 0)
    # The error against the analytic GT plane is |Ẑ - plane depth| at the nearest pixel.
    gt = plane_depth(session.camera)
    col, row = np.floor(res.obs.uv_px[ok] + 0.5).astype(int).T
    np.testing.assert_allclose(res.kp_error_m[ok], np.abs(z - np.minimum(gt[row, col], 4.0)), atol=1e-4)


def test_sigma_and_error_colour_modes(session):
    from kinedepth_viz.app.config import DisplayConfig

    for mode in ("sigma", "error"):
        session.reset()
        res = session.result(
            0, DisplayConfig(color_mode=mode, max_points=2_000, show_gt_cloud=True, show_baseline_cloud=True)
        )
        assert res.cloud_colors.shape == res.cloud_points.shape
        assert res.gt_points is not None and res.baseline_points is not None


# ----------------------------------------------------------------------------- the loop
def test_loop_runs_frames_on_free_port_and_stops(session):
    from kinedepth_viz.app.server import App

    app = App(session, port=0)
    try:
        assert app.port > 0
        run_app(app, 6)
        assert app.frames_shown == 6 and app.frames_failed == 0
        assert app.error_views_visible()
        gen, res = app.tuner.latest()
        res = app.tuner.wait(max(gen, 1), timeout=30)
        assert res is not None and res.beta.shape == (len(session), 3)
        assert res.kp_error_m is not None and np.isfinite(res.scene_error_m).all()
    finally:
        app.stop()


def test_no_ground_truth_hides_error_views(rec_nogt):
    from kinedepth_viz.app.config import DisplayConfig
    from kinedepth_viz.app.server import App
    from kinedepth_viz.app.session import ReplaySession

    s = ReplaySession.open(rec_nogt)
    app = App(s, port=0, display=DisplayConfig(color_mode="error", show_gt_cloud=True))
    try:
        assert not app.error_views_visible()
        assert "error" not in app.controls.color_mode.options
        run_app(app, 3)
        assert app.frames_shown == 3
        assert app.last_result.kp_error_m is None and app.last_result.scene_error_m is None
        res = app.tuner.wait(1, timeout=30)
        assert res is not None and res.kp_error_m is None
    finally:
        app.stop()


@pytest.mark.parametrize(
    "changes",
    [
        {"sigma_o": 1e300, "sigma_t": 0.0, "sigma0": float("nan")},
        {"sigma_o": -1.0, "sigma_t": float("inf"), "sigma0": 1e-300, "tau": -5, "lstm_lr": 1e9},
        {"method": "bogus", "regressor": "nope"},
        {"method": "kf", "regressor": "power"},  # a KF needs a family linear in β: rejected, old one kept
    ],
)
def test_extreme_settings_do_not_break_the_loop(session, changes):
    from kinedepth_viz.app.config import LOG10_RANGES
    from kinedepth_viz.app.server import App

    app = App(session, port=0)
    try:
        cfg = app.state.update_config(**changes)
        for key, (lo, hi) in LOG10_RANGES.items():
            assert 10**lo <= getattr(cfg, key) <= 10**hi
        run_app(app, 3)
        assert app.frames_shown + app.frames_failed == 3 and app.frames_shown >= 1
        assert np.all(np.isfinite(app.last_result.cloud_points))
    finally:
        app.stop()


def test_a_failing_frame_is_skipped_and_the_loop_goes_on(session, monkeypatch):
    from kinedepth_viz.app.server import App

    app = App(session, port=0)
    real = session.result

    def flaky(i, display=None):
        if i == 1:
            raise RuntimeError("boom")
        return real(i, display)

    monkeypatch.setattr(session, "result", flaky)
    try:
        run_app(app, 4)
        assert app.frames_failed == 1 and app.frames_shown == 3
    finally:
        app.stop()
        monkeypatch.undo()

    # An estimator exception inside a frame: logged, the frame still drawn with the previous β.
    session.reset()
    session.result(0)
    monkeypatch.setattr(session.estimator, "step", lambda obs: (_ for _ in ()).throw(ValueError("bad")))
    res = session.result(1)
    assert res.estimate is None and np.isfinite(res.cloud_points).all() and len(res.cloud_points) > 0


def test_newer_tuning_request_wins(session):
    from kinedepth_viz.app.config import EstimatorConfig
    from kinedepth_viz.app.tuning import Tuner

    tuner = Tuner(session)
    try:
        tuner.submit(EstimatorConfig(sigma_o=1e-1))
        gen = tuner.submit(EstimatorConfig(sigma_o=1e-4))
        res = tuner.wait(gen, timeout=30)
        assert res is not None and res.config.sigma_o == pytest.approx(1e-4)
        assert tuner.latest()[0] == gen
    finally:
        tuner.stop()


def test_static_export_writes_a_viser_file(rec, tmp_path):
    from kinedepth_viz.app.export import export_static

    out = export_static(rec, tmp_path / "demo.viser", max_points=2_000, max_frames=3, client_dir=tmp_path)
    assert out.stat().st_size > 10_000
    assert (tmp_path / "index.html").stat().st_size > 100_000


# ----------------------------------------------------------------------------- clients
def _client(port: int, seconds: float, out: list) -> None:
    """Connect like a browser, keep every decoded message for ``seconds``, then drop the connection."""
    import asyncio

    import viser
    import websockets

    async def main() -> None:
        async with websockets.connect(
            f"ws://127.0.0.1:{port}", subprotocols=[f"viser-v{viser.__version__}"], max_size=None
        ) as ws:
            loop = asyncio.get_running_loop()
            end = loop.time() + seconds
            while (left := end - loop.time()) > 0:
                try:
                    out.extend(decode_viser_window(await asyncio.wait_for(ws.recv(), timeout=left)))
                except TimeoutError:
                    break

    asyncio.run(main())


def test_clients_connecting_and_dropping_do_not_stop_the_loop(session):
    """Five short-lived clients in a row, then two at once: frames keep coming, none fails."""
    from kinedepth_viz.app.server import App

    app = App(session, port=0, robot_meshes="collision")
    stop = threading.Event()
    loop = threading.Thread(target=app.run, kwargs={"stop_event": stop}, daemon=True)
    loop.start()
    try:
        first: list = []
        _client(app.port, 1.5, first)
        theme = [m for m in first if m.get("type") == "ThemeConfigurationMessage"]
        assert theme and theme[-1]["show_share_button"] is False, "the Share button would reach outside"
        shown = [app.frames_shown]
        for _ in range(5):
            _client(app.port, 0.3, [])
            shown.append(app.frames_shown)
        assert all(b > a for a, b in zip(shown, shown[1:])), f"loop stalled while clients came and went: {shown}"
        both: tuple[list, list] = ([], [])
        ts = [threading.Thread(target=_client, args=(app.port, 1.5, b)) for b in both]
        for t in ts:
            t.start()
        for t in ts:
            t.join(timeout=30)
        for msgs in both:  # each client got the scene and several cloud updates
            updates = [
                m for m in msgs if m.get("type") == "SceneNodeUpdateMessage" and m.get("name") == "/cloud/metric"
            ]
            assert len(updates) >= 2, "a client received no stream of metric-cloud updates"
        assert app.frames_shown > shown[-1] and app.frames_failed == 0 and loop.is_alive()
        deadline = time.monotonic() + 10
        while app.server.get_clients() and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not app.server.get_clients()  # every dropped connection was cleaned up
    finally:
        stop.set()
        loop.join(timeout=10)
        app.stop()


# ----------------------------------------------------------------------------- support-plane observations


@pytest.fixture(scope="module")
def sim_rec(tmp_path_factory) -> Path:
    """The first 12 frames of the simulator demo recording (its meta keeps the scenario, hence the table)."""
    from kinedepth_viz.io.recording.reader import Recording

    src = Recording.open(DEMO)
    out = tmp_path_factory.mktemp("app") / "sim12"
    with RecordingWriter(out, src.meta) as w:
        for i in range(12):
            w.append(src[i])
    return out


def _step_all(estimator, observations) -> np.ndarray:
    estimator.reset()
    return np.array([estimator.step(o).mean for o in observations])


def _table_plane(path: Path):
    """The support plane ``serve`` offers for a simulator recording: its scenario's table top."""
    from kinedepth_viz.io.recording.reader import Recording
    from kinedepth_viz.sim.scenario import recording_support_plane

    return recording_support_plane(Recording.open(path).meta.scenario_toml)


def test_keypoints_plus_plane_observes_the_table_and_lowers_the_scene_error(sim_rec):
    from kinedepth_viz.app.config import EstimatorConfig
    from kinedepth_viz.app.session import ReplaySession

    s = ReplaySession.open(sim_rec, support_plane=_table_plane(sim_rec))
    try:
        assert s.observation_choices == ("keypoints", "keypoints+plane")
        m = len(s.spec)
        errors, betas = {}, {}
        for src in ("keypoints", "keypoints+plane"):
            s.set_config(EstimatorConfig(observations=src))
            res = [s.result(i) for i in range(len(s))]
            errors[src] = np.mean([r.scene_error_m for r in res[3:]])
            betas[src] = res[-1].estimate.mean
            for r in res:  # keypoint errors and views stay at the M keypoints
                assert r.obs.num_keypoints == m and r.kp_error_m.shape == (m,)
        kp, both = s.cached(5).obs, s.estimator_obs(5, "keypoints+plane")
        assert both.num_keypoints == m + 64
        np.testing.assert_array_equal(both.rel[:m], kp.rel)  # keypoints first, unchanged
        # The plane samples lie on the scenario's table top (back-projected with their depth), and
        # their depth is the simulator's ground truth there (nothing stands on the table near them).
        pts = s.result(5).plane_points
        assert pts is not None and len(pts) >= 32
        assert np.abs(pts[:, 2] - s.plane_obs.plane.top_z).max() < 1e-6
        vis = both.visible[m:]
        gt = s.frame(5).depth_gt_m
        uv = np.round(both.uv_px[m:][vis]).astype(int)
        gt_at = gt[np.clip(uv[:, 1], 0, gt.shape[0] - 1), np.clip(uv[:, 0], 0, gt.shape[1] - 1)]
        assert np.median(np.abs(gt_at - both.depth_m[m:][vis])) < 0.01
        assert not np.allclose(betas["keypoints"], betas["keypoints+plane"])
        assert errors["keypoints+plane"] < errors["keypoints"], errors
    finally:
        s.close()


def test_rerun_with_plane_equals_stepping_frame_by_frame(sim_rec):
    from kinedepth_viz.app.config import EstimatorConfig, build_estimator
    from kinedepth_viz.app.session import ReplaySession
    from kinedepth_viz.app.tuning import Tuner
    from kinedepth_viz.observe.sources import ObservationSources

    s = ReplaySession.open(sim_rec, support_plane=_table_plane(sim_rec))
    tuner = Tuner(s)
    try:
        cfg = EstimatorConfig(observations="keypoints+plane")
        res = tuner.wait(tuner.submit(cfg), timeout=60)
        res_kp = tuner.wait(tuner.submit(EstimatorConfig()), timeout=60)
        assert res is not None and res_kp is not None and res.config.observations == "keypoints+plane"
        # The same frames through a fresh ObservationSources, seeded per frame as the app does.
        plane = _table_plane(sim_rec)
        obs = []
        for i in range(len(s)):
            f = s.frame(i)
            src = ObservationSources(
                s.robot, s.spec, {"keypoints+plane"}, plane=plane, plane_rng=np.random.default_rng([0, i])
            )
            obs.append(src.observe(f.q, f.camera, f.depth_rel)["keypoints+plane"])
        want = _step_all(build_estimator(cfg), obs)
        np.testing.assert_allclose(res.beta, want, rtol=1e-9, atol=1e-12)
        assert not np.allclose(res_kp.beta, want)  # the tuner did use the plane samples
        s.set_config(cfg)  # the live path (catching up over skipped frames) agrees too
        np.testing.assert_allclose(s.result(len(s) - 1).estimate.mean, want[-1], rtol=1e-9, atol=1e-12)
        assert np.isfinite(res.scene_error_m).all() and np.isfinite(res.kp_error_m).all()
    finally:
        tuner.stop()
        s.close()


def test_no_support_plane_is_not_offered_and_the_server_keeps_running(rec):
    from kinedepth_viz.app.config import EstimatorConfig
    from kinedepth_viz.app.server import App
    from kinedepth_viz.app.session import ReplaySession, SessionError

    with pytest.raises(SessionError, match="--support-plane"):
        ReplaySession.open(rec, config=EstimatorConfig(observations="keypoints+plane"))
    s = ReplaySession.open(rec)
    assert s.observation_choices == ("keypoints",) and s.plane_obs is None
    app = App(s, port=0)
    try:
        assert tuple(app.controls.observations.options) == ("keypoints",)
        assert "--support-plane" in app.controls.observations_note.content
        app.tuner.wait(1, timeout=60)  # the opening re-run, whose plot refresh would replace the message below
        run_app(app, 1)
        app.state.update_config(observations="keypoints+plane")  # as a stale or forged browser message
        run_app(app, 4)
        assert app.frames_shown == 4 and app.frames_failed == 0
        assert "settings rejected" in app.controls.rerun_info.content
        assert "--support-plane" in app.controls.rerun_info.content
        assert s.config.observations == "keypoints"
        # the rejected value is not kept: the next change applies on top of what the session runs
        assert app.state.config == s.config
        app.state.update_config(sigma_o=0.01)
        run_app(app, 6)  # max_frames counts all frames shown: 2 more
        assert s.config.sigma_o == pytest.approx(0.01) and s.config.observations == "keypoints"
    finally:
        app.stop()


def test_declared_support_plane_matches_the_ground_truth_plane(rec):
    """The synthetic recording's GT is the plane z = 0: a declared plane there gives its depth."""
    from kinedepth_viz.app.session import ReplaySession
    from kinedepth_viz.observe.sources import SupportPlane

    s = ReplaySession.open(rec, support_plane=SupportPlane(0.0, (-0.3, 1.0, -0.6, 0.6)))
    try:
        assert s.observation_choices == ("keypoints", "keypoints+plane")
        m = len(s.spec)
        o = s.estimator_obs(2, "keypoints+plane")
        vis = o.visible[m:]
        assert vis.sum() >= 32
        gt = plane_depth(s.camera)
        uv = o.uv_px[m:][vis]
        iu, iv = np.floor(uv[:, 0]).astype(int), np.floor(uv[:, 1]).astype(int)
        # The samples sit at pixel centres: the GT pixel there has the same plane depth.
        np.testing.assert_allclose(o.depth_m[m:][vis], gt[iv, iu], rtol=1e-4)
    finally:
        s.close()


def test_serve_support_plane_argument():
    from kinedepth_viz.cli import main as cli
    from kinedepth_viz.observe.sources import SupportPlane

    args = cli.build_parser().parse_args(["serve", "--data", "x", "--support-plane", "0.1", "-0.3", "1", "-0.6", "0.6"])
    assert args.support_plane == SupportPlane(0.1, (-0.3, 1.0, -0.6, 0.6))
    assert cli.build_parser().parse_args(["serve", "--data", "x"]).support_plane is None
    # An empty rectangle fails in one line before anything opens.
    assert cli.run(["serve", "--data", "/nonexistent", "--support-plane", "0", "1", "0", "-1", "1"]) == 2
