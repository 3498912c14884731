"""Scenario files and the `generate` command, end to end through the CLI function."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from kinedepth_viz.cli.main import run
from kinedepth_viz.io.recording.reader import Recording
from kinedepth_viz.sim.generate import Simulation
from kinedepth_viz.sim.mde_sim import MdeErrorParams
from kinedepth_viz.sim.scenario import default_scenario, default_scenario_text, load_scenario, with_overrides
from kinedepth_viz.sim.scenario_parse import parse_scenario
from kinedepth_viz.sim.scenario_spec import (
    CAMERA_PRESETS,
    CameraSpec,
    LightSpec,
    RoomSpec,
    ScenarioError,
    TrajectorySpec,
)


def test_dump_scenario_parses_back_to_the_default(capsys):
    assert run(["generate", "--dump-scenario"]) == 0
    text = capsys.readouterr().out
    assert text == default_scenario_text()
    assert "#" in text  # commented
    parsed = parse_scenario(text)
    assert parsed == default_scenario()
    # the code defaults (missing keys) equal the file's values
    empty = parse_scenario("")
    assert empty.camera == parsed.camera == CameraSpec()
    assert empty.trajectory == parsed.trajectory == TrajectorySpec()
    assert empty.mde == parsed.mde == MdeErrorParams()
    assert empty.room == parsed.room == RoomSpec() and empty.light == parsed.light == LightSpec()
    assert parsed.room.enabled and parsed.table.texture == "wood"
    for name, preset in CAMERA_PRESETS.items():  # the preset list is generated into the comments
        assert f"{name!r}" in text and f"{preset.width}x{preset.height}" in text
    assert (empty.frames, empty.fps, empty.seed, empty.table) == (parsed.frames, parsed.fps, parsed.seed, parsed.table)
    assert {o.material for o in parsed.objects} >= {"diffuse", "reflective", "transparent"}
    assert {"cup", "marker"} <= {o.name for o in parsed.objects}


def test_intrinsics_as_K_and_camera_pose():
    s = parse_scenario(
        "[camera]\nwidth = 64\nheight = 48\nK = [[50.0, 0, 31.5], [0, 55.0, 23.5], [0, 0, 1]]\n"
        "eye = [1.0, 0.0, 0.5]\ntarget = [0.0, 0.0, 0.5]\n"
    )
    cam = s.camera.to_camera()
    np.testing.assert_allclose(cam.K, [[50, 0, 31.5], [0, 55, 23.5], [0, 0, 1]])
    uv, z = cam.project(np.array([[0.0, 0.0, 0.5]]))
    np.testing.assert_allclose(uv[0], [31.5, 23.5], atol=1e-9)
    assert np.isclose(z[0], 1.0)
    scaled = with_overrides(s, width=128, height=96).camera.to_camera()
    np.testing.assert_allclose(scaled.K, cam.scaled(2.0).K)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("[camera]\nfx = -1.0\n", "bad.toml: camera.fx: must be > 0"),
        ("[camera]\nwidth = 1.5\n", "bad.toml: camera.width: must be an integer"),
        ("[camera]\nfocal = 3.0\n", "bad.toml: camera.focal: unknown key"),
        ("[camera]\neye = [1, 2]\n", "bad.toml: camera.eye: must have 3 numbers"),
        ("frames = 0\n", "bad.toml: frames: must be > 0"),
        ("[mde]\ngamma = 5.0\n", "bad.toml: mde.gamma: must be in [0.5, 2]"),
        ("[mde]\nprofile = 'soft'\n", "bad.toml: mde.profile: must be one of 'calibrated', 'harsh'"),
        ("[mde]\nnoise = 1.0\n", "bad.toml: mde.noise: unknown key"),
        (
            "[[objects]]\nname = 'a'\nkind = 'cone'\nsize = [1]\nposition = [0, 0, 0]\n",
            "bad.toml: objects[0].kind: must be one of",
        ),
        (
            "[[objects]]\nname = 'a'\nkind = 'box'\nsize = [1, 1]\nposition = [0, 0, 0]\n",
            "bad.toml: objects[0].size: must have 3 numbers",
        ),
        ("[[objects]]\nname = 'a'\nkind = 'box'\nsize = [1, 1, 1]\n", "bad.toml: objects[0].position: is required"),
        (
            "[[objects]]\nname = 'a'\nkind = 'box'\nsize = [1, 1, 1]\nposition = [0, 0, 0]\nmaterial = 'glass'\n",
            "bad.toml: objects[0].material: must be one of",
        ),
        ("[trajectory]\nkind = 'pick_place'\n", "bad.toml: trajectory.pick_object: no object named 'marker'"),
        ("frames = [\n", "bad.toml: invalid TOML"),
        ("[camera]\npreset = 'kinect_v1'\n", "bad.toml: camera.preset: must be one of 'kinect_320x240'"),
        ("[camera]\npreset = 'kinect_nfov'\nfx = 500.0\n", "bad.toml: camera.fx: give either preset or"),
        ("[room]\nenabled = 1\n", "bad.toml: room.enabled: must be true or false"),
        ("[room]\nfloor_z = 0.2\n", "bad.toml: room.floor_z: must be below the table's underside"),
        ("[room]\nback_wall_x = -0.1\n", "bad.toml: room.back_wall_x: must lie behind the table"),
        ("[room]\nfront_wall_x = 1.2\n", "bad.toml: room.front_wall_x: must lie beyond the table and the camera"),
        ("[room]\nside_walls_y = [-0.5, 1.8]\n", "bad.toml: room.side_walls_y: must be [right, left]"),
        ("[room]\nceiling_z = 0.3\n", "bad.toml: room.ceiling_z: must be above the camera"),
        ("[room]\nfloor_texture = 'carpet'\n", "bad.toml: room.floor_texture: must be one of"),
        ("[room]\nwindow = true\n", "bad.toml: room.window: unknown key"),
        ("[room]\nback_wall_x = -6.0\n", "bad.toml: room.back_wall_x: the room's farthest corner is"),
        ("[light]\nambient = 1.5\n", "bad.toml: light.ambient: must be <= 0.95"),
        (
            "[[objects]]\nname = 'floor'\nkind = 'box'\nsize = [1, 1, 1]\nposition = [0, 0, 0]\n",
            "bad.toml: objects[0].name: must be a non-empty name other than",
        ),
    ],
)
def test_bad_scenario_gives_one_line_error(tmp_path, capsys, text, message):
    bad = tmp_path / "bad.toml"
    bad.write_text(text)
    with pytest.raises(ScenarioError) as exc:
        parse_scenario(text, source="bad.toml")
    assert str(exc.value).startswith(message)
    code = run(["generate", "--scenario", str(bad), "--out", str(tmp_path / "rec"), "--no-progress"])
    err = capsys.readouterr().err
    assert code != 0
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("kinedepth-viz: error: ") and message.split(": ", 1)[1] in lines[0]
    assert "Traceback" not in err
    assert not (tmp_path / "rec").exists()


def test_room_can_be_switched_off_and_back_wall_moved():
    s = parse_scenario("[room]\nenabled = false\nfloor_z = 5.0\n")  # disabled: no geometry checks
    assert not s.room.enabled
    s = parse_scenario("[room]\nback_wall_x = -2.0\nfloor_texture = 'wood'\nwall_texture = 'plain'\n")
    assert (s.room.back_wall_x, s.room.floor_texture, s.room.wall_texture) == (-2.0, "wood", "plain")


def test_camera_presets_and_resizing():
    nfov = parse_scenario("[camera]\npreset = 'kinect_nfov'\n").camera
    assert (nfov.width, nfov.height, nfov.fx, nfov.fy, nfov.cx, nfov.cy) == (640, 576, 504.0, 504.0, 319.5, 287.5)
    assert nfov.eye == CameraSpec().eye  # the preset sets the lens, not the pose
    d = default_scenario().camera
    assert (d.width, d.height) == (320, 240) and d.fx == d.fy == CAMERA_PRESETS["kinect_320x240"].fx
    assert abs(d.fx - 605.0 / 3) < 1e-9  # the 1280x720 colour camera at a third of its size
    # same aspect: everything doubles; other aspect: same lens (square pixels), sensor cropped/extended
    big = with_overrides(default_scenario(), width=640, height=480)
    assert (big.camera.fx, big.camera.fy, big.camera.cx, big.camera.cy) == (2 * d.fx, 2 * d.fy, 319.5, 239.5)
    tall = with_overrides(default_scenario(), width=640, height=576).camera
    assert tall.fx == tall.fy == 2 * d.fx and (tall.cx, tall.cy) == (319.5, 287.5)
    assert big.trajectory.margin_px == 2 * default_scenario().trajectory.margin_px


def test_camera_that_sees_no_robot_is_a_one_line_error(tmp_path, capsys):
    bad = tmp_path / "away.toml"
    bad.write_text("[camera]\neye = [1.4, 0.2, 0.5]\ntarget = [1.4, 3.0, 0.5]\n")  # looking sideways
    code = run(["generate", "--scenario", str(bad), "--out", str(tmp_path / "rec"), "--no-progress"])
    lines = capsys.readouterr().err.strip().splitlines()
    assert code != 0 and len(lines) == 1
    assert "away.toml: camera.target: the camera sees no robot" in lines[0]
    assert not (tmp_path / "rec").exists()


def test_cli_usage_errors_are_one_line(tmp_path, capsys):
    for argv in (
        ["generate"],
        ["generate", "--frames", "x", "--out", "o"],
        ["nope"],
        [],
        ["generate", "--out", str(tmp_path / "r"), "--frames", "-3"],
        ["generate", "--out", str(tmp_path / "r"), "--scenario", str(tmp_path / "missing.toml")],
    ):
        assert run(argv) != 0
        lines = capsys.readouterr().err.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("kinedepth-viz: error: "), (argv, lines)
    assert run(["generate", "--help"]) == 0
    assert "--dump-scenario" in capsys.readouterr().out
    assert run(["--help"]) == 0
    assert "generate" in capsys.readouterr().out


def test_generate_tiny_recording_end_to_end(tmp_path, capsys):
    out = tmp_path / "tiny"
    argv = [
        "generate",
        "--out",
        str(out),
        "--frames",
        "4",
        "--width",
        "96",
        "--height",
        "72",
        "--seed",
        "5",
        "--no-progress",
    ]
    assert run(argv) == 0
    rec = Recording.open(out)
    assert len(rec) == 4
    meta = rec.meta
    assert meta.scenario_toml == default_scenario_text()
    assert "generate" in meta.source and "--seed 5" in meta.source
    assert meta.robot == "panda" and "[[keypoint]]" in meta.keypoints_toml
    assert meta.has_rel and meta.has_gt and meta.has_seg
    assert meta.seg_labels[0] == "background" and "table" in meta.seg_labels.values()
    assert (meta.camera.width, meta.camera.height) == (96, 72)
    np.testing.assert_allclose(rec.timestamps(), np.arange(4) / default_scenario().fps)

    # the stored frames equal a fresh simulation of the same scenario (depth to the 0.1 mm quantum)
    scenario = with_overrides(load_scenario(), frames=4, seed=5, width=96, height=72)
    sim = Simulation(scenario)
    for stored, fresh in zip(rec, sim):
        np.testing.assert_array_equal(stored.rgb, fresh.rgb)
        np.testing.assert_array_equal(stored.seg, fresh.seg)
        np.testing.assert_allclose(stored.q, fresh.q)
        finite = np.isfinite(fresh.depth_gt_m)
        np.testing.assert_array_equal(np.isfinite(stored.depth_gt_m), finite)
        assert np.max(np.abs(stored.depth_gt_m[finite] - fresh.depth_gt_m[finite])) < 1e-4
        np.testing.assert_allclose(stored.depth_rel, fresh.depth_rel, rtol=2e-3, atol=1e-3)
        assert stored.depth_rel[stored.seg > 0].min() > 0

    # existing output: refused without --force, replaced with it
    assert run(argv) == 2
    assert "exists; pass --force to replace it" in capsys.readouterr().err
    assert run([*argv[:-1], "--frames", "2", "--force", "--no-progress"]) == 0
    assert len(Recording.open(out)) == 2


def test_pick_place_scenario_moves_the_marker(tmp_path):
    text = default_scenario_text().replace('kind = "random"', 'kind = "pick_place"')
    scenario = with_overrides(parse_scenario(text), frames=220, width=64, height=48)
    sim = Simulation(scenario)
    poses = sim.trajectory.object_poses["marker"]
    assert np.linalg.norm(poses[-1][:3, 3] - poses[0][:3, 3]) > 0.2
    sid = next(k for k, v in sim.scene.seg_labels.items() if v == "marker")
    uv, _ = sim.camera.project(poses[0][None, :3, 3])
    u, v = np.round(uv[0]).astype(int)
    first = sim.frame(0)
    for i in range(1, len(sim)):
        last = sim.frame(i)
    # the marker's first pixel shows the marker, and the table once it has been carried away
    assert first.seg[v, u] == sid
    assert sim.scene.seg_labels[int(last.seg[v, u])] == "table"
    assert dataclasses.replace(scenario, text="") == scenario  # text does not take part in equality
