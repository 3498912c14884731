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
Decoders read the size a file declares (PNG IHDR, JPEG SOF, the .npy headers inside an npz) before
decoding it and refuse a size other than the expected one or beyond ``core.limits``, so a damaged or
hostile file never makes the decoder allocate for it.
"""

from __future__ import annotations

import io
import struct

import cv2
import numpy as np

from ...core.limits import check_image_size

_F16_MAX = 65504.0
_PNG_SIG = b"\x89PNG\r\n\x1a\n"
_PNG_END = b"\x00\x00\x00\x00IEND\xaeB`\x82"
PNG_LEVEL = 3
"""zlib level of every PNG a recording writes. Measured on a 640x480 rendered frame of the default scene
(``benchmarks/generate.py`` stages): level 6 took 18 ms (depth_gt, 67 KB) and 59 ms (rgb, 221 KB), level 3
9 ms (83 KB) and 21 ms (240 KB), level 1 7 ms (105 KB) and 14 ms (262 KB). Level 3 keeps the files within
25 % of level 6 at less than half its time (the 640x480 generate target, issue 11)."""
# JPEG start-of-frame markers (baseline, progressive, lossless, arithmetic); C4, C8 and CC are not SOFs.
_JPEG_SOF = frozenset({0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF})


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


def npy_header(z: np.lib.npyio.NpzFile, name: str) -> tuple[tuple[int, ...], np.dtype]:
    """(shape, dtype) an npz member declares in its .npy header, read without reading its data.

    A damaged zip raises what ``zipfile`` raises (the reader reports it as corrupt)."""
    with z.zip.open(name + ".npy") as f:
        version = np.lib.format.read_magic(f)
        if version == (1, 0):
            shape, _, dtype = np.lib.format.read_array_header_1_0(f)
        elif version == (2, 0):
            shape, _, dtype = np.lib.format.read_array_header_2_0(f)
        else:
            raise ValueError(f"{name}: unsupported .npy version {version[0]}.{version[1]}")
    return tuple(int(n) for n in shape), np.dtype(dtype)


def _check_npy(z: np.lib.npyio.NpzFile, names: tuple[str, ...], shape: tuple[int, int] | None) -> None:
    """Each member's declared shape is 2-D, within the image limits and ``shape`` (H, W) when given."""
    for name in names:
        got, _ = npy_header(z, name)
        if len(got) != 2:
            raise ValueError(f"{name}: expected a 2-D array, the file declares shape {got} (not decoded)")
        if shape is not None and got != tuple(shape):
            raise ValueError(
                f"size {got[1]}x{got[0]}, expected {shape[1]}x{shape[0]} (declared by the file; not decoded)"
            )
        check_image_size(got[1], got[0], f"{name} (declared by the file; not decoded)")


def decode_rel(data: bytes, shape: tuple[int, int] | None = None) -> np.ndarray:
    """npz bytes -> (H, W) float32 relative depth; ``shape`` (H, W): the size it must have, checked in
    the .npy headers before any array is read."""
    with np.load(io.BytesIO(data), allow_pickle=False) as z:
        if "f16_zigzag_lo" in z.files and "f16_zigzag_hi" in z.files:
            _check_npy(z, ("f16_zigzag_lo", "f16_zigzag_hi"), shape)
            lo, hi = z["f16_zigzag_lo"], z["f16_zigzag_hi"]
            if lo.dtype != np.uint8 or hi.dtype != np.uint8 or lo.ndim != 2 or lo.shape != hi.shape:
                raise ValueError(
                    f"f16_zigzag: expected two equal 2-D uint8 arrays, got {lo.shape} {lo.dtype}, {hi.shape} {hi.dtype}"
                )
            zz = lo.astype(np.int32) | (hi.astype(np.int32) << 8)
            s = ((zz >> 1) ^ -(zz & 1)).astype(np.int16).view(np.uint16)
            return np.cumsum(s, axis=1, dtype=np.uint16).view(np.float16).astype(np.float32)
        if "f32" in z.files:
            _check_npy(z, ("f32",), shape)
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
    ok, buf = cv2.imencode(".png", img, [cv2.IMWRITE_PNG_COMPRESSION, PNG_LEVEL])
    if not ok:
        raise ValueError("PNG encoding failed")
    return buf.tobytes()


def image_size(data: bytes, ext: str) -> tuple[int, int]:
    """(width, height) a PNG (IHDR) or JPEG (start of frame) declares, read without decoding it."""
    if ext == ".png":
        if len(data) < 24 or not data.startswith(_PNG_SIG) or data[12:16] != b"IHDR":
            raise ValueError("corrupt PNG (no PNG signature and IHDR header)")
        return struct.unpack(">II", data[16:24])
    if not data.startswith(b"\xff\xd8"):
        raise ValueError("corrupt JPEG (no start-of-image marker)")
    i = 2
    while i + 4 <= len(data):
        if data[i] != 0xFF:
            raise ValueError("corrupt JPEG (bad marker before the frame header)")
        marker = data[i + 1]
        if marker == 0xFF:  # fill byte
            i += 1
            continue
        if marker == 0x01 or 0xD0 <= marker <= 0xD7:  # markers without a length
            i += 2
            continue
        (length,) = struct.unpack(">H", data[i + 2 : i + 4])
        if marker in _JPEG_SOF:
            if i + 9 > len(data):
                break
            height, width = struct.unpack(">HH", data[i + 5 : i + 9])
            return width, height
        i += 2 + length
    raise ValueError("corrupt JPEG (no frame header)")


def decode_image(data: bytes, ext: str, field: str, size: tuple[int, int] | None = None) -> np.ndarray:
    """Decode PNG/JPEG bytes; ``size`` (W, H): the size it must have.

    Truncation is caught by the end marker, a wrong or oversized image by its header (``image_size``),
    both before the decoder runs.
    """
    kind = "PNG" if ext == ".png" else "JPEG"
    if (ext == ".png" and not data.endswith(_PNG_END)) or (ext == ".jpg" and not data.endswith(b"\xff\xd9")):
        raise ValueError(f"corrupt {kind} (truncated: no end marker)")
    w, h = image_size(data, ext)
    if size is not None and (w, h) != tuple(size):
        raise ValueError(f"size {w}x{h}, expected {size[0]}x{size[1]} (declared by the file; not decoded)")
    check_image_size(w, h, f"{kind} header (not decoded)")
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
