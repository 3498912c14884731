"""What one pick-and-place frame tells the controller (``episode.Episode``'s perception): the goals (marker and
cup, from the detector's pixels and the regressor, paper eq. compute_goal) and the end-effector state (eq. state).

``Perception`` is the half of ``Episode`` that reads a frame; ``Episode.__init__`` sets the attributes it uses
(camera, scenario objects, estimator and regressor, the task settings) and ``Episode._frame`` the frame's
(``rel``, ``depth_gt``, ``seg``, ``beta``, ``obs``). ``StageClock`` books the loop's time per stage.
``goal_weights``: the keypoint weights of the goal-weighted methods (``config.GOAL_WEIGHTED``, beyond the paper).
"""

from __future__ import annotations

import dataclasses
import math
import time
from typing import Any

import numpy as np

from ..observe.rel_sampling import sample_bilinear
from .task import axis_point_behind_surface, cup_axis_on_table, detect, marker_yaw_on_table


def goal_weights(points_base: np.ndarray, camera: Any, goal_px: np.ndarray, length_m: float) -> np.ndarray:
    """(M,) weights w_i = exp(-min(d_i, 3ℓ)² / 2ℓ²) of keypoints at ``points_base`` (M, 3), d_i the distance of
    keypoint i (forward kinematics) from the goal pixel's ray (calibrated camera): no depth estimate enters, so
    the weights cannot follow an error of β. One length scale ℓ; at 3ℓ and beyond the weight stays at
    exp(-4.5) = 1.1 %, so far keypoints still count a little."""
    if not (np.isfinite(length_m) and length_m > 0):
        raise ValueError(f"goal weight length must be > 0, got {length_m!r}")
    c = camera.position_base
    ray = camera.backproject(np.asarray(goal_px, float).reshape(1, 2), np.ones(1))[0] - c
    ray = ray / np.linalg.norm(ray)
    v = np.asarray(points_base, float) - c
    d = np.linalg.norm(v - (v @ ray)[:, None] * ray, axis=1)
    return np.exp(-0.5 * (np.minimum(d, 3.0 * length_m) / length_m) ** 2)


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


class Perception:
    """Goals and end-effector state from the current frame (mixed into ``episode.Episode``)."""

    def _depth(self, uv: np.ndarray) -> np.ndarray:
        """Metric depth at pixels (N, 2): f(r(uv), β), or the ground truth for the oracle."""
        if self.estimator is None:
            return sample_bilinear(self.depth_gt, uv)
        return np.asarray(self.regressor.apply(sample_bilinear(self.rel, uv), self.beta), dtype=np.float64)

    def _lift(self, uv: np.ndarray) -> np.ndarray:
        uv = np.asarray(uv, float).reshape(-1, 2)
        return self.camera.backproject(uv, self._depth(uv))

    def _goal_px(self) -> np.ndarray | None:
        """The current goal's pixel: the marker's until it is held (this frame's detection before the first
        running mean), then the cup's; None if not seen yet."""
        if self.held is not None:
            return self.cup_px
        if self.marker_px is not None:
            return self.marker_px
        det = detect(self.seg, self.marker_id)
        return None if det is None else det.uv_px

    def _weigh_by_goal(self, obs: Any, *, relative: bool) -> Any:
        """``obs`` with ``Observation.weight`` = ``goal_weights`` of its keypoints (``config.GOAL_WEIGHTED``);
        ``relative``: divided by the largest weight among its usable keypoints (the nearest gets 1)."""
        px = self._goal_px()
        if px is None:
            return obs
        w = goal_weights(self.observer.projector.keypoints_base(self.q), self.camera, px, self.cfg.goal_weight_length_m)
        if relative and obs.valid.any():
            w = np.minimum(w / w[obs.valid].max(), 1.0)
        return dataclasses.replace(obs, weight=w)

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

    def _unoccluded(self, det: Any, seg_id: int) -> bool:
        """Whether the object shows (nearly) all of its first frame's pixels: ``TaskConfig.goal_read_frac``.
        The ``mean3d`` goals keep the looser ``_visible`` rule they were measured with."""
        if self.cfg.goal_model != "relift":
            return True
        return det.num_px >= self.cfg.goal_read_frac * self.n_ref[seg_id]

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
                    if self._unoccluded(det, self.marker_id):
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
            if self._unoccluded(det, self.cup_id):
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
