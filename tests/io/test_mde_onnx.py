"""Tests of the ONNX relative-depth path (kinedepth_viz.io.mde.onnx) on small models built here with onnx.helper.

Truth comes from elsewhere: hand-computed sizes and constant-colour values, a float64 re-implementation
of the official preprocessing, a numpy evaluation of the same convolution, and torch's F.interpolate
for the align_corners=True bilinear upsampling.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

onnx = pytest.importorskip("onnx")
from onnx import TensorProto, helper, numpy_helper  # noqa: E402

from kinedepth_viz.io.mde.base import official_input_size, resize_align_corners
from kinedepth_viz.io.mde.cache import DepthCache, default_cache_dir, recording_relative_depth
from kinedepth_viz.io.mde.onnx import OnnxDepthModel

MEAN = np.array([0.485, 0.456, 0.406])
STD = np.array([0.229, 0.224, 0.225])

# Fixed 3x3 conv weights 3 -> out_channels, deterministic.
_W = np.random.default_rng(7).normal(size=(3, 3, 3, 3)).astype(np.float32) * 0.2
_B = np.array([0.3, -0.1, 0.05], dtype=np.float32)


def build_model(
    path: Path,
    *,
    input_name: str = "image",
    output_name: str = "depth",
    hw: tuple[int, int] | None = None,
    in_channels: int = 3,
    out_4d_channels: int | None = None,
    extra_input: bool = False,
    seed: int | None = None,
    batch_dim: str | int = "batch",
    channel_dim: str | None = None,
    fp16_input: bool = False,
) -> Path:
    """Conv(3x3, pad 1) -> ReLU -> Squeeze to (N, H, W); or kept 4-D with ``out_4d_channels`` channels."""
    h, w = hw if hw is not None else ("height", "width")
    out_c = out_4d_channels or 1
    weights = _W[:out_c, :in_channels] if in_channels <= 3 else np.ones((out_c, in_channels, 3, 3), np.float32)
    if seed is not None:  # a different model file (another hash) with otherwise the same graph
        weights = weights + np.float32(seed * 1e-3)
    inits = [numpy_helper.from_array(weights, "W"), numpy_helper.from_array(_B[:out_c], "B")]
    conv_in = input_name
    nodes = []
    if fp16_input:  # half-precision exports: the model casts, the runtime must feed float16
        nodes.append(helper.make_node("Cast", [input_name], ["x32"], to=TensorProto.FLOAT))
        conv_in = "x32"
    nodes += [
        helper.make_node("Conv", [conv_in, "W", "B"], ["conv"], pads=[1, 1, 1, 1]),
        helper.make_node("Relu", ["conv"], ["relu" if out_4d_channels is None else output_name]),
    ]
    if out_4d_channels is None:
        inits.append(numpy_helper.from_array(np.array([1], dtype=np.int64), "axes"))
        nodes.append(helper.make_node("Squeeze", ["relu", "axes"], [output_name]))
        out_shape = [batch_dim, h, w]
    else:
        out_shape = [batch_dim, out_4d_channels, h, w]
    in_type = TensorProto.FLOAT16 if fp16_input else TensorProto.FLOAT
    in_shape = [batch_dim, channel_dim or in_channels, h, w]
    inputs = [helper.make_tensor_value_info(input_name, in_type, in_shape)]
    if extra_input:
        inputs.append(helper.make_tensor_value_info("scale", TensorProto.FLOAT, [1]))
        nodes.append(helper.make_node("Identity", ["scale"], ["scale_out"]))
    outputs = [helper.make_tensor_value_info(output_name, TensorProto.FLOAT, out_shape)]
    if extra_input:
        outputs.append(helper.make_tensor_value_info("scale_out", TensorProto.FLOAT, [1]))
    graph = helper.make_graph(nodes, "tiny_depth", inputs, outputs, initializer=inits)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)], ir_version=8)
    onnx.checker.check_model(model)
    onnx.save(model, str(path))
    return path


def conv_relu_numpy(x: np.ndarray) -> np.ndarray:
    """(1, 3, h, w) -> (h, w): the 3x3 cross-correlation (pad 1) + bias + ReLU of channel 0, in float64."""
    xp = np.pad(x[0].astype(np.float64), ((0, 0), (1, 1), (1, 1)))
    h, w = x.shape[2:]
    acc = np.full((h, w), float(_B[0]))
    for c in range(3):
        for dy in range(3):
            for dx in range(3):
                acc += float(_W[0, c, dy, dx]) * xp[c, dy : dy + h, dx : dx + w]
    return np.maximum(acc, 0.0)


def official_preprocess_f64(rgb: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """The official image2tensor in float64 (RGB input, so no BGR conversion), for comparison."""
    img = rgb / 255.0
    img = cv2.resize(img, (size[1], size[0]), interpolation=cv2.INTER_CUBIC)
    img = (img - MEAN) / STD
    return np.ascontiguousarray(img.transpose(2, 0, 1))[None].astype(np.float32)


@pytest.fixture(scope="module")
def models(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("onnx")
    return {
        "dynamic": build_model(d / "dynamic.onnx"),
        "hf": build_model(d / "hf.onnx", input_name="pixel_values", output_name="predicted_depth"),
        "fixed": build_model(d / "fixed.onnx", hw=(518, 518)),
        "other": build_model(d / "other.onnx", seed=1),
    }


def _image(h: int, w: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    # Smooth content plus noise, so resizing has something to do.
    yy, xx = np.mgrid[0:h, 0:w]
    base = np.stack([128 + 100 * np.sin(xx / 17.0), 128 + 100 * np.cos(yy / 23.0), (xx + yy) % 256], axis=-1)
    return np.clip(base + rng.normal(0, 10, base.shape), 0, 255).astype(np.uint8)


# --- sizes ------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("hw", "expected"),
    [
        # 640x480 (W x H): scale 518/480; width 690.67 -> 49.33 patches -> 49*14 = 686.
        ((480, 640), (518, 686)),
        ((640, 480), (686, 518)),
        # 1920x1080: scale 518/1080; width 920.89 -> 65.78 -> 66*14 = 924.
        ((1080, 1920), (518, 924)),
        ((518, 518), (518, 518)),
        # Square upscale: both sides exactly 518 = 37*14.
        ((100, 100), (518, 518)),
        # 600x1000: scale 518/600 = 0.8633; width 863.3 -> 61.67 -> 62*14 = 868.
        ((600, 1000), (518, 868)),
    ],
)
def test_official_input_size_by_hand(hw: tuple[int, int], expected: tuple[int, int]) -> None:
    assert official_input_size(*hw) == expected


def test_official_input_size_ceils_below_lower_bound() -> None:
    # target 20, multiple 14: 20/14 = 1.43 rounds to 14 < 20, so it must ceil to 28.
    assert official_input_size(20, 40, target=20, multiple=14) == (28, 42)


def test_input_size_for_fixed_and_dynamic(models: dict[str, Path]) -> None:
    assert OnnxDepthModel(models["fixed"]).input_size_for(480, 640) == (518, 518)
    assert OnnxDepthModel(models["dynamic"]).input_size_for(480, 640) == (518, 686)
    assert OnnxDepthModel(models["fixed"]).fixed_size == (518, 518)
    assert OnnxDepthModel(models["dynamic"]).fixed_size is None


# --- preprocessing ----------------------------------------------------------------------------


@pytest.mark.parametrize("colour", [(200, 50, 120), (0, 0, 0), (255, 255, 255), (17, 99, 254)])
@pytest.mark.parametrize(
    ("hw", "size_in"), [((480, 640), (518, 686)), ((1080, 1920), (518, 924)), ((100, 37), (1400, 518))]
)
def test_preprocess_constant_colour_exact(models: dict[str, Path], colour, hw, size_in) -> None:
    m = OnnxDepthModel(models["dynamic"])
    rgb = np.broadcast_to(np.array(colour, dtype=np.uint8), (*hw, 3)).copy()
    x = m.preprocess(rgb)
    assert x.shape == (1, 3, *size_in) and x.dtype == np.float32
    expected = ((np.array(colour) / 255.0 - MEAN) / STD).astype(np.float32)
    for c in range(3):
        assert np.all(x[0, c] == expected[c])  # bit-exact: cubic weights sum to 1 on a flat image


def test_preprocess_matches_official_float64(models: dict[str, Path]) -> None:
    rgb = _image(480, 640)
    dyn = OnnxDepthModel(models["dynamic"])
    np.testing.assert_allclose(dyn.preprocess(rgb), official_preprocess_f64(rgb, (518, 686)), rtol=0, atol=1e-6)
    fixed = OnnxDepthModel(models["fixed"])
    np.testing.assert_allclose(fixed.preprocess(rgb), official_preprocess_f64(rgb, (518, 518)), rtol=0, atol=1e-6)


def test_preprocess_rejects_bad_image(models: dict[str, Path]) -> None:
    m = OnnxDepthModel(models["dynamic"])
    with pytest.raises(ValueError, match="uint8"):
        m.preprocess(np.zeros((10, 10, 3), np.float32))
    with pytest.raises(ValueError, match=r"\(H, W, 3\)"):
        m.preprocess(np.zeros((10, 10), np.uint8))


# --- postprocessing ---------------------------------------------------------------------------


@pytest.mark.parametrize(("src", "dst"), [((518, 686), (480, 640)), ((37, 49), (480, 640)), ((518, 518), (1080, 1920))])
def test_postprocess_matches_torch_align_corners(models: dict[str, Path], src, dst) -> None:
    torch = pytest.importorskip("torch")
    m = OnnxDepthModel(models["dynamic"])
    out = np.random.default_rng(3).random((1, *src)).astype(np.float32) * 5
    ref = torch.nn.functional.interpolate(
        torch.from_numpy(out.astype(np.float64))[:, None], dst, mode="bilinear", align_corners=True
    )[0, 0]
    got = m.postprocess(out, dst)
    assert got.shape == dst and got.dtype == np.float32
    np.testing.assert_allclose(got, ref.numpy(), rtol=0, atol=1e-5)
    np.testing.assert_allclose(m.postprocess(out[:, None], dst), got)  # (1, 1, h, w) accepted too


def test_postprocess_rejects_batch_of_two(models: dict[str, Path]) -> None:
    with pytest.raises(ValueError, match="expected"):
        OnnxDepthModel(models["dynamic"]).postprocess(np.zeros((2, 5, 5), np.float32), (5, 5))


# --- end to end -------------------------------------------------------------------------------


@pytest.mark.parametrize("kind", ["dynamic", "hf", "fixed"])
@pytest.mark.parametrize("hw", [(480, 640), (640, 480)])
def test_predict_matches_numpy_conv(models: dict[str, Path], kind: str, hw: tuple[int, int]) -> None:
    m = OnnxDepthModel(models[kind])
    rgb = _image(*hw, seed=1)
    depth_rel = m.predict(rgb)
    assert depth_rel.shape == hw and depth_rel.dtype == np.float32
    x = m.preprocess(rgb)
    assert x.shape[2:] == m.input_size_for(*hw)
    expected = resize_align_corners(conv_relu_numpy(x).astype(np.float32), *hw)
    np.testing.assert_allclose(depth_rel, expected, rtol=0, atol=1e-4)
    assert set(m.last_timings_ms) == {"preprocess", "inference", "postprocess", "total"}
    assert all(v >= 0 for v in m.last_timings_ms.values())


def test_names_read_from_session(models: dict[str, Path]) -> None:
    a, b = OnnxDepthModel(models["dynamic"]), OnnxDepthModel(models["hf"])
    assert (a.input_name, a.output_name) == ("image", "depth")
    assert (b.input_name, b.output_name) == ("pixel_values", "predicted_depth")
    rgb = _image(120, 160, seed=2)
    np.testing.assert_array_equal(a.predict(rgb), b.predict(rgb))  # same weights, other names


def test_symbolic_channels_and_fp16_input(tmp_path: Path, models: dict[str, Path]) -> None:
    # Hugging Face exports name every axis, the channel one included ("num_channels").
    hf = OnnxDepthModel(
        build_model(
            tmp_path / "hf_sym.onnx",
            input_name="pixel_values",
            output_name="predicted_depth",
            batch_dim="batch_size",
            channel_dim="num_channels",
        )
    )
    half = OnnxDepthModel(build_model(tmp_path / "half.onnx", fp16_input=True))
    ref = OnnxDepthModel(models["dynamic"])
    rgb = _image(60, 80, seed=4)
    np.testing.assert_array_equal(hf.predict(rgb), ref.predict(rgb))
    # float16 input rounding (relative 2^-11 of |x| <= ~2.6) bounds the difference.
    np.testing.assert_allclose(half.predict(rgb), ref.predict(rgb), rtol=0, atol=5e-3)


def test_error_fixed_batch_and_mixed_axes(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="fixed batch size 2"):
        OnnxDepthModel(build_model(tmp_path / "b2.onnx", batch_dim=2))
    m = build_model(tmp_path / "mixed.onnx")
    proto = onnx.load(str(m))
    proto.graph.input[0].type.tensor_type.shape.dim[2].dim_value = 518  # fixed H, dynamic W
    onnx.save(proto, str(m))
    with pytest.raises(ValueError, match="both fixed or both dynamic"):
        OnnxDepthModel(m)


def test_default_providers_cpu(models: dict[str, Path]) -> None:
    m = OnnxDepthModel(models["dynamic"])
    assert "CPUExecutionProvider" in m._session.get_providers()
    assert "OnnxDepthModel(" in repr(m)


# --- bad models -------------------------------------------------------------------------------


def test_error_one_channel_input(tmp_path: Path) -> None:
    p = build_model(tmp_path / "gray.onnx", in_channels=1)
    with pytest.raises(ValueError) as info:
        OnnxDepthModel(p)
    assert str(info.value) == f"{p}: model input 'image' has 1 channel, expected 3 (not a Depth Anything V2 export?)"


def test_error_two_inputs(tmp_path: Path) -> None:
    p = build_model(tmp_path / "two.onnx", extra_input=True)
    with pytest.raises(ValueError, match=r"model has 2 inputs \('image', 'scale'\), expected exactly 1"):
        OnnxDepthModel(p)


def test_error_output_with_three_channels(tmp_path: Path) -> None:
    p = build_model(tmp_path / "rgb_out.onnx", out_4d_channels=3)
    with pytest.raises(ValueError, match=r"model output 'depth' has shape .* with 3 channels"):
        OnnxDepthModel(p)


def test_error_corrupt_and_missing_file(tmp_path: Path) -> None:
    bad = tmp_path / "corrupt.onnx"
    bad.write_bytes(np.random.default_rng(0).bytes(256))
    with pytest.raises(ValueError, match=r"cannot load ONNX model .*corrupt\.onnx") as info:
        OnnxDepthModel(bad)
    assert "\n" not in str(info.value)
    with pytest.raises(FileNotFoundError, match="ONNX model not found"):
        OnnxDepthModel(tmp_path / "missing.onnx")


# --- cache ------------------------------------------------------------------------------------


class CountingModel:
    """Wraps a model and counts predict calls."""

    def __init__(self, inner: OnnxDepthModel) -> None:
        self.inner = inner
        self.calls = 0

    @property
    def cache_key(self) -> str:
        return self.inner.cache_key

    def predict(self, rgb: np.ndarray) -> np.ndarray:
        self.calls += 1
        return self.inner.predict(rgb)


def test_cache_reuse_and_model_key(models: dict[str, Path], tmp_path: Path) -> None:
    rec = tmp_path / "rec"
    rec.mkdir()
    (rec / "frame.txt").write_text("untouched")
    frames = [(i, _image(48, 64, seed=10 + i)) for i in range(3)]
    cache_dir = default_cache_dir(rec)
    assert cache_dir == tmp_path / "rec.mde-cache"

    model = CountingModel(OnnxDepthModel(models["dynamic"]))
    first = {i: DepthCache(cache_dir, model).get(i, rgb) for i, rgb in frames}
    assert model.calls == 3
    second = {i: DepthCache(cache_dir, model).get(i, rgb) for i, rgb in frames}
    assert model.calls == 3  # all from disk
    for i, _ in frames:
        np.testing.assert_array_equal(first[i], second[i])
        assert second[i].dtype == np.float32 and second[i].shape == (48, 64)
    assert sorted(p.name for p in rec.iterdir()) == ["frame.txt"]  # the recording is not modified
    key = model.cache_key
    assert len(key) == 16 and (cache_dir / key / "000002.npz").is_file()

    other = CountingModel(OnnxDepthModel(models["other"]))
    assert other.cache_key != key
    third = {i: DepthCache(cache_dir, other).get(i, rgb) for i, rgb in frames}
    assert other.calls == 3  # another model file never reuses the first one's cache
    assert not np.array_equal(third[0], first[0])

    # Changed pixels for the same index, and a corrupt entry: both recomputed.
    cache = DepthCache(cache_dir, model)
    cache.get(0, _image(48, 64, seed=99))
    cache.path_for(1).write_bytes(b"not an npz")
    cache.get(1, frames[1][1])
    cache.get(2, frames[2][1])
    assert (model.calls, cache.misses, cache.hits) == (5, 2, 1)
    assert not list((cache_dir / key).glob(".tmp-*"))


def test_sha256_of_file(models: dict[str, Path]) -> None:
    import hashlib

    m = OnnxDepthModel(models["dynamic"])
    assert m.sha256 == hashlib.sha256(models["dynamic"].read_bytes()).hexdigest()


def test_recording_wiring(models: dict[str, Path], tmp_path: Path) -> None:
    from kinedepth_viz.core.camera import PinholeCamera
    from kinedepth_viz.core.types import Frame
    from kinedepth_viz.io.recording.meta import RecordingMeta
    from kinedepth_viz.io.recording.reader import Recording
    from kinedepth_viz.io.recording.writer import RecordingWriter

    cam = PinholeCamera.look_at((1.0, 0.0, 0.5), (0.0, 0.0, 0.3), width=64, height=48, fx=60.0)
    meta = RecordingMeta(
        camera=cam,
        fps=10.0,
        joint_names=("j1",),
        robot="panda",
        keypoints_toml="",
        seg_labels={0: "background"},
        has_rel=False,
        has_gt=False,
        has_seg=False,
    )
    path = tmp_path / "rec"
    rgbs = [_image(48, 64, seed=20 + i) for i in range(2)]
    with RecordingWriter(path, meta) as w:
        for i, rgb in enumerate(rgbs):
            w.append(Frame(index=i, t=0.1 * i, rgb=rgb, q=np.zeros(1), camera=cam))
    model = CountingModel(OnnxDepthModel(models["dynamic"]))
    got = dict(recording_relative_depth(path, model))
    assert model.calls == 2 and sorted(got) == [0, 1]
    np.testing.assert_array_equal(got[1], model.inner.predict(rgbs[1]))  # PNG is lossless: same pixels
    assert (default_cache_dir(path) / model.cache_key / "000001.npz").is_file()
    assert dict(recording_relative_depth(path, model)).keys() == got.keys() and model.calls == 2  # all from disk

    frame = Recording.open(path)[0]
    np.testing.assert_array_equal(DepthCache(default_cache_dir(path), model).get(0, frame.rgb), got[0])
    assert model.calls == 2  # the recording's own RGB hits the same cache entry
