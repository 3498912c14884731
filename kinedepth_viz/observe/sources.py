"""Observation sources of a method: what metric-depth measurements an estimator sees each frame.

One place builds them for the benchmark, ``eval`` and pick-and-place, so a preset observes the same
thing everywhere. A source is one of ``SOURCES``:

- ``keypoints``: the M robot keypoints (``observe.keypoints.KeypointProjector``), the paper's measurements;
- ``surface``: random robot-surface pixels (``observe.keypoints.RobotSurfaceSampler``);
- ``plane``: pixels of the plane the robot stands on (``observe.support_plane.SupportPlaneSampler``); needs a
  declared ``SupportPlane``;
- ``keypoints+plane``: both, keypoints first.

With ``anchor=True`` every observation also carries the frame's alignment to the static scene
(``Observation.anchor``: ``core.anchoring.StaticAnchor`` on the relative depth outside the robot's FK
silhouette, ``observe.robot_mask.RobotMask``), for ``core.estimators.anchored.AnchoredEstimator``; one fit
per frame, shared by every source. The anchor keeps its reference across frames: one
``ObservationSources`` per run, frames in order.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Collection
from typing import Any

import numpy as np
import numpy.typing as npt

from ..core.camera import PinholeCamera
from ..core.types import Observation
from ..robot.keypoint_spec import KeypointSpec
from ..robot.model import RobotModel
from .keypoints import KeypointProjector

__all__ = ["PLANE_SAMPLER_OPTIONS", "PLANE_STREAM", "SOURCES", "SURFACE_STREAM", "ObservationSources", "SupportPlane"]

SOURCES: tuple[str, ...] = ("keypoints", "surface", "plane", "keypoints+plane")

PLANE_SAMPLER_OPTIONS: dict[str, Any] = {
    "num_samples": 64,
    "stride": 4,
    "edge_margin_m": 0.05,
    "robot_margin_px": 8.0,
    "reject_k": None,
}
"""``SupportPlaneSampler`` options of the ``plane`` source (tuned on seeds 100..105; 64 samples keep
the KF update ~2 ms)."""


@dataclasses.dataclass(frozen=True)
class SupportPlane:
    """The plane z = ``top_z`` (robot base frame) the robot stands on, over a base-frame rectangle.

    A user's declaration (nothing checks it): the plane is flat, visible and free of other surfaces
    over ``region_xy_m`` = (x0, x1, y0, y1), except for objects standing on it.
    """

    top_z: float
    region_xy_m: tuple[float, float, float, float]

    def __post_init__(self) -> None:
        x0, x1, y0, y1 = self.region_xy_m
        if not (np.isfinite([self.top_z, x0, x1, y0, y1]).all() and x0 < x1 and y0 < y1):
            raise ValueError(
                f"support plane: need finite top_z and x0 < x1, y0 < y1; got {self.top_z}, {self.region_xy_m}"
            )

    def sampler(self, robot: RobotModel, *, rng: Any = 0) -> Any:  # -> support_plane.SupportPlaneSampler
        """The sampler of this plane with the ``plane`` source's options (``PLANE_SAMPLER_OPTIONS``)."""
        from .support_plane import SupportPlaneSampler

        return SupportPlaneSampler(
            robot, top_z=self.top_z, region_xy_m=self.region_xy_m, rng=rng, **PLANE_SAMPLER_OPTIONS
        )

    @classmethod
    def from_table(cls, table: Any) -> SupportPlane:
        """The top of a scenario's ``TableSpec`` (``sim.scenario_spec``); for a recording's stored scenario,
        ``sim.scenario.recording_support_plane``."""
        (cx, cy), (sx, sy) = table.center_xy, table.size[:2]
        return cls(float(table.top_z), (cx - sx / 2, cx + sx / 2, cy - sy / 2, cy + sy / 2))


SURFACE_STREAM = 1
PLANE_STREAM = 3
"""Stream ids of the samplers' generators in a seeded run, ``default_rng([seed, id])`` (``seeded``); the
benchmark's correlation sample draws stream 2."""


class ObservationSources:
    """Builds, per frame, the observations of every source a set of methods needs.

    Args:
        robot, spec: the robot and its keypoint spec.
        sources: the sources needed (``keypoints`` is always built: errors are scored there).
        plane: the declared support plane; required for ``plane`` sources.
        surface_rng, plane_rng: the samplers' random generators (or seeds).
        surface_samples: robot-surface pixels per frame.
        anchor: attach each frame's static-scene anchor to every observation.
        anchor_config: options of that ``StaticAnchor`` (default ``AnchorConfig()``).

    Raises:
        ValueError: an unknown source, or a ``plane`` source without ``plane``.
    """

    def __init__(
        self,
        robot: RobotModel,
        spec: tuple[KeypointSpec, ...],
        sources: Collection[str],
        *,
        plane: SupportPlane | None = None,
        surface_rng: Any = 0,
        plane_rng: Any = 0,
        surface_samples: int = 256,
        anchor: bool = False,
        anchor_config: Any = None,
    ) -> None:
        from .keypoints import RobotSurfaceSampler

        unknown = set(sources) - set(SOURCES)
        if unknown:
            raise ValueError(f"unknown observation source(s) {sorted(unknown)}; valid: {', '.join(SOURCES)}")
        self.sources = frozenset(sources) | {"keypoints"}
        self.projector = KeypointProjector(robot, spec)
        self.surface = (
            RobotSurfaceSampler(robot, num_samples=surface_samples, rng=surface_rng)
            if "surface" in self.sources
            else None
        )
        self.plane = None
        if any("plane" in s for s in self.sources):
            if plane is None:
                raise ValueError("a method observes the support plane, but none is declared")
            self.plane = plane.sampler(robot, rng=plane_rng)
        self.anchor = self.robot_mask = None
        self.anchor_fits: list[Any] = []
        """Every frame's ``AnchorFit`` so far, in order (with ``anchor`` only; ``core.anchoring.AnchorTrack``)."""
        if anchor:
            from ..core.anchoring import StaticAnchor
            from .robot_mask import RobotMask

            self.anchor = StaticAnchor(anchor_config)
            self.robot_mask = RobotMask(robot)

    @classmethod
    def seeded(
        cls,
        robot: RobotModel,
        spec: tuple[KeypointSpec, ...],
        sources: Collection[str],
        *,
        seed: int,
        plane: SupportPlane | None = None,
        surface_samples: int = 256,
        anchor: bool = False,
    ) -> ObservationSources:
        """The sources of one seeded run (a benchmark trajectory, a pick-place trial): each sampler draws
        from its own stream of ``seed`` (``SURFACE_STREAM``, ``PLANE_STREAM``)."""
        return cls(
            robot,
            spec,
            sources,
            plane=plane,
            surface_rng=np.random.default_rng([seed, SURFACE_STREAM]),
            plane_rng=np.random.default_rng([seed, PLANE_STREAM]),
            surface_samples=surface_samples,
            anchor=anchor,
        )

    def observe(self, q: npt.ArrayLike, camera: PinholeCamera, depth_rel: np.ndarray) -> dict[str, Observation]:
        """Source name -> this frame's Observation, for every source asked for (and ``keypoints``)."""
        from .support_plane import concat_observations

        out = {"keypoints": self.projector.observe(q, camera, depth_rel)}
        if self.surface is not None:
            out["surface"] = self.surface.observe(q, camera, depth_rel)
        if self.plane is not None:
            plane = self.plane.observe(q, camera, depth_rel)
            if "plane" in self.sources:
                out["plane"] = plane
            if "keypoints+plane" in self.sources:
                out["keypoints+plane"] = concat_observations(out["keypoints"], plane)
        if self.anchor is not None:
            stride = self.anchor.stride(camera.height, camera.width)
            fit = self.anchor.update(depth_rel, self.robot_mask(q, camera, stride=stride))
            self.anchor_fits.append(fit)
            out = {k: dataclasses.replace(v, anchor=fit) for k, v in out.items()}
        return out
