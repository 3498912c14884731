"""Tests of the recording format: round trips within the documented quantisation, lazy reading,
one-line errors naming path/frame/field, and the never-half-written guarantees of the writer."""

from __future__ import annotations

import dataclasses
import json
import shutil
from pathlib import Path

import cv2
import hypothesis.extra.numpy as hnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from kinedepth_viz.core.camera import PinholeCamera
from kinedepth_viz.core.types import Frame
from kinedepth_viz.io.outputs import OutputError
from kinedepth_viz.io.recording.codecs import decode_rel, encode_depth_gt, encode_rel
from kinedepth_viz.io.recording.meta import (
    FORMAT_VERSION,
    RecordingError,
    RecordingMeta,
    camera_from_json,
    camera_to_json,
)
from kinedepth_viz.io.recording.reader import Recording
from kinedepth_viz.io.recording.writer import RecordingWriter

W, H, J = 32, 24, 3
CAM = PinholeCamera.look_at([1.2, -0.4, 0.9], [0.0, 0.0, 0.3], width=W, height=H, fx=30.0, cx=15.3, cy=11.7)
GT_TOL_M = 5e-5 + 1e-6  # half the 0.1 mm quantum, plus float32 rounding of metres near 6 m
F16_REL = 2.0**-11  # float16's unit roundoff


def make_meta(**kw) -> RecordingMeta:
    base = dict(
        camera=CAM,
        fps=15.0,
        joint_names=("j1", "j2", "j3"),
        robot="panda",
        keypoints_toml='[[keypoint]]\nlink = "panda_link0"\n',
        seg_labels={0: "background", 1: "table", 300: "cup"},
        has_rel=True,
        has_gt=True,
        has_seg=True,
        scenario_toml="seed = 0\n",
        source="pytest",
    )
    base.update(kw)
    return RecordingMeta(**base)


def make_frame(k: int, meta: RecordingMeta, rng: np.random.Generator) -> Frame:
    """A frame with a smooth depth field, a no-surface region and a few flat-coloured shapes."""
    v, u = np.mgrid[0:H, 0:W]
    depth = (0.4 + 0.2 * k + 5.0 * u / W + 0.3 * np.sin(v / 5.0)).astype(np.float32)  # up to ~6.1 m
    depth[:3, :5] = np.inf
    rgb = rng.integers(0, 256, (H, W, 3), dtype=np.uint8)
    rgb[5:12, 8:20] = (200, 30, 40)
    seg = np.zeros((H, W), np.int32)
    seg[5:12, 8:20] = 300
    seg[15:, :] = 1
    rel = (1.0 / depth + 0.01 * rng.standard_normal((H, W))).astype(np.float32)
    return Frame(
        index=k,
        t=0.1 * k + 0.001,
        rgb=rgb,
        q=rng.uniform(-2, 2, J),
        camera=meta.camera,
        depth_rel=rel if meta.has_rel else None,
        depth_gt_m=depth if meta.has_gt else None,
        seg=seg if meta.has_seg else None,
    )


def write(path: Path, n: int = 5, meta: RecordingMeta | None = None, seed: int = 0, **kw) -> list[Frame]:
    meta = meta or make_meta()
    rng = np.random.default_rng(seed)
    frames = [make_frame(k, meta, rng) for k in range(n)]
    with RecordingWriter(path, meta, **kw) as w:
        for f in frames:
            w.append(f)
    return frames


def edit_meta(path: Path, **changes) -> None:
    d = json.loads((path / "meta.json").read_text())
    d.update(changes)
    (path / "meta.json").write_text(json.dumps(d))


def assert_one_line_error(match: str, fn, *args):
    with pytest.raises(RecordingError, match=match) as info:
        fn(*args)
    assert "\n" not in str(info.value)
    return str(info.value)


# ----------------------------------------------------------------------------- round trips
def test_round_trip_all_fields(tmp_path):
    path = tmp_path / "rec"
    frames = write(path)
    rec = Recording.open(path)
    assert len(rec) == 5 and rec.meta.num_frames == 5 and rec.meta.format_version == FORMAT_VERSION
    m = rec.meta
    assert np.array_equal(m.camera.K, CAM.K) and np.array_equal(m.camera.T_cam_base, CAM.T_cam_base)
    assert (m.camera.width, m.camera.height, m.fps, m.robot) == (W, H, 15.0, "panda")
    assert m.joint_names == ("j1", "j2", "j3") and m.seg_labels == {0: "background", 1: "table", 300: "cup"}
    assert m.keypoints_toml == make_meta().keypoints_toml and m.scenario_toml == "seed = 0\n"
    assert (m.has_rel, m.has_gt, m.has_seg, m.source) == (True, True, True, "pytest")
    for f, g in zip(frames, rec):
        assert g.camera is m.camera
        assert g.t == f.t and np.array_equal(g.q, f.q) and np.array_equal(g.rgb, f.rgb)
        assert g.seg.dtype == np.int32 and np.array_equal(g.seg, f.seg)
        assert g.depth_gt_m.dtype == np.float32 and g.depth_rel.dtype == np.float32
        surface = np.isfinite(f.depth_gt_m)
        assert np.array_equal(np.isinf(g.depth_gt_m), ~surface)
        assert np.max(np.abs(g.depth_gt_m[surface] - f.depth_gt_m[surface])) <= GT_TOL_M
        assert np.all(np.abs(g.depth_rel - f.depth_rel) <= F16_REL * np.abs(f.depth_rel))
    assert np.array_equal(rec.joint_trajectory(), np.stack([f.q for f in frames]))
    assert np.array_equal(rec.timestamps(), [f.t for f in frames])
    assert rec[-1].index == 4 and rec[1].index == 1
    with pytest.raises(IndexError):
        rec[5]


def test_float32_rel_jpeg_rgb_and_coarse_gt_unit(tmp_path):
    path = tmp_path / "rec"
    meta = make_meta()
    v, u = np.mgrid[0:H, 0:W]
    smooth = np.stack([40 + 5 * u, 60 + 4 * v, 120 + 2 * u + 2 * v], axis=-1).astype(np.uint8)  # rendered-like
    frames = [dataclasses.replace(make_frame(k, meta, np.random.default_rng(k)), rgb=smooth) for k in range(2)]
    with RecordingWriter(
        path, meta, rgb_format="jpeg", jpeg_quality=95, rel_precision="float32", depth_gt_unit_m=1e-3
    ) as w:
        for f in frames:
            w.append(f)
    assert sorted(p.name for p in (path / "rgb").iterdir()) == ["000000.jpg", "000001.jpg"]
    for f, g in zip(frames, Recording.open(path)):
        assert np.array_equal(g.depth_rel, f.depth_rel)  # lossless
        s = np.isfinite(f.depth_gt_m)
        assert np.max(np.abs(g.depth_gt_m[s] - f.depth_gt_m[s])) <= 5e-4 + 1e-6
        assert np.abs(g.rgb.astype(int) - f.rgb).max() <= 6  # lossy, but close on a smooth image


def test_rel_special_values_and_float16_overflow_fallback(tmp_path):
    path = tmp_path / "rec"
    meta = make_meta()
    f = make_frame(0, meta, np.random.default_rng(1))
    rel = f.depth_rel.copy()
    rel[0, 0], rel[0, 1], rel[0, 2], rel[0, 3] = np.nan, np.inf, -0.5, 0.0
    big = rel * 1e5  # beyond float16: must be stored as float32, exactly
    with RecordingWriter(path, meta) as w:
        w.append(dataclasses.replace(f, depth_rel=rel))
        w.append(dataclasses.replace(f, index=1, depth_rel=big))
    rec = Recording.open(path)
    g = rec[0].depth_rel
    assert np.isnan(g[0, 0]) and g[0, 1] == np.inf and g[0, 2] == -0.5 and g[0, 3] == 0.0
    np.testing.assert_array_equal(rec[1].depth_rel, big)


@settings(max_examples=40, deadline=None)
@given(hnp.arrays(np.float32, (4, 5), elements=st.floats(-1e4, 1e4, width=32, allow_subnormal=False)))
def test_rel_float16_error_bound(rel):
    back = decode_rel(encode_rel(rel, "float16"))
    big = np.abs(rel) >= 2.0**-14  # float16 normal range: relative bound; below it, absolute 2^-25
    assert np.all(np.abs(back - rel)[big] <= F16_REL * np.abs(rel)[big])
    assert np.all(np.abs(back - rel)[~big] <= 2.0**-25)


@settings(max_examples=40, deadline=None)
@given(hnp.arrays(np.float64, (3, 7), elements=st.floats(1e-6, 6.5535)))
def test_gt_quantisation_bound(depth):
    code = cv2.imdecode(np.frombuffer(encode_depth_gt(depth, 1e-4), np.uint8), cv2.IMREAD_UNCHANGED)
    assert code.dtype == np.uint16 and np.all(code >= 1)  # a surface never reads as "no surface"
    err = np.abs(code * 1e-4 - depth)
    assert np.all((err <= 5e-5 + 1e-12) | (depth < 5e-5))


def test_camera_json_round_trip_exact():
    cam = camera_from_json(json.loads(json.dumps(camera_to_json(CAM))))
    assert np.array_equal(cam.K, CAM.K) and np.array_equal(cam.T_cam_base, CAM.T_cam_base)
    with pytest.raises(ValueError, match=r"camera\.K: expected shape \(3, 3\), got \(2, 3\)"):
        camera_from_json({**camera_to_json(CAM), "K": [[1, 0, 0], [0, 1, 0]]})


def test_missing_optional_streams(tmp_path):
    path = tmp_path / "rec"
    meta = make_meta(has_rel=False, has_gt=False, has_seg=False)
    frames = write(path, n=3, meta=meta)
    assert sorted(p.name for p in path.iterdir()) == ["joints.npz", "meta.json", "rgb"]
    rec = Recording.open(path)
    for f, g in zip(frames, rec):
        assert g.depth_rel is None and g.depth_gt_m is None and g.seg is None
        assert np.array_equal(g.rgb, f.rgb)


def test_empty_recording(tmp_path):
    with RecordingWriter(tmp_path / "rec", make_meta()):
        pass
    rec = Recording.open(tmp_path / "rec")
    assert len(rec) == 0 and list(rec) == [] and rec.joint_trajectory().shape == (0, J)


def test_uint16_seg_ids(tmp_path):
    frames = write(tmp_path / "rec", n=1)  # id 300 > 255 forces a 16-bit PNG
    png = cv2.imread(str(tmp_path / "rec/seg/000000.png"), cv2.IMREAD_UNCHANGED)
    assert png.dtype == np.uint16
    assert np.array_equal(Recording.open(tmp_path / "rec")[0].seg, frames[0].seg)


# ----------------------------------------------------------------------------- laziness
def test_open_reads_no_frame_file_and_later_corruption_is_found_late(tmp_path, monkeypatch):
    path = tmp_path / "rec"
    write(path)
    target = path / "depth_gt" / "000003.png"
    target.write_bytes(target.read_bytes()[: len(target.read_bytes()) // 2])  # truncate frame 3
    read = []
    original = Path.read_bytes
    monkeypatch.setattr(Path, "read_bytes", lambda self: read.append(self) or original(self))
    rec = Recording.open(path)
    assert read == []  # opening listed folders but read no frame file
    rec[0]
    assert {p.parent.name for p in read} == {"rgb", "depth_rel", "depth_gt", "seg"}
    assert all(p.name == "000000" + p.suffix for p in read)
    assert rec.joint_trajectory().shape == (5, J)
    msg = assert_one_line_error(r"frame 3: depth_gt: corrupt PNG", rec.__getitem__, 3)
    assert msg.startswith(str(path) + ": ")


def test_read_decodes_only_the_streams_asked_for(tmp_path, monkeypatch):
    path = tmp_path / "rec"
    write(path)
    target = path / "depth_gt" / "000002.png"
    target.write_bytes(target.read_bytes()[:10])  # a damaged GT file is never touched below
    rec = Recording.open(path)
    read = []
    original = Path.read_bytes
    monkeypatch.setattr(Path, "read_bytes", lambda self: read.append(self) or original(self))
    light = rec.read(2, streams=("depth_rel",))
    assert {p.parent.name for p in read} == {"rgb", "depth_rel"}
    assert light.depth_gt_m is None and light.seg is None
    full = rec.read(1)
    lone = rec.read(1, streams=("depth_rel",))
    assert np.array_equal(lone.rgb, full.rgb) and np.array_equal(lone.depth_rel, full.depth_rel)
    assert lone.t == full.t and np.array_equal(lone.q, full.q)
    assert_one_line_error(r"frame 2: depth_gt: corrupt", rec.read, 2)


# ----------------------------------------------------------------------------- damaged frames
def _flip_middle(p: Path) -> None:
    b = bytearray(p.read_bytes())
    b[len(b) // 2] ^= 0xFF
    p.write_bytes(bytes(b))


@pytest.mark.parametrize(
    "damage, match",
    [
        (
            lambda r: (r / "rgb/000002.png").write_bytes((r / "rgb/000002.png").read_bytes()[:-20]),
            "frame 2: rgb: corrupt PNG",
        ),
        (lambda r: _flip_middle(r / "rgb/000002.png"), "frame 2: rgb: corrupt PNG"),
        (lambda r: (r / "seg/000002.png").write_bytes(b"not a png"), "frame 2: seg: corrupt PNG"),
        (
            lambda r: (r / "depth_rel/000002.npz").write_bytes((r / "depth_rel/000002.npz").read_bytes()[:100]),
            "frame 2: depth_rel: corrupt",
        ),
        (lambda r: _flip_middle(r / "depth_rel/000002.npz"), "frame 2: depth_rel: corrupt"),
        (
            lambda r: np.savez(r / "depth_rel/000002.npz", other=np.zeros(3)),
            "frame 2: depth_rel: no 'f16_zigzag_lo/hi'",
        ),
        (
            lambda r: cv2.imwrite(str(r / "rgb/000002.png"), np.zeros((12, 16, 3), np.uint8)),
            "frame 2: rgb: size 16x12, expected 32x24",
        ),
        (
            lambda r: cv2.imwrite(str(r / "depth_gt/000002.png"), np.zeros((H, W), np.uint8)),
            "frame 2: depth_gt: dtype uint8, expected uint16",
        ),
    ],
)
def test_damaged_frame_file_names_frame_and_field(tmp_path, damage, match):
    path = tmp_path / "rec"
    write(path)
    damage(path)
    rec = Recording.open(path)
    rec[1]
    assert_one_line_error(match, rec.__getitem__, 2)


# ----------------------------------------------------------------------------- damaged metadata
@pytest.mark.parametrize(
    "damage, match",
    [
        (lambda r: (r / "meta.json").unlink(), r"meta\.json: missing"),
        (lambda r: (r / "meta.json").write_text('{"format_version": 1,'), r"meta\.json: invalid JSON"),
        (lambda r: edit_meta(r, format_version=99), r"meta\.json: format_version: unsupported version 99"),
        (
            lambda r: edit_meta(r, camera={**camera_to_json(CAM), "K": [[1.0, 0, 0]]}),
            r"meta\.json: camera\.K: expected shape \(3, 3\), got \(1, 3\)",
        ),
        (lambda r: edit_meta(r, fps=0), r"meta\.json: fps: must be finite and > 0"),
        (lambda r: edit_meta(r, has_gt="yes"), r"meta\.json: has_gt: expected bool"),
        (lambda r: edit_meta(r, num_frames=None), r"meta\.json: num_frames: missing \(the recording was never closed"),
        (lambda r: edit_meta(r, num_frames=7), r"joints\.npz: t: expected \(7,\)"),
        (
            lambda r: (r / "seg/000004.png").unlink(),
            r"seg: 4 of num_frames=5 frame files present \(first missing: frame 4",
        ),
        (
            lambda r: shutil.copy(r / "rgb/000000.png", r / "rgb/000005.png"),
            r"rgb: 6 files for num_frames=5 \(unexpected rgb/000005\.png\)",
        ),
        (lambda r: (r / "joints.npz").unlink(), r"joints\.npz: missing"),
        (lambda r: (r / "joints.npz").write_bytes(b"PK\x03\x04garbage"), r"joints\.npz: corrupt"),
    ],
)
def test_damaged_metadata_fails_at_open(tmp_path, damage, match):
    path = tmp_path / "rec"
    write(path)
    damage(path)
    assert_one_line_error(f"^{path}: " + match, Recording.open, path)


def test_nan_joint_angle_names_frame(tmp_path):
    path = tmp_path / "rec"
    frames = write(path)
    q = np.stack([f.q for f in frames])
    q[3, 1] = np.nan
    np.savez_compressed(path / "joints.npz", t=[f.t for f in frames], q=q)
    assert_one_line_error(r": frame 3: q: joint j2 is nan", Recording.open, path)

    meta = make_meta()
    bad = dataclasses.replace(frames[0], q=np.array([0.0, 0.0, np.nan]))
    with pytest.raises(RecordingError, match=r"frame 2: q: joint j3 is nan"):
        with RecordingWriter(tmp_path / "new", meta) as w:
            w.append(frames[0])
            w.append(frames[1])
            w.append(bad)
    assert not (tmp_path / "new").exists() and not (tmp_path / "new.partial").exists()


@pytest.mark.parametrize(
    "change, match",
    [
        (dict(q=np.zeros(2)), r"frame 0: q: 2 values for 3 joint_names"),
        (dict(t=float("nan")), r"frame 0: t: not finite"),
        (dict(depth_rel=None), r"frame 0: depth_rel: missing but meta says it is recorded"),
        (dict(depth_gt_m=np.full((H, W), 7.0, np.float32)), r"frame 0: depth_gt_m: depth 7\.0000 m beyond the range"),
        (dict(depth_gt_m=np.full((H, W), np.nan, np.float32)), r"frame 0: depth_gt_m: NaN"),
        (dict(depth_gt_m=np.zeros((H, W), np.float32)), r"frame 0: depth_gt_m: depth 0\.0 m <= 0"),
        (dict(seg=np.full((H, W), -1)), r"frame 0: seg: ids must lie in 0\.\.65535"),
        (
            dict(camera=PinholeCamera.look_at([1, 1, 1], [0, 0, 0], width=W, height=H, fx=30.0)),
            r"frame 0: camera: K or T_cam_base differs",
        ),
    ],
)
def test_writer_rejects_bad_frames(tmp_path, change, match):
    meta = make_meta()
    f = make_frame(0, meta, np.random.default_rng(0))
    with pytest.raises(RecordingError, match=match):
        with RecordingWriter(tmp_path / "rec", meta) as w:
            w.append(dataclasses.replace(f, **change))
    assert list(tmp_path.iterdir()) == []


def test_writer_rejects_stream_not_in_meta_and_time_going_back(tmp_path):
    meta = make_meta(has_seg=False)
    f = make_frame(0, make_meta(), np.random.default_rng(0))
    with pytest.raises(RecordingError, match=r"frame 0: seg: given but meta does not record it"):
        with RecordingWriter(tmp_path / "a", meta) as w:
            w.append(f)
    with pytest.raises(RecordingError, match=r"frame 1: t: 0\.0 s before previous frame's 0\.001 s"):
        with RecordingWriter(tmp_path / "b", make_meta()) as w:
            w.append(f)
            w.append(dataclasses.replace(f, t=0.0))


# ----------------------------------------------------------------------------- writer safety
def test_existing_recording_not_overwritten_without_force(tmp_path):
    path = tmp_path / "rec"
    first = write(path, n=2, seed=0)
    with pytest.raises(OutputError, match="exists; pass force=True to replace it"):
        write(path, n=3, seed=1)
    rec = Recording.open(path)
    assert len(rec) == 2 and np.array_equal(rec[0].rgb, first[0].rgb)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["rec"]


def test_force_replaces_only_when_complete(tmp_path):
    path = tmp_path / "rec"
    write(path, n=2, seed=0)
    meta = make_meta()
    rng = np.random.default_rng(5)
    with RecordingWriter(path, meta, force=True) as w:
        w.append(make_frame(0, meta, rng))
        assert len(Recording.open(path)) == 2  # the old recording is intact while the new one is written
    assert len(Recording.open(path)) == 1
    with pytest.raises(RuntimeError):
        with RecordingWriter(path, meta, force=True) as w:
            w.append(make_frame(0, meta, rng))
            raise RuntimeError("boom")
    assert len(Recording.open(path)) == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == ["rec"]  # no .partial, no renamed-away old copy


def test_force_never_replaces_a_non_recording(tmp_path):
    (tmp_path / "rec").mkdir()
    (tmp_path / "rec" / "thesis.tex").write_text("precious")
    with pytest.raises(OutputError, match="not a recording"):
        RecordingWriter(tmp_path / "rec", make_meta(), force=True)
    assert (tmp_path / "rec" / "thesis.tex").read_text() == "precious"


def test_exception_inside_with_leaves_nothing(tmp_path):
    meta = make_meta()
    with pytest.raises(KeyboardInterrupt):
        with RecordingWriter(tmp_path / "rec", meta) as w:
            w.append(make_frame(0, meta, np.random.default_rng(0)))
            raise KeyboardInterrupt
    assert list(tmp_path.iterdir()) == []


def test_partial_recording_is_never_opened(tmp_path):
    path = tmp_path / "rec"
    meta = make_meta()
    w = RecordingWriter(path, meta)
    w.append(make_frame(0, meta, np.random.default_rng(0)))
    partial = tmp_path / "rec.partial"
    assert partial.is_dir()
    assert_one_line_error(r"rec\.partial: path: .*never opened", Recording.open, partial)
    assert_one_line_error(r"rec: path: not found \(an unfinished write", Recording.open, path)
    shutil.copytree(partial, tmp_path / "renamed")  # renaming by hand does not make it complete
    assert_one_line_error(r"renamed: meta\.json: num_frames: missing", Recording.open, tmp_path / "renamed")
    # A new writer (after a crash) clears the stale partial and succeeds.
    write(path, n=2)
    assert len(Recording.open(path)) == 2 and not partial.exists()
    w.abort()
