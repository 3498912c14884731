"""One closed-loop pick-and-place trial (``kinedepth_viz.pickplace.run``): perception, state, goals, phases.

One control step (paper's loop, repeated until a phase ends or its step cap):
render the frame (``sim.render.Renderer``) -> simulated relative depth (``SimulatedMde``) ->
robot keypoints (``KeypointProjector.observe``) -> β_t (the estimator's ``step``) -> goal
g_t = f(r(g^p), β_t) K^-1 g^p from the detector's pixel (eq. compute_goal) -> end-effector state
x_t = f(r(γ^x), β_t) K^-1 γ^x (eq. state) -> one LQR action u_t on x_{t+1} = x_t + u_t ->
``DifferentialIK`` joint step on the Panda, with a null-space term holding the hand's orientation
(``pickplace_motion``).

How γ^x becomes the TCP estimate and how goals are offset from what pixels show: docs/pickplace.md.
"""

from __future__ import annotations

import dataclasses
import math
import time
from typing import Any

import numpy as np

from ..observe.keypoints import KeypointProjector
from ..observe.rel_sampling import sample_bilinear
from ..robot.keypoint_spec import DEFAULT_KEYPOINT_SPEC, load_keypoint_spec
from ..robot.model import default_robot
from .config import EE_KEYPOINTS, METHOD_VARIANTS, PLACE_IMAGE_VARIANTS, TABLE_YAW_VARIANTS, TaskConfig
from .control import DifferentialIK, LQRController
from .motion import hand_down_orientation, hold_orientation, joint7_for_yaw
from .task import (
    TIP_BELOW_TCP_M,
    Placement,
    axis_point_behind_surface,
    cup_axis_on_table,
    detect,
    grasp_check,
    marker_yaw_on_table,
    place_check,
    placed_scenario,
    point_at_height,
    with_camera_preset,
)


class StageClock:
    """Seconds spent per stage of the loop: ``clock(stage)`` books the time since the last call to ``stage``
    (``clock(None)`` restarts without booking)."""

    def __init__(self) -> None:
        self.seconds: dict[str, float] = {}
        self._t = time.perf_counter()

    def clock(self, stage: str | None) -> None:
        now = time.perf_counter()
        if stage is not None:
            self.seconds[stage] = self.seconds.get(stage, 0.0) + now - self._t
        self._t = now

    def rounded(self) -> dict[str, float]:
        return {k: round(v, 3) for k, v in self.seconds.items()}


MARKER_ABOVE_TABLE_TOL_M = 0.01
"""An ``image_diff`` goal whose axis point lies more than this above the known axis height (table top + marker
radius) contradicts the known table; the table goal is used instead. About the grasp's vertical window, not tuned."""


class Episode:
    """One trial of one method: the simulator, the estimator and the controller."""

    def __init__(self, method: str, placement: Placement, mde_seed: int, cfg: TaskConfig) -> None:
        from ..core.regressors.registry import get_regressor
        from ..observe.sources import ObservationSources, SupportPlane
        from ..presets import make_method, needs_anchor
        from ..sim.mde_sim import SimulatedMde
        from ..sim.render import Renderer
        from ..sim.scenario import default_scenario
        from ..sim.scene import SimScene

        base, _, variant = method.partition("+")
        if variant:
            cfg = dataclasses.replace(cfg, final_approach=METHOD_VARIANTS[variant])
            if variant in PLACE_IMAGE_VARIANTS:
                cfg = dataclasses.replace(cfg, place_approach="image_table")
            if variant in TABLE_YAW_VARIANTS:
                cfg = dataclasses.replace(cfg, marker_yaw="table")
        self.cfg, self.method = cfg, method
        self.scenario = with_camera_preset(placed_scenario(default_scenario(), placement), cfg.camera_preset)
        robot = self.robot = default_robot(self.scenario.robot.mesh_kind)
        self.scene = SimScene(self.scenario, robot)
        self.renderer = Renderer(self.scene)
        self.camera = self.scene.camera
        self.mde = SimulatedMde(self.scenario.mde, seed=mde_seed, image_size=(self.camera.height, self.camera.width))
        self.ee = KeypointProjector(robot, EE_KEYPOINTS)
        self.estimator, self.obs_kind = (None, "keypoints") if base == "oracle" else make_method(base)
        # what the preset observes (robot-surface and table-plane samplers seeded per trial)
        spec = load_keypoint_spec(DEFAULT_KEYPOINT_SPEC) + (EE_KEYPOINTS if cfg.ee_in_update else ())
        self.observer = ObservationSources.seeded(
            robot, spec, {self.obs_kind}, seed=mde_seed,
            plane=SupportPlane.from_table(self.scenario.table), anchor=needs_anchor([base]),
        )  # fmt: skip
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
        self.marker_z: float | None = None  # running mean of the marker surface depth, FK(γ^x) + that difference
        self.final = False  # in the image-space final approach
        self.obs: Any = None  # this frame's observation (its anchoring fit, if any)
        self.marker_r: float | None = None  # r_g of the marker's last view, reference units when anchored
        self.cup_r: float | None = None  # the same for the cup wall at its centroid pixel
        self.cup_px: np.ndarray | None = None
        self.timing = StageClock()
        self.penetration_m = 0.0  # deepest commanded fingertip depth below the table top (compliant contact)

    # ------------------------------------------------------------------ perception
    def _frame(self) -> None:
        """Render, relative depth, β, detections and the state estimate of the current q."""
        poses = {"marker": self.T_marker}
        clock = self.timing.clock
        clock(None)
        out = self.renderer.render(self.q, poses)
        clock("render")
        self.steps += 1
        rel = self.mde.predict(
            out.depth_m,
            seg=out.seg,
            transparent_mask=out.see_through_mask,
            behind_depth_m=out.behind_depth_m,
            rgb=out.rgb,
        )
        clock("depth_model")
        self.rel, self.depth_gt, self.seg = rel, out.depth_m, out.seg
        if self.estimator is not None:
            obs = self.observer.observe(self.q, self.camera, rel)[self.obs_kind]
            clock("keypoints")
            self.beta = self.estimator.step(obs).mean
            self.obs = obs
            clock("estimator")
        self._update_goals()
        self._update_state()
        clock("goals_state")

    def _depth(self, uv: np.ndarray) -> np.ndarray:
        """Metric depth at pixels (N, 2): f(r(uv), β), or the ground truth for the oracle."""
        if self.estimator is None:
            return sample_bilinear(self.depth_gt, uv)
        return np.asarray(self.regressor.apply(sample_bilinear(self.rel, uv), self.beta), dtype=np.float64)

    def _lift(self, uv: np.ndarray) -> np.ndarray:
        uv = np.asarray(uv, float).reshape(-1, 2)
        return self.camera.backproject(uv, self._depth(uv))

    def _anchor(self) -> tuple[bool, Any]:
        """(anchored, this frame's usable fit or None): the anchored presets attach a fit to every frame."""
        fit = getattr(self.obs, "anchor", None) if self.estimator is not None else None
        return fit is not None, fit if fit is not None and fit.usable else None

    def _goal_r(self, uu: np.ndarray, vv: np.ndarray) -> float | None:
        """r_g of an object seen at pixels (uu, vv): the median relative depth there (the oracle: GT depth),
        in reference units when the frame is anchored; None when there is nothing to read (then the last
        r_g is kept)."""
        src = self.depth_gt if self.estimator is None else self.rel
        vals = src[vv, uu]
        vals = vals[np.isfinite(vals)]
        anchored, fit = self._anchor()
        if len(vals) == 0 or (anchored and fit is None):
            return None
        med = float(np.median(vals))
        return float(fit.to_reference(med)) if fit is not None else med

    def _relift_z(self, r_g: float) -> float:
        """The metric depth of a stored r_g under the current β_t (paper eq. compute_goal; the oracle's r_g
        is already its GT depth). An anchored frame maps r_g from reference units into its own first."""
        if self.estimator is None:
            return r_g
        _, fit = self._anchor()
        r = r_g * fit.scale + fit.shift if fit is not None else r_g
        return float(self.regressor.apply(np.array([r]), self.beta)[0])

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
                    r_g = self._goal_r(u, v)
                    self.marker_r = self.marker_r if r_g is None else r_g
                    self.marker_f = float(np.median(self.camera.project(p)[1]))
                    if self.cfg.marker_depth == "median":
                        # robust: median depth of the marker's pixels, on the centroid pixel's ray
                        c = self.camera.backproject(det.uv_px[None], np.array([self.marker_f]))[0]
                    w, V = np.linalg.eigh(np.cov((p[:, :2] - c[:2]).T))
                    axis = np.r_[V[:, -1], 0.0]  # the marker lies on the table
                    self.marker_axis = axis
                    # the area-weighted visible half of a cylinder is (pi/4) r in front of its axis
                    if self.cfg.goal_model == "mean3d":
                        g = axis_point_behind_surface(
                            self.camera, det.uv_px, c, axis, math.pi / 4 * self.marker.size[0]
                        )
                        self.goal_marker = self._blend(self.goal_marker, g)
                    yaw = math.atan2(axis[1], axis[0])
                    if self.cfg.marker_yaw == "table":
                        yaw_t = marker_yaw_on_table(
                            self.camera, self.seg, self.marker_id, plane_z=self.top_z + self.marker.size[0]
                        )
                        yaw = yaw if yaw_t is None else yaw_t
                    if self.marker_yaw is not None:  # axis sign is arbitrary: keep the nearer one
                        yaw = self.marker_yaw + ((yaw - self.marker_yaw + math.pi / 2) % math.pi - math.pi / 2)
                    self.marker_yaw = (
                        yaw if self.marker_yaw is None else self._blend(np.array(self.marker_yaw), np.array(yaw)).item()
                    )
        det = detect(self.seg, self.cup_id)
        if self._visible(det, self.cup_id):
            # median depth of the cup pixels in a 5x5 window: the wall the centroid ray hits
            u0, v0 = np.round(det.uv_px).astype(int)
            vv, uu = np.mgrid[v0 - 2 : v0 + 3, u0 - 2 : u0 + 3]
            ok = (vv >= 0) & (uu >= 0) & (vv < self.seg.shape[0]) & (uu < self.seg.shape[1])
            vv, uu = vv[ok], uu[ok]
            sel = self.seg[vv, uu] == self.cup_id
            z = np.nanmedian(self._depth(np.stack([uu[sel], vv[sel]], axis=1).astype(np.float64)))
            self.cup_px = self._blend(self.cup_px, det.uv_px)
            r_g = self._goal_r(uu[sel], vv[sel]) if sel.any() else None
            self.cup_r = self.cup_r if r_g is None else r_g
            if self.cfg.goal_model == "mean3d" and np.isfinite(z) and z > 0:
                p = self.camera.backproject(det.uv_px[None], np.array([z]))[0]
                g = axis_point_behind_surface(self.camera, det.uv_px, p, np.array([0.0, 0.0, 1.0]), self.cup.size[0])
                self.goal_cup = self._blend(self.goal_cup, g)
            if self.cfg.place_approach == "image_table" and self.held is None:
                # frozen once the marker is held: the arm may then cover the cup's bottom contour
                c_xy = cup_axis_on_table(
                    self.camera, self.seg, self.cup_id, table_z=self.top_z, radius=self.cup.size[0]
                )
                if c_xy is not None:
                    self.cup_xy_img = self._blend(self.cup_xy_img, c_xy)
        if self.cfg.goal_model == "relift":
            self._relift_goals()

    def _relift_goals(self) -> None:
        """g_t = f(r_g, β_t) K^-1 g^p for marker and cup, every step, hidden or not (``TaskConfig.goal_model``)."""
        cam = self.camera
        if self.held is None and self.marker_r is not None and self.marker_axis is not None:
            z = self._relift_z(self.marker_r)
            if np.isfinite(z) and z > 0:
                c = cam.backproject(self.marker_px[None], np.array([z]))[0]
                r = math.pi / 4 * self.marker.size[0]  # the visible half's area-weighted depth behind the surface
                self.goal_marker = axis_point_behind_surface(cam, self.marker_px, c, self.marker_axis, r)
        if self.cup_r is not None:
            z = self._relift_z(self.cup_r)
            if np.isfinite(z) and z > 0:
                p = cam.backproject(self.cup_px[None], np.array([z]))[0]
                up = np.array([0.0, 0.0, 1.0])
                self.goal_cup = axis_point_behind_surface(cam, self.cup_px, p, up, self.cup.size[0])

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
                    # z is each keypoint's own camera z, so it lies on the ray through γ^i (uv_proj_px),
                    # not through the pixel r and o^i were read at
                    uv_kp = ob.uv_px if ob.uv_proj_px is None else ob.uv_proj_px
                    meas = (self.camera.backproject(uv_kp[vis][ok], z[ok]) + (p_tcp - p_x[vis][ok])).mean(axis=0)
                a = self.cfg.state_alpha
                self.x_hat = meas if self.x_hat is None else self.x_hat + a * (meas - self.x_hat)
        else:
            self.ee_f = None
        # else keep the model prediction x_t + u_t made by the last action
        if self.final and self.marker_f is not None and self.ee_f is not None:
            # the depth difference marker - hand, both through the same regressor in the same frame
            d = self.marker_f - float(np.mean(self.ee_f[0]))
            self.depth_diff = (
                d if self.depth_diff is None else self.depth_diff + self.cfg.goal_alpha * (d - self.depth_diff)
            )
            # the marker's surface depth: the hand surface's kinematic depth *of this frame* plus the difference.
            # Fused as an absolute depth: the first version added the running difference to the hand's
            # current FK depth, so while the marker was hidden (under the hand) the goal moved with the hand
            # and a difference above the floor made the descent chase it (seed 0, kf+image trials 3, 13, 19, 23)
            z = float(np.mean(self.ee_f[1])) + d
            self.marker_z = z if self.marker_z is None else self.marker_z + self.cfg.goal_alpha * (z - self.marker_z)
        if self.x_hat is not None:
            self.state_err.append(float(np.linalg.norm(self.x_hat - p_tcp)))

    # ------------------------------------------------------------------ control
    def _goal_tcp_marker(self, above: float) -> np.ndarray:
        g = self.goal_marker.copy()
        g[2] += self.cfg.grasp_z_offset_m
        floor = self.top_z + TIP_BELOW_TCP_M + 0.002
        if g[2] < floor:
            if self.cfg.floor_on_ray:  # depth too large: the goal lies where its ray meets the floor height
                g = point_at_height(self.camera.position_base, g, floor)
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
        regressor's difference f(r(g^p)) - f(r(γ^x)), both of one frame, fused over the frames that show the
        marker (``marker_z``; a shift error common to both cancels exactly, a scale error s gives (s - 1)
        times the small difference); ``image_table`` or no difference
        measured yet, or a difference goal more than ``MARKER_ABOVE_TABLE_TOL_M`` above the table-known
        axis height: the ray meets the known axis height, table top + marker radius. The state it is
        compared with is the FK TCP, i.e. the TCP pixel and its camera depth, so the lateral error is
        the pixel error (u_g - u_tcp) times depth / f.
        """
        cam, r = self.camera, self.marker.size[0]
        uv = self.marker_px[None]
        c = cam.position_base
        table_goal = point_at_height(c, cam.backproject(uv, np.ones(1))[0], self.top_z + r)  # known axis height
        g = table_goal
        if self.cfg.final_approach == "image_diff" and self.marker_z is not None:
            z_s = self.marker_z  # marker surface depth (camera z)
            p_s = cam.backproject(uv, np.array([z_s]))[0]
            g = axis_point_behind_surface(cam, self.marker_px, p_s, self.marker_axis, math.pi / 4 * r)
        if not np.all(np.isfinite(g)) or g[2] - c[2] >= 0 or g[2] > self.top_z + r + MARKER_ABOVE_TABLE_TOL_M:
            g = table_goal
        floor = self.top_z + TIP_BELOW_TCP_M + 0.002
        g = g.copy()
        g[2] += self.cfg.grasp_z_offset_m
        if g[2] < floor:  # slide back along the ray (as ``floor_on_ray``)
            g = point_at_height(c, g, floor)
        g[2] = max(g[2], floor) + above
        return g

    def _act(self, goal: np.ndarray) -> None:
        u = self.lqr.action(self._tcp_fk() if self.final else self.x_hat, goal)
        q = self.dik.step(self.q, u)
        q = hold_orientation(self.robot, q, self.R_des, "panda_hand_tcp", self.arm)
        if self.cfg.contact == "compliant":
            q = self._stop_on_table(q)
        # Prediction of x_{t+1}: the displacement the joints actually made (FK of the measured q), not
        # the commanded u, which the first-order IK and the orientation term only approximate; the
        # first version (x + u) lagged 3-4 mm at the end of the descent. Only a difference of FK is
        # used, the absolute state stays the regressor's (paper: biases of goal and state cancel).
        fk0, fk1 = np.asarray(self.robot.fk(np.stack([self.q, q]))["panda_hand_tcp"], dtype=np.float64)[:, :3, 3]
        self.q = q
        self.x_hat = self.x_hat + (fk1 - fk0)
        if self.held is not None:
            self.T_marker = self.robot.fk(self.q)["panda_hand_tcp"] @ self.held

    def _tip_z(self, q: np.ndarray) -> np.ndarray:
        """Fingertip height (base z) of joint vectors (N, n) or (n,)."""
        T = np.asarray(self.robot.fk(np.atleast_2d(q))["panda_hand_tcp"], dtype=np.float64).reshape(-1, 4, 4)
        return T[:, 2, 3] + T[:, 2, 2] * TIP_BELOW_TCP_M

    def _stop_on_table(self, q_cmd: np.ndarray) -> np.ndarray:
        """Compliant contact (``TaskConfig.contact``): the step towards ``q_cmd`` ends where the fingertips touch
        the table top; how far below the top the command reached is kept (``penetration_m``)."""
        tip0, tip1 = self._tip_z(np.stack([self.q, q_cmd]))
        if tip1 >= self.top_z:
            return q_cmd
        self.penetration_m = max(self.penetration_m, float(self.top_z - tip1))
        if tip0 <= self.top_z:
            return self.q.copy()
        # cut the step where the tips reach the top: regula falsi on its fraction (nearly linear for a
        # control step; a few FK evaluations, only in contact)
        lo, hi, t_lo, t_hi = 0.0, 1.0, float(tip0), float(tip1)
        for _ in range(8):
            lam = lo + (hi - lo) * (t_lo - self.top_z) / (t_lo - t_hi)
            t = float(self._tip_z(self.q + lam * (q_cmd - self.q))[0])
            if abs(t - self.top_z) < 1e-4:
                break
            lo, t_lo, hi, t_hi = (lam, t, hi, t_hi) if t > self.top_z else (lo, t_lo, lam, t)
        return self.q + lam * (q_cmd - self.q)

    def _servo(self, goal_fn: Any, tol: float, cap: int) -> None:
        for _ in range(cap):
            goal = goal_fn()
            if np.linalg.norm((self._tcp_fk() if self.final else self.x_hat) - goal) < tol:
                return
            self.timing.clock(None)
            self._act(goal)
            self.timing.clock("control")
            self._frame()

    def run(self) -> dict[str, Any]:
        cfg, robot = self.cfg, self.robot
        for _ in range(cfg.warmup_steps):
            self._frame()
        if self.goal_marker is None or self.goal_cup is None or self.x_hat is None:
            return {
                "success": False,
                "grasp": False,
                "place": False,
                "reason": "not_detected",
                "steps": self.steps,
                "stage_s": self.timing.rounded(),
            }
        # rotate joint 7 so that the hand's x axis lies along the marker (the hand points down at home)
        q7 = joint7_for_yaw(robot, self.q, self.marker_yaw)
        for q7_t in np.linspace(self.q[6], q7, cfg.rotate_steps + 1)[1:]:
            self.q[6] = q7_t
            self._frame()
        self.R_des = hand_down_orientation(robot, self.q)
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
        grasp = grasp_check(
            T_tcp,
            m_true,
            self.T_marker[:3, 2],
            radius=self.marker.size[0],
            length=self.marker.size[1],
            table_top_z=self.top_z,
            commanded_penetration_m=self.penetration_m if self.cfg.contact == "compliant" else None,
            max_penetration_m=self.cfg.max_penetration_m,
        )
        res: dict[str, Any] = {
            "grasp": grasp.success,
            "grasp_reason": grasp.reason,
            "grasp_error_mm": [round(v, 2) for v in grasp.error_tcp_mm],
            "grasp_yaw_error_deg": round(grasp.yaw_error_deg, 2),
            "marker_goal_error_mm": round(float(np.linalg.norm(self.goal_marker - m_true)) * 1000, 2),
            "penetration_mm": round(self.penetration_m * 1000, 2),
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
            place = place_check(
                self.T_marker[:3, 3],
                cup_xy,
                cup_inner_radius=self.cup.size[0] - self.cup.size[2],
                rim_z=rim_z,
                marker_radius=self.marker.size[0],
            )
            res.update(
                {
                    "place": place.success,
                    "place_reason": place.reason,
                    "release_error_mm": round(place.horizontal_error_mm, 2),
                    "release_height_above_rim_mm": round(place.height_above_rim_mm, 2),
                    "cup_goal_error_mm": round(float(np.hypot(*(self.goal_cup[:2] - cup_xy))) * 1000, 2),
                    "cup_image_goal_error_mm": (
                        None
                        if self.cup_xy_img is None
                        else round(float(np.hypot(*(self.cup_xy_img - cup_xy))) * 1000, 2)
                    ),
                }
            )
        else:
            res.update({"place": False, "place_reason": "no_grasp", "release_error_mm": None})
        res["success"] = bool(res["grasp"] and res["place"])
        res["reason"] = "ok" if res["success"] else (res["grasp_reason"] if not grasp.success else res["place_reason"])
        res["steps"] = self.steps
        res["stage_s"] = self.timing.rounded()
        res["state_error_mm_median"] = round(float(np.median(self.state_err)) * 1000, 2) if self.state_err else None
        return res
