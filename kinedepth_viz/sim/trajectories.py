"""Joint trajectories for the simulator: the paper's random trajectories and pick-and-place.

Random trajectories (paper section "Trajectory Following for MMDE"): waypoints drawn uniformly in
joint space, rejection-sampled so that the end effector projects inside the image (with a margin)
and every link frame stays above the table, joined by minimum-jerk segments
``q(τ) = q0 + (q1 - q0)(10τ³ - 15τ⁴ + 6τ⁵)``. A min-jerk segment is a monotone blend of its two
end points, so it never leaves the box of the joint limits; the view and table constraints are
checked at every frame of every segment and a waypoint is redrawn when a frame breaks them.

Pick-and-place: keyframes home -> above the pick object -> down -> close -> lift -> above the
place object -> open, each solved with a small damped-least-squares IK on the hand TCP pose (FK
from the robot model, finite-difference Jacobian) and joined by min-jerk segments in joint
space. This is an open-loop, ground-truth approach path; the closed-loop LQR controller of the
paper lives in ``kinedepth_viz.pickplace.control``. The picked object is attached to the TCP from the
grasp on, so its pose moves with the hand. Self-collision is not checked.

Sliding objects (a scene event, ``[[objects]] slide_*``): :func:`slide_poses` interpolates an object's
position (and yaw) between two frames; :func:`make_trajectory` adds them to ``Trajectory.object_poses``.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ..core.camera import PinholeCamera
from ..robot.kinematics import perturbed_poses, rotation_error
from ..robot.model import RobotModel
from .scenario_spec import ObjectSpec, Scenario, TrajectorySpec, pose_matrix

_MIN_JERK = (10.0, -15.0, 6.0)
_PEAK_SPEED = 1.875  # max of d/dτ of the min-jerk blend


@dataclasses.dataclass(frozen=True)
class Trajectory:
    """Sampled joint trajectory plus the poses of objects that move with it."""

    t: np.ndarray
    """(T,) float64 timestamps in seconds, k / fps."""
    q: np.ndarray
    """(T, J) float64 joint values in the robot's actuated order."""
    waypoints: np.ndarray
    """(K, J) float64 configurations the trajectory stops at."""
    object_poses: dict[str, np.ndarray] = dataclasses.field(default_factory=dict)
    """Object name -> (T, 4, 4) ``T_base_object`` for objects that move (picked and sliding objects)."""


def ee_link(robot: RobotModel) -> str:
    """The link that must stay in view: ``panda_hand`` for the Panda, else the last link."""
    return "panda_hand" if "panda_hand" in robot.link_names else robot.link_names[-1]


def _tcp_link(robot: RobotModel) -> str:
    return "panda_hand_tcp" if "panda_hand_tcp" in robot.link_names else ee_link(robot)


def min_jerk(q0: np.ndarray, q1: np.ndarray, tau: np.ndarray) -> np.ndarray:
    """(N, J) points of the min-jerk blend from q0 to q1 at normalised times tau in [0, 1]."""
    tau = np.clip(np.asarray(tau, dtype=np.float64), 0.0, 1.0)[:, None]
    s = tau**3 * (_MIN_JERK[0] + tau * (_MIN_JERK[1] + tau * _MIN_JERK[2]))
    return q0 + (q1 - q0) * s


def _feasible(
    robot: RobotModel, camera: PinholeCamera, q: np.ndarray, spec: TrajectorySpec, table_top_z: float
) -> np.ndarray:
    """(B,) bool: hand inside the image with margin and every non-root link frame above the table."""
    T = robot.fk(np.atleast_2d(q))
    hand = T[ee_link(robot)][:, :3, 3]
    uv, z = camera.project(hand)
    ok = camera.in_image(uv, spec.margin_px) & (z > 0.1)
    root = robot.link_names[0]
    for name, Tl in T.items():
        if name != root:
            ok &= Tl[:, 2, 3] > table_top_z + spec.min_link_height_m
    return ok


def _segment_duration(rng: np.random.Generator, q0: np.ndarray, q1: np.ndarray, spec: TrajectorySpec) -> float:
    lo, hi = spec.segment_s
    return max(float(rng.uniform(lo, hi)), _PEAK_SPEED * float(np.max(np.abs(q1 - q0))) / spec.max_joint_speed)


def _sample_keyframes(
    keyframes: list[np.ndarray], durations: list[float], num_frames: int, fps: float
) -> tuple[np.ndarray, np.ndarray]:
    """Min-jerk through keyframes (stopping at each) sampled at k / fps; holds the last one."""
    t = np.arange(num_frames, dtype=np.float64) / fps
    q = np.repeat(keyframes[-1][None], num_frames, axis=0)
    start = 0.0
    for q0, q1, d in zip(keyframes[:-1], keyframes[1:], durations):
        sel = (t >= start) & (t < start + d)
        if sel.any():
            q[sel] = min_jerk(q0, q1, (t[sel] - start) / d)
        start += d
    return t, q


def random_trajectory(
    robot: RobotModel,
    camera: PinholeCamera,
    rng: np.random.Generator,
    *,
    num_frames: int,
    fps: float,
    spec: TrajectorySpec = TrajectorySpec(),
    table_top_z: float = 0.0,
    max_tries: int = 200,
) -> Trajectory:
    """A random smooth trajectory that keeps the hand in view and the arm above the table.

    Args:
        robot: the robot model (limits and FK).
        camera: the fixed camera that must see the hand.
        rng: the only source of randomness.
        num_frames: T, the number of samples.
        fps: samples per second.
        spec: durations, margins and speed limit (scenario ``[trajectory]``).
        table_top_z: height of the table top in the base frame.
        max_tries: batches of 64 candidate waypoints tried per waypoint before giving up.

    Raises:
        ValueError: no feasible waypoint found (camera does not see the workspace).
    """
    start = robot.home_q
    if not _feasible(robot, camera, start, spec, table_top_z)[0]:
        start = _draw_waypoint(robot, camera, rng, spec, table_top_z, None, max_tries)
    keyframes, durations = [start], []
    total = (num_frames - 1) / fps
    while sum(durations) < total:
        q_next = _draw_waypoint(robot, camera, rng, spec, table_top_z, keyframes[-1], max_tries)
        keyframes.append(q_next)
        durations.append(_segment_duration(rng, keyframes[-2], q_next, spec))
        # draw the duration before the feasibility check so a redraw changes both
    t, q = _sample_keyframes(keyframes, durations, num_frames, fps)
    return Trajectory(t=t, q=q, waypoints=np.stack(keyframes))


def _draw_waypoint(
    robot: RobotModel,
    camera: PinholeCamera,
    rng: np.random.Generator,
    spec: TrajectorySpec,
    table_top_z: float,
    previous: np.ndarray | None,
    max_tries: int,
) -> np.ndarray:
    """A random feasible configuration; with ``previous``, the whole min-jerk segment is feasible."""
    check = np.linspace(0.0, 1.0, 24)
    for _ in range(max_tries):
        cand = robot.random_configuration(rng, 64, margin=0.05)
        ok = np.flatnonzero(_feasible(robot, camera, cand, spec, table_top_z))
        for i in ok:
            if previous is None:
                return cand[i]
            path = min_jerk(previous, cand[i], check)
            if _feasible(robot, camera, path, spec, table_top_z).all():
                return cand[i]
    raise ValueError(
        f"no joint configuration found with {ee_link(robot)} in view ({spec.margin_px:g} px margin) and "
        f"all links {spec.min_link_height_m:g} m above the table: check camera.eye/target"
    )


# --------------------------------------------------------------------------- pick and place
def solve_ik(
    robot: RobotModel,
    T_goal: np.ndarray,
    q_seed: np.ndarray,
    *,
    link: str | None = None,
    iters: int = 200,
    damping: float = 1e-2,
    tol_m: float = 1e-4,
) -> tuple[np.ndarray, float]:
    """Damped least-squares IK of one link's pose (position + orientation), arm joints only.

    The orientation error is ½ Σ_i r_i × r*_i over the rotation columns, a standard gradient that
    vanishes only at the goal orientation (for errors below π). The Jacobian is central finite
    differences of the model's FK in one batched call. Finger (prismatic, last) joints keep
    their seed values for the Panda.

    Returns:
        q: (J,) float64 within the joint limits.
        err_m: final position error in metres.
    """
    link = link or _tcp_link(robot)
    q = robot.clip_to_limits(q_seed).copy()
    lim = robot.joint_limits
    arm = [i for i, n in enumerate(robot.actuated_joint_names) if "finger" not in n]
    eps = 1e-6

    def error(Ts: np.ndarray) -> np.ndarray:
        e_p = T_goal[:3, 3] - Ts[..., :3, 3]
        e_r = rotation_error(Ts[..., :3, :3], T_goal[:3, :3])
        return np.concatenate([e_p, 0.3 * e_r], axis=-1)  # 0.3 m per rad: a hand-sized lever

    for _ in range(iters):
        T0, T_plus, T_minus = perturbed_poses(robot, q, link, arm, eps)
        e0 = error(T0)
        if np.linalg.norm(e0[:3]) < tol_m and np.linalg.norm(e0[3:]) < tol_m:
            break
        J = -(error(T_plus) - error(T_minus)).T / (2 * eps)  # d(pose)/dq = -d(error)/dq
        dq = J.T @ np.linalg.solve(J @ J.T + damping**2 * np.eye(6), e0)
        q[arm] = np.clip(q[arm] + np.clip(dq, -0.3, 0.3), lim[arm, 0], lim[arm, 1])
    err = float(np.linalg.norm(T_goal[:3, 3] - robot.fk(q)[link][:3, 3]))
    return q, err


def _grasp_pose(T_obj: np.ndarray, p_tcp: np.ndarray) -> np.ndarray:
    """TCP pointing down, fingers closing across the object's longest horizontal axis."""
    axis = T_obj[:3, 0].copy()
    if abs(T_obj[2, 2]) < 0.7:  # a lying cylinder: its axis (local z) is horizontal
        axis = T_obj[:3, 2].copy()
    axis[2] = 0.0
    axis = axis / np.linalg.norm(axis) if np.linalg.norm(axis) > 1e-6 else np.array([1.0, 0.0, 0.0])
    z = np.array([0.0, 0.0, -1.0])
    x = axis if axis[0] >= 0 else -axis  # the Panda's hand x along the object's axis, fingers across
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, y, z], axis=1)
    T[:3, 3] = p_tcp
    return T


def pick_place_trajectory(
    robot: RobotModel, scenario: Scenario, rng: np.random.Generator, *, num_frames: int, fps: float
) -> Trajectory:
    """Home -> above ``pick_object`` -> grasp -> lift -> above ``place_object`` -> open.

    Object sizes and positions come from the scenario; the picked object follows the TCP from
    the moment the fingers close. If the sequence is shorter than ``num_frames`` the last
    configuration is held; if longer it is cut.
    """
    spec = scenario.trajectory
    pick, place = scenario.object(spec.pick_object), scenario.object(spec.place_object)
    T_pick, T_place = pick.T_base_object(), place.T_base_object()
    up = np.array([0.0, 0.0, 1.0])
    top_z = scenario.table.top_z
    grasp_z = max(T_pick[2, 3], top_z + 0.02)
    lo, hi = robot.joint_limits[-1]
    finger_open = hi if "finger" in robot.actuated_joint_names[-1] else None
    half_width = 0.5 * min(pick.size[:2]) if pick.kind == "box" else pick.size[0]

    def with_finger(q: np.ndarray, value: float | None) -> np.ndarray:
        q = q.copy()
        if value is not None and finger_open is not None:
            q[-1] = np.clip(value, lo, hi)
        return q

    home = with_finger(robot.home_q, finger_open)
    T_pre = _grasp_pose(T_pick, np.r_[T_pick[:2, 3], grasp_z] + spec.approach_height_m * up)
    T_grasp = _grasp_pose(T_pick, np.r_[T_pick[:2, 3], grasp_z])
    place_top = T_place[2, 3] + 0.5 * (
        place.size[1]
        if place.kind in ("cup", "cylinder")
        else place.size[0]
        if place.kind == "sphere"
        else place.size[2]
    )
    T_over = _grasp_pose(T_pick, np.r_[T_place[:2, 3], place_top + spec.approach_height_m])
    q_pre, _ = solve_ik(robot, T_pre, home)
    q_grasp, _ = solve_ik(robot, T_grasp, q_pre)
    q_closed = with_finger(q_grasp, half_width * 0.9)
    q_lift = with_finger(q_pre, half_width * 0.9)
    q_over, _ = solve_ik(robot, T_over, q_lift)
    q_open = with_finger(q_over, finger_open)
    keyframes = [home, home, q_pre, q_grasp, q_closed, q_lift, q_over, q_open]
    durations = [0.5] + [_segment_duration(rng, a, b, spec) for a, b in zip(keyframes[1:-1], keyframes[2:])]
    durations[3] = durations[6] = 0.6  # finger motions
    t, q = _sample_keyframes(keyframes, durations, num_frames, fps)
    # attach the picked object to the TCP from the end of the closing motion on
    t_attach = sum(durations[:4])
    tcp = robot.fk(q)[_tcp_link(robot)]
    T_tcp_obj = np.linalg.inv(robot.fk(q_closed)[_tcp_link(robot)]) @ T_pick
    poses = np.repeat(T_pick[None], num_frames, axis=0)
    held = t >= t_attach
    poses[held] = tcp[held] @ T_tcp_obj
    return Trajectory(t=t, q=q, waypoints=np.stack(keyframes), object_poses={pick.name: poses})


# --------------------------------------------------------------------------- sliding objects
def slide_poses(obj: ObjectSpec, num_frames: int) -> np.ndarray:
    """(T, 4, 4) ``T_base_object`` of a sliding object at frames 0..T-1 (``obj.slide``).

    Up to frame ``start`` it stands at its pose, from frame ``end`` on at ``slide.to`` (with yaw
    ``slide.yaw``), exactly; in between position and yaw follow the min-jerk blend (or a straight
    line at constant speed, ``profile = "linear"``) at τ = (k - start) / (end - start). Roll and
    pitch stay.
    """
    slide = obj.slide
    if slide is None:
        raise ValueError(f"object {obj.name!r} does not slide")
    start, end = slide.frames
    tau = np.clip((np.arange(num_frames, dtype=np.float64) - start) / (end - start), 0.0, 1.0)
    roll, pitch, yaw = obj.rpy
    p0 = np.array([*obj.position, yaw])
    p1 = np.array([*slide.to, yaw if slide.yaw is None else slide.yaw])
    path = min_jerk(p0, p1, tau) if slide.profile == "min_jerk" else p0 + (p1 - p0) * tau[:, None]
    path[tau >= 1.0] = p1  # the blend's end point up to rounding: exactly the target
    return np.stack([pose_matrix(tuple(x[:3]), (roll, pitch, x[3])) for x in path])


def make_trajectory(robot: RobotModel, scenario: Scenario, rng: np.random.Generator) -> Trajectory:
    """The trajectory a scenario asks for (``trajectory.kind``), ``scenario.frames`` long.

    The objects that slide (``ObjectSpec.slide``) join ``object_poses``; they draw nothing from ``rng``,
    so the joint trajectory is the same with and without them.
    """
    camera = scenario.camera.to_camera()
    if scenario.trajectory.kind == "pick_place":
        traj = pick_place_trajectory(robot, scenario, rng, num_frames=scenario.frames, fps=scenario.fps)
    else:
        traj = random_trajectory(
            robot,
            camera,
            rng,
            num_frames=scenario.frames,
            fps=scenario.fps,
            spec=scenario.trajectory,
            table_top_z=scenario.table.top_z,
        )
    slides = {o.name: slide_poses(o, scenario.frames) for o in scenario.objects if o.slide is not None}
    return dataclasses.replace(traj, object_poses={**traj.object_poses, **slides}) if slides else traj
