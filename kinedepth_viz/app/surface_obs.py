"""The app's ``surface`` observations (the ``*_surface`` presets): robot-surface pixels, cached per frame.

``observe.keypoints.RobotSurfaceSampler`` ray-casts the posed robot and draws interior pixels of its surface at
random, the benchmark's ``surface`` source. The draw comes from one generator in the order frames are first
asked for; each frame is drawn once and cached, so the live estimator and the background re-run see the same
samples whichever asks first.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import Any

from ..core.types import Observation


class SurfaceObservations:
    """Per-frame robot-surface samples (thread-safe; each frame sampled once)."""

    def __init__(self, robot: Any, *, num_samples: int = 256, seed: int = 0) -> None:
        from ..observe.keypoints import RobotSurfaceSampler

        self._sampler = RobotSurfaceSampler(robot, num_samples=num_samples, rng=seed)
        self._cache: dict[int, Observation] = {}
        self._lock = threading.Lock()  # the sampler's ray caster and generator are not thread-safe

    def observe(self, i: int, load: Callable[[], Any]) -> Observation:
        """Frame ``i``'s samples; ``load()`` gives the frame (q, camera, depth_rel), called only when not drawn yet."""
        with self._lock:
            obs = self._cache.get(i)
            if obs is None:
                frame = load()
                obs = self._sampler.observe(frame.q, frame.camera, frame.depth_rel)
                self._cache[i] = obs
            return obs
