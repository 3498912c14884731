"""Tests of the observation sources shared by the benchmark, ``eval`` and pick-and-place: the
support-plane source reaches ``eval`` (a recording of an exact plane with exact disparity, where the
plane observations alone must recover the depth), and a plane source without a declared plane fails
with a clear message."""

from __future__ import annotations

import json

import numpy as np
import pytest

from kinedepth_viz.cli.main import run
from kinedepth_viz.eval.recording_eval import evaluate_recording
from kinedepth_viz.io.recording.reader import Recording
from kinedepth_viz.observe.sources import ObservationSources, SupportPlane
from kinedepth_viz.robot.keypoint_spec import load_keypoint_spec
from kinedepth_viz.robot.model import RobotModel

PLANE = SupportPlane(0.0, (-0.6, 1.2, -0.9, 0.9))


def test_plane_observations_are_the_recorded_plane_depth(tiny_plane_recording, panda: RobotModel) -> None:
    rec = Recording.open(tiny_plane_recording)
    robot = panda
    from kinedepth_viz.robot.keypoint_spec import DEFAULT_KEYPOINT_SPEC

    spec = load_keypoint_spec(DEFAULT_KEYPOINT_SPEC, link_names=robot.link_names)
    obs = ObservationSources(robot, spec, {"keypoints+plane"}, plane=PLANE).observe(
        rec[0].q, rec[0].camera, rec[0].depth_rel
    )
    both, kp = obs["keypoints+plane"], obs["keypoints"]
    assert set(obs) == {"keypoints", "keypoints+plane"}
    plane = slice(len(kp.depth_m), None)
    assert np.array_equal(both.depth_m[: len(kp.depth_m)], kp.depth_m, equal_nan=True)
    vis = both.visible[plane]
    assert vis.sum() >= 32
    # the recording's depth there is the same plane, and r = 1 / depth (bilinear on a smooth field)
    assert np.allclose(both.rel[plane][vis], 1.0 / both.depth_m[plane][vis], rtol=2e-3)


def test_eval_plane_preset_recovers_exact_disparity(tiny_plane_recording, tmp_path) -> None:
    res = evaluate_recording(
        tiny_plane_recording, ["kf_disparity_plane", "kf_disparity_slow"], oracles=False, support_plane=PLANE
    )
    # the plane samples alone give 1/Z = 1 r + 0 exactly: the filter converges to it from its prior
    a, b = res.methods["kf_disparity_plane"].final_beta
    assert a == pytest.approx(1.0, abs=0.02) and b == pytest.approx(0.0, abs=0.02)
    # the keypoint preset sees the (unrendered) robot's depths, which this recording does not show
    assert res.methods["kf_disparity_plane"].scene_error_m < 0.5 * res.methods["kf_disparity_slow"].scene_error_m


def test_eval_plane_preset_needs_a_declared_plane(tiny_plane_recording, tmp_path, capsys, panda: RobotModel) -> None:
    with pytest.raises(ValueError, match="no scenario in the recording to take the support plane from"):
        evaluate_recording(tiny_plane_recording, ["kf_disparity_plane"], oracles=False)
    out = tmp_path / "e.json"
    assert (
        run(
            [
                "eval",
                "--data",
                str(tiny_plane_recording),
                "--method",
                "kf_disparity_kp_plane",
                "--json",
                str(out),
                "--no-progress",
                "--no-oracles",
            ]
        )
        == 1
    )
    assert "eval --support-plane TOP_Z X0 X1 Y0 Y1" in capsys.readouterr().err
    assert (
        run(
            [
                "eval",
                "--data",
                str(tiny_plane_recording),
                "--method",
                "kf_disparity_kp_plane",
                "--json",
                str(out),
                "--no-progress",
                "--no-oracles",
                "--support-plane",
                "0",
                *map(str, PLANE.region_xy_m),
            ]
        )
        == 0
    )
    assert "kf_disparity_kp_plane" in json.loads(out.read_text())["methods"]
    with pytest.raises(ValueError, match="x0 < x1"):
        SupportPlane(0.0, (1.0, 0.0, -1.0, 1.0))
    with pytest.raises(ValueError, match="unknown observation source"):
        ObservationSources(panda, (), {"lidar"})
