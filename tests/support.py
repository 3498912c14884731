"""Helpers the tests import as functions: repo paths, the test arm's files, tiny written recordings, a tiny ONNX
model, synthetic keypoint recordings for the tuner.

Importable as ``support`` from every test module: ``tests/conftest.py`` has no ``__init__.py`` beside it, so
pytest (rootdir import mode "prepend") puts ``tests/`` on ``sys.path`` when it loads that conftest. Test modules
never import each other; what two of them share lives here (functions) or in ``conftest.py`` (fixtures).
"""

from __future__ import annotations

import json
import shutil
from collections.abc import Callable
from pathlib import Path

import numpy as np

from kinedepth_viz.core.camera import PinholeCamera
from kinedepth_viz.core.types import Frame
from kinedepth_viz.io.recording.meta import RecordingMeta
from kinedepth_viz.io.recording.writer import RecordingWriter
from kinedepth_viz.robot.keypoint_spec import DEFAULT_KEYPOINT_SPEC
from kinedepth_viz.robot.model import PANDA_HOME_Q
from kinedepth_viz.tune.data import TuneRecording

REPO_ROOT = Path(__file__).resolve().parents[1]
TEST_ARM_URDF = REPO_ROOT / "urdf" / "test_arm.urdf"
TEST_ARM_KEYPOINTS = REPO_ROOT / "urdf" / "test_arm_keypoints.toml"
DEMO = REPO_ROOT / "demo_data" / "panda_random"

PANDA_JOINTS = tuple(f"panda_joint{i}" for i in range(1, 8)) + ("panda_finger_joint1",)


# ----------------------------------------------------------------------------- written recordings
def plane_depth(cam: PinholeCamera) -> np.ndarray:
    """(H, W) camera z of the plane z = 0 along each pixel ray (inf where the ray goes up)."""
    rays = cam.rays_cam(cam.pixel_grid().reshape(-1, 2)) @ cam.T_base_cam[:3, :3].T  # base-frame dirs, z_cam = 1
    t = -cam.position_base[2] / rays[:, 2]
    return np.where(t > 0, t, np.inf).reshape(cam.height, cam.width).astype(np.float32)


def make_recording(
    path: Path,
    *,
    frames: int = 8,
    width: int = 160,
    height: int = 120,
    gt: bool = True,
    rel_of: Callable[[int, np.ndarray], np.ndarray] | None = None,
) -> Path:
    """A small deterministic recording of the Panda moving its joints sinusoidally.

    Ground truth is the table plane z = 0 (:func:`plane_depth`, capped at 4 m); relative depth is exactly
    1 / GT (disparity), so a regressor has something to fit, or ``rel_of(i, 1 / GT)`` for frame ``i``
    (e.g. a depth model's per-frame scale and shift). No scenario in the meta.
    """
    cam = PinholeCamera.look_at([1.6, 0.6, 0.9], [0.3, 0.0, 0.35], width=width, height=height, fx=0.9 * width)
    meta = RecordingMeta(
        camera=cam,
        fps=30.0,
        joint_names=PANDA_JOINTS,
        robot="panda",
        keypoints_toml=DEFAULT_KEYPOINT_SPEC.read_text(),
        seg_labels={0: "background"},
        has_rel=True,
        has_gt=gt,
        has_seg=False,
    )
    depth = np.minimum(plane_depth(cam), 4.0)
    rel = (1.0 / depth).astype(np.float32)
    rgb = np.zeros((height, width, 3), np.uint8)
    rgb[..., 0] = np.linspace(0, 255, width)[None]
    rgb[..., 1] = np.linspace(0, 255, height)[:, None]
    with RecordingWriter(path, meta) as w:
        for i in range(frames):
            q = PANDA_HOME_Q + 0.3 * np.sin(0.2 * i + np.arange(8)) * np.r_[np.ones(7), 0.0]
            w.append(
                Frame(
                    index=i,
                    t=i / 30.0,
                    rgb=rgb,
                    q=q,
                    camera=cam,
                    depth_rel=rel if rel_of is None else np.asarray(rel_of(i, rel), dtype=np.float32),
                    depth_gt_m=depth if gt else None,
                )
            )
    return path


# ----------------------------------------------------------------------------- damaged recordings
CORRUPTIONS: dict[str, tuple[str, str]] = {
    "truncated_png": ("rgb", "corrupt PNG (truncated"),
    "empty_file": ("rgb", "corrupt PNG (truncated"),
    "wrong_size": ("rgb", "size 10x8, expected"),
    "directory": ("rgb", "unreadable"),
    "junk_depth_rel": ("depth_rel", "corrupt"),
    "nan_depth_rel": ("depth_rel", "no finite value"),
    "truncated_depth_gt": ("depth_gt", "corrupt PNG (truncated"),
}
"""Ways to damage one frame (``corrupt_frame``) -> (the field its error names, the start of the reason)."""


def corrupt_frame(rec: Path, i: int, kind: str) -> None:
    """Damage frame ``i`` of recording ``rec`` in place, one way of ``CORRUPTIONS``."""
    import cv2

    from kinedepth_viz.io.recording.codecs import encode_rel

    rgb, rel, gt = rec / "rgb" / f"{i:06d}.png", rec / "depth_rel" / f"{i:06d}.npz", rec / "depth_gt" / f"{i:06d}.png"
    if kind == "truncated_png":
        rgb.write_bytes(rgb.read_bytes()[: len(rgb.read_bytes()) // 2])
    elif kind == "empty_file":
        rgb.write_bytes(b"")
    elif kind == "wrong_size":
        rgb.write_bytes(cv2.imencode(".png", np.zeros((8, 10, 3), np.uint8))[1].tobytes())
    elif kind == "directory":
        rgb.unlink()
        rgb.mkdir()
    elif kind == "junk_depth_rel":
        rel.write_bytes(b"PK\x03\x04 not a zip")
    elif kind == "nan_depth_rel":
        shape = json.loads((rec / "meta.json").read_text())["camera"]
        rel.write_bytes(encode_rel(np.full((shape["height"], shape["width"]), np.nan, np.float32), "float16"))
    elif kind == "truncated_depth_gt":
        gt.write_bytes(gt.read_bytes()[:40])
    else:
        raise ValueError(f"unknown corruption {kind!r}")


def damaged_copy(src: Path, dst: Path, kind: str, frames: tuple[int, ...]) -> Path:
    """A copy of recording ``src`` at ``dst`` with ``frames`` damaged by ``corrupt_frame(kind)``."""
    shutil.copytree(src, dst)
    for i in frames:
        corrupt_frame(dst, i, kind)
    return dst


def assert_one_bad_frame_line(records: list, k: int, kind: str) -> None:
    """Of the log ``records`` (pytest's ``caplog.records``), the package's warnings are exactly one line
    for frame ``k`` damaged by ``kind``: ``frame k: <field>: <reason>``, without a traceback."""
    import logging

    field, reason = CORRUPTIONS[kind]
    ours = [r for r in records if r.name.startswith("kinedepth_viz") and r.levelno >= logging.WARNING]
    assert len(ours) == 1, [r.getMessage() for r in ours]
    msg = ours[0].getMessage()
    assert msg.startswith(f"frame {k}: {field}: {reason}") and "\n" not in msg, msg
    assert ours[0].exc_info is None  # a traceback only with KINEDEPTH_VIZ_DEBUG


def copy_recording(src: Path, dst: Path, *, drop: tuple[int, ...] = ()) -> Path:
    """``src`` rewritten to ``dst`` without the frames ``drop`` (their neighbours keep their times)."""
    from kinedepth_viz.io.recording.reader import Recording

    rec = Recording.open(src)
    if dst.exists():
        shutil.rmtree(dst)
    with RecordingWriter(dst, rec.meta) as w:
        for i in range(len(rec)):
            if i not in drop:
                w.append(rec[i])
    return dst


# ----------------------------------------------------------------------------- a tiny ONNX depth model
def build_mean_model(path: Path) -> Path:
    """(N, 3, H, W) -> ReduceMean over channels -> (N, 1, H, W), dynamic spatial axes.

    Needs the ``onnx`` package (the test extra); callers skip with ``pytest.importorskip("onnx")`` first.
    """
    import onnx
    from onnx import helper, numpy_helper

    axes = numpy_helper.from_array(np.array([1], dtype=np.int64), "axes")
    node = helper.make_node("ReduceMean", ["image", "axes"], ["depth"], keepdims=1)
    graph = helper.make_graph(
        [node],
        "mean_depth",
        [helper.make_tensor_value_info("image", onnx.TensorProto.FLOAT, ["n", 3, "h", "w"])],
        [helper.make_tensor_value_info("depth", onnx.TensorProto.FLOAT, ["n", 1, "h", "w"])],
        initializer=[axes],
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 18)], ir_version=8)
    onnx.checker.check_model(model)
    onnx.save(model, str(path))
    return path


# ----------------------------------------------------------------------------- viser's wire format
def decode_viser_window(raw: bytes) -> list[dict]:
    """The messages of one websocket frame from a viser server (two uint64 lengths, zstd msgpack, raw buffers)."""
    import msgspec
    import zstandard

    inner_len = int.from_bytes(raw[:8], "little")
    comp_len = int.from_bytes(raw[8:16], "little")
    inner = zstandard.ZstdDecompressor().decompress(raw[16 : 16 + comp_len], max_output_size=inner_len)
    return list(msgspec.msgpack.decode(inner)["messages"])


# ----------------------------------------------------------------------------- tuning
def synthetic_tune_recording(
    seed: int, *, frames: int = 12, keypoints: int = 6, noise_m: float = 0.01
) -> TuneRecording:
    """Keypoints whose depth is poly2(r; β_t) + noise, β_t drifting slowly; a few hidden."""
    rng = np.random.default_rng(seed)
    rel = rng.uniform(0.3, 1.2, size=(frames, keypoints))
    beta = np.array([0.4, -1.6, 2.2]) + np.cumsum(rng.normal(0, 0.01, size=(frames, 3)), axis=0)
    depth = (beta[:, :1] * rel**2 + beta[:, 1:2] * rel + beta[:, 2:]) + rng.normal(0, noise_m, size=rel.shape)
    visible = rng.uniform(size=rel.shape) > 0.2
    return TuneRecording(f"synthetic {seed}", rel, depth, visible)
