"""Frame files that would make a decoder allocate far beyond the recording's size are refused from their
headers (PNG IHDR, JPEG start of frame, the .npy headers of an npz) before any decoding."""

from __future__ import annotations

import io
import struct
import zipfile
import zlib
from pathlib import Path

import cv2
import numpy as np
import pytest
from support import make_recording

from kinedepth_viz.io.recording.meta import FrameError
from kinedepth_viz.io.recording.reader import Recording

W, H = 64, 48


def huge_png(width: int, height: int) -> bytes:
    """A valid 1-bit grey PNG of ``width`` x ``height`` (decodes to width * height bytes), built row by row."""

    def chunk(tag: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + tag + data + struct.pack(">I", zlib.crc32(tag + data) & 0xFFFFFFFF)

    c = zlib.compressobj(6)
    row = b"\x00" * (1 + (width + 7) // 8)
    idat = b"".join([c.compress(row) for _ in range(height)] + [c.flush()])
    ihdr = struct.pack(">IIBBBBB", width, height, 1, 0, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", idat) + chunk(b"IEND", b"")


def huge_npz(height: int, width: int, *, data: bool = True) -> bytes:
    """A valid npz in the f16-zigzag layout of ``height`` x ``width`` zeros, streamed (never in memory);
    ``data=False``: only the .npy headers, no array data."""
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as zf:
        for name in ("f16_zigzag_lo", "f16_zigzag_hi"):
            with zf.open(name + ".npy", "w", force_zip64=True) as f:
                np.lib.format.write_array_header_1_0(
                    f, {"descr": "|u1", "fortran_order": False, "shape": (height, width)}
                )
                zeros = bytes(width)
                for _ in range(height if data else 0):
                    f.write(zeros)
    return buf.getvalue()


@pytest.fixture(scope="module")
def png_rec(tmp_path_factory) -> Path:
    return make_recording(tmp_path_factory.mktemp("files") / "rec", frames=3, width=W, height=H)


def forbid_decoding(monkeypatch) -> None:
    """From now on, fail the test if an image or npz array decoder produces more than one W x H x 3 image
    (it ran on the oversized file)."""
    imdecode, read_array = cv2.imdecode, np.lib.format.read_array

    def checked(decode):
        def run(*args, **kwargs):
            out = decode(*args, **kwargs)
            assert out is None or out.size <= W * H * 3, f"decoded a {out.shape} array"
            return out

        return run

    monkeypatch.setattr(cv2, "imdecode", checked(imdecode))
    monkeypatch.setattr(np.lib.format, "read_array", checked(read_array))


@pytest.mark.parametrize(
    "case, stream, name, data, reason",
    [
        ("16000x16000 PNG as rgb", "rgb", "000001.png", lambda: huge_png(16000, 16000), "rgb: size 16000x16000"),
        ("16000x16000 PNG as depth_gt", "depth_gt", "000001.png", lambda: huge_png(16000, 16000), "depth_gt: size"),
        ("8000x8000 npz as depth_rel", "depth_rel", "000001.npz", lambda: huge_npz(8000, 8000), "depth_rel: size 8000"),
        (
            "npz header declaring 1e6 x 1e6, no data",
            "depth_rel",
            "000001.npz",
            lambda: huge_npz(10**6, 10**6, data=False),
            "depth_rel: size 1000000x1000000",
        ),
    ],
)
def test_oversized_frame_file_is_refused_from_its_header(
    case, stream, name, data, reason, png_rec, tmp_path, monkeypatch
):
    import shutil

    rec = shutil.copytree(png_rec, tmp_path / "rec")
    (rec / stream / name).write_bytes(data())
    r = Recording.open(rec)
    forbid_decoding(monkeypatch)  # joints.npz is read at open; no frame file from here on
    with pytest.raises(FrameError) as e:
        r[1]
    assert e.value.index == 1 and e.value.field == stream
    assert e.value.line.startswith(f"frame 1: {reason}") and "not decoded" in e.value.line, e.value.line
    assert "\n" not in str(e.value)


def test_jpeg_headers_are_read_before_decoding(tmp_path, monkeypatch):
    from kinedepth_viz.io.recording.meta import RecordingMeta
    from kinedepth_viz.io.recording.writer import RecordingWriter

    src = Recording.open(make_recording(tmp_path / "png", frames=3, width=W, height=H))
    meta = RecordingMeta(**{**src.meta.__dict__, "num_frames": 0})
    rec = tmp_path / "jpeg"
    with RecordingWriter(rec, meta, rgb_format="jpeg") as w:
        for i in range(3):
            w.append(src[i])
    small = cv2.imencode(".jpg", np.zeros((8, 10, 3), np.uint8))[1].tobytes()
    (rec / "rgb" / "000001.jpg").write_bytes(small)
    (rec / "rgb" / "000002.jpg").write_bytes(b"\xff\xd8\xff\xd9")  # no frame header at all
    r = Recording.open(rec)
    assert r[0].rgb.shape == (H, W, 3)  # an intact JPEG frame still decodes
    forbid_decoding(monkeypatch)
    with pytest.raises(
        FrameError, match=r"frame 1: rgb: size 10x8, expected 64x48 \(declared by the file; not decoded\)"
    ):
        r[1]
    with pytest.raises(FrameError, match=r"frame 2: rgb: corrupt JPEG \(no frame header\)"):
        r[2]
