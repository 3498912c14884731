"""A cache of per-frame relative depth beside a recording (``<recording>.mde-cache``), keyed by the
model's weights and each frame's pixels, so a recording with only RGB pays for the network once and the
recording itself is never written."""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from ..outputs import atomic_path, write_atomic
from .base import RelativeDepthModel

_CACHE_FORMAT = 1


def default_cache_dir(recording_dir: str | os.PathLike[str]) -> Path:
    """``<recording>.mde-cache``: beside the recording, so the recording itself is never modified."""
    rec = Path(recording_dir)
    return rec.parent / f"{rec.name}.mde-cache"


def _rgb_digest(rgb: np.ndarray) -> str:
    # Guards against a recording regenerated in place: a cached map is reused only for the same pixels.
    h = hashlib.blake2b(digest_size=16)
    h.update(repr(rgb.shape).encode())
    h.update(np.ascontiguousarray(rgb).tobytes())
    return h.hexdigest()


class DepthCache:
    """Relative depth per frame, stored as ``<cache_dir>/<model.cache_key>/<index:06d>.npz``.

    Each file holds ``depth_rel`` (H, W) float32 and a digest of the RGB it came from; a file whose
    digest, shape or content does not match is recomputed and overwritten. Writes are atomic
    (temporary file + rename), so an interrupted run leaves no half-written entry.

    Attributes:
        root: the model's folder inside ``cache_dir``.
        hits, misses: counts of frames served from disk / computed by the model.
    """

    def __init__(self, cache_dir: str | os.PathLike[str], model: RelativeDepthModel) -> None:
        """Args:
        cache_dir: the cache folder (e.g. ``default_cache_dir(recording_dir)``); created on demand.
        model: the model; its ``cache_key`` names the sub-folder, so another model never reuses it.
        """
        self.model = model
        self.root = Path(cache_dir) / model.cache_key
        self.hits = 0
        self.misses = 0

    def path_for(self, index: int) -> Path:
        """File of frame ``index``."""
        return self.root / f"{int(index):06d}.npz"

    def _load(self, index: int, digest: str, shape: tuple[int, int]) -> np.ndarray | None:
        path = self.path_for(index)
        if not path.is_file():
            return None
        try:
            with np.load(path, allow_pickle=False) as f:
                if str(f["rgb_digest"]) != digest:
                    return None
                depth_rel = f["depth_rel"]
        except Exception:  # a corrupt entry is a miss, not an error: it gets rewritten
            return None
        if depth_rel.shape != shape or depth_rel.dtype != np.float32:
            return None
        return depth_rel

    def _store(self, index: int, digest: str, depth_rel: np.ndarray) -> None:
        if not self.root.is_dir():
            self.root.mkdir(parents=True, exist_ok=True)
            meta = {
                "format": _CACHE_FORMAT,
                "model": str(getattr(self.model, "path", type(self.model).__name__)),
                "sha256": getattr(self.model, "sha256", None),
                "cache_key": self.model.cache_key,
            }
            write_atomic(self.root / "meta.json", json.dumps(meta, indent=2) + "\n")
        with atomic_path(self.path_for(index)) as tmp:
            np.savez(tmp, depth_rel=depth_rel, rgb_digest=np.array(digest))

    def get(self, index: int, rgb: np.ndarray) -> np.ndarray:
        """(H, W) float32 relative depth of frame ``index`` with image ``rgb``: from disk, else computed and stored."""
        rgb = np.asarray(rgb)
        digest = _rgb_digest(rgb)
        cached = self._load(index, digest, rgb.shape[:2])
        if cached is not None:
            self.hits += 1
            return cached
        depth_rel = np.asarray(self.model.predict(rgb), dtype=np.float32)
        if depth_rel.shape != rgb.shape[:2]:
            raise ValueError(f"frame {index}: model returned shape {depth_rel.shape}, expected {rgb.shape[:2]}")
        self._store(index, digest, depth_rel)
        self.misses += 1
        return depth_rel


def recording_relative_depth(
    recording_dir: str | os.PathLike[str], model: RelativeDepthModel, *, cache_dir: str | os.PathLike[str] | None = None
) -> Iterator[tuple[int, np.ndarray]]:
    """Model relative depth of every frame of a recording (``kinedepth_viz.io.recording.reader``), cached.

    The recording is read, never written; any stored ``depth_rel`` is ignored (this is the model's).

    Args:
        recording_dir: a recording directory.
        model: the relative depth model.
        cache_dir: default ``default_cache_dir(recording_dir)`` (``<recording>.mde-cache``).

    Yields:
        (index, depth_rel (H, W) float32) for each frame in order.
    """
    from ..recording.reader import Recording

    rec = Recording.open(recording_dir)
    cache = DepthCache(default_cache_dir(recording_dir) if cache_dir is None else cache_dir, model)
    for i in range(len(rec)):
        yield i, cache.get(i, rec[i].rgb)
