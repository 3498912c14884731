"""ROS message decoding for the bag importer: image encodings, stamps, joint-state interpolation and
undistortion onto an ideal pinhole (``sensor_msgs/Image``, ``CompressedImage``, ``CameraInfo``)."""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Any, Literal

import cv2
import numpy as np


class RosbagImportError(ValueError):
    """A bag, topic, message or extrinsics file cannot be imported (one-line message)."""


_RAW_CHANNELS = {
    "rgb8": (3, None),
    "bgr8": (3, cv2.COLOR_BGR2RGB),
    "mono8": (1, cv2.COLOR_GRAY2RGB),
    "rgba8": (4, cv2.COLOR_RGBA2RGB),
    "bgra8": (4, cv2.COLOR_BGRA2RGB),
}
"""Raw ``sensor_msgs/Image`` encoding -> (channels, cv2 conversion to RGB or None)."""


# ----------------------------------------------------------------------------- messages
def short_type(msgtype: str) -> str:
    """'sensor_msgs/msg/Image' -> 'sensor_msgs/Image' (ROS1 and ROS2 spellings compare equal)."""
    return msgtype.replace("/msg/", "/")


def stamp_ns(msg: Any, bag_time_ns: int) -> int:
    """A message's ``header.stamp`` in ns, or the bag's receive time where it has none (or zero)."""
    header = getattr(msg, "header", None)
    stamp = getattr(header, "stamp", None)
    if stamp is not None:
        ns = int(stamp.sec) * 1_000_000_000 + int(getattr(stamp, "nanosec", getattr(stamp, "nsec", 0)))
        if ns > 0:
            return ns
    return int(bag_time_ns)


def decode_image(msg: Any, msgtype: str) -> np.ndarray:
    """An Image or CompressedImage message as (H, W, 3) uint8 RGB.

    Raises:
        RosbagImportError: unsupported raw encoding (named), undecodable compressed data, or a
            data size that does not match width/height/step.
    """
    kind = short_type(msgtype)
    if kind == "sensor_msgs/CompressedImage":
        fmt = str(msg.format)
        if "compresseddepth" in fmt.lower():
            raise RosbagImportError(
                f"CompressedImage format {fmt!r} (a depth image) is not supported; give a colour topic"
            )
        img = cv2.imdecode(np.frombuffer(np.asarray(msg.data, dtype=np.uint8).tobytes(), np.uint8), cv2.IMREAD_COLOR)
        if img is None:
            raise RosbagImportError(f"CompressedImage format {fmt!r}: cv2.imdecode cannot decode the data")
        return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    if kind != "sensor_msgs/Image":
        raise RosbagImportError(f"{msgtype} is not an image message type")
    enc = str(msg.encoding).lower()
    if enc not in _RAW_CHANNELS:
        raise RosbagImportError(
            f"Image encoding {msg.encoding!r} is not supported (supported: {', '.join(_RAW_CHANNELS)})"
        )
    ch, code = _RAW_CHANNELS[enc]
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    data = np.asarray(msg.data, dtype=np.uint8).ravel()
    if h <= 0 or w <= 0 or step < w * ch or data.size < h * step:
        raise RosbagImportError(f"Image {w}x{h} {enc}: step {step} and {data.size} data bytes do not fit")
    # rows may be padded to `step` bytes
    img = data[: h * step].reshape(h, step)[:, : w * ch].reshape(h, w, ch)
    return np.ascontiguousarray(img if code is None else cv2.cvtColor(img, code))


def interpolate_joints(
    t_query: np.ndarray, samples: Mapping[str, tuple[np.ndarray, np.ndarray]], names: Sequence[str]
) -> np.ndarray:
    """Joint angles at ``t_query`` by linear interpolation, per joint, of its own samples.

    Args:
        t_query: (N,) times, inside every joint's sample span (not checked here).
        samples: joint name -> ((S,) increasing times, (S,) positions).
        names: the output column order.

    Returns:
        (N, len(names)) float64.
    """
    return np.stack([np.interp(t_query, *samples[n]) for n in names], axis=1) if names else np.zeros((len(t_query), 0))


# ----------------------------------------------------------------------------- distortion
def undistorter(
    ci: Any, K_src: np.ndarray, K: np.ndarray, w: int, h: int, mode: Literal["undistort", "ignore"], notes: list[str]
) -> Callable[[np.ndarray], np.ndarray] | None:
    """An image -> undistorted image function for the CameraInfo's D, or None when not needed.

    The source camera matrix is the CameraInfo's own (``K_src``, the one D was calibrated with); the
    output follows ``K``, the recording's (the same unless the extrinsics file overrides it).
    """
    D = np.asarray(getattr(ci, "D", getattr(ci, "d", [])), dtype=np.float64).ravel()
    model = str(ci.distortion_model)
    if D.size == 0 or not np.any(D):
        return None
    if mode == "ignore":
        notes.append(f"CameraInfo has {model} distortion D={D.round(5).tolist()}; kept as is (--distortion ignore)")
        return None
    if model in ("plumb_bob", "rational_polynomial"):
        m1, m2 = cv2.initUndistortRectifyMap(K_src, D, None, K, (w, h), cv2.CV_32FC1)
    elif model == "equidistant":
        m1, m2 = cv2.fisheye.initUndistortRectifyMap(K_src, D[:4].reshape(4, 1), np.eye(3), K, (w, h), cv2.CV_32FC1)
    else:
        raise RosbagImportError(
            f"CameraInfo distortion_model {model!r} cannot be undistorted; pass --distortion ignore"
        )
    notes.append(f"images undistorted ({model}, D={D.round(5).tolist()}) onto the same K")
    return lambda img: cv2.remap(img, m1, m2, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
