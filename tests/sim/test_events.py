"""Scene events (camera bump, sliding objects, a passing person), checked against truth computed another way.

A bumped recording is compared with a render from a camera built by hand (scipy's rotation vector, not
the simulator's); a slid object's frames with renders of a scenario where it stands at its start or
target; the depth model's re-drawn frozen errors through its hidden per-frame affine map. Small images
(80x60), few frames, the Panda's collision meshes.
"""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from kinedepth_viz.core.camera import PinholeCamera
from kinedepth_viz.sim.events import EVENTS, add_person, apply_events, bump_camera, check_events, slide_object
from kinedepth_viz.sim.generate import Simulation
from kinedepth_viz.sim.mde_profiles import resolve_profile
from kinedepth_viz.sim.mde_sim import MdeErrorParams, SimulatedMde
from kinedepth_viz.sim.render import Renderer
from kinedepth_viz.sim.scenario import default_scenario, default_scenario_text, with_overrides
from kinedepth_viz.sim.scenario_parse import parse_scenario
from kinedepth_viz.sim.scenario_spec import CameraBump, ObjectSlide, ObjectSpec, RobotSpec, ScenarioError
from kinedepth_viz.sim.scene import SimScene
from kinedepth_viz.sim.trajectories import slide_poses

BUMP = dict(translation_m=(0.01, 0.0, 0.0), rotation_deg=(0.0, 0.5, 0.0))


@pytest.fixture(scope="module")
def small():
    """The default scenario at 80x60, 6 frames, with the collision meshes (the ``panda`` fixture's)."""
    s = with_overrides(default_scenario(), frames=6, seed=1, width=80, height=60)
    return dataclasses.replace(s, robot=RobotSpec(mesh_kind="collision"))


def _frames(scenario, robot):
    return list(Simulation(scenario, robot=robot))


def _seg_id(sim: Simulation, name: str) -> int:
    return next(k for k, v in sim.scene.seg_labels.items() if v == name)


# ----------------------------------------------------------------------------- camera bump
def test_bump_pose_is_the_hand_built_pose():
    cam = default_scenario().camera.to_camera()
    bump = CameraBump(frame=0, translation_m=(0.02, -0.01, 0.005), rotation_deg=(0.3, -0.7, 1.1))
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(bump.rotation_deg, degrees=True).as_matrix()
    T[:3, 3] = bump.translation_m
    np.testing.assert_allclose(bump.apply(cam).T_cam_base, np.linalg.inv(cam.T_base_cam @ T), atol=1e-12)
    # a pure translation of a look-at camera is the look-at camera with eye and target moved
    shift = CameraBump(frame=0, translation_m=(0.02, -0.01, 0.005))
    d = cam.T_base_cam[:3, :3] @ np.asarray(shift.translation_m)
    c = default_scenario().camera
    moved = PinholeCamera.look_at(
        np.add(c.eye, d), np.add(c.target, d), width=c.width, height=c.height, fx=c.fx, fy=c.fy, cx=c.cx, cy=c.cy
    )
    np.testing.assert_allclose(shift.apply(cam).T_cam_base, moved.T_cam_base, atol=1e-12)
    np.testing.assert_array_equal(shift.apply(cam).K, cam.K)


def test_bump_renders_from_the_moved_camera_from_its_frame_on(small, panda):
    k = 3
    bumped = bump_camera(small, frame=k, **BUMP)
    plain, moved = _frames(small, panda), _frames(bumped, panda)
    sim = Simulation(bumped, robot=panda)
    calib = small.camera.to_camera()
    for a, b in zip(plain, moved):
        same = [np.array_equal(getattr(a, n), getattr(b, n)) for n in ("rgb", "depth_gt_m", "seg", "depth_rel")]
        assert all(same) if a.index < k else not any(same), (a.index, same)
        # the calibration every method projects with is the old camera, also after the bump
        np.testing.assert_array_equal(b.camera.T_cam_base, calib.T_cam_base)
        np.testing.assert_array_equal(b.camera.K, calib.K)
        np.testing.assert_array_equal(a.q, b.q)
    meta = sim.meta()
    np.testing.assert_array_equal(meta.camera.T_cam_base, calib.T_cam_base)
    np.testing.assert_array_equal(sim.camera.T_cam_base, calib.T_cam_base)
    # truth: the scene rendered from a camera built by hand at the bumped pose
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(BUMP["rotation_deg"], degrees=True).as_matrix()
    T[:3, 3] = BUMP["translation_m"]
    hand = PinholeCamera(
        K=calib.K, width=calib.width, height=calib.height, T_cam_base=np.linalg.inv(calib.T_base_cam @ T)
    )
    scene = SimScene(small, panda)
    scene.set_camera(hand)
    renderer = Renderer(scene)
    for b in moved[k:]:
        out = renderer.render(b.q)
        np.testing.assert_allclose(out.depth_m, b.depth_gt_m, rtol=1e-6)
        assert np.mean(out.seg != b.seg) < 1e-3 and np.mean(out.rgb != b.rgb) < 1e-3


def test_recalibrated_bump_gives_the_frames_the_moved_camera_and_generate_refuses_it(small, panda, tmp_path):
    k = 3
    told = bump_camera(small, frame=k, **BUMP)
    told = dataclasses.replace(
        told, camera=dataclasses.replace(told.camera, bump=dataclasses.replace(told.camera.bump, recalibrated=True))
    )
    stale, moved = _frames(bump_camera(small, frame=k, **BUMP), panda), _frames(told, panda)
    bumped = Simulation(told, robot=panda).bumped_camera
    for a, b in zip(stale, moved):
        np.testing.assert_array_equal(a.depth_rel, b.depth_rel)  # the same images ...
        want = bumped if a.index >= k else a.camera  # ... but the frames now carry the pose they were taken from
        np.testing.assert_array_equal(b.camera.T_cam_base, want.T_cam_base)
    from kinedepth_viz.sim.generate import generate

    with pytest.raises(ScenarioError, match="camera.bump.recalibrated: a recording has one fixed camera"):
        generate(tmp_path / "rec", told, robot=panda, progress=False)
    assert not (tmp_path / "rec").exists()


def test_bump_redraws_the_frozen_depth_errors_at_its_frame(small, panda):
    """A bump without motion renders the same frames; only the depth model's frozen errors change,
    from the bump frame on, and then stay: on static pixels far from the robot, the ratio of the
    disparities with and without the bump (the per-frame affine map removed) is 1 before and a
    constant != 1 after."""
    k = 3
    scenario = dataclasses.replace(with_overrides(small, frames=7), mde=MdeErrorParams())
    runs = []
    for s in (scenario, bump_camera(scenario, frame=k)):
        sim = Simulation(s, robot=panda)
        sim.mde.reset()
        frames, spatial = [], []
        for i in range(len(sim)):
            frames.append(sim.frame(i))
            st = sim.mde.last_state  # the hidden affine map of this frame
            spatial.append((frames[-1].depth_rel.astype(np.float64) - st.shift) / st.scale)
        runs.append((frames, spatial))
    (plain, a), (bumped, b) = runs
    for f, g in zip(plain, bumped):
        np.testing.assert_array_equal(f.depth_gt_m, g.depth_gt_m)
        np.testing.assert_array_equal(f.rgb, g.rgb)
    seg = np.stack([f.seg for f in plain])
    labels = sim.scene.seg_labels
    room = np.isin(seg, list(sim.scene.room_seg_ids.values())).all(axis=0)
    robot = np.isin(seg, [sid for sid, name in labels.items() if name in sim.robot.link_names]).any(axis=0)
    near_robot = cv2.dilate(robot.astype(np.uint8), np.ones((9, 9), np.uint8)) > 0
    static = room & ~near_robot
    assert static.sum() > 200
    ratio = np.stack([y[static] / x[static] for x, y in zip(a, b)])
    np.testing.assert_array_equal(ratio[:k], 1.0)
    assert np.median(np.abs(ratio[k] - 1.0)) > 0.01  # a new error, of the frozen errors' size
    np.testing.assert_allclose(ratio[k:], np.broadcast_to(ratio[k], ratio[k:].shape), rtol=1e-4)


@pytest.mark.parametrize("profile", ["calibrated", "harsh"])
def test_redraw_frozen_hook(profile):
    """Direct: a redraw changes the spatial error from that frame on, leaves the affine walk and is seeded."""
    rng = np.random.default_rng(0)
    depth = (1.0 + rng.random((60, 80))).astype(np.float32)
    seg = np.repeat(np.arange(4, dtype=np.int32), 20)[None, :].repeat(60, axis=0) + 1
    rgb = np.full((60, 80, 3), 128, np.uint8)
    params = dataclasses.replace(resolve_profile(profile), noise_std=0.0, bias_field_tau_frames=0.0)
    k = 4

    def run(redraw_at):
        mde, out = SimulatedMde(params, seed=9, image_size=(60, 80)), []
        for i in range(8):
            if i in redraw_at:
                mde.redraw_frozen()
            rel = mde.predict(depth, seg=seg, rgb=rgb)
            out.append(((rel.astype(np.float64) - mde.last_state.shift) / mde.last_state.scale, mde.last_state))
        return out

    plain, once, again = run(()), run((k,)), run((k,))
    for i in range(8):
        assert plain[i][1] == once[i][1]  # the walk, flicker and jumps are untouched
        np.testing.assert_array_equal(once[i][0], again[i][0])  # seeded
        if i < k:
            np.testing.assert_array_equal(once[i][0], plain[i][0])
        else:
            np.testing.assert_allclose(once[i][0], once[k][0], rtol=1e-5)  # frozen again after the redraw
            assert np.std(once[i][0] / plain[i][0] - 1.0) > 0.005
    twice = run((k, k + 2))
    assert not np.allclose(twice[k + 2][0], once[k + 2][0])  # a second redraw draws a third error


def test_bump_bad_values_are_one_line_errors(small):
    with pytest.raises(ScenarioError, match=r"camera\.bump\.frame: must be an integer in \[0, frames\) = \[0, 6\)"):
        bump_camera(small, frame=6, **BUMP)
    with pytest.raises(ScenarioError, match=r"camera\.bump\.rotation_deg: must be 3 finite numbers"):
        bump_camera(small, frame=2, rotation_deg=(0.0, float("nan"), 0.0))
    with pytest.raises(ScenarioError, match=r"--frames: 2 frames end before the camera bump"):
        with_overrides(bump_camera(small, frame=3), frames=2)


# ----------------------------------------------------------------------------- sliding objects
@pytest.mark.parametrize("profile", ["min_jerk", "linear"])
def test_slide_poses_hold_then_move_monotonically_then_hold(profile):
    obj = ObjectSpec(
        "b",
        "box",
        (0.1, 0.1, 0.1),
        (0.2, -0.1, 0.05),
        rpy=(0.1, 0.0, 0.4),
        slide=ObjectSlide(to=(0.5, 0.3, 0.05), frames=(3, 9), yaw=1.0, profile=profile),
    )
    T = slide_poses(obj, 14)
    np.testing.assert_array_equal(T[:4], np.broadcast_to(obj.T_base_object(), (4, 4, 4)))
    target = dataclasses.replace(obj, position=obj.slide.to, rpy=(0.1, 0.0, 1.0)).T_base_object()
    np.testing.assert_array_equal(T[9:], np.broadcast_to(target, (5, 4, 4)))
    p = T[:, :3, 3]
    dist = np.linalg.norm(p - p[0], axis=1)
    assert np.all(np.diff(dist[3:10]) > 0) and np.all(np.diff(dist) >= 0)
    # on the straight line between the end points, the orientation keeps roll and pitch
    direction = np.subtract(obj.slide.to, obj.position)
    np.testing.assert_allclose(np.cross(p - p[0], direction), 0.0, atol=1e-12)
    yaw = np.arctan2(T[:, 1, 0], T[:, 0, 0])
    assert np.all(np.diff(yaw) >= -1e-12) and np.isclose(yaw[-1], 1.0)
    if profile == "linear":
        np.testing.assert_allclose(np.diff(dist[3:10]), np.diff(dist[3:10])[0])


def test_slid_object_renders_at_its_start_and_target(small, panda):
    """The trajectory's object_poses move it: before the slide the frames equal the unchanged scenario's,
    after it a scenario where the object stands at the target (same joint trajectory)."""
    moved = slide_object(small, "box", to=(0.68, 0.15, 0.03), frames=(2, 4))
    at_target = dataclasses.replace(
        small,
        objects=tuple(
            dataclasses.replace(o, position=(0.68, 0.15, 0.03)) if o.name == "box" else o for o in small.objects
        ),
    )
    frames, before, after = _frames(moved, panda), _frames(small, panda), _frames(at_target, panda)
    sim = Simulation(moved, robot=panda)
    assert set(sim.trajectory.object_poses) == {"box"}
    box = _seg_id(sim, "box")
    for f, b, a in zip(frames, before, after):
        np.testing.assert_array_equal(f.q, b.q)
        ref = b if f.index <= 2 else a if f.index >= 4 else None
        if ref is not None:
            np.testing.assert_array_equal(f.seg, ref.seg)
            np.testing.assert_array_equal(f.depth_gt_m, ref.depth_gt_m)
    assert not np.array_equal(frames[0].seg == box, frames[-1].seg == box)


def test_person_crosses_the_view(small, panda):
    scenario = apply_events(with_overrides(small, frames=12), ["person"])
    sim = Simulation(scenario, robot=panda)
    pid = _seg_id(sim, "person")
    masks = [f.seg == pid for f in sim]
    area = np.array([m.mean() for m in masks])
    u = np.array([np.nonzero(m)[1].mean() for m in masks])
    assert area[:5].max() < 0.02 and area[5:].min() > 0.03  # a sliver at the image edge, then in view
    assert np.all(np.diff(u[4:9]) < 0) and u[8] < 0.5 * u[0]  # walks from the right edge to the middle
    person = scenario.object("person")
    assert person.size == (0.5, 0.35, 1.7) and person.slide.frames == (4, 8) and person.slide.profile == "linear"


# ----------------------------------------------------------------------------- the registry and bad input
def test_named_events_place_themselves_in_the_run(small):
    out = apply_events(with_overrides(small, frames=90), ["camera_bump", "object_moved", "person"])
    assert out.camera.bump == CameraBump(45, (0.01, 0.0, 0.0), (0.0, 0.5, 0.0))
    told = apply_events(with_overrides(small, frames=90), ["camera_bump_recalibrated"]).camera.bump
    assert told == CameraBump(45, (0.01, 0.0, 0.0), (0.0, 0.5, 0.0), recalibrated=True)
    box = out.object("box")
    assert box.slide.frames == (37, 52) and np.isclose(box.slide.to[1] - box.position[1], 0.20)
    assert out.object("person").slide.frames == (30, 60)
    assert apply_events(small, []) == small
    assert check_events(["person", "person", "camera_bump"]) == ("person", "camera_bump")
    with pytest.raises(
        ValueError, match="unknown event 'bump'; valid: camera_bump, camera_bump_recalibrated, object_moved, person"
    ):
        apply_events(small, ["bump"])
    for frames in (1, 2, 3):  # the shortest runs still fit
        apply_events(with_overrides(small, frames=frames), list(EVENTS))


@pytest.mark.parametrize(
    ("call", "message"),
    [
        (lambda s: slide_object(s, "nope", to=(0, 0, 0), frames=(1, 2)), r"objects: no object named 'nope'"),
        (lambda s: slide_object(s, "box", to=(0, 0, 0), frames=(3, 3)), r"objects\[2\]\.slide_frames: must be"),
        (
            lambda s: slide_object(s, "box", to=(0, np.inf, 0), frames=(1, 2)),
            r"objects\[2\]\.slide_to: must be 3 finite",
        ),
        (lambda s: add_person(add_person(s, frames=(1, 2)), frames=(1, 2)), r"an object is already named 'person'"),
    ],
)
def test_event_api_errors_are_one_line(small, call, message):
    with pytest.raises(ScenarioError, match=message) as e:
        call(small)
    assert "\n" not in str(e.value)


_OBJ = "[[objects]]\nname = 'a'\nkind = 'box'\nsize = [1, 1, 1]\nposition = [0, 0, 0]\n"


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("frames = 10\n[camera.bump]\nframe = 10\n", "bad.toml: camera.bump.frame: must be an integer in [0, frames)"),
        ("[camera.bump]\nframe = -1\n", "bad.toml: camera.bump.frame: must be >= 0"),
        ("[camera.bump]\ntranslation_m = [0.01, 0, 0]\n", "bad.toml: camera.bump.frame: is required"),
        (
            "[camera.bump]\nframe = 1\nrotation_deg = [nan, 0, 0]\n",
            "bad.toml: camera.bump.rotation_deg: must be finite",
        ),
        (
            "[camera.bump]\nframe = 1\ntranslation_m = [inf, 0, 0]\n",
            "bad.toml: camera.bump.translation_m: must be finite",
        ),
        ("[camera.bump]\nframe = 1\nyaw = 1\n", "bad.toml: camera.bump.yaw: unknown key"),
        ("[camera]\nbump = 3\n", "bad.toml: camera.bump: must be a table"),
        (_OBJ + "slide_to = [1, 0, 0]\n", "bad.toml: objects[0].slide_frames: is required with slide_to"),
        (_OBJ + "slide_frames = [1, 2]\n", "bad.toml: objects[0].slide_to: is required with slide_frames"),
        (_OBJ + "slide_yaw = 1.0\n", "bad.toml: objects[0].slide_to: is required with slide_yaw"),
        (
            _OBJ + "slide_to = [1, 0, 0]\nslide_frames = [5, 4]\n",
            "bad.toml: objects[0].slide_frames: must be [start, end]",
        ),
        (
            _OBJ + "slide_to = [1, 0, 0]\nslide_frames = [1.0, 4]\n",
            "objects[0].slide_frames: must be a list of integers",
        ),
        (_OBJ + "slide_to = [1, 0, 0]\nslide_frames = [-1, 4]\n", "objects[0].slide_frames: every entry must be >= 0"),
        (_OBJ + "slide_to = [1, nan, 0]\nslide_frames = [1, 4]\n", "bad.toml: objects[0].slide_to: must be finite"),
        (_OBJ + "slide_to = [1, 0, 0]\nslide_frames = [1, 4]\nslide_profile = 'cubic'\n", "objects[0].slide_profile"),
        (
            _OBJ + "slide_to = [1, 0, 0]\nslide_frames = [1, 4]\nslide_speed = 1\n",
            "objects[0].slide_speed: unknown key",
        ),
        (
            "[trajectory]\nkind = 'pick_place'\nplace_object = 'a'\npick_object = 'b'\n"
            + _OBJ
            + _OBJ.replace("'a'", "'b'")
            + "slide_to = [1, 0, 0]\nslide_frames = [1, 4]\n",
            "bad.toml: objects[1].slide_to: 'b' is the pick_place trajectory's pick_object",
        ),
    ],
)
def test_bad_event_keys_are_one_line_errors(text, message):
    with pytest.raises(ScenarioError) as e:
        parse_scenario(text, source="bad.toml")
    assert message in str(e.value) and "\n" not in str(e.value)


def test_dumped_scenario_shows_the_event_keys_commented_out():
    """Uncommenting the event lines of ``--dump-scenario`` gives exactly the values its comments show."""
    keys = ("# [camera.bump]", "# frame =", "# translation_m =", "# rotation_deg =", "# slide_")
    text = default_scenario_text()
    assert all(k in text for k in keys)
    live = "\n".join(line[2:] if line.startswith(keys) else line for line in text.splitlines())
    s = parse_scenario(live)
    assert s.camera.bump == CameraBump(45, (0.01, 0.0, 0.0), (0.0, 0.5, 0.0))
    assert s.object("box").slide == ObjectSlide((0.68, 0.15, 0.03), (83, 98), 0.4, "min_jerk")
    assert dataclasses.replace(s, camera=default_scenario().camera, objects=default_scenario().objects) == (
        default_scenario()
    )
