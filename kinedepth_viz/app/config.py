"""Settings the app's controls edit: estimator configuration and display options (no viser here).

Every value that arrives from a browser goes through ``clamped()``: a slider dragged to an extreme, a
number field typed as ``1e300`` or ``nan`` ends up as the nearest valid setting, never in the filter.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

from ..presets import METHODS as PRESETS

METHODS: tuple[str, ...] = tuple(name for name, spec in PRESETS.items() if spec.fusion is None)
"""Method names offered in the GUI: every preset of the registry (``presets.METHODS``): an estimator of
``core.estimators.registry.make_estimator`` with fixed options, an observation source and anchoring. Not the
``*_fused`` presets: the app draws each frame's own r (its display frames keep r at the cloud's stride), so a
fused preset would show its un-fused base under another name."""
REGRESSOR_FAMILIES: tuple[str, ...] = ("poly2", "linear", "power", "rational", "log", "gaussian", "inverse_affine")
"""Regressor families offered in the GUI (``core.regressors.registry.get_regressor``)."""
OBSERVATIONS: tuple[str, ...] = ("keypoints", "keypoints+plane", "plane", "surface")
"""What the estimator observes (``observe.sources.SOURCES``); ``keypoints+plane`` and ``plane`` need a known
support plane. A preset whose source is not ``keypoints`` fixes it (``EstimatorConfig.clamped``)."""

GUI_FIELDS: dict[str, str] = {
    "sigma0": "sigma0",
    "sigma_t": "sigma_t",
    "sigma_o": "sigma_o",
    "lr": "lstm_lr",
    "tau": "tau",
}
"""Estimator config field -> the ``EstimatorConfig`` field (and control) that sets it."""
COLOR_MODES: tuple[str, ...] = ("rgb", "depth", "sigma", "error")
"""Point-cloud colouring: camera colour, metric depth (the depth view's colours), predicted σ, |error| against GT."""
COLORMAPS: tuple[str, ...] = ("turbo", "viridis", "inferno", "grey")
"""Colour maps of the depth views and the cloud (``views.colormap_lut``)."""
PICK_MODES: tuple[str, ...] = ("readout", "ruler")
"""What a click in the scene does: read one pixel's depth, or pick the two ends of a ruler."""
CAMERA_IMAGES: tuple[str, ...] = ("rgb", "depth")
"""What the camera frustum shows (and a click on it reads): the frame, or its metric depth in colour."""
DEPTH_RANGE_PERCENTILES = (2.0, 98.0)
"""Auto depth colour range: these percentiles of the frame's metric depth (the cloud's pixels)."""

# log10 ranges of the covariance controls (variances, m² or β units²).
LOG10_RANGES: dict[str, tuple[float, float]] = {
    "sigma0": (-8.0, 4.0),
    "sigma_t": (-12.0, 2.0),
    "sigma_o": (-10.0, 2.0),
    "lstm_lr": (-6.0, -0.5),
}
TAU_RANGE = (1, 50)
MAX_DEPTH_RANGE_M = (0.2, 20.0)
"""Range of the "Max depth (m)" display control."""


def _clamp(x: Any, lo: float, hi: float, default: float) -> float:
    try:
        x = float(x)
    except (TypeError, ValueError):
        return default
    if not math.isfinite(x):
        # +inf clamps to the top, -inf to the bottom, nan to the default.
        return hi if x == math.inf else lo if x == -math.inf else default
    return min(max(x, lo), hi)


def _clamp_log(x: Any, key: str, default: float) -> float:
    lo, hi = LOG10_RANGES[key]
    try:
        x = float(x)
    except (TypeError, ValueError):
        return default
    if math.isnan(x) or x <= 0:
        return 10.0**lo if x <= 0 else default
    return 10.0 ** _clamp(math.log10(x) if math.isfinite(x) else hi, lo, hi, math.log10(default))


@dataclasses.dataclass(frozen=True)
class EstimatorConfig:
    """Which estimator runs and how it is tuned (paper section "Kalman Filter", "LSTM")."""

    method: str = "kf"
    """Estimator name, one of ``METHODS``."""
    regressor: str = "poly2"
    """Regressor family, one of ``REGRESSOR_FAMILIES``."""
    sigma0: float = 1.0
    """Σ0: initial variance of β."""
    sigma_t: float = 0.5
    """Σt: process-noise variance of β per frame (random walk). Paper: 0.5."""
    sigma_o: float = 0.03
    """Σo: observation-noise variance of o^i, m². Paper: 0.03."""
    lstm_lr: float = 1e-2
    """Adam learning rate of the online LSTM (lstm, hybrid)."""
    tau: int = 20
    """τ: LSTM optimisation steps per frame (lstm, hybrid)."""
    observations: str = "keypoints"
    """Observation source, one of ``OBSERVATIONS`` (errors are always scored at the keypoints)."""
    anchor: bool = False
    """Anchor to the static scene: each frame's relative depth is aligned to a static reference
    (``core.anchoring``, ``app.anchor``) and the estimator runs in its coordinates
    (``core.estimators.anchored.AnchoredEstimator``); only for families in ``ANCHORABLE_FAMILIES``."""

    def clamped(self) -> EstimatorConfig:
        """The same config with every value forced into its valid range (unknown names -> default)."""
        d = EstimatorConfig()
        method = self.method if isinstance(self.method, str) and self.method in METHODS else d.method
        spec = PRESETS[method]
        observations = self.observations if self.observations in OBSERVATIONS else d.observations
        if spec.observation != "keypoints":
            observations = spec.observation  # the preset's source, fixed
        return EstimatorConfig(
            method=method,
            regressor=self.regressor if self.regressor in REGRESSOR_FAMILIES else d.regressor,
            sigma0=_clamp_log(self.sigma0, "sigma0", d.sigma0),
            sigma_t=_clamp_log(self.sigma_t, "sigma_t", d.sigma_t),
            sigma_o=_clamp_log(self.sigma_o, "sigma_o", d.sigma_o),
            lstm_lr=_clamp_log(self.lstm_lr, "lstm_lr", d.lstm_lr),
            tau=int(round(_clamp(self.tau, *TAU_RANGE, d.tau))),
            observations=observations,
            # a flag, never a truthy string; an anchored preset always anchors
            anchor=spec.anchored or (not isinstance(self.anchor, str) and self.anchor in (True, 1)),
        )

    def replace(self, **changes: Any) -> EstimatorConfig:
        """A clamped copy with ``changes`` applied."""
        return dataclasses.replace(self, **changes).clamped()


def build_estimator(config: EstimatorConfig) -> Any:
    """Create the estimator ``config`` describes, passing only the options its config declares.

    The families take different options (a per-frame least-squares fit has no Σt, the affine
    baseline has no regressor choice); our names are matched against the config dataclass's fields.

    With ``config.anchor`` the estimator is wrapped in ``AnchoredEstimator`` (its observations then
    need ``Observation.anchor``, ``app.anchor.AnchorRun``).

    Raises:
        ValueError: the estimator rejects the combination (e.g. a Kalman filter on a family that is
            not linear in β, or anchoring on a family that an affine change of r does not preserve).
    """
    from ..core.estimators.anchored import ANCHORABLE_FAMILIES, AnchoredEstimator
    from ..core.estimators.registry import ESTIMATORS, make_estimator

    config = config.clamped()
    spec = PRESETS[config.method]
    values = {
        "regressor": config.regressor,
        "sigma0": config.sigma0,
        "sigma_t": config.sigma_t,
        "sigma_o": config.sigma_o,
        "lr": config.lstm_lr,
        "tau": int(round(config.tau)),
    }
    _, config_cls = ESTIMATORS[spec.estimator]
    fields = {f.name for f in dataclasses.fields(config_cls)}
    values = {k: v for k, v in values.items() if k in fields}
    values.update(spec.options)  # the preset's fixed options win over the controls
    estimator = make_estimator(spec.estimator, **values)
    if not config.anchor:
        return estimator
    family = getattr(estimator, "family", config.regressor)
    if family not in ANCHORABLE_FAMILIES:
        raise ValueError(
            f"anchor to static scene: {config.method} with the {family} regressor cannot be anchored "
            f"(needs {', '.join(ANCHORABLE_FAMILIES)})"
        )
    return AnchoredEstimator(estimator)


def fixed_options(method: str) -> dict[str, Any]:
    """The options preset ``method`` fixes (estimator config field -> value); the GUI disables their controls."""
    return dict(PRESETS[method].options) if method in PRESETS else {}


def fixed_controls(method: str) -> set[str]:
    """The ``EstimatorConfig`` fields whose control has no effect under ``method``: fixed by the preset, or an
    option the estimator does not have (lsq has no Σt, a Kalman filter no τ)."""
    from ..core.estimators.registry import ESTIMATORS

    spec = PRESETS[method]
    fields = {f.name for f in dataclasses.fields(ESTIMATORS[spec.estimator][1])}
    fixed = set(dict(spec.options))
    return {ours for theirs, ours in GUI_FIELDS.items() if theirs in fixed or theirs not in fields}


def preset_markdown(method: str) -> str:
    """One line on a preset: its description and what it fixes (shown under the method list)."""
    spec = PRESETS[method]
    fixed = [f"{k} = {v}" for k, v in spec.options]
    if spec.observation != "keypoints":
        fixed.append(f"observations = {spec.observation}")
    if spec.anchored:
        fixed.append("anchored")
    tail = f"; fixed: {', '.join(fixed)}" if fixed else ""
    return f"*`{method}` ({spec.estimator}): {spec.description}{tail}*"


_FAMILIES: dict[tuple[str, bool], tuple[str, ...]] = {}


def supported_regressors(method: str, anchor: bool = False) -> tuple[str, ...]:
    """The regressor families ``method`` runs with (tried: ``build_estimator`` accepts them), in
    ``REGRESSOR_FAMILIES`` order; an estimator without a regressor option offers its own family only."""
    from ..core.estimators.registry import ESTIMATORS

    key = (method, bool(anchor or PRESETS[method].anchored))
    if key not in _FAMILIES:
        spec = PRESETS[method]
        fields = {f.name for f in dataclasses.fields(ESTIMATORS[spec.estimator][1])}
        if "regressor" not in fields or "regressor" in dict(spec.options):
            est = build_estimator(EstimatorConfig(method=method))
            fams: tuple[str, ...] = (getattr(est, "family", REGRESSOR_FAMILIES[0]),)
        else:
            ok = []
            for fam in REGRESSOR_FAMILIES:
                try:
                    build_estimator(EstimatorConfig(method=method, regressor=fam, anchor=key[1]))
                except ValueError:
                    continue
                ok.append(fam)
            fams = tuple(ok)
        _FAMILIES[key] = fams
    return _FAMILIES[key]


def fit_regressor(config: EstimatorConfig) -> EstimatorConfig:
    """``config`` with its regressor replaced by the method's first supported family when it has none of them."""
    fams = supported_regressors(config.method, config.anchor)
    return config if config.regressor in fams or not fams else config.replace(regressor=fams[0])


@dataclasses.dataclass(frozen=True)
class DisplayConfig:
    """What the 3D scene and 2D views show."""

    color_mode: str = "rgb"
    """One of ``COLOR_MODES``."""
    point_size: float = 0.006
    """Point size in metres."""
    max_points: int = 100_000
    """Upper bound on the metric cloud's size (pixels are strided to fit)."""
    max_depth_m: float = 3.0
    """Points farther than this camera depth (m) are dropped from every cloud. The regressor gives
    every pixel a depth, also the background with no surface (no GT there), which would otherwise
    form a large plane far behind the scene."""
    hide_rel_floor: bool = True
    """Drop pixels whose relative depth sits at the frame's minimum: the depth model's far limit,
    given to pixels with no surface in range (``session.rel_above_floor``)."""
    show_cloud: bool = True
    show_gt_cloud: bool = False
    show_baseline_cloud: bool = False
    show_robot: bool = True
    show_keypoints: bool = True
    show_frustum: bool = False
    """The camera frustum with the frame in it (off by default: the first view is from the camera, where its
    image would fill the view)."""
    colormap: str = "turbo"
    """One of ``COLORMAPS``: the depth, σ and error colours of the 2D views and the cloud."""
    depth_auto: bool = True
    """Depth colour range from the percentiles (``DEPTH_RANGE_PERCENTILES``), kept while they settle
    (``views.settled_range``); False: depth_min_m..max."""
    depth_min_m: float = 0.0
    depth_max_m: float = 3.0
    picks: tuple[tuple[int, int], ...] = ()
    """Picked full-resolution pixels (u, v), at most 2: re-lifted every frame with that frame's β."""
    pick_mode: str = "readout"
    """One of ``PICK_MODES``."""
    camera_image: str = "rgb"
    """One of ``CAMERA_IMAGES``."""
    live_images: bool = False
    """Encode and send the 2D views (Images tab) every frame (off: a third of a 640x480 frame's cost saved)."""
    second_method: str = "none"
    """Side by side: a preset of ``METHODS`` run alongside on the same frames ("none": off)."""
    show_second_cloud: bool = True
    """The second method's cloud (in its own colour)."""

    def stride(self, camera: Any) -> int:
        """The cloud's pixel stride for ``camera``'s image: the smallest that gives at most ``max_points`` points."""
        return max(1, math.ceil(math.sqrt(camera.width * camera.height / self.max_points)))

    def clamped(self, *, has_gt: bool) -> DisplayConfig:
        """Valid ranges; error colouring and the GT cloud only with ground truth."""
        mode = self.color_mode if self.color_mode in COLOR_MODES else "rgb"
        if mode == "error" and not has_gt:
            mode = "rgb"
        lo = _clamp(self.depth_min_m, 0.0, MAX_DEPTH_RANGE_M[1], 0.0)
        hi = _clamp(self.depth_max_m, 0.0, MAX_DEPTH_RANGE_M[1], 3.0)
        picks = []
        for p in self.picks if isinstance(self.picks, (tuple, list)) else ():
            try:
                u, v = (int(round(float(x))) for x in p)
            except (TypeError, ValueError, OverflowError):
                continue
            picks.append((u, v))
        return dataclasses.replace(
            self,
            color_mode=mode,
            point_size=_clamp(self.point_size, 1e-4, 0.1, 0.006),
            max_points=int(_clamp(self.max_points, 1_000, 100_000, 100_000)),
            max_depth_m=_clamp(self.max_depth_m, *MAX_DEPTH_RANGE_M, 3.0),
            show_gt_cloud=bool(self.show_gt_cloud and has_gt),
            colormap=self.colormap if self.colormap in COLORMAPS else "turbo",
            depth_auto=bool(self.depth_auto),
            depth_min_m=min(lo, hi),
            depth_max_m=max(hi, lo + 1e-3),
            picks=tuple(picks[-2:]),
            pick_mode=self.pick_mode if self.pick_mode in PICK_MODES else "readout",
            camera_image=self.camera_image if self.camera_image in CAMERA_IMAGES else "rgb",
            second_method=self.second_method if self.second_method in METHODS else "none",
            show_second_cloud=bool(self.show_second_cloud),
            live_images=bool(self.live_images),
        )
