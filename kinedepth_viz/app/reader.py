"""Thread-safe reads of a recording's frames: a one-frame read-ahead, a decoded-frame cache, display frames.

Image decoding releases the GIL, so frame i + 1 loads on the second core while frame i is computed
and sent. The recording reader itself is not thread-safe: every read goes through one lock.

Decoding is most of a replay's CPU: a 1280x720 frame's RGB PNG and compressed relative depth take
~30 ms on one core, more than the rest of the app's frame together (``benchmarks/app_loop.py``).
Playback loops and users seek back, so decoded frames are kept, least recently used first out,
within a byte budget (``FrameCache``); a cached frame's arrays are read-only, so no consumer can
change what the next one sees.

A decoded 1280x720 frame is ~14 MB (RGB, relative depth, GT, seg), so a budget of 1 GiB holds ~75 of them:
a minute-long recording would play at the decode rate. Playback draws much less: the relative depth
and RGB at the cloud's pixel stride and the RGB panel (``DisplayFrame``, ~0.6 MB at 720p). Those are
kept too, in the same budget and first: the decoded frames get what the display frames leave
(``FrameReader``). The startup re-run reads every frame once, so it fills both.
"""

from __future__ import annotations

import collections
import dataclasses
import threading
from concurrent.futures import Future, ThreadPoolExecutor
from typing import Any

import numpy as np

from ..core.types import Frame

DEFAULT_CACHE_MB = 1024.0
"""Default budget of both caches: ~1800 display frames at 1280x720 (stride 4, 0.58 MB each), the rest for decoded frames."""

PANEL_WIDTH = 320
"""Width of the RGB panel a display frame keeps (the app's 2D views are drawn at most this wide)."""

_ARRAYS = ("rgb", "depth_rel", "depth_gt_m", "seg")


def frame_nbytes(frame: Frame) -> int:
    """Bytes of a frame's image arrays (what the cache holds)."""
    return sum(int(np.asarray(a).nbytes) for a in (getattr(frame, n) for n in _ARRAYS) if a is not None)


def _frozen(frame: Frame) -> Frame:
    """The frame with read-only views of its arrays (a write raises instead of changing the cached frame)."""
    arrays = {}
    for name in _ARRAYS:
        a = getattr(frame, name)
        if a is not None:
            v = np.asarray(a).view()
            v.flags.writeable = False
            arrays[name] = v
    return dataclasses.replace(frame, **arrays)


@dataclasses.dataclass(frozen=True)
class DisplayFrame:
    """What playback draws of one frame, at the cloud's pixel stride (read-only arrays).

    Every array is computed from the decoded frame exactly as ``ReplaySession.result`` would compute it
    from the frame, so a result drawn from a display frame equals one drawn from the frame.
    """

    t: float
    q: np.ndarray
    """(J,) joint angles."""
    stride: int
    rel: np.ndarray
    """(H', W') float32 relative depth, every ``stride``-th pixel."""
    rgb: np.ndarray
    """(H', W', 3) uint8 camera image at the same pixels (the cloud's colours)."""
    panel_rgb: np.ndarray
    """(h, w, 3) uint8 camera image at most ``PANEL_WIDTH`` wide (area-averaged)."""
    panel_scale: float
    """Panel pixels per image pixel."""

    @classmethod
    def of(cls, frame: Frame, stride: int) -> DisplayFrame:
        import cv2

        rel = np.ascontiguousarray(np.asarray(frame.depth_rel, dtype=np.float32)[::stride, ::stride])
        rgb = np.ascontiguousarray(frame.rgb[::stride, ::stride])
        h, w = frame.rgb.shape[:2]
        if w > PANEL_WIDTH:
            size = (PANEL_WIDTH, max(1, round(h * PANEL_WIDTH / w)))
            panel = cv2.resize(np.ascontiguousarray(frame.rgb), size, interpolation=cv2.INTER_AREA)
        else:  # the cloud's colours at stride 1 are the panel itself: one array, not two
            panel = rgb if stride == 1 else np.ascontiguousarray(frame.rgb)
        for a in (rel, rgb, panel):
            a.flags.writeable = False
        return cls(float(frame.t), np.asarray(frame.q), int(stride), rel, rgb, panel, panel.shape[1] / w)

    @property
    def nbytes(self) -> int:
        panel = 0 if self.panel_rgb is self.rgb else self.panel_rgb.nbytes
        return int(self.rel.nbytes + self.rgb.nbytes + panel)


class _ByteLru:
    """(value, size) entries by key, least recently used evicted first, within ``max_bytes``. Thread-safe."""

    def __init__(self, max_bytes: float) -> None:
        self.max_bytes = max(0, int(max_bytes))
        self._frames: collections.OrderedDict[Any, tuple[Any, int]] = collections.OrderedDict()
        self.nbytes = 0
        self.hits = 0
        self.misses = 0
        self._lock = threading.Lock()

    def __len__(self) -> int:
        return len(self._frames)

    def resize(self, max_bytes: int) -> None:
        """Set the budget, evicting least recently used entries until the cache fits it."""
        with self._lock:
            self.max_bytes = max(0, int(max_bytes))
            self._evict()

    def _evict(self) -> None:
        while self.nbytes > self.max_bytes:
            self.nbytes -= self._frames.popitem(last=False)[1][1]

    def _drop(self, key: Any) -> None:
        kept = self._frames.pop(key, None)
        if kept is not None:
            self.nbytes -= kept[1]


class FrameCache(_ByteLru):
    """Decoded frames by (index, full), least recently used evicted first, within ``max_bytes``.

    A full frame (GT and seg decoded) also answers a light request for the same index.
    Thread-safe.
    """

    def __contains__(self, key: tuple[int, bool]) -> bool:
        i, full = key
        with self._lock:
            return (i, True) in self._frames or (not full and (i, False) in self._frames)

    def get(self, i: int, full: bool) -> Frame | None:
        with self._lock:
            for key in ((i, True),) if full else ((i, False), (i, True)):
                kept = self._frames.get(key)
                if kept is not None:
                    self._frames.move_to_end(key)
                    self.hits += 1
                    return kept[0]
            self.misses += 1
            return None

    def put(self, i: int, full: bool, frame: Frame) -> Frame:
        """Keep ``frame`` (if it fits the budget); returns the read-only frame to hand out."""
        frame = _frozen(frame)
        size = frame_nbytes(frame)
        if size > self.max_bytes:
            return frame
        with self._lock:
            self._drop((i, full))
            if full:  # the full frame answers light requests: no light copy is needed
                self._drop((i, False))
            self._frames[(i, full)] = (frame, size)
            self.nbytes += size
            self._evict()
        return frame


class DisplayCache(_ByteLru):
    """Display frames by (index, stride), least recently used evicted first, within ``max_bytes``. Thread-safe."""

    def get(self, i: int, stride: int) -> DisplayFrame | None:
        with self._lock:
            kept = self._frames.get((i, stride))
            if kept is None:
                self.misses += 1
                return None
            self._frames.move_to_end((i, stride))
            self.hits += 1
            return kept[0]

    def put(self, i: int, shown: DisplayFrame) -> None:
        size = shown.nbytes
        if size > self.max_bytes:
            return
        with self._lock:
            self._drop((i, shown.stride))
            self._frames[(i, shown.stride)] = (shown, size)
            self.nbytes += size
            self._evict()


class FrameReader:
    """Frames of a recording (or any FrameSource with ``__getitem__``/``__len__``), read one at a time.

    Args:
        recording: the frame source.
        cache_mb: budget in MiB of the display frames and the decoded frames together, display frames
            first (0: no cache; each read decodes).
    """

    def __init__(self, recording: Any, *, cache_mb: float = DEFAULT_CACHE_MB) -> None:
        self.recording = recording
        self.budget = max(0, int(float(cache_mb) * 2**20))
        self.display = DisplayCache(self.budget)
        self.cache = FrameCache(self.budget)
        self._read_lock = threading.Lock()
        self._prefetch_pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="kinedepth-prefetch")
        self._prefetch: tuple[tuple[int, bool], Future] | None = None

    def __len__(self) -> int:
        return len(self.recording)

    def frame(self, i: int) -> Frame:
        """Frame ``i`` of the recording (reads are serialised: the reader is not thread-safe)."""
        i = int(i)
        frame = self.cache.get(i, True)
        if frame is None:
            with self._read_lock:
                frame = self.cache.put(i, True, self.recording[i])
        return frame

    def shown(self, i: int, stride: int) -> DisplayFrame | None:
        """Frame ``i``'s display frame at ``stride`` if kept (None: read the frame and ``keep_shown`` it)."""
        return self.display.get(int(i) % len(self), stride)

    def keep_shown(self, i: int, frame: Frame, stride: int) -> DisplayFrame:
        """Frame ``i``'s display frame at ``stride``, kept; the decoded frames get the budget it leaves."""
        shown = DisplayFrame.of(frame, stride)
        self.display.put(int(i) % len(self), shown)
        self.cache.resize(self.budget - self.display.nbytes)
        return shown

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
        i = int(i) % len(self)
        frame = self.cache.get(i, False)
        if frame is None:
            with self._read_lock:
                frame = self.cache.put(i, False, read(i, streams=("depth_rel",)))
        return frame

    def frame_ahead(self, i: int, *, full: bool = True) -> Frame:
        """Frame ``i`` (from the cache or the read-ahead), then start reading ``i + 1`` unless cached.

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
        if (nxt, full) in self.cache:
            return frame
        try:
            self._prefetch = ((nxt, full), self._prefetch_pool.submit(read, nxt))
        except RuntimeError:  # pool shut down (session closed)
            pass
        return frame

    def close(self) -> None:
        """Stop the read-ahead worker."""
        self._prefetch_pool.shutdown(wait=True, cancel_futures=True)
