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
from typing import Any

import numpy as np

from ..observe.keypoints import KeypointProjector
from ..robot.keypoint_spec import DEFAULT_KEYPOINT_SPEC, load_keypoint_spec
from ..robot.model import default_robot
from .config import EE_KEYPOINTS, GOAL_WEIGHTED, METHOD_VARIANTS, PLACE_IMAGE_VARIANTS, TABLE_YAW_VARIANTS, TaskConfig
from .control import DifferentialIK, LQRController
from .motion import hand_down_orientation, hold_orientation, joint7_for_yaw
from .perception import Perception, StageClock
from .task import (
    TIP_BELOW_TCP_M,
    Placement,
    axis_point_behind_surface,
    grasp_check,
    place_check,
    placed_scenario,
    point_at_height,
    with_camera_preset,
)

MARKER_ABOVE_TABLE_TOL_M = 0.01
"""An ``image_diff`` goal whose axis point lies more than this above the known axis height (table top + marker
radius) contradicts the known table; the table goal is used instead. About the grasp's vertical window, not tuned."""


def _tip_height(T_tcp: np.ndarray) -> np.ndarray:
    """Fingertip height (base z) of TCP poses (..., 4, 4): ``TIP_BELOW_TCP_M`` down the hand's z axis."""
    return T_tcp[..., 2, 3] + T_tcp[..., 2, 2] * TIP_BELOW_TCP_M


class Episode(Perception):
    """One trial of one method: the simulator, the estimator and the controller (its perception of goals and
    state from each frame: ``perception.Perception``)."""

    def __init__(self, method: str, placement: Placement, mde_seed: int, cfg: TaskConfig) -> None:
        from ..core.regressors.registry import get_regressor
        from ..eval.mde_variants import mde_params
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
        mde = mde_params(self.scenario.mde, cfg.mde_profile, dict(cfg.mde_overrides))
        self.mde = SimulatedMde(mde, seed=mde_seed, image_size=(self.camera.height, self.camera.width))
        self.ee = KeypointProjector(robot, EE_KEYPOINTS)
        # beyond the paper: keypoints weighted by closeness to the goal (None: not goal-weighted; else relative)
        self.goal_weighted: bool | None = GOAL_WEIGHTED[base][1] if base in GOAL_WEIGHTED else None
        base = GOAL_WEIGHTED[base][0] if base in GOAL_WEIGHTED else base
        self.estimator, self.obs_kind = (None, "keypoints") if base == "oracle" else make_method(base)
        if self.goal_weighted is not None and self.obs_kind != "keypoints":
            raise ValueError(f"goal weights need a keypoints preset, {base!r} observes {self.obs_kind!r}")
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
            obs = obs if self.goal_weighted is None else self._weigh_by_goal(obs, relative=self.goal_weighted)
            clock("keypoints")
            self.beta = self.estimator.step(obs).mean
            self.obs = obs
            clock("estimator")
        self._update_goals()
        self._update_state()
        clock("goals_state")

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
        T = self._tcp_poses(np.stack([self.q, q]))  # one FK for the contact test, the prediction and the held marker
        if self.cfg.contact == "compliant" and _tip_height(T[1]) < self.top_z:
            q = self._stop_on_table(q)
            T = self._tcp_poses(np.stack([self.q, q]))
        # Prediction of x_{t+1}: the displacement the joints actually made (FK of the measured q), not
        # the commanded u, which the first-order IK and the orientation term only approximate; the
        # first version (x + u) lagged 3-4 mm at the end of the descent. Only a difference of FK is
        # used, the absolute state stays the regressor's (paper: biases of goal and state cancel).
        self.q = q
        self.x_hat = self.x_hat + (T[1, :3, 3] - T[0, :3, 3])
        if self.held is not None:
            self.T_marker = T[1] @ self.held

    def _tcp_poses(self, q: np.ndarray) -> np.ndarray:
        """(N, 4, 4) base-frame TCP poses of joint vectors (N, n) or (n,)."""
        return np.asarray(self.robot.fk(np.atleast_2d(q))["panda_hand_tcp"], dtype=np.float64).reshape(-1, 4, 4)

    def _tip_z(self, q: np.ndarray) -> np.ndarray:
        """Fingertip height (base z) of joint vectors (N, n) or (n,)."""
        return _tip_height(self._tcp_poses(q))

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
