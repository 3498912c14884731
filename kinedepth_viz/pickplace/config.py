"""Settings of the closed-loop pick-and-place (``kinedepth_viz.pickplace.run``): the controller and phase
parameters (``TaskConfig``), the method names and their suffixes, the end-effector keypoints γ^x, and
the one robot model a process loads.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ..robot.keypoint_spec import KeypointSpec

DEFAULT_METHODS: tuple[str, ...] = (
    "kf",
    "lstm",
    "hybrid",
    "lstm_joint",
    "hybrid_memory",
    "affine",
    "kf_disparity_anchored",
    "oracle",
)
"""Table II's eight: the paper's three variants, their other readings (``lstm_joint``, ``hybrid_memory``), the
per-frame baseline ``affine``, the best keypoints-only preset of Table I (beyond the paper), the GT oracle."""
METHOD_VARIANTS: dict[str, str] = {
    "image": "image_diff",
    "table": "image_table",
    "imagecup": "image_diff",
    "tablecup": "image_table",
}
"""Method-name suffixes (``kf+image``) selecting ``TaskConfig.final_approach`` for that method."""
PLACE_IMAGE_VARIANTS: frozenset[str] = frozenset({"imagecup", "tablecup"})
"""Suffixes that also set ``TaskConfig.place_approach = "image_table"`` (``kf+tablecup``)."""
TABLE_YAW_VARIANTS: frozenset[str] = frozenset({"table", "tablecup"})
"""Suffixes that also set ``TaskConfig.marker_yaw = "table"`` (``kf+table``, ``kf+tablecup``)."""
EE_KEYPOINTS = tuple(
    KeypointSpec(name=f"ee{i}", link="panda_hand", offset_m=np.array([0.0, y, 0.03]))
    for i, y in enumerate((0.0, -0.05, 0.05))
)
"""End-effector keypoints γ^x: the hand housing's centre and two points 5 cm to either side."""


GOAL_WEIGHTED: dict[str, tuple[str, bool]] = {
    "kf_disparity_anchored_goal": ("kf_disparity_anchored", False),
    "kf_disparity_anchored_goal_rel": ("kf_disparity_anchored", True),
    "kf_goal_rel": ("kf", True),
}
"""Beyond the paper: goal-weighted method -> (its base preset, relative). Each keypoint's observation noise in
the β update is Σo / w_i with w_i = exp(-min(d_i, 3ℓ)² / 2ℓ²), d_i its FK distance from the current goal pixel's
ray (``perception.goal_weights``, ℓ = ``TaskConfig.goal_weight_length_m``), so the keypoints near the goal
dominate β as the hand approaches it (the paper's claim made explicit). Relative (``_rel``): divided by the
largest w of the frame's usable keypoints, so the nearest one keeps the full Σo and a frame with every keypoint
far (the warm-up at home) is the base's update exactly; absolute, that frame's keypoints all have Σo / 0.011 and
β starts weak (docs/pickplace.md: the yaw of the grasp, set after the warm-up, got worse). Pick-and-place only:
elsewhere there is no goal."""


def pick_method_names() -> tuple[str, ...]:
    """The names ``run_pick_place`` accepts before an optional ``+suffix`` of ``METHOD_VARIANTS``: every
    ``presets.method_names()`` but the ``*_fused`` presets, the goal-weighted ``GOAL_WEIGHTED`` and "oracle" (the
    ground-truth depth). A fused preset's temporal fusion acts on the metric-depth map of the benchmark's scoring
    loop only; the task lifts single pixels from the frame's own r, so it would run its un-fused base."""
    from ..presets import METHODS, method_names

    fused = {name for name, spec in METHODS.items() if spec.fusion is not None}
    return (*(n for n in method_names() if n not in fused), *GOAL_WEIGHTED, "oracle")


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
    the known table plane (``pickplace.task.cup_axis_on_table``: bottom-contour pixel rays meet the
    table, a circle of the known cup radius is fitted), at the known rim height (table top + cup
    height, an object-model constant) + ``release_above_rim_m``; no depth is used after the grasp.
    Suffixes ``+tablecup`` / ``+imagecup`` = ``+table`` / ``+image`` plus this."""
    goal_model: str = "relift"
    """How the goals are formed each step. ``"relift"`` (the paper's eq. compute_goal): g_t = f(r_g, β_t) on the
    goal pixel's ray with the *current* β_t, r_g the median relative depth over the object's pixels in the
    last frame that showed it (while the hand hides the marker its last r_g is re-lifted with each new β_t,
    in the anchored presets through the frame's alignment to the static reference, so r_g stays valid), so
    goal and state come from one β_t in every step. ``"mean3d"`` (v2-v6): an exponential running mean
    (``goal_alpha``) of the 3D goals of the frames that showed the object, frozen while it is hidden."""
    goal_read_frac: float = 0.95
    """``relift``: the goal pixel and r_g are re-read only while the object shows at least this fraction of its
    first frame's pixels. The approaching hand covers part of the marker and moves the median and the centroid
    (measured, seed 0 trial 2, oracle: r_g 7.7 mm nearer at 88 % visible, 17 mm at ~70 %; the goal then lay
    11 mm above the axis and the grasp failed); below it the last reading is re-lifted."""
    goal_weight_length_m: float = 0.10
    """ℓ of the goal-weighted methods (``GOAL_WEIGHTED``): the approach height ``approach_height_m``, i.e. the
    hand's distance above the marker where the descent starts (geometry, not tuned). Within ℓ of the goal's ray
    a keypoint keeps >= 61 % of its weight; the weight stops falling at 3ℓ (1.1 %), so the far arm and base
    still count a little and keep β determined where the hand's keypoints alone would not."""
    ee_in_update: bool = True
    """The end-effector keypoints γ^x (``EE_KEYPOINTS``) join the robot keypoints that update β (the paper's
    claim that depth improves as the hand approaches the target needs the hand in the fit). False: only the
    preset's own keypoints (v2-v6)."""
    contact: str = "compliant"
    """The table under the hand. ``"compliant"``: a joint step that would push the fingertips below the table
    top is cut where they touch it (a Franka under impedance control stops on the surface) and the
    commanded depth below the surface is recorded; the grasp fails only when that exceeds
    ``max_penetration_m``. ``"none"`` (v2-v6): the hand moves through the table, and tips more than 5 mm
    below its top fail the grasp."""
    max_penetration_m: float = 0.02
    """Largest commanded fingertip depth below the table top that still grasps (the issue's ~2 cm: the
    impedance controller's contact force grows with it; not measured here)."""
    camera_preset: str = "kinect_640x480"
    """The camera of the task (``sim.scenario_spec.CAMERA_PRESETS``, same pose): 640x480, Kinect-like, puts
    8-10 px across the 2 cm marker (320x240: 4-5 px)."""
    mde_profile: str | None = None
    """The simulated depth model's profile (``sim.mde_profiles``; None: the scenario's own, ``calibrated``)."""
    mde_overrides: tuple[tuple[str, float], ...] = ()
    """Depth-model numbers replacing the profile's (``pick-place --mde-set``): what a sensitivity of Table II
    to one error of the depth model varies."""
    marker_yaw: str = "regressor"
    """The marker yaw the hand is turned to. ``"regressor"``: principal axis of the regressor-lifted marker
    pixels. ``"table"``: principal axis of the marker pixels' rays cast onto the known axis-height plane
    (``pickplace.task.marker_yaw_on_table``; no depth). Set by the suffixes ``+table`` / ``+tablecup``."""
