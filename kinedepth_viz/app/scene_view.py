"""The 3D scene: robot, camera frustum, point clouds and keypoints, built once and updated per frame.

Every node is created in ``SceneView.__init__``; ``update`` only assigns properties, all inside one
``server.atomic()`` block so a browser never draws a frame whose points and colours disagree.
Arrays handed to viser are numpy (float32 positions, uint8 colours): never torch tensors.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import viser
import viser.transforms as vtf
from viser.extras import ViserUrdf

from .config import DisplayConfig
from .frame_data import FrameResult
from .session import ReplaySession

_EMPTY = np.zeros((1, 3), dtype=np.float32)
_EMPTY_RGB = np.zeros((1, 3), dtype=np.uint8)
KP_KINEMATIC_RGB = (40, 200, 60)
KP_ESTIMATED_RGB = (230, 40, 40)
BASELINE_RGB = (255, 170, 0)
PLANE_RGB = (0, 200, 220)
PICK_RGB = (255, 0, 255)
SECOND_RGB = (0, 120, 255)
"""The second method's cloud (side by side): one colour, so it is told apart from the first's."""
FRUSTUM_SCALE = 0.15
F16_MAX_EXTENT_M = 2.0
"""Clouds go out as float16 when every point lies within this of the cloud node's origin (per coordinate).

float16 has 10 fraction bits: a coordinate |x| < 2 m (exponent <= 0) is rounded to a multiple of 2^-10 m, an
error of at most 2^-11 m = 0.49 mm, so a point moves at most √3 · 2^-11 m = 0.85 mm < 1 mm. Each cloud node is
placed at the centre of its points' bounding box (snapped to ``F16_ORIGIN_GRID_M`` so it rarely moves) and the
points are sent relative to it; a cloud wider than 2 × 2 m goes out as float32 (exact as before)."""
F16_ORIGIN_GRID_M = 0.25


def cloud_payload(
    points: np.ndarray, origin: tuple[float, float, float] | None = None
) -> tuple[np.ndarray, tuple[float, float, float], str]:
    """(points relative to the node origin, the origin, "float16" or "float32") for a point-cloud node.

    ``origin``: the node's current origin, kept while the points fit around it in float16 (a flat max, cheap);
    otherwise a new one from the points' bounding box (snapped to ``F16_ORIGIN_GRID_M``).
    """
    p = np.asarray(points, dtype=np.float32)
    if origin is not None:
        rel = p - np.asarray(origin, dtype=np.float32)
        if len(rel) == 0 or float(np.abs(rel).max()) < F16_MAX_EXTENT_M:
            return rel, origin, "float16"
    lo, hi = (p.min(axis=0), p.max(axis=0)) if len(p) else (np.zeros(3), np.zeros(3))
    new = tuple(float(x) for x in np.round((lo + hi) / 2 / F16_ORIGIN_GRID_M) * F16_ORIGIN_GRID_M)
    rel = p - np.asarray(new, dtype=np.float32)
    extent = float(np.abs(rel).max()) if len(rel) else 0.0
    return rel, new, "float16" if extent < F16_MAX_EXTENT_M else "float32"


def _assign_cloud(handle: Any, points: np.ndarray, payload: tuple | None = None) -> None:
    """Assign a cloud's points as ``cloud_payload`` says (precision first: viser casts points to it);
    ``payload``: ``cloud_payload`` already computed (on the compute thread) for these points."""
    old = tuple(float(x) for x in handle.position)
    rel, origin, precision = payload or cloud_payload(points, old if handle.precision == "float16" else None)
    if handle.precision != precision:
        handle.precision = precision
    if origin != old:
        handle.position = origin
    handle.points = rel


def frustum_image_depth(fov: float, aspect: float, scale: float) -> float:
    """Camera z (m) of the plane where viser draws a frustum's image: its client normalises the frustum
    (x, y, z) = (tan(fov/2) aspect, tan(fov/2), 1) to volume 1/3 by the cube root, then scales it
    (``client/src/CameraFrustumVariants.tsx``), so a click on the image can be traced back to its pixel."""
    y = math.tan(fov / 2.0)
    return scale / math.cbrt(y * y * aspect / 3.0)


class SceneView:
    """Scene nodes of one replay session on one viser server (shared by all connected browsers)."""

    def __init__(self, server: viser.ViserServer, session: ReplaySession, *, robot_meshes: str = "visual") -> None:
        """Create every node.

        Args:
            robot_meshes: "visual" (~135k triangles, ~10 MB on first connect) or "collision"
                (~2k triangles; used for small static exports).
        """
        self._server = server
        self._session = session
        self._collision = robot_meshes == "collision"
        scene = server.scene
        scene.set_up_direction("+z")
        cam = session.camera
        T = cam.T_base_cam
        wxyz = vtf.SO3.from_matrix(T[:3, :3]).wxyz
        collision = robot_meshes == "collision"
        self.urdf = ViserUrdf(
            server,
            session.robot.urdf,
            root_node_name="/robot",
            load_meshes=not collision,
            load_collision_meshes=collision,
            collision_mesh_color_override=(0.85, 0.85, 0.88),
        )
        self.grid = scene.add_grid("/grid", width=2.0, height=2.0, cell_size=0.1, position=(0.0, 0.0, 0.0))
        fov = 2.0 * math.atan(cam.height / (2.0 * cam.K[1, 1]))
        self.fov = fov
        self.image_depth_m = frustum_image_depth(fov, cam.width / cam.height, FRUSTUM_SCALE)
        """Camera z of the frustum's image plane (``readout.pick_image``)."""
        self.frustum = scene.add_camera_frustum(
            "/camera",
            fov=fov,
            aspect=cam.width / cam.height,
            scale=FRUSTUM_SCALE,
            thickness=0.004,
            color=(60, 60, 200),
            wxyz=wxyz,
            position=T[:3, 3],
        )
        self.cloud = scene.add_point_cloud(
            "/cloud/metric", _EMPTY, _EMPTY_RGB, point_size=0.006, precision="float32", point_shape="square"
        )
        self.gt_cloud = scene.add_point_cloud(
            "/cloud/gt", _EMPTY, _EMPTY_RGB, point_size=0.006, precision="float32", visible=False
        )
        self.baseline_cloud = scene.add_point_cloud(
            "/cloud/baseline", _EMPTY, BASELINE_RGB, point_size=0.006, precision="float32", visible=False
        )
        # The support-plane samples the estimator observes (keypoints+plane only).
        self.plane_samples = scene.add_point_cloud(
            "/keypoints/plane",
            _EMPTY,
            PLANE_RGB,
            point_size=0.012,
            precision="float32",
            point_shape="circle",
            visible=False,
        )
        m = len(session.spec)
        zeros = np.zeros((m, 3), dtype=np.float32)
        self.kp_kinematic = scene.add_point_cloud(
            "/keypoints/kinematic", zeros, KP_KINEMATIC_RGB, point_size=0.025, precision="float32", point_shape="circle"
        )
        self.kp_estimated = scene.add_point_cloud(
            "/keypoints/estimated",
            zeros,
            KP_ESTIMATED_RGB,
            point_size=0.025,
            precision="float32",
            point_shape="diamond",
        )
        # One batched node for all M error segments (viser's performance tips).
        self.kp_error = scene.add_line_segments(
            "/keypoints/error", np.zeros((m, 2, 3), dtype=np.float32), (230, 40, 40), thickness=0.004
        )
        # Picks: a marker per picked pixel, the ruler's segment and its length.
        self.picks = scene.add_point_cloud(
            "/measure/picks",
            _EMPTY,
            PICK_RGB,
            point_size=0.03,
            precision="float32",
            point_shape="circle",
            visible=False,
        )
        self.ruler = scene.add_line_segments(
            "/measure/ruler", np.zeros((1, 2, 3), np.float32), PICK_RGB, thickness=0.006, visible=False
        )
        self.ruler_label = scene.add_label("/measure/ruler_label", "", visible=False)
        # The second method's cloud (side by side).
        self.second_cloud = scene.add_point_cloud(
            "/cloud/second", _EMPTY, SECOND_RGB, point_size=0.006, precision="float32", visible=False
        )
        # The first view is the recording's camera: the robot and table fill it as in the frames.
        self.set_initial_view()

    def camera_view(self) -> tuple[tuple[float, ...], tuple[float, ...], tuple[float, ...], float]:
        """(position, look_at, up, vertical fov) of the recording's camera, for a browser's camera."""
        cam = self._session.camera
        T = cam.T_base_cam
        pos = T[:3, 3]
        look = pos + T[:3, 2] * 1.0  # along the optical axis (camera +z)
        # Image up is camera -y; with no roll (the camera's x axis horizontal) the scene's +z gives the same
        # view and keeps the orbit controls level.
        up = np.array([0.0, 0.0, 1.0]) if abs(T[2, 0]) < 1e-3 else -T[:3, 1]
        return tuple(map(float, pos)), tuple(map(float, look)), tuple(map(float, up)), float(self.fov)

    def set_initial_view(self) -> None:
        """Every new browser starts looking from the recording's camera."""
        pos, look, up, fov = self.camera_view()
        ic = self._server.initial_camera
        ic.position, ic.look_at, ic.up = pos, look, up
        ic.fov = fov

    def view_from_camera(self, client: viser.ClientHandle) -> None:
        """Move one browser's camera to the recording's camera."""
        pos, look, up, fov = self.camera_view()
        with client.atomic():
            client.camera.up_direction = up
            client.camera.position = pos
            client.camera.look_at = look
            client.camera.fov = fov

    def cloud_payload(self, points: np.ndarray) -> tuple:
        """``cloud_payload`` of the metric cloud around its node's current origin (for ``update(cloud=...)``)."""
        h = self.cloud
        return cloud_payload(points, tuple(float(x) for x in h.position) if h.precision == "float16" else None)

    def robot_poses(self, q: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]] | None:
        """(wxyz, position) of every URDF joint frame at ``q``: what ``ViserUrdf.update_cfg`` assigns.

        Split off so the app's compute thread can do the forward kinematics (yourdfpy, ~10 ms for
        the Panda) while the loop thread draws; ``update(..., robot_poses=...)`` only assigns.
        None if this viser's ``ViserUrdf`` is not laid out as expected (``update`` then calls
        ``update_cfg``). Not thread-safe: one caller at a time.
        """
        u = self.urdf
        try:
            urdf, joints, scale = u._urdf, u._joint_map_values, u._scale
            urdf.update_cfg(np.asarray(q, dtype=np.float64))
            out = []
            for joint in joints:
                T = urdf.get_transform(joint.child, joint.parent, collision_geometry=not u._load_meshes)
                out.append((vtf.SO3.from_matrix(T[:3, :3]).wxyz, T[:3, 3] * scale))
            return out
        except AttributeError:
            return None

    def update(
        self,
        res: FrameResult,
        display: DisplayConfig,
        *,
        frustum_image: np.ndarray | None = None,
        robot_poses: list[tuple[np.ndarray, np.ndarray]] | None = None,
        second: np.ndarray | None = None,
        second_visible: bool = True,
        cloud: tuple | None = None,
    ) -> None:
        """Show frame ``res``. Arrays are prepared first; the atomic block only assigns.

        Args:
            robot_poses: ``robot_poses(res.q)`` computed beforehand (None: computed here).
            second: the second method's cloud (side by side), None: hidden.
            second_visible: its toggle.
            cloud: ``cloud_payload(res.cloud_points, ...)`` computed beforehand (None: computed here).
        """
        pts, cols = _nonempty(res.cloud_points, res.cloud_colors)
        kin = np.nan_to_num(res.kp_kinematic).astype(np.float32)
        est = res.kp_estimated.astype(np.float32)
        # A keypoint without an estimate collapses to its kinematic position (zero-length segment).
        est = np.where(np.isfinite(est), est, kin).astype(np.float32)
        segs = np.ascontiguousarray(np.stack([kin, est], axis=1), dtype=np.float32)
        gt = gt_c = None
        if res.gt_points is not None:
            gt, gt_c = _nonempty(res.gt_points, res.gt_colors)
        base = None if res.baseline_points is None else _nonempty(res.baseline_points, None)[0]
        plane = getattr(res, "plane_points", None)
        plane = None if plane is None else _nonempty(plane, None)[0]
        q = np.asarray(res.q, dtype=np.float64)
        frames = getattr(self.urdf, "_joint_frames", None)
        if robot_poses is None or frames is None or len(frames) != len(robot_poses):
            robot_poses = self.robot_poses(q)
        with self._server.atomic():
            if robot_poses is None or frames is None:
                self.urdf.update_cfg(q)
            else:
                for h, (wxyz, pos) in zip(frames, robot_poses):
                    h.wxyz, h.position = wxyz, pos
            if self._collision:
                self.urdf.show_collision = display.show_robot
            else:
                self.urdf.show_visual = display.show_robot
            _assign_cloud(self.cloud, pts, cloud if len(res.cloud_points) else None)
            self.cloud.colors = cols
            self.cloud.point_size = display.point_size
            self.cloud.visible = display.show_cloud
            if gt is not None:
                _assign_cloud(self.gt_cloud, gt)
                self.gt_cloud.colors = gt_c
                self.gt_cloud.point_size = display.point_size
            self.gt_cloud.visible = gt is not None and display.show_gt_cloud
            if base is not None:
                _assign_cloud(self.baseline_cloud, base)
                self.baseline_cloud.point_size = display.point_size
            self.baseline_cloud.visible = base is not None and display.show_baseline_cloud
            self.kp_kinematic.points = kin
            self.kp_estimated.points = est
            self.kp_error.points = segs
            for h in (self.kp_kinematic, self.kp_estimated, self.kp_error):
                h.visible = display.show_keypoints
            if plane is not None:
                self.plane_samples.points = plane
            self.plane_samples.visible = plane is not None and display.show_keypoints
            self.frustum.visible = display.show_frustum
            if frustum_image is not None:
                self.frustum.image = frustum_image
            self._show_picks(res)
            if second is not None:
                sp = _nonempty(second, None)[0]
                _assign_cloud(self.second_cloud, sp)
                self.second_cloud.point_size = display.point_size
            self.second_cloud.visible = second is not None and second_visible

    def _show_picks(self, res: FrameResult) -> None:
        """Markers at the picks that have depth; the ruler's segment and length label."""
        pts = [r.point_base for r in res.readouts if r is not None]
        self.picks.visible = bool(pts)
        if pts:
            self.picks.points = np.asarray(pts, dtype=np.float32).reshape(-1, 3)
        d = res.distance
        self.ruler.visible = self.ruler_label.visible = d is not None
        if d is not None:
            a, b = res.readouts[0].point_base, res.readouts[1].point_base
            self.ruler.points = np.asarray([[a, b]], dtype=np.float32)
            self.ruler_label.text = f"{d.distance_m:.3f} ± {d.sigma_m:.3f} m"
            self.ruler_label.position = tuple(float(x) for x in (a + b) / 2)


def _nonempty(points: np.ndarray, colors: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """viser needs at least one point: an empty cloud becomes one black point at the origin."""
    if len(points) == 0:
        return _EMPTY, _EMPTY_RGB
    cols = colors if colors is not None else np.zeros_like(points, dtype=np.uint8)
    return np.ascontiguousarray(points, dtype=np.float32), np.ascontiguousarray(cols, dtype=np.uint8)
