"""The samples of the benchmark's correlation figure, part of ``schema.BenchmarkResult``: ``Correlation``
(relative against GT depth on one frame, the observations, every method's curve) and ``Curve`` (one
fitted regressor). Same JSON rules as ``schema``.
"""

from __future__ import annotations

import dataclasses
from typing import Any

__all__ = ["Correlation", "Curve"]


@dataclasses.dataclass(frozen=True)
class Curve:
    """A fitted regressor Z = f(r, β)."""

    family: str
    """Regressor family (``core.regressors.get_regressor``)."""
    beta: tuple[float, ...]
    """Its parameters β."""

    def to_json(self) -> dict[str, Any]:
        return {"family": self.family, "beta": list(self.beta)}

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> Curve:
        return cls(d["family"], tuple(d["beta"]))


@dataclasses.dataclass(frozen=True)
class Correlation:
    """Relative against GT depth on one frame of the first trajectory (the correlation figure)."""

    frame: int
    """The frame's index."""
    rel: tuple[float, ...]
    """(K,) relative depth r of a random subset of the task-region pixels."""
    depth_gt_m: tuple[float, ...]
    """(K,) their GT depth, metres."""
    keypoint_rel: tuple[float, ...]
    """Relative depth at the valid keypoint observations."""
    keypoint_depth_m: tuple[float, ...]
    """Their kinematic depth, metres."""
    surface_rel: tuple[float, ...]
    """Relative depth at the robot-surface samples (empty without a ``*_surface`` method)."""
    surface_depth_m: tuple[float, ...]
    """Their kinematic depth, metres."""
    betas: dict[str, Curve]
    """Method -> its regressor on this frame (an oracle without pixels to fit is absent)."""

    def to_json(self) -> dict[str, Any]:
        d: dict[str, Any] = {f.name: list(getattr(self, f.name)) for f in dataclasses.fields(self)[1:-1]}
        return {"frame": self.frame, **d, "betas": {m: c.to_json() for m, c in self.betas.items()}}

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> Correlation:
        return cls(
            d["frame"],
            *(tuple(d[f.name]) for f in dataclasses.fields(cls)[1:-1]),
            betas={m: Curve.from_json(c) for m, c in d["betas"].items()},
        )
