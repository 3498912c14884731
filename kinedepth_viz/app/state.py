"""The state GUI callbacks write and the server loop reads (no viser here).

Callbacks run on viser's thread pool, concurrently with the loop: every access goes through one lock,
and the loop takes a consistent ``snapshot()`` once per iteration.
"""

from __future__ import annotations

import dataclasses
import math
import threading
from typing import Any

from ..core.errors import one_line
from .config import DisplayConfig, EstimatorConfig


@dataclasses.dataclass(frozen=True)
class Snapshot:
    """A consistent copy of the app state for one loop iteration."""

    playing: bool
    frame: int
    speed: float
    loop: bool
    config: EstimatorConfig
    display: DisplayConfig
    reset_requested: bool
    config_version: int


class AppState:
    """Mutable, lock-protected state shared between GUI callbacks and the loop."""

    def __init__(self, num_frames: int, config: EstimatorConfig, display: DisplayConfig | None = None) -> None:
        self._lock = threading.Lock()
        self.num_frames = max(1, int(num_frames))
        self._playing = True
        self._frame = 0
        self._speed = 1.0
        self._loop = True
        self._config = config.clamped()
        self._display = display or DisplayConfig()
        self._reset = False
        self._config_version = 0
        self._seek_version = 0

    # ----------------------------------------------------------------- writers (callbacks)
    def set_playing(self, playing: bool) -> None:
        with self._lock:
            self._playing = bool(playing)

    def toggle_playing(self) -> None:
        with self._lock:
            self._playing = not self._playing

    def seek(self, frame: float) -> None:
        """Jump to ``frame`` (clamped to the recording)."""
        with self._lock:
            self._frame = self._clamp_frame(frame)
            self._seek_version += 1

    def step(self, delta: int) -> None:
        """Pause and move ``delta`` frames."""
        with self._lock:
            self._playing = False
            self._frame = self._clamp_frame(self._frame + int(delta))
            self._seek_version += 1

    def set_speed(self, speed: float) -> None:
        with self._lock:
            s = float(speed) if isinstance(speed, (int, float)) and math.isfinite(speed) else 1.0
            self._speed = min(max(s, 0.05), 8.0)

    def set_loop(self, loop: bool) -> None:
        with self._lock:
            self._loop = bool(loop)

    def update_config(self, **changes: object) -> EstimatorConfig:
        """Change estimator settings (clamped); bumps ``config_version`` only on a real change."""
        with self._lock:
            new = dataclasses.replace(self._config, **changes).clamped()  # type: ignore[arg-type]
            if new != self._config:
                self._config = new
                self._config_version += 1
            return self._config

    def restore_config(self, config: EstimatorConfig) -> None:
        """Set the settings the session actually runs after it rejected a change (no new version: nothing to
        re-run), so that the next change starts from them and not from the rejected value."""
        with self._lock:
            self._config = config

    def update_display(self, **changes: object) -> None:
        with self._lock:
            self._display = dataclasses.replace(self._display, **changes)  # type: ignore[arg-type]

    def request_reset(self) -> None:
        with self._lock:
            self._reset = True
            self._config_version += 1

    # ----------------------------------------------------------------- readers (loop)
    @property
    def playing(self) -> bool:
        with self._lock:
            return self._playing

    @property
    def config(self) -> EstimatorConfig:
        with self._lock:
            return self._config

    @property
    def display(self) -> DisplayConfig:
        with self._lock:
            return self._display

    @property
    def seek_version(self) -> int:
        with self._lock:
            return self._seek_version

    def snapshot(self) -> Snapshot:
        """Copy the state and consume a pending reset request."""
        with self._lock:
            snap = Snapshot(
                playing=self._playing,
                frame=self._frame,
                speed=self._speed,
                loop=self._loop,
                config=self._config,
                display=self._display,
                reset_requested=self._reset,
                config_version=self._config_version,
            )
            self._reset = False
            return snap

    def advance(self, from_frame: int, n: int = 1) -> int | None:
        """Loop's move to the next frame; None at the end without looping (playback stops).

        Only moves if nobody seeked meanwhile (a slider drag wins over playback).
        """
        with self._lock:
            if self._frame != from_frame:
                return self._frame
            nxt = from_frame + n
            if nxt >= self.num_frames:
                if not self._loop:
                    self._playing = False
                    return None
                nxt = nxt % self.num_frames
            self._frame = nxt
            return nxt

    def _clamp_frame(self, frame: float) -> int:
        try:
            f = int(round(float(frame)))
        except (TypeError, ValueError, OverflowError):
            f = 0
        return min(max(f, 0), self.num_frames - 1)


def apply_settings(session: Any, state: AppState, snap: Any) -> str | None:
    """Apply a snapshot's estimator settings to the session (and its reset request).

    Returns:
        None, or the one-line reason the session rejected them; the state then goes back to the
        settings the session still runs, so a rejected value does not stick for the next change.
    """
    try:
        session.set_config(snap.config)
        if snap.reset_requested:
            session.reset()
    except Exception as e:
        state.restore_config(session.config)
        return one_line(e)
    return None
