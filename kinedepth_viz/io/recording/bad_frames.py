"""The one rule for a frame that cannot be read: it is skipped alone, with one log line.

A recording's ``FrameError`` (a file missing, damaged, of the wrong size, no finite relative depth)
costs that frame and no other: every reader of a recording (the app's replay, its catch-up and
whole-recording re-run, ``eval``, ``fit-table``, the static export) keeps a ``BadFrames``, which logs
each bad frame once, as ``frame N: <field>: <reason>``, and counts them. A skipped frame steps no
estimator and scores nothing. The traceback is logged only with ``KINEDEPTH_VIZ_DEBUG=1``.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Iterable, Iterator
from typing import Any

from ...core.errors import debug_enabled
from ...core.types import Frame
from .meta import FrameError

log = logging.getLogger(__name__)


class BadFrames:
    """The bad frames of one source found so far (thread-safe); each is logged the first time only."""

    def __init__(self, logger: logging.Logger | None = None) -> None:
        self._log = log if logger is None else logger
        self._lock = threading.Lock()
        self._errors: dict[int, FrameError] = {}

    def add(self, err: FrameError) -> None:
        """Record frame ``err.index`` as bad; log it in one line if it is new."""
        with self._lock:
            new = err.index not in self._errors
            if new:
                self._errors[err.index] = err
        if new:
            self._log.warning("%s (frame skipped)", err.line, exc_info=err if debug_enabled() else None)

    def get(self, i: int) -> FrameError | None:
        """Frame ``i``'s error if it is known to be bad, else None."""
        with self._lock:
            return self._errors.get(int(i))

    def __contains__(self, i: object) -> bool:
        with self._lock:
            return i in self._errors

    def __len__(self) -> int:
        with self._lock:
            return len(self._errors)

    def items(self) -> list[tuple[int, str]]:
        """(frame, "<field>: <reason>") of every bad frame, in frame order."""
        with self._lock:
            return [(i, f"{e.field}: {e.reason}") for i, e in sorted(self._errors.items())]


def good_frames(source: Any, indices: Iterable[int], bad: BadFrames) -> Iterator[Frame]:
    """``source[i]`` for each ``i`` of ``indices`` in order, leaving out (and adding to ``bad``) each
    frame that raises ``FrameError``."""
    for i in indices:
        try:
            frame = source[i]
        except FrameError as e:
            bad.add(e)
            continue
        yield frame
