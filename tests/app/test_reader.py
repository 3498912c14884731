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


def _results_equal(a, b) -> None:
    for name in ("cloud_points", "cloud_colors", "depth_rel", "depth_m", "sigma_m", "kp_estimated", "rgb", "q"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    assert (a.t, a.rgb_scale, a.stride, a.scene_error_m) == (b.t, b.rgb_scale, b.stride, b.scene_error_m)
    np.testing.assert_array_equal(a.kp_error_m, b.kp_error_m)


@pytest.mark.parametrize("max_points", [100_000, 1_000])  # stride 1 and 5 on the 160x120 recording
def test_playback_from_display_frames_decodes_nothing_and_draws_what_decoding_draws(
    tiny_sim_recording: Path, max_points: int
) -> None:
    from kinedepth_viz.app.config import DisplayConfig
    from kinedepth_viz.app.session import ReplaySession

    display = DisplayConfig(max_points=max_points)
    kept = ReplaySession.open(tiny_sim_recording)  # default budget: display frames kept
    decoding = ReplaySession.open(tiny_sim_recording, frame_cache_mb=0)  # decodes every frame it draws
    try:
        n = len(kept)
        for i in range(n):  # what the startup re-run does: every frame's observations (and display frame)
            kept.cached(i)
            decoding.cached(i)
        counted = CountingRecording(tiny_sim_recording)
        kept.reader.recording = counted
        for _ in range(2):  # a looping playback, passes 2 and 3
            for i in range(n):
                a, b = kept.result(i, display), decoding.result(i, display)
                _results_equal(a, b)
                imgs_a, imgs_b = kept.images(a), decoding.images(b)
                for k in imgs_a:
                    np.testing.assert_array_equal(imgs_a[k], imgs_b[k], err_msg=k)
        # The re-run kept display frames at the default stride; another stride's come from the decoded frames.
        assert counted.full_reads == [] and counted.light_reads == []
        assert len(kept.reader.display) == (n if max_points == 100_000 else 2 * n)
        assert kept.reader.display.hits >= n
        assert len(decoding.reader.display) == 0 and len(decoding.reader.cache) == 0
    finally:
        kept.close()
        decoding.close()


def test_display_frames_come_first_in_the_budget(tiny_sim_recording: Path) -> None:
    from kinedepth_viz.app.reader import DisplayFrame

    rec = Recording.open(tiny_sim_recording)
    frame = rec[0]
    shown = DisplayFrame.of(frame, 2)
    assert shown.nbytes < frame_nbytes(frame) / 2
    reader = FrameReader(rec, cache_mb=2.5 * shown.nbytes / 2**20)  # room for two display frames
    try:
        for i in range(3):
            reader.keep_shown(i, reader.frame(i), 2)  # the third display frame evicts the first
        assert len(reader.display) == 2 and reader.shown(0, 2) is None and reader.shown(2, 2) is not None
        # The decoded frames get what the display frames leave: less than one frame here.
        assert reader.cache.max_bytes == reader.budget - reader.display.nbytes < frame_nbytes(frame)
        assert len(reader.cache) == 0 and reader.cache.nbytes == 0
        assert reader.shown(2, 1) is None  # another stride is another display frame
        with pytest.raises(ValueError, match="read-only"):
            reader.shown(2, 2).rel[0, 0] = 0.0
    finally:
        reader.close()


def test_a_reduced_panel_draws_keypoints_where_the_full_image_does() -> None:
    from kinedepth_viz.app.reader import PANEL_WIDTH, DisplayFrame
    from kinedepth_viz.core.camera import PinholeCamera
    from kinedepth_viz.core.types import Frame

    rng = np.random.default_rng(1)
    w, h = 1280, 720
    cam = PinholeCamera.look_at((1.5, 0.0, 0.7), (0.0, 0.0, 0.3), width=w, height=h, fx=900.0)
    frame = Frame(
        index=0,
        t=0.0,
        rgb=rng.integers(0, 255, (h, w, 3), dtype=np.uint8),
        q=np.zeros(7),
        camera=cam,
        depth_rel=rng.random((h, w), dtype=np.float32),
    )
    shown = DisplayFrame.of(frame, 4)
    assert shown.panel_rgb.shape == (180, PANEL_WIDTH, 3) and shown.panel_scale == PANEL_WIDTH / w
    np.testing.assert_array_equal(shown.rel, frame.depth_rel[::4, ::4])
    np.testing.assert_array_equal(shown.rgb, frame.rgb[::4, ::4])
    uv = np.array([[10.0, 20.0], [640.2, 359.7], [1279.0, 719.0], [np.nan, 3.0]])
    vis = np.array([True, False, True, True])
    whole = views.rgb_with_keypoints(frame.rgb, uv, vis, width=PANEL_WIDTH)
    reduced = views.rgb_with_keypoints(shown.panel_rgb, uv, vis, width=PANEL_WIDTH, rgb_scale=shown.panel_scale)
    np.testing.assert_array_equal(whole, reduced)
