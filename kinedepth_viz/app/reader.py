"""Thread-safe reads of a recording's frames with a one-frame read-ahead.

Image decoding releases the GIL, so frame i + 1 loads on the second core while frame i is computed
and sent. The recording reader itself is not thread-safe: every read goes through one lock.
"""

from __future__ import annotations

import threading
from concurrent.futures import Future, ThreadPoolExecutor
from typing import Any

from ..core.types import Frame


class FrameReader:
    """Frames of a recording (or any FrameSource with ``__getitem__``/``__len__``), read one at a time."""

    def __init__(self, recording: Any) -> None:
        self.recording = recording
        self._read_lock = threading.Lock()
        self._prefetch_pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="kinedepth-prefetch")
        self._prefetch: tuple[tuple[int, bool], Future] | None = None

    def __len__(self) -> int:
        return len(self.recording)

    def frame(self, i: int) -> Frame:
        """Frame ``i`` of the recording (reads are serialised: the reader is not thread-safe)."""
        with self._read_lock:
            return self.recording[int(i)]

    def frame_light(self, i: int) -> Frame:
        """Frame ``i`` with only the RGB image and the relative depth decoded (no GT, no seg).

        At 640x480 the GT PNG, its conversion to metres and the seg PNG are ~10 ms of the ~22 ms a
        full read costs; the live view needs them only for the GT cloud and the error colouring
        (keypoint and scene errors come from the observation cache). A source without
        ``Recording.read`` gets a full read.
        """
        read = getattr(self.recording, "read", None)  # a plain FrameSource (e.g. RelativeDepthSource) has none
        if read is None:
            return self.frame(i)
        with self._read_lock:
            return read(int(i) % len(self), streams=("depth_rel",))

    def frame_ahead(self, i: int, *, full: bool = True) -> Frame:
        """Frame ``i`` (from the read-ahead if it guessed right), then start reading ``i + 1``.

        ``full=False`` reads only what ``frame_light`` reads (the read-ahead guesses the same).
        """
        pending, self._prefetch = self._prefetch, None
        frame = None
        if pending is not None and pending[0] == (i, full):
            try:
                frame = pending[1].result()
            except Exception:
                frame = None  # read again below, so the error surfaces in this thread
        read = self.frame if full else self.frame_light
        if frame is None:
            frame = read(i)
        nxt = (i + 1) % len(self)
        try:
            self._prefetch = ((nxt, full), self._prefetch_pool.submit(read, nxt))
        except RuntimeError:  # pool shut down (session closed)
            pass
        return frame

    def close(self) -> None:
        """Stop the read-ahead worker."""
        self._prefetch_pool.shutdown(wait=True, cancel_futures=True)
