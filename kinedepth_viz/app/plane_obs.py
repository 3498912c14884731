"""The app's ``keypoints+plane`` observations: support-plane samples beside the keypoints, cached per frame.

The plane is the scenario's table for a simulator recording or one the user declares
(``serve --support-plane``). Each frame's observation is ``ObservationSources(...).observe(...)
["keypoints+plane"]``, the benchmark's; its random draw of plane pixels is seeded by the frame index,
so the live estimator and the background re-run see the same observation whichever computes it first.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable
from typing import Any

import numpy as np

from ..observations import ObservationSources, SupportPlane
from ..types import Observation

log = logging.getLogger(__name__)

NO_PLANE_MESSAGE = ("keypoints+plane needs a support plane: the recording has no simulator scenario; "
                    "declare it with serve --support-plane TOP_Z X0 X1 Y0 Y1")


def recording_plane(meta: Any, declared: SupportPlane | None = None) -> SupportPlane | None:
    """The declared plane, else the table of the recording's scenario, else None (logged)."""
    if declared is not None:
        return declared
    text = getattr(meta, "scenario_toml", None)
    if not text:
        return None
    try:
        return SupportPlane.from_scenario_toml(text)
    except Exception as e:  # a scenario we cannot read: the app goes on with keypoints only
        log.warning("support plane from the recording's scenario: %s", e)
        return None


def check_observations(config: Any, choices: tuple[str, ...]) -> Any:
    """``config`` if its observation source is one of ``choices``; else ValueError (one line)."""
    if config.observations not in choices:
        raise ValueError(NO_PLANE_MESSAGE if config.observations == "keypoints+plane"
                         else f"observations {config.observations!r} not available; valid: {', '.join(choices)}")
    return config


def plane_observation(plane_obs: PlaneObservations | None, i: int, frame: Any,
                      read: Callable[[int], Any]) -> Observation:
    """Frame ``i``'s keypoints+plane observation (``read(i)`` loads the frame when not cached and not given)."""
    if plane_obs is None:
        raise ValueError(NO_PLANE_MESSAGE)
    obs = plane_obs.get(i)
    return obs if obs is not None else plane_obs.observe(i, frame if frame is not None else read(i))


class PlaneObservations:
    """Per-frame ``keypoints+plane`` observations (thread-safe; each frame computed once)."""

    def __init__(self, robot: Any, spec: Any, plane: SupportPlane, *, seed: int = 0) -> None:
        self.plane = plane
        self._seed = int(seed)
        self._rng = np.random.default_rng(self._seed)
        self._sources = ObservationSources(robot, spec, {"keypoints+plane"}, plane=plane, plane_rng=self._rng)
        self._cache: dict[int, Observation] = {}
        self._lock = threading.Lock()  # the sampler's ray caster and generator are not thread-safe

    def get(self, i: int) -> Observation | None:
        """Frame ``i``'s observation if already computed."""
        with self._lock:
            return self._cache.get(i)

    def observe(self, i: int, frame: Any) -> Observation:
        """Frame ``i``'s observation (keypoints first, then the plane samples)."""
        with self._lock:
            obs = self._cache.get(i)
            if obs is None:
                self._rng.bit_generator.state = np.random.default_rng([self._seed, i]).bit_generator.state
                obs = self._sources.observe(frame.q, frame.camera, frame.depth_rel)["keypoints+plane"]
                self._cache[i] = obs
            return obs

    @staticmethod
    def points(obs: Observation | None, num_keypoints: int, camera: Any) -> np.ndarray | None:
        """(N, 3) float32 base-frame points of the visible plane samples of ``obs`` (None without)."""
        if obs is None or obs.uv_px is None:
            return None
        uv, z, vis = obs.uv_px[num_keypoints:], obs.depth_m[num_keypoints:], obs.visible[num_keypoints:]
        ok = vis & np.isfinite(z)
        if not ok.any():
            return np.zeros((0, 3), np.float32)
        return np.asarray(camera.backproject(uv[ok], z[ok]), dtype=np.float32)
