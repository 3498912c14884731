"""The app's frame reader: decoded-frame cache and read-ahead, against direct reads of the recording."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from kinedepth_viz.app import views
from kinedepth_viz.app.reader import FrameCache, FrameReader, frame_nbytes
from kinedepth_viz.io.recording.reader import Recording


class CountingRecording:
    """A real recording that counts the decodes it does (full reads and light reads)."""

    def __init__(self, path: Path) -> None:
        self.rec = Recording.open(path)
        self.meta = self.rec.meta
        self.full_reads: list[int] = []
        self.light_reads: list[int] = []

    def __len__(self) -> int:
        return len(self.rec)

    def __getitem__(self, i: int):
        self.full_reads.append(int(i))
        return self.rec[i]

    def read(self, i: int, *, streams=None):
        self.light_reads.append(int(i))
        return self.rec.read(i, streams=streams)


def _same(a, b) -> None:
    for name in ("rgb", "depth_rel", "depth_gt_m", "seg"):
        x, y = getattr(a, name), getattr(b, name)
        assert (x is None) == (y is None), name
        if x is not None:
            np.testing.assert_array_equal(x, y, err_msg=name)
    np.testing.assert_array_equal(a.q, b.q)


def test_cached_frames_equal_direct_reads_and_decode_once(tiny_sim_recording: Path) -> None:
    rec = CountingRecording(tiny_sim_recording)
    reader = FrameReader(rec)
    try:
        direct = Recording.open(tiny_sim_recording)
        for _ in range(3):  # three passes of a looping playback
            for i in range(len(rec)):
                _same(reader.frame_ahead(i, full=False), direct.read(i, streams=("depth_rel",)))
        assert sorted(set(rec.light_reads)) == list(range(len(rec)))
        assert len(rec.light_reads) == len(rec)  # each frame decoded once, read-ahead included
        # A full read decodes again (GT and seg were not read), then also answers light requests.
        _same(reader.frame(2), direct[2])
        _same(reader.frame_light(2), direct[2])
        assert rec.full_reads == [2]
    finally:
        reader.close()


def test_no_cache_decodes_every_time(tiny_sim_recording: Path) -> None:
    rec = CountingRecording(tiny_sim_recording)
    reader = FrameReader(rec, cache_mb=0)
    try:
        for _ in range(2):
            for i in range(len(rec)):
                reader.frame_light(i)
        assert len(rec.light_reads) == 2 * len(rec)
        assert len(reader.cache) == 0
    finally:
        reader.close()


def test_cached_arrays_are_read_only(tiny_sim_recording: Path) -> None:
    reader = FrameReader(CountingRecording(tiny_sim_recording))
    try:
        frame = reader.frame(0)
        with pytest.raises(ValueError, match="read-only"):
            frame.rgb[0, 0, 0] = 1
        with pytest.raises(ValueError, match="read-only"):
            frame.depth_rel[0, 0] = 1.0
        np.testing.assert_array_equal(reader.frame(0).rgb, Recording.open(tiny_sim_recording)[0].rgb)
    finally:
        reader.close()


def test_cache_evicts_least_recently_used_within_its_budget(tiny_sim_recording: Path) -> None:
    rec = Recording.open(tiny_sim_recording)
    frames = [rec.read(i, streams=("depth_rel",)) for i in range(4)]
    size = frame_nbytes(frames[0])
    cache = FrameCache(2.5 * size)  # room for two
    cache.put(0, False, frames[0])
    cache.put(1, False, frames[1])
    assert cache.get(0, False) is not None  # 0 is now the most recent
    cache.put(2, False, frames[2])  # evicts 1
    assert (1, False) not in cache and (0, False) in cache and (2, False) in cache
    assert cache.nbytes == 2 * size <= cache.max_bytes
    assert cache.get(1, False) is None
    assert cache.get(0, True) is None  # a light frame never answers a full request
    # A frame larger than the whole budget is handed out, not kept.
    small = FrameCache(size / 2)
    handed = small.put(3, False, frames[3])
    np.testing.assert_array_equal(handed.depth_rel, frames[3].depth_rel)
    assert len(small) == 0 and small.nbytes == 0 and (3, False) not in small


def test_auto_range_settles_and_follows_real_changes() -> None:
    assert views.settled_range(None, (1.0, 2.0)) == (1.0, 2.0)
    assert views.settled_range((1.0, 2.0), (1.05, 1.93)) == (1.0, 2.0)  # within 10 % of the span
    assert views.settled_range((1.0, 2.0), (1.0, 2.2)) == (1.0, 2.2)  # far end moved by 20 %
    assert views.settled_range((1.0, 2.0), (0.85, 2.0)) == (0.85, 2.0)


def test_depth_range_of_a_subsample_matches_the_full_percentiles() -> None:
    rng = np.random.default_rng(0)
    d = rng.gamma(4.0, 0.4, size=(480, 640)).astype(np.float32)
    d[::7, ::5] = np.inf  # background pixels are ignored
    lo, hi = views.depth_range(d, (2.0, 98.0))
    full = d[np.isfinite(d)]
    # Quantile levels of the subsample's range in the full map: binomial std at 20k samples is 0.1 %.
    assert np.mean(full < lo) == pytest.approx(0.02, abs=0.004)
    assert np.mean(full < hi) == pytest.approx(0.98, abs=0.004)
