"""The app's ``keypoints+plane`` observations: support-plane samples, cached per frame.

The plane is the scenario's table for a simulator recording or one the user declares
(``serve --support-plane``). The session joins a frame's plane samples to its cached keypoint
observation (``observe.support_plane.concat_observations``), which is the benchmark's ``keypoints+plane``
source. The random draw of plane pixels is seeded by the frame index, so the live estimator and the
background re-run see the same samples whichever computes them first.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable
from typing import Any

import numpy as np

from ..core.types import Observation
from ..observe.sources import SupportPlane

log = logging.getLogger(__name__)

NO_PLANE_MESSAGE = (
    "keypoints+plane needs a support plane: the recording has no simulator scenario; "
    "declare it with serve --support-plane TOP_Z X0 X1 Y0 Y1"
)


def check_observations(config: Any, choices: tuple[str, ...]) -> Any:
    """``config`` if its observation source is one of ``choices``; else ValueError (one line)."""
    if config.observations not in choices:
        raise ValueError(
            NO_PLANE_MESSAGE
            if config.observations in ("keypoints+plane", "plane")
            else f"observations {config.observations!r} not available; valid: {', '.join(choices)}"
        )
    return config


class PlaneObservations:
    """Per-frame support-plane samples (thread-safe; each frame sampled once)."""

    def __init__(self, robot: Any, plane: SupportPlane, *, seed: int = 0) -> None:
        self.plane = plane
        self._seed = int(seed)
        self._sampler = plane.sampler(robot)
        self._cache: dict[int, Observation] = {}
        self._lock = threading.Lock()  # the sampler's ray caster is not thread-safe

    def get(self, i: int) -> Observation | None:
        """Frame ``i``'s plane samples if already drawn."""
        with self._lock:
            return self._cache.get(i)

    def observe(self, i: int, load: Callable[[], Any]) -> Observation:
        """Frame ``i``'s plane samples (drawn with a generator seeded by ``i``); ``load()`` gives the frame
        (q, camera, depth_rel) and is called only when they are not drawn yet."""
        with self._lock:
            obs = self._cache.get(i)
            if obs is None:
                frame = load()
                obs = self._sampler.observe(
                    frame.q, frame.camera, frame.depth_rel, rng=np.random.default_rng([self._seed, i])
                )
                self._cache[i] = obs
            return obs

    @staticmethod
    def points(obs: Observation | None, camera: Any) -> np.ndarray | None:
        """(N, 3) float32 base-frame points of the visible plane samples of ``obs`` (None without)."""
        if obs is None or obs.uv_px is None:
            return None
        ok = obs.visible & np.isfinite(obs.depth_m)
        return np.asarray(camera.backproject(obs.uv_px[ok], obs.depth_m[ok]), dtype=np.float32).reshape(-1, 3)
