"""Camera calibration files: the camera's pose ``T_cam_base`` (and optionally its intrinsics) in TOML
(``.toml``) or JSON (any other suffix), used by ``import-rosbag --extrinsics`` and ``serve-live --calib``::

    # T_cam_base: 4x4 rigid transform mapping robot-base coordinates into the OpenCV camera
    # frame (x right, y down, z forward), metres. Alternatively T_base_cam (the camera's pose in
    # the base frame, e.g. from a hand-eye calibration); exactly one of the two.
    T_cam_base = [[1, 0, 0, 0], [0, -1, 0, 0.2], [0, 0, -1, 1.5], [0, 0, 0, 1]]
    # Optional, needed when the bag has no CameraInfo; when given, K overrides the CameraInfo's.
    K = [[600, 0, 320], [0, 600, 240], [0, 0, 1]]
    width = 640
    height = 480
"""

from __future__ import annotations

import dataclasses
import json
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from ..core.camera import PinholeCamera


class CalibrationError(ValueError):
    """A calibration file cannot be read or is invalid (one-line message)."""


@dataclasses.dataclass(frozen=True)
class Extrinsics:
    """The content of an extrinsics file."""

    T_cam_base: np.ndarray
    """(4, 4) float64 base -> camera transform."""
    K: np.ndarray | None = None
    """(3, 3) float64 intrinsics, pixels, if given (overrides the CameraInfo's)."""
    width: int | None = None
    """Image width in pixels, if given."""
    height: int | None = None
    """Image height in pixels, if given."""


def _matrix(d: Mapping[str, Any], key: str, shape: tuple[int, int], where: str) -> np.ndarray:
    try:
        arr = np.asarray(d[key], dtype=np.float64)
    except (TypeError, ValueError):
        raise CalibrationError(f"{where}: {key}: not a numeric matrix") from None
    if arr.shape != shape:
        raise CalibrationError(f"{where}: {key}: expected shape {shape}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise CalibrationError(f"{where}: {key}: not finite")
    return arr


def load_extrinsics(path: str | Path) -> Extrinsics:
    """Read an extrinsics file (format in the module docstring).

    Raises:
        CalibrationError: unreadable or unparsable file, missing/ill-shaped ``T_cam_base``, a
            rotation that is not proper, or a non-integer width/height.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as e:
        raise CalibrationError(f"{path}: cannot read ({e.strerror or e})") from None
    try:
        d = tomllib.loads(text) if path.suffix.lower() == ".toml" else json.loads(text)
    except (tomllib.TOMLDecodeError, json.JSONDecodeError) as e:
        kind = "TOML" if path.suffix.lower() == ".toml" else "JSON"
        raise CalibrationError(f"{path}: not valid {kind} ({e})") from None
    if not isinstance(d, dict):
        raise CalibrationError(f"{path}: expected a table/object at the top level")
    keys = [k for k in ("T_cam_base", "T_base_cam") if k in d]
    if len(keys) != 1:
        raise CalibrationError(f"{path}: expected exactly one of T_cam_base or T_base_cam (4x4), got {keys or 'none'}")
    T = _matrix(d, keys[0], (4, 4), str(path))
    R = T[:3, :3]
    if not np.allclose(R @ R.T, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0 or not np.allclose(T[3], [0, 0, 0, 1]):
        raise CalibrationError(
            f"{path}: {keys[0]}: not a rigid transform (rotation not proper or last row not 0 0 0 1)"
        )
    if keys[0] == "T_base_cam":
        T = np.linalg.inv(T)
    K = _matrix(d, "K", (3, 3), str(path)) if "K" in d else None
    size: dict[str, int | None] = {}
    for key in ("width", "height"):
        v = d.get(key)
        if v is not None and (not isinstance(v, int) or isinstance(v, bool) or v <= 0):
            raise CalibrationError(f"{path}: {key}: expected a positive integer, got {v!r}")
        size[key] = v
    return Extrinsics(T_cam_base=T, K=K, width=size["width"], height=size["height"])


def load_calibration(path: str | Path) -> PinholeCamera:
    """The camera of a calibration file: TOML (``.toml``) or JSON with ``K``, ``width``, ``height``
    and one of ``T_cam_base`` / ``T_base_cam`` (4x4, metres), as an extrinsics file.

    Raises:
        CalibrationError: unreadable file, missing or ill-shaped entries.
    """
    ext = load_extrinsics(path)
    if ext.K is None or ext.width is None or ext.height is None:
        raise CalibrationError(f"{path}: a live calibration needs K, width and height besides T_cam_base")
    try:
        return PinholeCamera(K=ext.K, width=ext.width, height=ext.height, T_cam_base=ext.T_cam_base)
    except ValueError as e:
        raise CalibrationError(f"{path}: {e}") from None
