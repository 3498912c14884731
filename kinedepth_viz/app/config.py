"""Settings the app's controls edit: estimator configuration and display options (no viser here).

Every value that arrives from a browser goes through ``clamped()``: a slider dragged to an extreme, a
number field typed as ``1e300`` or ``nan`` ends up as the nearest valid setting, never in the filter.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

METHODS: tuple[str, ...] = ("kf", "hybrid", "lstm", "lsq", "affine", "kf_disparity")
"""Estimator names offered in the GUI (``core.estimators.registry.make_estimator``)."""
REGRESSOR_FAMILIES: tuple[str, ...] = ("poly2", "linear", "power", "rational", "log", "gaussian", "inverse_affine")
"""Regressor families offered in the GUI (``core.regressors.registry.get_regressor``)."""
OBSERVATIONS: tuple[str, ...] = ("keypoints", "keypoints+plane")
"""What the estimator observes (``observe.sources.SOURCES``); ``keypoints+plane`` needs a known support plane."""
COLOR_MODES: tuple[str, ...] = ("rgb", "sigma", "error")
"""Point-cloud colouring: camera colour, predicted σ, |error| against ground truth."""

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
        return EstimatorConfig(
            method=self.method if self.method in METHODS else d.method,
            regressor=self.regressor if self.regressor in REGRESSOR_FAMILIES else d.regressor,
            sigma0=_clamp_log(self.sigma0, "sigma0", d.sigma0),
            sigma_t=_clamp_log(self.sigma_t, "sigma_t", d.sigma_t),
            sigma_o=_clamp_log(self.sigma_o, "sigma_o", d.sigma_o),
            lstm_lr=_clamp_log(self.lstm_lr, "lstm_lr", d.lstm_lr),
            tau=int(round(_clamp(self.tau, *TAU_RANGE, d.tau))),
            observations=self.observations if self.observations in OBSERVATIONS else d.observations,
            anchor=not isinstance(self.anchor, str) and self.anchor in (True, 1),  # a flag, never a truthy string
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
    values = {
        "regressor": config.regressor,
        "sigma0": config.sigma0,
        "sigma_t": config.sigma_t,
        "sigma_o": config.sigma_o,
        "lr": config.lstm_lr,
        "tau": int(round(config.tau)),
    }
    _, config_cls = ESTIMATORS[config.method]
    fields = {f.name for f in dataclasses.fields(config_cls)}
    estimator = make_estimator(config.method, **{k: v for k, v in values.items() if k in fields})
    if not config.anchor:
        return estimator
    family = getattr(estimator, "family", config.regressor)
    if family not in ANCHORABLE_FAMILIES:
        raise ValueError(
            f"anchor to static scene: {config.method} with the {family} regressor cannot be anchored "
            f"(needs {', '.join(ANCHORABLE_FAMILIES)})"
        )
    return AnchoredEstimator(estimator)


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
    show_frustum: bool = True

    def clamped(self, *, has_gt: bool) -> DisplayConfig:
        """Valid ranges; error colouring and the GT cloud only with ground truth."""
        mode = self.color_mode if self.color_mode in COLOR_MODES else "rgb"
        if mode == "error" and not has_gt:
            mode = "rgb"
        return dataclasses.replace(
            self,
            color_mode=mode,
            point_size=_clamp(self.point_size, 1e-4, 0.1, 0.006),
            max_points=int(_clamp(self.max_points, 1_000, 100_000, 100_000)),
            max_depth_m=_clamp(self.max_depth_m, *MAX_DEPTH_RANGE_M, 3.0),
            show_gt_cloud=bool(self.show_gt_cloud and has_gt),
        )
