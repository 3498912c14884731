"""The video files of a LeRobot dataset through PyAV: frame times of a time window, the frames at chosen
times, and the encoder the dataset writer uses.

PyAV ships its own FFmpeg: AV1 (dav1d, the LeRobot default ``libsvtav1`` output) and H.264 decode without
a system FFmpeg. Frame times are presentation timestamps (``pts * time_base``), read from the packets
alone in a first pass (nothing decoded), so an episode of a long file is located before any pixel is
decoded and only its frames are converted to RGB. PyAV (``av``) is the ``[lerobot]`` extra.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from fractions import Fraction
from pathlib import Path
from typing import Any

import numpy as np

from .dataset import EXTRA_HINT, LeRobotError


def _av() -> Any:
    try:
        import av
    except ImportError:
        raise LeRobotError(f"decoding LeRobot videos {EXTRA_HINT}") from None
    return av


def _open(path: Path) -> tuple[Any, Any]:
    """(container, its first video stream); a missing or undecodable file is a LeRobotError naming it."""
    av = _av()
    if not path.is_file():
        raise LeRobotError(f"{path}: video file missing")
    try:
        container = av.open(str(path))
    except av.error.FFmpegError as e:
        raise LeRobotError(f"{path}: cannot be decoded ({_reason(e)})") from None
    if not container.streams.video:
        container.close()
        raise LeRobotError(f"{path}: no video stream")
    return container, container.streams.video[0]


def _reason(e: BaseException) -> str:
    return " ".join(str(getattr(e, "strerror", None) or e).split())


def frame_times(path: Path, lo_s: float, hi_s: float) -> tuple[np.ndarray, Fraction, tuple[int, int]]:
    """(pts (N,) int64, time_base, (width, height)) of the frames whose time lies in [lo_s, hi_s), sorted.

    Reads packets only (no decoding); a file whose container is damaged raises LeRobotError.
    """
    av = _av()
    container, stream = _open(path)
    try:
        tb = stream.time_base
        size = (int(stream.codec_context.width), int(stream.codec_context.height))
        pts = []
        try:
            for packet in container.demux(stream):
                if packet.pts is None:
                    continue
                t = float(packet.pts * tb)
                if lo_s <= t < hi_s:
                    pts.append(int(packet.pts))
        except av.error.FFmpegError as e:
            raise LeRobotError(f"{path}: cannot be read past {len(pts)} frames of the episode ({_reason(e)})") from None
    finally:
        container.close()
    return np.sort(np.asarray(pts, dtype=np.int64)), tb, size


def frames_at(path: Path, pts: np.ndarray, lo_s: float) -> Iterator[tuple[int, np.ndarray]]:
    """(pts, (H, W, 3) uint8 RGB) of the frames with these presentation timestamps, in time order.

    Seeks to the keyframe before ``lo_s`` and decodes forward; a frame that does not decode, or the file
    ending before the last wanted frame, raises LeRobotError naming the file.
    """
    av = _av()
    wanted = set(int(p) for p in pts)
    last = int(max(wanted)) if wanted else -1
    container, stream = _open(path)
    stream.thread_type = "AUTO"
    got = 0
    try:
        try:
            container.seek(max(0, int(lo_s / stream.time_base)), stream=stream, backward=True, any_frame=False)
            for frame in container.decode(stream):
                if frame.pts is None or int(frame.pts) not in wanted:
                    if frame.pts is not None and frame.pts > last:
                        break
                    continue
                got += 1
                yield int(frame.pts), frame.to_ndarray(format="rgb24")
                if frame.pts >= last:
                    break
        except av.error.FFmpegError as e:
            raise LeRobotError(f"{path}: cannot be decoded after {got} frames of the episode ({_reason(e)})") from None
    finally:
        container.close()
    if got < len(wanted):
        raise LeRobotError(f"{path}: {got} of the episode's {len(wanted)} frames decode (a truncated file?)")


def encode_video(path: Path, frames: Iterable[np.ndarray], *, fps: float, codec: str = "libx264", crf: int = 12) -> str:
    """Write (H, W, 3) uint8 RGB frames as an mp4, frame i at i / fps; returns the codec's short name.

    ``codec``: "libx264" (H.264, yuv420p, ``crf`` 0..51: 0 is lossless in luma), "libsvtav1" (AV1) or
    "mpeg4"; the encoder must be in PyAV's FFmpeg.
    """
    av = _av()
    rate = Fraction(fps).limit_denominator(1001)
    with av.open(str(path), "w", format="mp4") as out:
        try:
            stream = out.add_stream(codec, rate=rate)
        except (av.error.FFmpegError, ValueError) as e:
            raise LeRobotError(f"{path}: encoder {codec!r} not available in PyAV's FFmpeg ({_reason(e)})") from None
        stream.pix_fmt = "yuv420p"
        if codec in ("libx264", "libsvtav1"):
            stream.options = {"crf": str(crf)}
        first = True
        for i, rgb in enumerate(frames):
            if first:
                stream.height, stream.width = rgb.shape[:2]
                first = False
            frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(rgb, dtype=np.uint8), format="rgb24")
            frame.pts = i
            frame.time_base = 1 / rate
            for packet in stream.encode(frame):
                out.mux(packet)
        for packet in stream.encode():
            out.mux(packet)
        return stream.codec_context.codec.name
