"""The 3D scene: robot, camera frustum, point clouds and keypoints, built once and updated per frame.

Every node is created in ``SceneView.__init__``; ``update`` only assigns properties, all inside one
``server.atomic()`` block so a browser never draws a frame whose points and colours disagree.
Arrays handed to viser are numpy (float32 positions, uint8 colours): never torch tensors.
"""

from __future__ import annotations

import math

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
        self.frustum = scene.add_camera_frustum(
            "/camera",
            fov=fov,
            aspect=cam.width / cam.height,
            scale=0.15,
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
        # Start the browser camera beside the real one (rotated 35° about +Z, a bit further and higher),
        # looking at the robot, so the frustum and the cloud are both in view.
        c, s_ = math.cos(math.radians(35)), math.sin(math.radians(35))
        eye = np.array([[c, -s_, 0], [s_, c, 0], [0, 0, 1]]) @ cam.position_base * 1.4 + np.array([0, 0, 0.3])
        server.initial_camera.position = tuple(float(x) for x in eye)
        server.initial_camera.look_at = (0.2, 0.0, 0.3)
        server.initial_camera.up = (0.0, 0.0, 1.0)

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
    ) -> None:
        """Show frame ``res``. Arrays are prepared first; the atomic block only assigns.

        Args:
            robot_poses: ``robot_poses(res.q)`` computed beforehand (None: computed here).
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
            self.cloud.points = pts
            self.cloud.colors = cols
            self.cloud.point_size = display.point_size
            self.cloud.visible = display.show_cloud
            if gt is not None:
                self.gt_cloud.points, self.gt_cloud.colors = gt, gt_c
                self.gt_cloud.point_size = display.point_size
            self.gt_cloud.visible = gt is not None and display.show_gt_cloud
            if base is not None:
                self.baseline_cloud.points = base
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


def _nonempty(points: np.ndarray, colors: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """viser needs at least one point: an empty cloud becomes one black point at the origin."""
    if len(points) == 0:
        return _EMPTY, _EMPTY_RGB
    cols = colors if colors is not None else np.zeros_like(points, dtype=np.uint8)
    return np.ascontiguousarray(points, dtype=np.float32), np.ascontiguousarray(cols, dtype=np.uint8)
