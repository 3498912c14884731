"""Simulated recordings: scenario -> frames (RGB, GT depth, segmentation, simulated MDE) -> disk.

:class:`Simulation` is the simulator's FrameSource: it renders each frame of the scenario's
trajectory (``render.Renderer``), runs the simulated monocular depth model on the ground truth
(``mde_sim.SimulatedMde``, which sees through transparent and reflective objects: it gets their
mask and the depth behind them) and yields :class:`~kinedepth_viz.core.types.Frame` objects.
:func:`generate` writes them with :class:`~kinedepth_viz.io.recording.reader.RecordingWriter`, storing the
scenario text, the keypoint spec text and the command in the metadata, so a recording is
self-contained and reproducible.

Scene events (docs/simulator.md, "Scene events"): objects that slide move through the trajectory's
``object_poses``; a camera bump (``[camera.bump]``) renders frames ``frame`` on from the moved camera
and re-draws the depth model's frozen errors there, while every frame and the metadata keep the
calibration, ``Simulation.camera``.
"""

from __future__ import annotations

from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

from ..core.camera import PinholeCamera
from ..core.errors import one_line
from ..core.types import Frame
from ..io.recording.meta import RecordingMeta
from ..io.recording.writer import RecordingWriter, check_recording_target
from ..robot.keypoint_spec import DEFAULT_KEYPOINT_SPEC, KeypointSpec, read_keypoint_spec
from ..robot.model import RobotModel
from ..robot.urdf import PANDA
from .mde_sim import SimulatedMde
from .render import Renderer
from .scenario_spec import Scenario, ScenarioError
from .scene import SimScene
from .trajectories import Trajectory, make_trajectory


class Simulation:
    """A scenario, ready to produce frames in order.

    Randomness: one ``numpy.random.SeedSequence(scenario.seed)`` spawns the trajectory's and the
    MDE's streams, so a seed fixes the whole recording.

    Args:
        scenario: what to simulate.
        robot: an already loaded robot model to reuse (must match ``scenario.robot``).

    Attributes:
        camera: the calibration: the camera of every frame and of the metadata, also after a bump
            (unless the bump is ``recalibrated``: then the frames from the bump on carry ``bumped_camera``).
        bumped_camera: the physical camera from ``scenario.camera.bump.frame`` on (None: no bump).
        keypoint_spec: the scenario's keypoints (``robot.keypoints``), checked against the robot's links.
        keypoints_toml: their file's text, what the recording embeds: only a spec that parsed and fits
            the robot, so a scenario naming some other file (``keypoints = "/etc/passwd"``) fails here,
            before any frame is rendered, and its text is copied nowhere.

    Raises:
        ScenarioError: the robot (``robot.urdf``) or its keypoints (``robot.keypoints``) do not load.
    """

    def __init__(self, scenario: Scenario, *, robot: RobotModel | None = None) -> None:
        self.scenario = scenario
        self.scene = SimScene(scenario, robot)
        self.keypoints_toml, self.keypoint_spec = self._read_keypoints()
        self.renderer = Renderer(self.scene)
        self.camera = self.scene.camera
        bump = scenario.camera.bump
        self.bumped_camera: PinholeCamera | None = None if bump is None else bump.apply(self.camera)
        traj_seed, mde_seed = np.random.SeedSequence(scenario.seed).spawn(2)
        self.trajectory: Trajectory = make_trajectory(self.scene.robot, scenario, np.random.default_rng(traj_seed))
        self.mde = SimulatedMde(
            scenario.mde, seed=int(mde_seed.generate_state(1)[0]), image_size=(self.camera.height, self.camera.width)
        )

    @property
    def robot(self) -> RobotModel:
        """The robot model."""
        return self.scene.robot

    def __len__(self) -> int:
        return len(self.trajectory.t)

    def keypoints_path(self) -> Path:
        """The keypoint spec file of the scenario (default: ``urdf/panda_keypoints.toml``)."""
        kp = self.scenario.robot.keypoints
        return self.scenario.resolve(kp) if kp else DEFAULT_KEYPOINT_SPEC

    def _read_keypoints(self) -> tuple[str, tuple[KeypointSpec, ...]]:
        try:
            return read_keypoint_spec(self.keypoints_path(), link_names=self.robot.link_names)
        except (OSError, ValueError) as e:
            key = "robot.keypoints" if self.scenario.robot.keypoints else "robot.keypoints (not set: the Panda's)"
            raise ScenarioError(f"{self.scenario.label}: {key}: {one_line(e)}") from None

    def meta(self, *, source: str = "") -> RecordingMeta:
        """The recording metadata of this simulation."""
        urdf = self.scenario.robot.urdf
        return RecordingMeta(
            camera=self.camera,
            fps=self.scenario.fps,
            joint_names=self.robot.actuated_joint_names,
            robot=str(self.scenario.resolve(urdf)) if urdf else PANDA,
            keypoints_toml=self.keypoints_toml,
            seg_labels=dict(self.scene.seg_labels),
            has_rel=True,
            has_gt=True,
            has_seg=True,
            scenario_toml=self.scenario.text or None,
            source=source,
        )

    def render_camera(self, i: int) -> PinholeCamera:
        """The camera frame ``i`` is seen from: the bumped one from the bump on, else the calibration."""
        bump = self.scenario.camera.bump
        return self.bumped_camera if bump is not None and i >= bump.frame else self.camera  # type: ignore[return-value]

    def frame(self, i: int) -> Frame:
        """Render frame ``i``. Frames must be requested in order 0, 1, ... (the MDE has state)."""
        tr = self.trajectory
        poses = {name: T[i] for name, T in tr.object_poses.items()}
        self.scene.set_camera(self.render_camera(i))
        bump = self.scenario.camera.bump
        if bump is not None and i == bump.frame:
            self.mde.redraw_frozen()  # the network's whole input changed: new frozen errors
        out = self.renderer.render(tr.q[i], poses)
        mask = out.see_through_mask if out.behind_depth_m is not None else None
        rel = self.mde.predict(
            out.depth_m, seg=out.seg, transparent_mask=mask, behind_depth_m=out.behind_depth_m, rgb=out.rgb
        )
        return Frame(
            index=i,
            t=float(tr.t[i]),
            rgb=out.rgb,
            q=tr.q[i],
            camera=self.render_camera(i) if bump is not None and bump.recalibrated else self.camera,
            depth_rel=rel,
            depth_gt_m=out.depth_m,
            seg=out.seg,
        )

    def __iter__(self) -> Iterator[Frame]:
        self.mde.reset()
        for i in range(len(self)):
            yield self.frame(i)


def generate(
    out: str | Path,
    scenario: Scenario,
    *,
    force: bool = False,
    progress: bool = True,
    source: str = "",
    robot: RobotModel | None = None,
    rgb_format: str = "png",
) -> Path:
    """Simulate a scenario and write it as a recording.

    Args:
        out: the recording folder to create.
        scenario: what to simulate (``frames``, ``fps``, ``seed`` inside).
        force: replace an existing recording at ``out``.
        progress: show a tqdm progress bar on stderr.
        source: free text stored in the metadata (the command line).
        robot: a loaded robot model to reuse.
        rgb_format: "png" (lossless) or "jpeg".

    Returns:
        The path of the written recording.

    Raises:
        OutputError: ``out`` exists and ``force`` is False, is not a recording, or is (or is inside, or
            holds) one of the scenario's files (``io.recording.writer.check_recording_target``).
        ScenarioError: the robot or its keypoints do not load, or the camera bump is ``recalibrated``
            (a recording has one fixed camera). All before any frame is rendered.
    """
    from tqdm import tqdm

    bump = scenario.camera.bump
    if bump is not None and bump.recalibrated:
        raise ScenarioError(
            f"{scenario.source_path or 'scenario'}: camera.bump.recalibrated: a recording has one fixed camera "
            "(use the recalibrated bump in the benchmark, --event camera_bump_recalibrated)"
        )
    out = check_recording_target(out, force=force, inputs=scenario.input_files())
    sim = Simulation(scenario, robot=robot)
    # Frame i is encoded and written on a second thread while frame i + 1 renders (PNG encoding and
    # ray casting release the GIL); at most one frame waits, so memory stays bounded and order kept.
    with (
        RecordingWriter(out, sim.meta(source=source), force=force, rgb_format=rgb_format) as writer,
        ThreadPoolExecutor(max_workers=1, thread_name_prefix="kinedepth-write") as pool,
    ):  # type: ignore[arg-type]
        pending = None
        for frame in tqdm(
            sim, total=len(sim), desc=f"generate {out.name}", unit="frame", disable=not progress, dynamic_ncols=True
        ):
            if pending is not None:
                pending.result()  # re-raises a write error here, before the next frame is queued
            pending = pool.submit(writer.append, frame)
        if pending is not None:
            pending.result()
    return out
