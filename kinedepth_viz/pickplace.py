"""Closed-loop marker pick-and-place in simulation (paper sections "End Effector Control" and
"Marker pick place task", Table II); the ``kinedepth-viz pick-place`` subcommand.

One control step (paper's loop, repeated until a phase ends or its step cap):
render the frame (``sim.render.Renderer``) -> simulated relative depth (``SimulatedMde``) ->
robot keypoints (``KeypointProjector.observe``) -> β_t (the estimator's ``step``) -> goal
g_t = f(r(g^p), β_t) K^-1 g^p from the detector's pixel (eq. compute_goal) -> end-effector state
x_t = f(r(γ^x), β_t) K^-1 γ^x (eq. state) -> one LQR action u_t on x_{t+1} = x_t + u_t ->
``DifferentialIK`` joint step on the Panda, with a null-space term holding the hand's orientation.

End-effector keypoint. The TCP pixel shows what lies between the fingers (marker, table), so γ^x
is a point on the hand housing's visible face: ``panda_hand`` + (0, 0, 0.03) m, its centre. The
regressor gives the depth of the surface seen at γ^x; the robot's own mesh gives how far behind
that surface the keypoint lies along the ray (δ, the same kinematic surface cast that yields o^i),
and forward kinematics the rigid hand offset from keypoint to TCP. The TCP estimate (``state_model="ray"``) lies on the
TCP's own pixel ray (FK + calibrated camera) at depth f(r(γ^x), β) + δ + (z_tcp - z_x), the last term
the camera-z offset keypoint -> TCP from FK: every depth comes from the regressor, and near the goal
state and goal share (nearly) one ray, so a common depth error moves both alike and cancels in the
image (the paper's reason for not using FK for x_t). Between measurements the state is predicted
with the FK displacement of the executed joint step (not the commanded u, which the IK only
approximates: that lag stopped the oracle 11-13 mm above the marker), then blended with the
measurement (``state_alpha``).

Goal offsets. The marker's pixel shows its upper surface; its axis lies one radius further along
the ray, perpendicular to the axis (``axis_point_behind_surface``), and the TCP is sent there
(plus ``grasp_z_offset_m``, never below a fingertip floor 2 mm above the table: the robot knows the
table it is mounted on; a goal below it slides back along its pixel ray to the floor height). The
marker depth is the median of f(r) over its pixels, on the centroid ray. The cup's centroid pixel shows its outer wall; its axis lies one cup
radius further (horizontally); the TCP is sent ``release_above_rim_m`` above the rim (table +
known cup height). A goal whose object is hidden (visible pixels < 70 % of the first frame's, e.g.
under the gripper) keeps its last 3D value.

Image-space final approach (``TaskConfig.final_approach``, method suffix ``+image`` / ``+table``, e.g.
``kf+image``): the descent from ``approach_height_m`` above the marker compares the FK TCP (its pixel and
camera depth, from kinematics + calibration) with a goal on the marker's pixel ray, whose depth is the
kinematic surface depth at γ^x plus the regressor's depth difference marker - γ^x (``+image``; a common
shift of f cancels), or the known marker-axis height above the table (``+table``; no depth in the descent).
Image-space placing (``TaskConfig.place_approach``, suffix ``+tablecup`` / ``+imagecup``): after the grasp the
FK TCP is lifted and servoed onto the cup axis found from the cup silhouette's bottom contour on the known
table plane (``pickplace_task.cup_axis_on_table``), at the known rim height (cup model) + release height.

The oracle method replaces f(r(.), β) by the ground-truth depth at the same pixels (upper bound).
Trial placements whose marker or cup is partly hidden at the start (``placement_visible``) are
re-drawn. Methods: the estimators and the presets of ``benchmark.METHODS`` (e.g. kf_disparity_slow).
Phases: warm-up (static, estimator converges) -> rotate the hand to the marker's yaw (joint 7) ->
approach above the marker -> descend -> close (grasp check, marker attached on success) -> lift
-> above the cup -> open (place check). Success criteria: ``pickplace_task``.
"""

from __future__ import annotations

import dataclasses
import math
import multiprocessing as mp
import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from .control import DifferentialIK, LQRController
from .keypoints import KeypointProjector, sample_bilinear
from .pickplace_task import (
    CONFIGS,
    TIP_BELOW_TCP_M,
    Placement,
    axis_point_behind_surface,
    cup_axis_on_table,
    detect,
    grasp_check,
    place_check,
    placed_scenario,
    sample_placement,
)
from .robot import DEFAULT_KEYPOINT_SPEC, KeypointSpec, RobotModel, load_keypoint_spec

DEFAULT_METHODS: tuple[str, ...] = ("kf", "lstm", "hybrid", "lsq", "affine", "kf_disparity_slow",
                                    "kf_disparity_surface", "oracle")
"""Paper variants, per-frame baselines, the depth benchmark's best presets (``benchmark.METHODS``), oracle."""
METHOD_VARIANTS: dict[str, str] = {"image": "image_diff", "table": "image_table",
                                   "imagecup": "image_diff", "tablecup": "image_table"}
"""Method-name suffixes (``kf+image``) selecting ``TaskConfig.final_approach`` for that method."""
PLACE_IMAGE_VARIANTS: frozenset[str] = frozenset({"imagecup", "tablecup"})
"""Suffixes that also set ``TaskConfig.place_approach = "image_table"`` (``kf+tablecup``)."""
EE_KEYPOINTS = tuple(KeypointSpec(name=f"ee{i}", link="panda_hand", offset_m=np.array([0.0, y, 0.03]))
                     for i, y in enumerate((0.0, -0.05, 0.05)))
"""End-effector keypoints γ^x: the hand housing's centre and two points 5 cm to either side."""


@dataclasses.dataclass(frozen=True)
class TaskConfig:
    """Controller and phase settings (defaults used for every reported number)."""

    lqr_Q: float = 1.0
    lqr_R: float = 0.5
    max_step_m: float = 0.025
    """LQR action clamp per control step."""
    warmup_steps: int = 6
    rotate_steps: int = 5
    approach_height_m: float = 0.10
    grasp_z_offset_m: float = 0.0
    """TCP this far above the estimated marker axis at the grasp. 0: the fingertip floor (2 mm above
    the table, TCP 1.5 mm above the axis) decides, which centres the TCP in the vertical window of
    ``grasp_check`` (-5.5 mm table contact .. +9.5 mm tips above the axis)."""
    lift_m: float = 0.12
    release_above_rim_m: float = 0.06
    tol_approach_m: float = 0.01
    tol_descend_m: float = 0.002
    tol_transport_m: float = 0.006
    caps: tuple[int, int, int, int] = (45, 30, 15, 50)
    """Step caps of approach, descend, lift, transport."""
    occluded_frac: float = 0.7
    """A goal is re-detected only while this fraction of its first-frame pixels is visible."""
    goal_alpha: float = 0.15
    """Weight of a new goal measurement in the goals' running (exponential) mean: objects are static."""
    state_alpha: float = 0.35
    """Weight of the regressor's state measurement against the kinematic prediction (below)."""
    state_model: str = "ray"
    """How x_t is formed from the regressor. ``"ray"``: on the TCP's own pixel ray (FK + camera), at
    depth f(r(γ^x), β) + δ + (z_tcp - z_x) (camera z offsets from FK), so near the goal state and goal
    lie on (nearly) the same ray and a common depth error cancels laterally. ``"offset"`` (the first
    version): the keypoint's 3D point plus the rigid 3D offset keypoint -> TCP."""
    floor_on_ray: bool = True
    """A marker goal below the fingertip floor slides back along its pixel ray to the floor height
    (keeps the image alignment) instead of being lifted vertically."""
    marker_depth: str = "median"
    """Marker goal depth: ``"median"`` of f(r) over the marker's pixels on the centroid ray (robust to
    pixels the MDE blends with the table), or ``"mean"`` (centroid of the lifted pixels)."""
    final_approach: str = "cartesian"
    """The descent onto the marker. ``"cartesian"``: state and goal both from the regressor (above).
    ``"image_diff"``: image-space final approach (``_goal_image``): the TCP's pixel and camera depth come
    from FK + calibration, the goal is the marker's pixel ray, and its depth is the FK depth of the hand
    keypoints' visible surface plus the regressor's depth *difference* marker - hand keypoints (a common
    shift of f cancels, a scale error only scales the small difference). ``"image_table"``: the same,
    with the goal on the marker pixel's ray at the known axis height (table top + marker radius; no
    depth used in the descent). Method-name suffixes ``+image`` / ``+table`` select them per method."""
    place_approach: str = "cartesian"
    """Lift and transport to the cup. ``"cartesian"``: regressor state x_t and the regressor-lifted cup
    goal. ``"image_table"``: the FK TCP is servoed onto the cup axis found from the cup's silhouette and
    the known table plane (``pickplace_task.cup_axis_on_table``: bottom-contour pixel rays meet the
    table, a circle of the known cup radius is fitted), at the known rim height (table top + cup
    height, an object-model constant) + ``release_above_rim_m``; no depth is used after the grasp.
    Suffixes ``+tablecup`` / ``+imagecup`` = ``+table`` / ``+image`` plus this."""


_ROBOT: RobotModel | None = None


def _robot() -> RobotModel:
    global _ROBOT
    if _ROBOT is None:
        _ROBOT = RobotModel.load(None, mesh_kind="collision")
    return _ROBOT


def _rot_error(R: np.ndarray, R_des: np.ndarray) -> np.ndarray:
    """½ Σ r_i × r*_i: zero only at R = R_des (errors below π)."""
    return 0.5 * np.cross(np.swapaxes(R, -1, -2), R_des.T).sum(axis=-2)


def _hold_orientation(robot: RobotModel, q: np.ndarray, R_des: np.ndarray, link: str, arm: np.ndarray,
                      gain: float = 0.7) -> np.ndarray:
    """One orientation correction in the null space of the link's position Jacobian."""
    eps = 1e-6
    batch = np.repeat(q[None], 1 + 2 * len(arm), axis=0)
    for k, j in enumerate(arm):
        batch[1 + 2 * k, j] += eps
        batch[2 + 2 * k, j] -= eps
    T = np.asarray(robot.fk(batch)[link], dtype=np.float64)
    e = _rot_error(T[:, :3, :3], R_des)
    Jp = ((T[1::2, :3, 3] - T[2::2, :3, 3]) / (2 * eps)).T
    Jr = -((e[1::2] - e[2::2]) / (2 * eps)).T
    N = np.eye(len(arm)) - np.linalg.pinv(Jp, rcond=1e-4) @ Jp
    JrN = Jr @ N
    dq = N @ (JrN.T @ np.linalg.solve(JrN @ JrN.T + 1e-4 * np.eye(3), gain * e[0]))
    out = q.copy()
    out[arm] = np.clip(q[arm] + np.clip(dq, -0.2, 0.2), robot.joint_limits[arm, 0], robot.joint_limits[arm, 1])
    return out


class _Episode:
    """One trial of one method: the simulator, the estimator and the controller."""

    def __init__(self, method: str, placement: Placement, mde_seed: int, cfg: TaskConfig) -> None:
        from .benchmark import make_method
        from .keypoints import RobotSurfaceSampler
        from .regressors import get_regressor
        from .sim.mde_sim import SimulatedMde
        from .sim.render import Renderer
        from .sim.scenario import default_scenario
        from .sim.scene import SimScene

        base, _, variant = method.partition("+")
        if variant:
            cfg = dataclasses.replace(cfg, final_approach=METHOD_VARIANTS[variant])
            if variant in PLACE_IMAGE_VARIANTS:
                cfg = dataclasses.replace(cfg, place_approach="image_table")
        self.cfg, self.method = cfg, method
        robot = self.robot = _robot()
        self.scenario = placed_scenario(default_scenario(), placement)
        self.scene = SimScene(self.scenario, robot)
        self.renderer = Renderer(self.scene)
        self.camera = self.scene.camera
        self.mde = SimulatedMde(self.scenario.mde, seed=mde_seed, image_size=(self.camera.height, self.camera.width))
        self.kp = KeypointProjector(robot, load_keypoint_spec(DEFAULT_KEYPOINT_SPEC))
        self.ee = KeypointProjector(robot, EE_KEYPOINTS)
        self.estimator, obs_kind = (None, "keypoints") if base == "oracle" else make_method(base)
        # dense robot-surface observations for the "*_surface" presets (seeded per trial)
        self.surface = (RobotSurfaceSampler(robot, num_samples=256, rng=np.random.default_rng([mde_seed, 1]))
                        if obs_kind == "surface" else None)
        self.regressor = None if self.estimator is None else get_regressor(self.estimator.family)
        self.marker, self.cup = self.scenario.object("marker"), self.scenario.object("cup")
        self.marker_id = self.scene.object_seg_ids["marker"]
        self.cup_id = self.scene.object_seg_ids["cup"]
        self.T_marker = self.marker.T_base_object()
        self.top_z = self.scenario.table.top_z
        self.q = robot.home_q.copy()
        self.q[-1] = robot.joint_limits[-1, 1]  # fingers open
        self.arm = np.array([i for i, n in enumerate(robot.actuated_joint_names) if "finger" not in n])
        self.lqr = LQRController(Q=cfg.lqr_Q, R=cfg.lqr_R, max_step_m=cfg.max_step_m)
        self.steps = 0
        self.n_ref: dict[int, int] = {}
        self.goal_marker: np.ndarray | None = None
        self.marker_yaw: float | None = None
        self.goal_cup: np.ndarray | None = None
        self.cup_xy_img: np.ndarray | None = None  # cup axis from silhouette + table plane (running mean)
        self.held: np.ndarray | None = None  # T_tcp_marker while grasped
        self.x_hat: np.ndarray | None = None
        self.state_err: list[float] = []
        self.marker_px: np.ndarray | None = None  # detector centroid pixel (running mean; camera static)
        self.marker_f: float | None = None  # median f(r) over the marker's pixels, this frame (None: hidden)
        self.marker_axis: np.ndarray | None = None
        self.ee_f: tuple[np.ndarray, np.ndarray] | None = None  # f(r(γ^x)) and FK surface depth at γ^x
        self.depth_diff: float | None = None  # running mean of f(marker) - f(γ^x) in the final approach
        self.final = False  # in the image-space final approach

    # ------------------------------------------------------------------ perception
    def _frame(self) -> None:
        """Render, relative depth, β, detections and the state estimate of the current q."""
        poses = {"marker": self.T_marker}
        out = self.renderer.render(self.q, poses)
        self.steps += 1
        rel = self.mde.predict(out.depth_m, seg=out.seg, transparent_mask=out.see_through_mask,
                               behind_depth_m=out.behind_depth_m)
        self.rel, self.depth_gt, self.seg = rel, out.depth_m, out.seg
        if self.estimator is not None:
            src = self.kp if self.surface is None else self.surface
            self.beta = self.estimator.step(src.observe(self.q, self.camera, rel)).mean
        self._update_goals()
        self._update_state()

    def _depth(self, uv: np.ndarray) -> np.ndarray:
        """Metric depth at pixels (N, 2): f(r(uv), β), or the ground truth for the oracle."""
        if self.estimator is None:
            return sample_bilinear(self.depth_gt, uv)
        return np.asarray(self.regressor.apply(sample_bilinear(self.rel, uv), self.beta), dtype=np.float64)

    def _lift(self, uv: np.ndarray) -> np.ndarray:
        uv = np.asarray(uv, float).reshape(-1, 2)
        return self.camera.backproject(uv, self._depth(uv))

    def _visible(self, det: Any, seg_id: int) -> bool:
        if det is None:
            return False
        self.n_ref.setdefault(seg_id, det.num_px)
        u, v = np.round(det.uv_px).astype(int)
        return det.num_px >= self.cfg.occluded_frac * self.n_ref[seg_id] and self.seg[v, u] == seg_id

    def _blend(self, old: np.ndarray | None, new: np.ndarray) -> np.ndarray:
        return new if old is None else old + self.cfg.goal_alpha * (new - old)

    def _update_goals(self) -> None:
        self.marker_f = None
        if self.held is None:
            det = detect(self.seg, self.marker_id)
            if self._visible(det, self.marker_id):
                v, u = np.nonzero(self.seg == self.marker_id)
                p = self._lift(np.stack([u, v], axis=1).astype(np.float64))
                p = p[np.all(np.isfinite(p), axis=1)]
                if len(p) >= 3:
                    c = p.mean(axis=0)  # centroid of the visible surface
                    self.marker_px = self._blend(self.marker_px, det.uv_px)
                    self.marker_f = float(np.median(self.camera.project(p)[1]))
                    if self.cfg.marker_depth == "median":
                        # robust: median depth of the marker's pixels, on the centroid pixel's ray
                        z_med = float(np.median(self.camera.project(p)[1]))
                        c = self.camera.backproject(det.uv_px[None], np.array([z_med]))[0]
                    w, V = np.linalg.eigh(np.cov((p[:, :2] - c[:2]).T))
                    axis = np.r_[V[:, -1], 0.0]  # the marker lies on the table
                    self.marker_axis = axis
                    # the area-weighted visible half of a cylinder is (pi/4) r in front of its axis
                    g = axis_point_behind_surface(self.camera, det.uv_px, c, axis, math.pi / 4 * self.marker.size[0])
                    self.goal_marker = self._blend(self.goal_marker, g)
                    yaw = math.atan2(axis[1], axis[0])
                    if self.marker_yaw is not None:  # axis sign is arbitrary: keep the nearer one
                        yaw = self.marker_yaw + ((yaw - self.marker_yaw + math.pi / 2) % math.pi - math.pi / 2)
                    self.marker_yaw = yaw if self.marker_yaw is None else self._blend(
                        np.array(self.marker_yaw), np.array(yaw)).item()
        det = detect(self.seg, self.cup_id)
        if self._visible(det, self.cup_id):
            # median depth of the cup pixels in a 5x5 window: the wall the centroid ray hits
            u0, v0 = np.round(det.uv_px).astype(int)
            vv, uu = np.mgrid[v0 - 2:v0 + 3, u0 - 2:u0 + 3]
            ok = (vv >= 0) & (uu >= 0) & (vv < self.seg.shape[0]) & (uu < self.seg.shape[1])
            vv, uu = vv[ok], uu[ok]
            sel = self.seg[vv, uu] == self.cup_id
            z = np.nanmedian(self._depth(np.stack([uu[sel], vv[sel]], axis=1).astype(np.float64)))
            if np.isfinite(z) and z > 0:
                p = self.camera.backproject(det.uv_px[None], np.array([z]))[0]
                g = axis_point_behind_surface(self.camera, det.uv_px, p, np.array([0.0, 0.0, 1.0]), self.cup.size[0])
                self.goal_cup = self._blend(self.goal_cup, g)
            if self.cfg.place_approach == "image_table" and self.held is None:
                # frozen once the marker is held: the arm may then cover the cup's bottom contour
                c_xy = cup_axis_on_table(self.camera, self.seg, self.cup_id, table_z=self.top_z,
                                         radius=self.cup.size[0])
                if c_xy is not None:
                    self.cup_xy_img = self._blend(self.cup_xy_img, c_xy)

    def _update_state(self) -> None:
        ob = self.ee.observe(self.q, self.camera)
        p_tcp = self.robot.fk(self.q)["panda_hand_tcp"][:3, 3]
        p_x = self.ee.keypoints_base(self.q)
        vis = ob.visible & np.isfinite(ob.depth_m)
        if vis.any():
            _, z_kp = self.camera.project(p_x[vis])
            delta = z_kp - ob.depth_m[vis]  # keypoints behind the surface their pixels show (robot mesh)
            f_kp = self._depth(ob.uv_px[vis])
            z = f_kp + delta
            ok_f = np.isfinite(f_kp)
            self.ee_f = (f_kp[ok_f], ob.depth_m[vis][ok_f]) if ok_f.any() else None
            ok = np.isfinite(z) & (z > 0)
            if ok.any():
                if self.cfg.state_model == "ray":
                    uv_tcp, z_tcp = self.camera.project(p_tcp[None])
                    z_t = float(np.mean(z[ok] + (z_tcp[0] - z_kp[ok])))  # TCP depth, FK camera-z offsets
                    meas = self.camera.backproject(uv_tcp, np.array([z_t]))[0]
                else:
                    meas = (self.camera.backproject(ob.uv_px[vis][ok], z[ok]) + (p_tcp - p_x[vis][ok])).mean(axis=0)
                a = self.cfg.state_alpha
                self.x_hat = meas if self.x_hat is None else self.x_hat + a * (meas - self.x_hat)
        else:
            self.ee_f = None
        # else keep the model prediction x_t + u_t made by the last action
        if self.final and self.marker_f is not None and self.ee_f is not None:
            # the depth difference marker - hand, both through the same regressor in the same frame
            d = self.marker_f - float(np.mean(self.ee_f[0]))
            self.depth_diff = d if self.depth_diff is None else self.depth_diff + self.cfg.goal_alpha * (d - self.depth_diff)
        if self.x_hat is not None:
            self.state_err.append(float(np.linalg.norm(self.x_hat - p_tcp)))

    # ------------------------------------------------------------------ control
    def _goal_tcp_marker(self, above: float) -> np.ndarray:
        g = self.goal_marker.copy()
        g[2] += self.cfg.grasp_z_offset_m
        floor = self.top_z + TIP_BELOW_TCP_M + 0.002
        if g[2] < floor:
            if self.cfg.floor_on_ray:  # depth too large: the goal lies where its ray meets the floor height
                c = self.camera.position_base
                g = c + (g - c) * (floor - c[2]) / (g[2] - c[2])
            g[2] = floor
        g[2] += above
        return g

    def _tcp_fk(self) -> np.ndarray:
        """The TCP from FK: in the image-space approach its pixel and camera depth (calibrated camera)."""
        return np.asarray(self.robot.fk(self.q)["panda_hand_tcp"], dtype=np.float64)[:3, 3]

    def _goal_image(self, above: float) -> np.ndarray:
        """Image-space final-approach goal for the TCP (``TaskConfig.final_approach``).

        The goal lies on the marker's pixel ray g^p (detector only). Its depth along the ray:
        ``image_diff``: the kinematic (robot-mesh) depth of the surface at the hand keypoints γ^x plus the
        regressor's difference f(r(g^p)) - f(r(γ^x)) (a shift error common to both cancels exactly, a
        scale error s gives (s - 1) times the small difference); ``image_table`` or no difference
        measured yet: the ray meets the known axis height, table top + marker radius. The state it is
        compared with is the FK TCP, i.e. the TCP pixel and its camera depth, so the lateral error is
        the pixel error (u_g - u_tcp) times depth / f.
        """
        cam, r = self.camera, self.marker.size[0]
        uv = self.marker_px[None]
        c = cam.position_base
        ray = cam.backproject(uv, np.ones(1))[0] - c
        if self.cfg.final_approach == "image_diff" and self.depth_diff is not None and self.ee_f is not None:
            z_s = float(np.mean(self.ee_f[1])) + self.depth_diff  # marker surface depth (camera z)
            p_s = cam.backproject(uv, np.array([z_s]))[0]
            g = axis_point_behind_surface(cam, self.marker_px, p_s, self.marker_axis, math.pi / 4 * r)
        else:
            g = c + ray * (self.top_z + r - c[2]) / ray[2]
        if not np.all(np.isfinite(g)) or g[2] - c[2] >= 0:
            g = c + ray * (self.top_z + r - c[2]) / ray[2]
        floor = self.top_z + TIP_BELOW_TCP_M + 0.002
        g = g.copy()
        g[2] += self.cfg.grasp_z_offset_m
        if g[2] < floor:  # slide back along the ray (as ``floor_on_ray``)
            g = c + (g - c) * (floor - c[2]) / (g[2] - c[2])
        g[2] = max(g[2], floor) + above
        return g

    def _act(self, goal: np.ndarray) -> None:
        u = self.lqr.action(self._tcp_fk() if self.final else self.x_hat, goal)
        q = self.dik.step(self.q, u)
        q = _hold_orientation(self.robot, q, self.R_des, "panda_hand_tcp", self.arm)
        # Prediction of x_{t+1}: the displacement the joints actually made (FK of the measured q), not
        # the commanded u, which the first-order IK and the orientation term only approximate; the
        # first version (x + u) lagged 3-4 mm at the end of the descent. Only a difference of FK is
        # used, the absolute state stays the regressor's (paper: biases of goal and state cancel).
        fk0, fk1 = np.asarray(self.robot.fk(np.stack([self.q, q]))["panda_hand_tcp"], dtype=np.float64)[:, :3, 3]
        self.q = q
        self.x_hat = self.x_hat + (fk1 - fk0)
        if self.held is not None:
            self.T_marker = self.robot.fk(self.q)["panda_hand_tcp"] @ self.held

    def _servo(self, goal_fn: Any, tol: float, cap: int) -> None:
        for _ in range(cap):
            goal = goal_fn()
            if np.linalg.norm((self._tcp_fk() if self.final else self.x_hat) - goal) < tol:
                return
            self._act(goal)
            self._frame()

    def run(self) -> dict[str, Any]:
        cfg, robot = self.cfg, self.robot
        for _ in range(cfg.warmup_steps):
            self._frame()
        if self.goal_marker is None or self.goal_cup is None or self.x_hat is None:
            return {"success": False, "grasp": False, "place": False, "reason": "not_detected", "steps": self.steps}
        # rotate joint 7 so that the hand's x axis lies along the marker (the hand points down at home)
        T0 = robot.fk(self.q)["panda_hand_tcp"]
        q_test = self.q.copy()
        q_test[6] += 0.1
        dyaw = math.atan2(*robot.fk(q_test)["panda_hand_tcp"][1::-1, 0]) - math.atan2(*T0[1::-1, 0])
        dyaw_dq = ((dyaw + math.pi) % (2 * math.pi) - math.pi) / 0.1
        d = (self.marker_yaw - math.atan2(T0[1, 0], T0[0, 0]) + math.pi / 2) % math.pi - math.pi / 2
        q7 = float(np.clip(self.q[6] + d / dyaw_dq, *robot.joint_limits[6]))
        for q7_t in np.linspace(self.q[6], q7, cfg.rotate_steps + 1)[1:]:
            self.q[6] = q7_t
            self._frame()
        R_now = robot.fk(self.q)["panda_hand_tcp"][:3, :3]
        z = np.array([0.0, 0.0, -1.0])
        x = R_now[:, 0] - (R_now[:, 0] @ z) * z
        x /= np.linalg.norm(x)
        self.R_des = np.stack([x, np.cross(z, x), z], axis=1)
        self.dik = DifferentialIK(robot, "panda_hand_tcp", q_home=self.q.copy())
        a, dsc, li, tr = cfg.caps
        self._servo(lambda: self._goal_tcp_marker(cfg.approach_height_m), cfg.tol_approach_m, a)
        if cfg.final_approach == "cartesian":
            self._servo(lambda: self._goal_tcp_marker(0.0), cfg.tol_descend_m, dsc)
        else:  # image-space final approach: the hand is ~approach_height_m above the marker now
            self.final = True
            self._frame()  # first depth-difference measurement with the hand near the marker
            self._servo(lambda: self._goal_image(0.0), cfg.tol_descend_m, dsc)
            self.final = False
        T_tcp = robot.fk(self.q)["panda_hand_tcp"]
        m_true = self.T_marker[:3, 3]
        grasp = grasp_check(T_tcp, m_true, self.T_marker[:3, 2], radius=self.marker.size[0],
                            length=self.marker.size[1], table_top_z=self.top_z)
        res: dict[str, Any] = {
            "grasp": grasp.success, "grasp_reason": grasp.reason,
            "grasp_error_mm": [round(v, 2) for v in grasp.error_tcp_mm],
            "grasp_yaw_error_deg": round(grasp.yaw_error_deg, 2),
            "marker_goal_error_mm": round(float(np.linalg.norm(self.goal_marker - m_true)) * 1000, 2),
        "depth_diff_m": None if self.depth_diff is None else round(self.depth_diff, 4),
        }
        if grasp.success:
            self.q[-1] = self.marker.size[0]  # fingers on the marker
            self.held = np.linalg.inv(T_tcp) @ self.T_marker
            self._frame()
            rim_z = self.top_z + self.cup.size[1]  # known cup model on the known table
            cup_goal_xy = self.goal_cup[:2]
            if cfg.place_approach == "image_table" and self.cup_xy_img is not None:
                self.final = True  # state = FK TCP from here on (no depth after the grasp)
                cup_goal_xy = self.cup_xy_img
            x_lift = (self._tcp_fk() if self.final else self.x_hat).copy()
            self._servo(lambda: x_lift + np.array([0.0, 0.0, cfg.lift_m]), cfg.tol_approach_m, li)
            if self.final:
                self._servo(lambda: np.r_[cup_goal_xy, rim_z + cfg.release_above_rim_m], cfg.tol_transport_m, tr)
            else:
                self._servo(lambda: np.r_[self.goal_cup[:2], rim_z + cfg.release_above_rim_m], cfg.tol_transport_m, tr)
            self.final = False
            cup_xy = np.asarray(self.cup.position[:2])
            place = place_check(self.T_marker[:3, 3], cup_xy, cup_inner_radius=self.cup.size[0] - self.cup.size[2],
                                rim_z=rim_z, marker_radius=self.marker.size[0])
            res.update({"place": place.success, "place_reason": place.reason,
                        "release_error_mm": round(place.horizontal_error_mm, 2),
                        "release_height_above_rim_mm": round(place.height_above_rim_mm, 2),
                        "cup_goal_error_mm": round(float(np.hypot(*(self.goal_cup[:2] - cup_xy))) * 1000, 2),
                        "cup_image_goal_error_mm": (None if self.cup_xy_img is None else
                                                    round(float(np.hypot(*(self.cup_xy_img - cup_xy))) * 1000, 2))})
        else:
            res.update({"place": False, "place_reason": "no_grasp", "release_error_mm": None})
        res["success"] = bool(res["grasp"] and res["place"])
        res["reason"] = "ok" if res["success"] else (res["grasp_reason"] if not grasp.success else res["place_reason"])
        res["steps"] = self.steps
        res["state_error_mm_median"] = round(float(np.median(self.state_err)) * 1000, 2) if self.state_err else None
        return res


def run_trial(method: str, placement: Placement, mde_seed: int, cfg: TaskConfig = TaskConfig()) -> dict[str, Any]:
    """One closed-loop pick-and-place trial; returns its JSON-ready details."""
    t0 = time.perf_counter()
    res = _Episode(method, placement, mde_seed, cfg).run()
    res["wall_s"] = round(time.perf_counter() - t0, 2)
    return res


def placement_visible(placement: Placement, *, min_frac: float = 0.9) -> bool:
    """Whether marker and cup are in clear view of the camera with the robot at home.

    Points inside the objects are projected: 11 on the marker's axis (over 90 % of its length) and
    24 + 12 inside the cup's wall (mid-wall radius) at the rim and, on the camera-facing half, at
    mid-height. The ray to a point inside a solid hits that solid first unless something is in
    front, so a point counts as seen where the rendered segmentation at its pixel is its own object. Both need ``min_frac`` seen: a
    marker half behind the glass or the arm gives a goal pixel that is not the marker's centre
    (trial 24 of seed 0 was "not_detected": its centroid pixel showed the glass in front of it).
    """
    from .sim.render import Renderer
    from .sim.scenario import default_scenario
    from .sim.scene import SimScene

    robot = _robot()
    sc = placed_scenario(default_scenario(), placement)
    scene = SimScene(sc, robot)
    out = Renderer(scene).render(robot.home_q)
    cam = scene.camera
    marker, cup = sc.object("marker"), sc.object("cup")
    T = marker.T_base_object()
    t = np.linspace(-0.45, 0.45, 11) * marker.size[1]
    pts_m = T[:3, 3] + t[:, None] * T[:3, 2]
    c = np.asarray(cup.position, float)
    ang = np.linspace(0, 2 * np.pi, 24, endpoint=False)
    ring = np.stack([np.cos(ang), np.sin(ang), np.zeros_like(ang)], axis=1) * (cup.size[0] - 0.5 * cup.size[2])
    front = ring[:, :2] @ (cam.position_base[:2] - c[:2]) > 0
    pts_c = np.concatenate([c + ring + [0.0, 0.0, 0.5 * cup.size[1] - 0.001], (c + ring)[front]])

    def seen(pts: np.ndarray, seg_id: int) -> float:
        uv, z = cam.project(pts)
        ok = cam.in_image(uv) & (z > 0)
        hit = np.zeros(len(pts), bool)
        ij = np.round(uv[ok]).astype(int)
        hit[ok] = out.seg[ij[:, 1], ij[:, 0]] == seg_id
        return float(hit.mean())

    return (seen(pts_m, scene.object_seg_ids["marker"]) >= min_frac
            and seen(pts_c, scene.object_seg_ids["cup"]) >= min_frac)


def trial_placements(trials: int, seed: int, *, check_visible: bool = True) -> list[tuple[Placement, int]]:
    """The placements (configs cycling easy, intermediate, hard) and MDE seeds of a run.

    Trial k draws from ``SeedSequence([seed, k])``; a placement failing ``placement_visible`` is
    re-drawn from ``SeedSequence([seed, k, attempt])`` (attempt 1, 2, ...), so visible placements
    are the same as without the check.
    """
    from .sim.scenario import default_scenario

    sc = default_scenario()
    out = []
    for k in range(trials):
        for attempt in range(50):
            ss = np.random.SeedSequence([seed, k] if attempt == 0 else [seed, k, attempt])
            place_ss, mde_ss = ss.spawn(2)
            placement = sample_placement(sc, CONFIGS[k % 3], np.random.default_rng(place_ss))
            if not check_visible or placement_visible(placement):
                break
        out.append((placement, int(mde_ss.generate_state(1)[0])))
    return out


def _worker_init() -> None:
    import torch

    torch.set_num_threads(1)


def _job(args: tuple[str, int, Placement, int]) -> tuple[str, int, dict[str, Any]]:
    method, k, placement, mde_seed = args
    return method, k, run_trial(method, placement, mde_seed)


def run_pick_place(*, trials: int = 25, seed: int = 0, methods: Sequence[str] = DEFAULT_METHODS,
                   workers: int = 1, progress: bool = True) -> dict[str, Any]:
    """Run every method on the same ``trials`` placements; the JSON of ``kinedepth-viz pick-place``.

    Deterministic for a seed (each trial's randomness comes from ``SeedSequence([seed, k])``,
    independent of the worker it runs on).
    """
    from tqdm import tqdm

    from .benchmark import METHODS
    from .estimators import ESTIMATORS

    methods = list(dict.fromkeys(methods))
    valid = list(dict.fromkeys([*METHODS, *ESTIMATORS, "oracle"]))
    for m in methods:
        base, plus, variant = m.partition("+")
        if base not in valid or (plus and variant not in METHOD_VARIANTS):
            raise ValueError(f"unknown method {m!r}; valid: {', '.join(valid)}")
    if trials < 1 or workers < 1:
        raise ValueError("trials and workers must be >= 1")
    t0 = time.perf_counter()
    plan = trial_placements(trials, seed)
    jobs = [(m, k, p, s) for m in methods for k, (p, s) in enumerate(plan)]
    results: dict[tuple[str, int], dict[str, Any]] = {}
    bar = tqdm(total=len(jobs), desc="pick-place", unit="trial", disable=not progress, dynamic_ncols=True)
    if workers == 1:
        _worker_init()
        for job in jobs:
            m, k, r = _job(job)
            results[m, k] = r
            bar.update()
    else:
        with mp.get_context("spawn").Pool(workers, initializer=_worker_init) as pool:
            for m, k, r in pool.imap_unordered(_job, jobs):
                results[m, k] = r
                bar.update()
    bar.close()
    out: dict[str, Any] = {"methods": {}, "trials": trials, "seed": seed,
                           "placements": [dataclasses.asdict(p) for p, _ in plan],
                           "task": dataclasses.asdict(TaskConfig())}
    for m in methods:
        per = [dict(results[m, k], trial=k, config=plan[k][0].config) for k in range(trials)]
        by = {}
        for c in CONFIGS:
            sel = [r["success"] for r in per if r["config"] == c]
            by[c] = round(float(np.mean(sel)), 4) if sel else None
        lat = [abs(r["grasp_error_mm"][1]) for r in per if r.get("grasp_error_mm")]
        rel_err = [r["release_error_mm"] for r in per if r.get("release_error_mm") is not None]
        out["methods"][m] = {
            "success_rate": round(float(np.mean([r["success"] for r in per])), 4),
            "by_config": by,
            "trials": trials,
            "grasp_rate": round(float(np.mean([r["grasp"] for r in per])), 4),
            "place_rate_given_grasp": (round(float(np.mean([r["place"] for r in per if r["grasp"]])), 4)
                                       if any(r["grasp"] for r in per) else None),
            "median_grasp_lateral_error_mm": round(float(np.median(lat)), 2) if lat else None,
            "median_release_error_mm": round(float(np.median(rel_err)), 2) if rel_err else None,
            "per_trial": per,
        }
    out["wall_s"] = round(time.perf_counter() - t0, 1)
    return out
