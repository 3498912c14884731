"""The simulated workspace: the robot on a table in a room, with a cup, a marker and clutter.

Builds :class:`~kinedepth_viz.robot.raycast.MeshScene` objects (exact embree ray casting) from a
:class:`~kinedepth_viz.sim.scenario.Scenario`: the moving scene holds one part per robot link
(posed by FK) and one part per object, made from trimesh primitives (box, cylinder, sphere; a
cup is an annulus with a bottom disc); the static scene holds the table (a box whose top face is
z = ``table.top_z``) and the room (``room.py``: floor, walls, ceiling, table legs). Segmentation
ids: robot links ``1..`` (``robot.raycast.robot_seg_ids``), then the table, then the room's parts, then
the objects in file order.

Nothing in the static scene moves and the camera is fixed, so it is cast once per camera and each
frame's hits of the moving scene are merged with it, pixel by pixel, keeping the nearer surface
(:meth:`SimScene.render_hits`): the same first hit one scene holding both would give, without
re-building and re-casting the static parts each frame.

Before anything is rendered the scene checks that the camera sees the robot (some link origin of
the home pose projects into the image), and otherwise raises a one-line
:class:`~kinedepth_viz.sim.scenario.ScenarioError` naming ``camera.target``.

See-through objects (material "transparent" or "reflective") need the depth *behind* them for
the simulated MDE, which reports what lies behind glass and mirrors. A second scene without them
(static opaque parts and the robot's collision meshes, which are cheap to re-pose) answers that
for the few pixels they cover.
"""

from __future__ import annotations

import numpy as np
import trimesh

from ..core.camera import PinholeCamera
from ..core.errors import one_line
from ..core.process_cache import ProcessCache
from ..robot.hits import PartialHits, RayHits
from ..robot.model import RobotModel, default_robot
from ..robot.raycast import MeshScene, add_robot, robot_seg_ids, update_robot
from .room import room_parts
from .scenario_spec import ObjectSpec, Scenario, ScenarioError

_STATIC_HITS: ProcessCache[RayHits] = ProcessCache(4)
"""Process-wide: (static scene content, camera) -> its read-only hits. Every trial of a pick-place worker
builds the same table and room and sees them from the same camera: they are cast once per process."""

# Panda-like palette for meshes without colours (the collision meshes): white links, light grey
# alternating so neighbouring links stay distinct, dark fingers.
_LINK_WHITE = np.array([236, 236, 232], dtype=np.uint8)
_LINK_GREY = np.array([196, 198, 200], dtype=np.uint8)
_LINK_DARK = np.array([64, 64, 66], dtype=np.uint8)
SEE_THROUGH = ("transparent", "reflective")


def object_mesh(spec: ObjectSpec) -> trimesh.Trimesh:
    """The trimesh primitive of an object, in its own frame (centred; cylinders along z)."""
    if spec.kind == "box":
        return trimesh.creation.box(extents=spec.size)
    if spec.kind == "sphere":
        return trimesh.creation.icosphere(subdivisions=3, radius=spec.size[0])
    if spec.kind == "cylinder":
        return trimesh.creation.cylinder(radius=spec.size[0], height=spec.size[1], sections=48)
    radius, height, wall = spec.size  # cup: open tube with a bottom disc, total height `height`
    tube = trimesh.creation.annulus(r_min=radius - wall, r_max=radius, height=height, sections=48)
    bottom = trimesh.creation.cylinder(radius=radius - wall, height=wall, sections=48)
    bottom.apply_translation([0.0, 0.0, -0.5 * height + 0.5 * wall])
    return trimesh.util.concatenate([tube, bottom])


def table_mesh(scenario: Scenario) -> tuple[trimesh.Trimesh, np.ndarray]:
    """The table box and its pose ``T_base_table`` (top face at z = top_z)."""
    t = scenario.table
    T = np.eye(4)
    T[:3, 3] = [t.center_xy[0], t.center_xy[1], t.top_z - 0.5 * t.size[2]]
    return trimesh.creation.box(extents=t.size), T


def check_camera_sees_robot(scenario: Scenario, robot: RobotModel, camera: PinholeCamera) -> None:
    """Raise :class:`ScenarioError` if no link origin of the robot's home pose lies in the image.

    A cheap guard against a camera pointed away from the robot: without it the trajectory sampler
    would search at length for a hand that can never be in view.
    """
    T = robot.fk(robot.home_q)
    p = np.stack([T[name][:3, 3] for name in robot.link_names])
    uv, z = camera.project(p)
    if np.any(camera.in_image(uv) & (z > 0.05)):
        return
    source = scenario.source_path.name if scenario.source_path is not None else "scenario"
    c = scenario.camera
    raise ScenarioError(
        f"{source}: camera.target: the camera sees no robot (no link of its home pose projects into the "
        f"{c.width}x{c.height} image from eye {list(c.eye)} towards {list(c.target)}): point it at the robot"
    )


def _palette_color(link: str, index: int) -> np.ndarray:
    if "finger" in link:
        return _LINK_DARK
    return _LINK_WHITE if index % 2 == 0 else _LINK_GREY


def _visual_face_colors(robot: RobotModel) -> dict[str, np.ndarray]:
    """Per-face material colours of each link's visual mesh, in ``robot.link_meshes()`` face order.

    ``RobotModel.link_meshes`` concatenates a link's pieces and loses their COLLADA materials; the
    same walk over the yourdfpy scene recovers each piece's main colour (face counts are checked,
    a mismatch falls back to the palette).
    """
    pieces: dict[str, list[np.ndarray]] = {}
    for link, _, geom in robot.geometry_pieces("visual"):
        try:
            c = np.asarray(geom.visual.material.main_color[:3], dtype=np.uint8)
        except AttributeError:
            try:
                c = np.asarray(geom.visual.face_colors[:, :3].mean(axis=0), dtype=np.uint8)
            except Exception:  # colour is cosmetic
                c = _LINK_WHITE
        pieces.setdefault(link, []).append(np.tile(c, (len(geom.faces), 1)))
    return {link: np.concatenate(cs) for link, cs in pieces.items()}


def robot_part_meshes(robot: RobotModel) -> dict[str, trimesh.Trimesh]:
    """Each link's mesh with per-face colours (materials for visual meshes, palette otherwise)."""
    meshes = robot.link_meshes()
    visual = _visual_face_colors(robot) if robot.mesh_kind == "visual" else {}
    out = {}
    for i, name in enumerate(robot.link_names):
        if name not in meshes:
            continue
        m = meshes[name]
        fc = visual.get(name)
        if fc is None or len(fc) != len(m.faces):
            fc = np.tile(_palette_color(name, i), (len(m.faces), 1))
        colored = trimesh.Trimesh(vertices=m.vertices, faces=m.faces, process=False, validate=False)
        colored.visual = trimesh.visual.ColorVisuals(colored, face_colors=np.c_[fc, np.full(len(fc), 255)])
        out[name] = colored
    return out


class SimScene:
    """The robot, table and objects of a scenario as ray-castable scenes.

    Attributes:
        scenario: the scenario it was built from.
        robot: the robot model (meshes of ``scenario.robot.mesh_kind``).
        camera: the camera rendered from: the scenario's calibration, unless :meth:`set_camera` moved it.
        mesh_scene: the robot and the objects (the parts that move or may be moved).
        static_scene: the table and the room's parts, which never move; see :meth:`render_hits`.
        seg_labels: segmentation id -> name ("background" = 0, link names, "table", room parts, objects).
        materials: part name -> material ("diffuse" for robot links, table and room).
        table_seg_id: segmentation id of the table.
        room_seg_ids: room part name -> segmentation id (empty without a room).

    Raises:
        ScenarioError: the camera sees no robot (:func:`check_camera_sees_robot`).
    """

    def __init__(self, scenario: Scenario, robot: RobotModel | None = None) -> None:
        """Args:
        scenario: camera, table, objects, robot choice.
        robot: a loaded robot model to reuse; None loads ``scenario.robot``.
        """
        self.scenario = scenario
        if robot is None:
            urdf = scenario.resolve(scenario.robot.urdf) if scenario.robot.urdf else None
            try:
                robot = RobotModel.load(urdf, mesh_kind=scenario.robot.mesh_kind)
            except (OSError, ValueError) as e:
                raise ScenarioError(f"{scenario.label}: robot.urdf: {one_line(e)}") from None
        self.robot = robot
        self.camera: PinholeCamera = scenario.camera.to_camera()
        check_camera_sees_robot(scenario, robot, self.camera)
        self.q = robot.home_q
        self.mesh_scene = MeshScene()
        ids = robot_seg_ids(robot)
        colored = robot_part_meshes(robot)
        for link, sid in ids.items():
            self.mesh_scene.add(link, colored[link], seg_id=sid, T_base_part=robot.fk(self.q)[link], moving=True)
        self.seg_labels: dict[int, str] = {0: "background", **{sid: link for link, sid in ids.items()}}
        self.materials: dict[str, str] = {link: "diffuse" for link in ids}
        next_id = max(ids.values(), default=0) + 1
        table, T_table = table_mesh(scenario)
        self.table_seg_id = next_id
        self.static_scene = MeshScene()
        self.static_scene.add(
            "table",
            table,
            seg_id=next_id,
            T_base_part=T_table,
            color=np.round(np.asarray(scenario.table.color) * 255).astype(np.uint8),
        )
        self.seg_labels[next_id] = "table"
        self.materials["table"] = "diffuse"
        self.room_seg_ids: dict[str, int] = {}
        for part in room_parts(scenario):
            next_id += 1
            self.static_scene.add(
                part.name,
                part.mesh,
                seg_id=next_id,
                T_base_part=np.eye(4),
                color=np.round(np.asarray(part.color) * 255).astype(np.uint8),
            )
            self.seg_labels[next_id] = part.name
            self.materials[part.name] = "diffuse"
            self.room_seg_ids[part.name] = next_id
        self._static_hits: tuple[tuple, RayHits] | None = None  # (camera key, hits)
        self._static_content: bytes | None = None  # static_scene.content_key(), once
        self._base: tuple | None = None  # (moving scene's kept hits, static hits, their merge)
        self.object_seg_ids: dict[str, int] = {}
        for obj in scenario.objects:
            next_id += 1
            self.mesh_scene.add(
                obj.name,
                object_mesh(obj),
                seg_id=next_id,
                T_base_part=obj.T_base_object(),
                color=np.round(np.asarray(obj.color) * 255).astype(np.uint8),
            )
            self.seg_labels[next_id] = obj.name
            self.materials[obj.name] = obj.material
            self.object_seg_ids[obj.name] = next_id
        self.see_through_ids = np.array(
            [self.object_seg_ids[o.name] for o in scenario.objects if o.material in SEE_THROUGH], dtype=np.int32
        )
        self.behind_scene: MeshScene | None = None
        if len(self.see_through_ids):
            self._build_behind_scene()

    def set_camera(self, camera: PinholeCamera) -> None:
        """Render from ``camera`` from now on (a bumped camera); the static hits are cast again for it."""
        self.camera = camera

    def static_hits(self) -> RayHits:
        """What the camera sees of the static scene (table and room) alone, cast once per camera."""
        cam = self.camera
        key = (cam.K.tobytes(), cam.T_cam_base.tobytes(), cam.width, cam.height)
        if self._static_hits is None or self._static_hits[0] != key:
            hits = _STATIC_HITS.get(self.static_key(), lambda: self.static_scene.render(cam).read_only())
            self._static_hits = (key, hits)
        return self._static_hits[1]

    def static_key(self) -> tuple:
        """What :meth:`static_hits` depends on: the static scene's content and the camera (a process-wide key)."""
        cam = self.camera
        if self._static_content is None:  # the static scene never changes (as the hits kept per camera assume)
            self._static_content = self.static_scene.content_key()
        return (self._static_content, cam.K.tobytes(), cam.T_cam_base.tobytes(), cam.width, cam.height)

    def render_hits(self) -> RayHits:
        """What every pixel of the camera sees now: the moving scene's hits merged with the static ones.

        A pixel takes the static surface (:meth:`static_hits`) where it is nearer than the moving
        scene's (or the moving scene has none there): the first hit of one scene holding both.
        """
        return self.render_partial().full()

    def render_partial(self) -> PartialHits:
        """:meth:`render_hits` as a kept frame and the pixels the moving parts may cover (``robot.hits``).

        The kept frame is the moving scene's resting parts (``MeshScene.render_partial``) merged with the
        static hits, once while both stay; each call merges only the pixels of the moving parts.
        """
        mesh = self.mesh_scene.render_partial(self.camera)
        room = self.static_hits()
        offset = len(mesh.base.part_names)
        if self._base is None or self._base[0] is not mesh.base or self._base[1] is not room:
            self._base = (mesh.base, room, _nearer(mesh.base, room.flat(), offset).read_only())
        hits = _nearer(mesh.hits, room.flat().rows(mesh.pixels), offset)
        return PartialHits(base=self._base[2], shape=mesh.shape, pixels=mesh.pixels, hits=hits)

    def _build_behind_scene(self) -> None:
        robot = self.robot
        if robot.mesh_kind != "collision":  # coarse meshes are enough behind glass, and cheap to re-pose
            urdf = self.scenario.resolve(self.scenario.robot.urdf) if self.scenario.robot.urdf else None
            # the Panda's collision model is loaded once per process (read only here, as the visual one)
            robot = default_robot("collision") if urdf is None else RobotModel.load(urdf, mesh_kind="collision")
        self._behind_robot = robot
        scene = MeshScene()
        add_robot(scene, robot, self.q)
        for obj in self.scenario.objects:
            if obj.material not in SEE_THROUGH:
                scene.add(
                    obj.name, object_mesh(obj), seg_id=self.object_seg_ids[obj.name], T_base_part=obj.T_base_object()
                )
        self.behind_scene = scene

    def set_state(self, q: np.ndarray, object_poses: dict[str, np.ndarray] | None = None) -> None:
        """Pose the robot at ``q`` (J,) and move objects (name -> (4, 4) ``T_base_object``)."""
        self.q = np.asarray(q, dtype=np.float64)
        update_robot(self.mesh_scene, self.robot, self.q)
        if object_poses:
            self.mesh_scene.set_poses(object_poses)
        if self.behind_scene is not None:
            self._behind_dirty = True
            self._behind_poses = object_poses

    def cast_behind(self, uv_px: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """What the rays through ``uv_px`` (N, 2) hit once see-through objects are removed.

        Returns:
            depth_m (N,), seg (N,) int32, point_base (N, 3), as :meth:`MeshScene.cast` (the static
            scene included: the nearer of its hit and the moving scene's).
        """
        if self.behind_scene is None:
            raise RuntimeError("the scene has no transparent or reflective objects")
        if getattr(self, "_behind_dirty", True):
            # one URDF, one chain: the rendered model's FK of q (kept since set_state) poses the coarse links too
            behind = self._behind_robot
            T = (self.robot if behind.urdf_path == self.robot.urdf_path else behind).fk(self.q)
            self.behind_scene.set_poses({link: T[link] for link in behind.link_meshes()})
            poses = {
                k: v for k, v in (getattr(self, "_behind_poses", None) or {}).items() if k in self.behind_scene.names
            }
            self.behind_scene.set_poses(poses)
            self._behind_dirty = False
        depth, seg, point = self.behind_scene.cast(self.camera, uv_px)
        d_static, s_static, p_static = self.static_scene.cast(self.camera, uv_px)
        nearer = d_static < depth
        depth, seg = np.where(nearer, d_static, depth), np.where(nearer, s_static, seg)
        return depth, seg, np.where(nearer[:, None], p_static, point)


def _nearer(hits: RayHits, room: RayHits, offset: int) -> RayHits:
    """Per ray the nearer of the moving scene's hit and the static one (flat hits of the same rays; a tie
    keeps the moving scene's). ``offset``: the moving scene's part count (the static parts' indices follow)."""
    nearer = room.depth_m < hits.depth_m
    pick = nearer[..., None]
    return RayHits(
        depth_m=np.where(nearer, room.depth_m, hits.depth_m),
        seg=np.where(nearer, room.seg, hits.seg),
        normal_base=np.where(pick, room.normal_base, hits.normal_base),
        point_base=np.where(pick, room.point_base, hits.point_base),
        part_index=np.where(nearer, room.part_index + offset, hits.part_index),
        part_names=hits.part_names + room.part_names,
        color=np.where(pick, room.color, hits.color),
        uv_px=hits.uv_px,
    )
