"""Per-stream codecs of the recording format: one frame's array <-> one file's bytes.

``recording`` (reader), ``recording_writer`` and ``recording_meta`` own the folder layout, ``meta.json``
and validation of whole recordings; this module only turns one stream of one frame into bytes and back:

- rgb: (H, W, 3) uint8 -> PNG (lossless) or JPEG (``encode_rgb``, ``decode_image``)
- depth_rel: float32 -> npz of float16 bits, row-differenced, zigzag, byte-split, or float32
  (``encode_rel``, ``decode_rel``)
- depth_gt: metres -> 16-bit PNG in units of ``depth_gt_unit_m``, 0 = no surface
  (``encode_depth_gt``, ``decode_depth_gt``)
- seg: integer ids -> uint8 (or uint16 when an id exceeds 255) PNG (``encode_seg``)

Encoders and decoders raise ValueError with a short reason; the caller adds path, frame and field.
"""

from __future__ import annotations

import io

import cv2
import numpy as np

_F16_MAX = 65504.0
_PNG_END = b"\x00\x00\x00\x00IEND\xaeB`\x82"


def stream_files(has_rel: bool, has_gt: bool, has_seg: bool, rgb_ext: str) -> dict[str, str]:
    """Stream folder -> file extension, for the streams a recording has."""
    streams = {"rgb": rgb_ext}
    if has_rel:
        streams["depth_rel"] = ".npz"
    if has_gt:
        streams["depth_gt"] = ".png"
    if has_seg:
        streams["seg"] = ".png"
    return streams


def frame_name(i: int, ext: str) -> str:
    """The file name of frame ``i`` in a stream folder: six digits, then ``ext``."""
    return f"{i:06d}{ext}"


def encode_rel(rel: np.ndarray, precision: str) -> bytes:
    """Relative depth -> npz bytes.

    float16 keeps a relative error <= 2^-11 (4.9e-4) for |r| >= 2^-14 and an absolute error <= 2^-25
    below, far finer than any monocular depth model's own error (several %). Its bit patterns are
    monotonic in r for r >= 0, so a smooth map has small row differences; zigzag-coding them and
    splitting low and high bytes lets deflate compress them (measured: 60 % of plain float16).
    Values beyond float16's range fall back to float32.
    """
    rel32 = np.asarray(rel, dtype=np.float32)
    buf = io.BytesIO()
    finite = rel32[np.isfinite(rel32)]
    if precision == "float16" and (finite.size == 0 or np.abs(finite).max() <= _F16_MAX):
        bits = rel32.astype(np.float16).view(np.uint16)
        # uint16 differences wrap modulo 2^16 (undone exactly by a uint16 cumsum); zigzag maps the
        # signed difference s to 2|s| (- 1 if negative) so small steps either way have a zero high byte.
        s = np.diff(bits, axis=1, prepend=np.uint16(0)).view(np.int16).astype(np.int32)
        zz = ((s << 1) ^ (s >> 31)) & 0xFFFF
        np.savez_compressed(buf, f16_zigzag_lo=(zz & 0xFF).astype(np.uint8), f16_zigzag_hi=(zz >> 8).astype(np.uint8))
    else:
        np.savez_compressed(buf, f32=rel32)
    return buf.getvalue()


def decode_rel(data: bytes) -> np.ndarray:
    with np.load(io.BytesIO(data), allow_pickle=False) as z:
        if "f16_zigzag_lo" in z.files and "f16_zigzag_hi" in z.files:
            lo, hi = z["f16_zigzag_lo"], z["f16_zigzag_hi"]
            if lo.dtype != np.uint8 or hi.dtype != np.uint8 or lo.ndim != 2 or lo.shape != hi.shape:
                raise ValueError(
                    f"f16_zigzag: expected two equal 2-D uint8 arrays, got {lo.shape} {lo.dtype}, {hi.shape} {hi.dtype}"
                )
            zz = lo.astype(np.int32) | (hi.astype(np.int32) << 8)
            s = ((zz >> 1) ^ -(zz & 1)).astype(np.int16).view(np.uint16)
            return np.cumsum(s, axis=1, dtype=np.uint16).view(np.float16).astype(np.float32)
        if "f32" in z.files:
            a = z["f32"]
            if a.dtype != np.float32 or a.ndim != 2:
                raise ValueError(f"f32: expected 2-D float32, got {a.ndim}-D {a.dtype}")
            return a
        raise ValueError(f"no 'f16_zigzag_lo/hi' or 'f32' arrays (found {z.files})")


def encode_depth_gt(depth_m: np.ndarray, unit_m: float) -> bytes:
    """Metric depth -> 16-bit PNG of round(depth / unit); inf -> 0. Out of range raises (never clips)."""
    d = np.asarray(depth_m, dtype=np.float64)
    if np.isnan(d).any():
        raise ValueError("NaN (use inf for 'no surface')")
    if (d == -np.inf).any():
        raise ValueError("-inf (use +inf for 'no surface')")
    surface = np.isfinite(d)
    if surface.any():
        lo, hi = d[surface].min(), d[surface].max()
        if lo <= 0:
            raise ValueError(f"depth {lo} m <= 0")
        if hi / unit_m >= 65535.5:
            raise ValueError(
                f"depth {hi:.4f} m beyond the range 0..{65535 * unit_m:.4f} m of "
                f"depth_gt_unit_m={unit_m} (write with a larger depth_gt_unit_m, e.g. 1e-3)"
            )
    # A surface nearer than half a unit still has code 1, so it never reads as "no surface".
    code = np.where(surface, np.clip(np.round(np.where(surface, d, 0) / unit_m), 1, 65535), 0)
    return encode_png(code.astype(np.uint16))


def encode_png(img: np.ndarray) -> bytes:
    # Level 6 halves OpenCV's default output on rendered frames at about the same speed (measured).
    ok, buf = cv2.imencode(".png", img, [cv2.IMWRITE_PNG_COMPRESSION, 6])
    if not ok:
        raise ValueError("PNG encoding failed")
    return buf.tobytes()


def decode_image(data: bytes, ext: str, field: str) -> np.ndarray:
    """Decode PNG/JPEG bytes; truncation is caught by the end marker before the decoder runs."""
    kind = "PNG" if ext == ".png" else "JPEG"
    if (ext == ".png" and not data.endswith(_PNG_END)) or (ext == ".jpg" and not data.endswith(b"\xff\xd9")):
        raise ValueError(f"corrupt {kind} (truncated: no end marker)")
    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise ValueError(f"corrupt {kind}")
    return img


def decode_depth_gt(code: np.ndarray, unit_m: float) -> np.ndarray:
    """Inverse of ``encode_depth_gt`` on the decoded uint16 PNG: metres as float32, 0 -> inf."""
    return np.where(code == 0, np.inf, code * float(unit_m)).astype(np.float32)


def encode_rgb(rgb: np.ndarray, ext: str, params: list[int]) -> bytes:
    """(H, W, 3) RGB uint8 -> PNG or JPEG bytes (``ext`` ".png" or ".jpg", OpenCV ``params``)."""
    ok, buf = cv2.imencode(ext, cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), params)
    if not ok:
        raise ValueError("encoding failed")
    return buf.tobytes()


def encode_seg(seg: np.ndarray) -> bytes:
    """Integer segmentation ids -> PNG, uint8 when every id is <= 255, else uint16."""
    seg = np.asarray(seg)
    if not (np.issubdtype(seg.dtype, np.integer) or seg.dtype == bool):
        raise ValueError(f"dtype {seg.dtype} is not integer")
    lo, hi = (int(seg.min()), int(seg.max())) if seg.size else (0, 0)
    if lo < 0 or hi > 65535:
        raise ValueError(f"ids must lie in 0..65535, got {lo}..{hi}")
    return encode_png(seg.astype(np.uint8 if hi <= 255 else np.uint16))
