"""The one registry of named methods: estimator presets (``METHODS``) and ground-truth oracles (``ORACLES``).

Methods are named presets (``METHODS``): an estimator of ``core.estimators.registry.make_estimator`` with config
overrides and an observation source. The paper's variants ("kf", "lstm", "hybrid") and the
baselines keep their defaults; the improved presets differ in one documented way each (Σt,
regressor family, dense robot-surface observations from ``observe.keypoints.RobotSurfaceSampler``), so the
ablation table shows what each change does; ``kf_disparity_gated``/``_scale``/``_prior`` combine the
disparity KF's options (noise model and gate; scale walk; shift prior). The improved presets' Σt and Σo were chosen on seeds
100..105 (60 and 90 frames), disjoint from the benchmark's default seeds 0..24. Errors are always scored at the M keypoints of
``KeypointProjector``, whatever a method observes.

``*_anchored`` observe the keypoints in the coordinates of a static reference of the scene
(``core.anchoring``, ``core.estimators.anchored``): the depth model's per-frame scale and shift are
measured on the static pixels and removed, so one relation holds for the whole history. Their only
extra input is the depth model's own output outside the robot's FK silhouette.

``kf_disparity_plane`` / ``kf_disparity_kp_plane`` add a different kind of knowledge: they assume the
robot stands on a visible plane z = ``table.top_z`` (base frame) over the table's rectangle, and
observe table pixels whose metric depth is the camera ray's intersection with that plane
(``observe.support_plane.SupportPlaneSampler``, options ``observe.sources.PLANE_SAMPLER_OPTIONS``; the plane and rectangle are
the scenario's table). Their ms/frame excludes the sampler (a robot ray cast, like ``*_surface``).
``kf_disparity_plane_anchored`` / ``kf_disparity_kp_plane_anchored`` are those two presets, options unchanged,
anchored: every observed r of the frame, keypoints and plane pixels alike, is mapped into the static
reference, r' = (r - d_t) / s_t. Beyond the paper and assuming the known table plane, like their un-anchored
versions (docs/anchoring.md, "Anchoring with the known table plane").

``*_fused`` are ``kf_disparity_anchored`` and the two anchored plane presets with ``MethodSpec.fusion``: the
metric-depth map of the static pixels from their r' averaged over the frames they stayed static
(``core.fusion``), in the scoring loop of the benchmark and ``eval`` (``AnchoredEstimator.map_rel``); the app
and pick-and-place map the frame's own r and do not offer them (docs/anchoring.md, "Temporal fusion of the static
pixels").
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from typing import Any, Literal

ORACLES: dict[str, str] = {"oracle_poly2": "poly2", "oracle_affine": "inverse_affine"}
"""Oracle method name -> regressor family fitted to each frame's own ground truth on the scored region."""


@dataclasses.dataclass(frozen=True)
class MethodSpec:
    """A named estimator preset of the benchmark."""

    estimator: str
    """Name for ``core.estimators.registry.make_estimator``."""
    options: tuple[tuple[str, Any], ...] = ()
    """Config overrides (field, value) on top of the estimator's paper defaults."""
    observation: Literal["keypoints", "surface", "plane", "keypoints+plane"] = "keypoints"
    """``keypoints``: the M keypoints (``KeypointProjector``); ``surface``: ``RobotSurfaceSampler``;
    ``plane``: support-plane pixels (``observe.support_plane.SupportPlaneSampler`` on the scenario's table top,
    assuming the robot stands on a visible plane z = ``table.top_z`` over the table's rectangle);
    ``keypoints+plane``: both, keypoints first."""
    anchored: bool = False
    """Observe in static-scene reference coordinates: the observations carry the frame's anchor
    (``observe.sources.ObservationSources(anchor=True)``) and the estimator is wrapped in
    ``core.estimators.anchored.AnchoredEstimator``."""
    fusion: tuple[tuple[str, Any], ...] | None = None
    """With ``anchored``: the metric-depth map of the static pixels from their temporal average in
    reference coordinates (``core.fusion``; ``AnchoredEstimator(fusion=FusionConfig(**dict(fusion)))``, so
    ``()`` is the default fusion); None: off."""
    description: str = ""
    """One line for the report."""

    def __post_init__(self) -> None:
        if self.fusion is not None and not self.anchored:
            raise ValueError("a fused preset must be anchored")


METHODS: dict[str, MethodSpec] = {
    "kf": MethodSpec("kf", description="paper KF, poly2, Σ0=I, Σt=0.5I, Σo=0.03"),
    "lstm": MethodSpec("lstm", description="paper LSTM (N=10, τ=20, online Adam)"),
    "hybrid": MethodSpec("hybrid", description="paper hybrid (LSTM prior, KF update, Σt=0.5I)"),
    "lsq": MethodSpec("lsq", description="per-frame least squares, poly2"),
    "affine": MethodSpec("affine", description="per-frame scale and shift in disparity (MiDaS alignment)"),
    "kf_disparity": MethodSpec("kf_disparity", description="KF on 1/Z = a r + b, Σt=0.5I"),
    # --- improvements, one change at a time, then combined
    "kf_slow": MethodSpec("kf", (("sigma_t", 1e-5),), description="paper KF with Σt=1e-5 I (integrates over time)"),
    "kf_disparity_slow": MethodSpec("kf_disparity", (("sigma_t", 1e-5),), description="disparity KF with Σt=1e-5 I"),
    "lsq_surface": MethodSpec("lsq", observation="surface", description="per-frame poly2 LSQ on robot-surface pixels"),
    "affine_surface": MethodSpec(
        "affine", observation="surface", description="per-frame disparity scale+shift on robot-surface pixels"
    ),
    "kf_surface": MethodSpec(
        "kf",
        (("sigma_t", 1e-5), ("sigma_o", 0.03 * 16)),
        observation="surface",
        description="poly2 KF, Σt=1e-5 I, robot-surface pixels, Σo=0.03·16",
    ),
    "kf_disparity_surface": MethodSpec(
        "kf_disparity",
        (("sigma_t", 1e-5), ("sigma_o", 0.03 * 16)),
        observation="surface",
        description="disparity KF, Σt=1e-5 I, robot-surface pixels, Σo=0.03·16",
    ),
    # --- noise model, gating and process-noise shape of the disparity KF (tuned on seeds 100..105)
    "kf_disparity_gated": MethodSpec(
        "kf_disparity",
        (
            ("sigma_t", 1e-5),
            ("noise_model", "relative"),
            ("sigma_rel", 1e-3),
            ("gate", 9.0),
            ("jump_gate", 4.0),
            ("jump_cov", 1e-3),
        ),
        description="disparity KF, Σt=1e-5 I, relative noise 3 % (NIS ≈ 1), 3σ keypoint gate, jump detection",
    ),
    "kf_disparity_scale": MethodSpec(
        "kf_disparity",
        (("sigma_t", 1e-6), ("scale_walk", 1e-3)),
        description="disparity KF, Σt=1e-6 I plus a common log-scale walk 1e-3",
    ),
    "kf_disparity_prior": MethodSpec(
        "kf_disparity",
        (("sigma_t", 1e-6), ("scale_walk", 1e-3), ("sigma0", (1.0, 1e-4)), ("beta0", (0.3, 0.05))),
        description="kf_disparity_scale with a prior on the shift, b ~ N(0.05, 0.01²)",
    ),
    # --- support-plane observations (support_plane.py): ASSUMES the robot stands on a visible plane
    # z = table.top_z over the table's declared rectangle; tuned on seeds 100..105 (60 frames)
    "kf_disparity_plane": MethodSpec(
        "kf_disparity",
        (("sigma_t", 1e-5), ("noise_model", "relative"), ("sigma_rel", 1e-3), ("huber", 2.0)),
        observation="plane",
        description="disparity KF on 64 table-plane pixels per frame (ray/plane depth; "
        "assumes a visible plane z = top_z), Σt=1e-5 I, relative noise 3 %, "
        "Huber k=2",
    ),
    "kf_disparity_kp_plane": MethodSpec(
        "kf_disparity",
        (("sigma_t", 1e-5), ("noise_model", "relative"), ("sigma_rel", 1e-3), ("huber", 2.0)),
        observation="keypoints+plane",
        description="kf_disparity_plane plus the M keypoints in the same update (assumes a visible plane z = top_z)",
    ),
    # --- the paper's variants read the other way the paper allows (issue 12): one LSTM h_t over all keypoints,
    # and the hybrid whose prior carries P_{t-1} (the paper's reason for the hybrid: smoothing over time)
    "lstm_joint": MethodSpec(
        "lstm", (("input", "joint"),), description="paper LSTM, one h_t over all keypoints' stacked masked histories"
    ),
    "hybrid_memory": MethodSpec(
        "hybrid",
        (("prior_cov", "propagate"), ("sigma_t", 1e-5)),
        description="paper hybrid whose prior propagates P_{t-1} + Σt, Σt=1e-5 I (kf_slow's, seeds 100..105)",
    ),
    # --- static-scene anchoring (core.anchoring): the keypoints of the whole history in one regression,
    # in the coordinates of a static reference (no knowledge beyond the paper's: the depth model's own
    # output on the static scene and the FK silhouette)
    "kf_anchored": MethodSpec(
        "kf", anchored=True, description="paper KF (poly2, paper Σ) on keypoints anchored to the static scene"
    ),
    "hybrid_anchored": MethodSpec(
        "hybrid", anchored=True, description="paper hybrid on keypoints anchored to the static scene"
    ),
    "kf_disparity_anchored": MethodSpec(
        "kf_disparity",
        (("sigma_t", 1e-5),),
        anchored=True,
        description="kf_disparity_slow on keypoints anchored to the static scene (Σt chosen on seeds 100..105)",
    ),
}
"""Preset name -> MethodSpec. The first six are the product's estimators with their defaults."""

# --- anchoring + the known table plane (beyond the paper: ASSUMES a visible plane z = table.top_z): the plane
# presets themselves, options unchanged (derived, so they cannot drift apart), nothing tuned for these
METHODS["kf_disparity_plane_anchored"] = dataclasses.replace(
    METHODS["kf_disparity_plane"],
    anchored=True,
    description="kf_disparity_plane anchored to the static scene (beyond the paper; assumes a visible plane z = top_z)",
)
METHODS["kf_disparity_kp_plane_anchored"] = dataclasses.replace(
    METHODS["kf_disparity_kp_plane"],
    anchored=True,
    description="kf_disparity_kp_plane anchored to the static scene: keypoints and table-plane pixels "
    "in reference coordinates (beyond the paper; assumes a visible plane z = top_z)",
)

# --- temporal fusion (core.fusion): the metric-depth map of the static pixels from their r' averaged over the
# frames they stayed static (docs/anchoring.md, "Temporal fusion"); the anchored presets, options unchanged.
# FusionConfig() chosen on seeds 100..105 (docs/checks/fusion_tuning.json)
for _base in ("kf_disparity_anchored", "kf_disparity_plane_anchored", "kf_disparity_kp_plane_anchored"):
    METHODS[_base + "_fused"] = dataclasses.replace(
        METHODS[_base],
        fusion=(),
        description=f"{_base} with the static pixels' r' averaged over the frames they stayed static (core.fusion)",
    )
del _base

PAPER_METHODS: tuple[str, ...] = ("kf", "lstm", "hybrid")
"""The paper's three variants (paper defaults)."""


def default_methods() -> tuple[str, ...]:
    """Every preset of ``METHODS`` (the benchmark's default)."""
    return tuple(METHODS)


def method_names() -> tuple[str, ...]:
    """Every name ``make_method`` accepts: the presets of ``METHODS``, then any other ``make_estimator`` name."""
    from .core.estimators.registry import ESTIMATORS

    return tuple(dict.fromkeys([*METHODS, *ESTIMATORS]))


def check_method(
    name: str, valid: Sequence[str], *, variants: Sequence[str] = (), error: type[Exception] = ValueError
) -> str:
    """``name`` if it is one of ``valid``, with an optional ``+variant`` suffix of ``variants``.

    The one check of a method name: the CLI's ``--method`` flags, ``make_method``, ``check_methods``,
    ``run_pick_place`` and the app's ``serve``/``serve_live`` all report an unknown name this way.

    Args:
        name: the name to check, e.g. "kf" or (with ``variants``) "kf+table".
        valid: the names accepted where it is used.
        variants: accepted suffixes after a "+" (none: a "+" is part of the name).
        error: the exception class raised.

    Raises:
        error: ``unknown method 'x'; valid: a, b, ...`` (``'x' is an oracle, not a method; ...`` for
            an oracle of ``ORACLES`` that ``valid`` lacks; ``...; suffixes: +v, ...`` with ``variants``).
    """
    base, plus, variant = name.partition("+") if variants else (name, "", "")
    if base in valid and (not plus or variant in variants):
        return name
    what = f"{name!r} is an oracle, not a method" if name in ORACLES else f"unknown method {name!r}"
    suffixes = f"; suffixes: {', '.join('+' + v for v in variants)}" if variants else ""
    raise error(f"{what}; valid: {', '.join(valid)}{suffixes}")


def make_method(name: str, extra: Mapping[str, MethodSpec] | None = None) -> tuple[Any, str]:
    """(estimator, observation source) of a preset of ``METHODS`` (or ``extra``) or any ``make_estimator`` name.

    Args:
        name: the method.
        extra: further named presets (a ``--config`` file's method), looked up before ``METHODS``.

    Raises:
        ValueError: unknown name.
    """
    from .core.estimators.registry import make_estimator

    spec = method_spec(name, extra)
    if spec is None:
        check_method(name, method_names())
    if spec is not None:
        est = make_estimator(spec.estimator, **dict(spec.options))
        if spec.anchored:
            from .core.estimators.anchored import AnchoredEstimator

            fusion = None
            if spec.fusion is not None:
                from .core.fusion import FusionConfig

                fusion = FusionConfig(**dict(spec.fusion))
            est = AnchoredEstimator(est, fusion=fusion)
        return est, spec.observation
    return make_estimator(name), "keypoints"


def method_spec(name: str, extra: Mapping[str, MethodSpec] | None = None) -> MethodSpec | None:
    """The preset ``name`` of ``extra`` or ``METHODS`` (None: neither has it)."""
    if extra and name in extra:
        return extra[name]
    return METHODS.get(name)


def needs_anchor(names: Sequence[str], extra: Mapping[str, MethodSpec] | None = None) -> bool:
    """Whether any of these method names is an ``anchored`` preset (its observations need the anchor)."""
    return any((s := method_spec(n, extra)) is not None and s.anchored for n in names)


def check_methods(methods: Sequence[str], extra: Mapping[str, MethodSpec] | None = None) -> list[str]:
    """The preset names (of ``METHODS`` or ``extra``), de-duplicated in order.

    Raises:
        ValueError: an oracle, an unknown name, none.
    """
    valid = (*METHODS, *(extra or {}))
    out = [check_method(m, valid) for m in dict.fromkeys(methods)]
    if not out:
        raise ValueError("no method given")
    return out
