"""The real Depth Anything V2 architecture without its weights: a tiny ``DepthAnythingConfig`` (DINOv2
backbone, DPT head) with seeded random weights, saved with ``save_pretrained``, run through
``HFDepthModel`` and through its ``export-mde`` ONNX export in ``OnnxDepthModel``.

Truth is the model called directly: ``DepthAnythingForDepthEstimation`` (loaded on its own) on the same
preprocessed input, upsampled with torch's ``F.interpolate(align_corners=True)``. Tolerances:
the HF path runs the same PyTorch operations, so only the upsampling differs (numpy's separable
gather against torch's kernel: float32 rounding, ~1e-7 relative); the ONNX path runs onnxruntime's
kernels (other operation order, fused attention), ~1e-5 relative measured, so 1e-4 relative is
allowed, while a wrong resize, a frozen size or wrong weights differ by O(1).
"""

from __future__ import annotations

import json
import shutil
import socket
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")
transformers = pytest.importorskip("transformers")
pytest.importorskip("onnxscript")
onnx = pytest.importorskip("onnx")
from onnx import TensorProto, helper  # noqa: E402

from kinedepth_viz.cli.main import run  # noqa: E402
from kinedepth_viz.io.mde.hf import HFDepthModel  # noqa: E402
from kinedepth_viz.io.mde.onnx import OnnxDepthModel  # noqa: E402
from kinedepth_viz.io.mde.spec import ModelSpec, parse_model_spec  # noqa: E402
from kinedepth_viz.io.mde.tiny import build_tiny_depth_anything  # noqa: E402

SIZES = [(480, 640), (250, 333)]  # (H, W): the common camera, and one whose sides are no multiple of 14


@pytest.fixture(scope="session")
def tiny_hf(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The tiny checkpoint folder (config.json, model.safetensors, preprocessor_config.json)."""
    return build_tiny_depth_anything(tmp_path_factory.mktemp("hf") / "tiny-da-v2")


@pytest.fixture(scope="session")
def tiny_onnx(tiny_hf: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """``kinedepth-viz export-mde --hf tiny_hf --out tiny.onnx``: the command users run."""
    out = tmp_path_factory.mktemp("onnx") / "tiny.onnx"
    assert run(["export-mde", "--hf", str(tiny_hf), "--out", str(out)]) == 0
    return out


@pytest.fixture(scope="session")
def direct(tiny_hf: Path):
    """The checkpoint as transformers loads it, called directly."""
    from transformers import DepthAnythingForDepthEstimation

    return DepthAnythingForDepthEstimation.from_pretrained(tiny_hf, local_files_only=True).eval()


def _rgb(h: int, w: int) -> np.ndarray:
    # smooth structure plus noise: the network sees edges and gradients, not only noise
    rng = np.random.default_rng(h * 1000 + w)
    yy, xx = np.mgrid[0:h, 0:w]
    base = np.stack([xx / w, yy / h, 0.5 + 0.5 * np.sin(xx / 17.0 + yy / 23.0)], axis=-1) * 200
    return np.clip(base + rng.normal(0, 20, (h, w, 3)), 0, 255).astype(np.uint8)


_DIRECT: dict[bytes, np.ndarray] = {}


def _direct_depth(direct, x: np.ndarray, hw: tuple[int, int]) -> np.ndarray:
    """The direct call on ``x``, upsampled to ``hw`` (memoised: several tests compare with the same call)."""
    key = x.tobytes() + repr(hw).encode()
    if key not in _DIRECT:
        with torch.inference_mode():
            out = direct(pixel_values=torch.from_numpy(x)).predicted_depth
            up = torch.nn.functional.interpolate(out[:, None], size=hw, mode="bilinear", align_corners=True)
        _DIRECT[key] = up[0, 0].numpy()
    return _DIRECT[key]


def _rel_err(got: np.ndarray, want: np.ndarray) -> float:
    return float(np.abs(got - want).max() / np.abs(want).max())


# ----------------------------------------------------------------------------- transformers backend
@pytest.mark.parametrize("hw, net_hw", [((480, 640), (518, 686)), ((250, 333), (392, 518))])
def test_hf_matches_direct_call(tiny_hf: Path, direct, hw, net_hw) -> None:
    model = HFDepthModel(tiny_hf)
    assert model.uses_processor and str(model.device) == "cpu"
    rgb = _rgb(*hw)
    x = model.preprocess(rgb)
    # DPT's rule, by hand: scale as little as possible (640x480: x518/480; 333x250: x518/333), then the
    # nearest multiple of 14: 686x518 and 518x392 (the official lower_bound rule would feed 686x518).
    assert x.shape == (1, 3, *net_hw) and x.dtype == np.float32
    depth_rel = model.predict(rgb)
    assert depth_rel.shape == hw and depth_rel.dtype == np.float32
    want = _direct_depth(direct, x, hw)
    assert want.std() > 0.3 and (want > 0).mean() > 0.99  # a map with structure, not clipped to zero
    assert _rel_err(depth_rel, want) < 1e-5
    assert set(model.last_timings_ms) == {"preprocess", "inference", "postprocess", "total"}


def test_hf_without_preprocessor_config_uses_official_preprocessing(
    tiny_hf: Path, tiny_onnx: Path, direct, tmp_path
) -> None:
    bare = tmp_path / "bare"
    shutil.copytree(tiny_hf, bare)
    (bare / "preprocessor_config.json").unlink()
    hf = HFDepthModel(bare, device="cpu")
    onnx_model = OnnxDepthModel(tiny_onnx)
    rgb = _rgb(480, 640)
    assert not hf.uses_processor
    x = hf.preprocess(rgb)
    np.testing.assert_array_equal(x, onnx_model.preprocess(rgb))  # the official preprocessing, both
    assert _rel_err(hf.predict(rgb), _direct_depth(direct, x, (480, 640))) < 1e-5
    assert hf.cache_key != HFDepthModel(tiny_hf).cache_key != onnx_model.cache_key


# ----------------------------------------------------------------------------- ONNX export
@pytest.mark.parametrize("hw", SIZES)
def test_export_matches_direct_call(tiny_onnx: Path, direct, hw) -> None:
    model = OnnxDepthModel(tiny_onnx)
    assert model.fixed_size is None and (model.input_name, model.output_name) == ("pixel_values", "predicted_depth")
    rgb = _rgb(*hw)
    x = model.preprocess(rgb)
    raw = model.infer(x)
    assert raw.shape == (1, *x.shape[2:]) != (1, 420, 560)  # the input's size, not the trace's
    want = _direct_depth(direct, x, hw)
    assert _rel_err(model.predict(rgb), want) < 1e-4


def test_export_is_dynamic_at_other_sizes(tiny_onnx: Path, direct) -> None:
    """At a size neither traced nor checked by the exporter, the output follows the input."""
    model = OnnxDepthModel(tiny_onnx)
    x = np.random.default_rng(1).normal(size=(1, 3, 308, 252)).astype(np.float32)
    raw = model.infer(x)
    with torch.inference_mode():
        want = direct(pixel_values=torch.from_numpy(x)).predicted_depth.numpy()
    assert raw.shape == want.shape == (1, 308, 252)
    assert _rel_err(raw, want) < 1e-4


def test_export_file_is_one_file_with_metadata(tiny_onnx: Path) -> None:
    proto = onnx.load(str(tiny_onnx))
    dims = [d.dim_param or d.dim_value for d in proto.graph.input[0].type.tensor_type.shape.dim]
    assert dims[:2] == [1, 3] and all(isinstance(d, str) for d in dims[2:])
    meta = {p.key: p.value for p in proto.metadata_props}
    assert meta["kinedepth_viz.output"] == "relative disparity, larger = nearer"
    assert sorted(p.name for p in tiny_onnx.parent.iterdir()) == ["tiny.onnx"]  # no external data beside it


def test_verify_export_rejects_another_model(tiny_onnx: Path, tmp_path: Path) -> None:
    """The check every export passes before it is written fails for weights that are not the file's."""
    from transformers import DepthAnythingForDepthEstimation

    from kinedepth_viz.io.mde.export import verify_export

    other = DepthAnythingForDepthEstimation.from_pretrained(build_tiny_depth_anything(tmp_path / "s1", seed=1)).eval()
    with pytest.raises(ValueError, match=r"differs from PyTorch at 182x140 \(W x H\) by .* \(relative; limit 0.0001\)"):
        verify_export(tiny_onnx, other, [(140, 182)])


def test_export_refuses_outputs_before_the_work(tiny_hf: Path, tiny_onnx: Path, capsys) -> None:
    assert run(["export-mde", "--hf", str(tiny_hf), "--out", str(tiny_onnx)]) == 2
    assert "--force" in capsys.readouterr().err
    assert run(["export-mde", "--hf", str(tiny_hf), "--out", str(tiny_hf / "m.onnx")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "inside the input --hf" in err[0]


# ----------------------------------------------------------------------------- bad input
def _one_line(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("kinedepth-viz: error: "), err
    return err[0]


def test_onnx_of_another_architecture(tmp_path: Path, tiny_plane_recording: Path, capsys) -> None:
    path = tmp_path / "seq.onnx"  # a sequence model: (N, C, L) in, (N, C, L) out
    x = helper.make_tensor_value_info("x", TensorProto.FLOAT, ["n", 3, "length"])
    y = helper.make_tensor_value_info("y", TensorProto.FLOAT, ["n", 3, "length"])
    graph = helper.make_graph([helper.make_node("Relu", ["x"], ["y"])], "seq", [x], [y])
    onnx.save(helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)], ir_version=8), str(path))
    argv = ["eval", "--data", str(tiny_plane_recording), "--json", str(tmp_path / "e.json"), "--mde", f"onnx:{path}"]
    assert run(argv) == 1
    line = _one_line(capsys)
    assert f"{path}: model input 'x' has 3 dimensions" in line and "not a Depth Anything V2 export" in line


def test_checkpoint_folder_without_weights(tiny_hf: Path, tmp_path: Path, tiny_plane_recording: Path, capsys) -> None:
    folder = tmp_path / "no-weights"
    folder.mkdir()
    shutil.copy(tiny_hf / "config.json", folder)
    with pytest.raises(FileNotFoundError, match="model.safetensors: no such file"):
        HFDepthModel(folder)
    argv = ["eval", "--data", str(tiny_plane_recording), "--json", str(tmp_path / "e.json"), "--mde", f"hf:{folder}"]
    assert run(argv) == 1
    assert f"{folder / 'model.safetensors'}: no such file (the checkpoint's weights)" in _one_line(capsys)
    (folder / "pytorch_model.bin").write_bytes(b"\x80\x04pickle")
    with pytest.raises(ValueError, match="pickled weights are not loaded"):
        HFDepthModel(folder)
    with pytest.raises(FileNotFoundError, match="config.json: no such file"):
        HFDepthModel(tmp_path)


def test_checkpoint_of_another_shape_or_kind(tiny_hf: Path, tmp_path: Path) -> None:
    folder = tmp_path / "other"
    shutil.copytree(tiny_hf, folder)
    config = json.loads((folder / "config.json").read_text())
    (folder / "config.json").write_text(json.dumps({**config, "fusion_hidden_size": 48}))
    with pytest.raises(ValueError, match=f"{folder}"):  # the weights do not fit: never random-filled
        HFDepthModel(folder)
    (folder / "config.json").write_text(json.dumps({**config, "depth_estimation_type": "metric"}))
    with pytest.raises(ValueError, match="only relative models"):
        HFDepthModel(folder)
    (folder / "config.json").write_text(json.dumps({**config, "model_type": "dpt"}))
    with pytest.raises(ValueError, match="model_type 'dpt', expected 'depth_anything'"):
        HFDepthModel(folder)


def test_hub_name_is_looked_up_locally_only(tiny_hf: Path, tmp_path: Path, monkeypatch) -> None:
    def no_network(*args, **kwargs):
        raise AssertionError("a connection was attempted")

    monkeypatch.setattr(socket.socket, "connect", no_network)
    name = "depth-anything/Depth-Anything-V2-Small-hf"
    with pytest.raises(FileNotFoundError) as info:
        HFDepthModel(name, cache_dir=tmp_path / "empty-cache")
    msg = str(info.value)
    assert msg.startswith(f"{name}: no such folder") and "never downloaded" in msg
    assert f"hf download {name} --local-dir DIR" in msg and "\n" not in msg
    # the same name, present in a Hugging Face cache (the layout huggingface_hub writes): found there
    repo = tmp_path / "cache" / "models--depth-anything--Depth-Anything-V2-Small-hf"
    snapshot = repo / "snapshots" / ("0" * 40)
    shutil.copytree(tiny_hf, snapshot)
    (repo / "refs").mkdir()
    (repo / "refs" / "main").write_text("0" * 40)
    model = HFDepthModel(name, cache_dir=tmp_path / "cache")
    assert model.path == snapshot


def test_file_instead_of_folder_and_bad_device(tiny_hf: Path) -> None:
    with pytest.raises(NotADirectoryError, match="not a folder"):
        HFDepthModel(tiny_hf / "config.json")
    with pytest.raises(ValueError, match="device 'tpu0'"):
        HFDepthModel(tiny_hf, device="tpu0")
    if not torch.cuda.is_available():
        with pytest.raises(ValueError, match="CUDA is not available"):
            HFDepthModel(tiny_hf, device="cuda")


def test_missing_extra_names_it(monkeypatch, tiny_hf: Path) -> None:
    import builtins

    real_import = builtins.__import__

    def fake_import(name, *args, **kwargs):
        if name == "transformers" or name.startswith("transformers."):
            raise ImportError("No module named 'transformers'")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", fake_import)
    with pytest.raises(ImportError, match=r"needs the 'hf' extra: pip install 'kinedepth-viz\[hf\]'"):
        HFDepthModel(tiny_hf)


# ----------------------------------------------------------------------------- --mde on the command line
def test_model_spec_parsing(tiny_hf: Path, tiny_onnx: Path) -> None:
    assert parse_model_spec(f"hf:{tiny_hf}") == ModelSpec("hf", str(tiny_hf))
    assert parse_model_spec("onnx:m.onnx") == ModelSpec("onnx", "m.onnx")
    assert parse_model_spec(str(tiny_hf)).kind == "hf" and parse_model_spec(str(tiny_onnx)).kind == "onnx"
    assert parse_model_spec("not/there").kind == "onnx"
    with pytest.raises(ValueError, match="expected hf:PATH"):
        parse_model_spec("hf:")


def test_mde_flags(capsys) -> None:
    from kinedepth_viz.cli.main import build_parser

    base = ["eval", "--data", "d", "--json", "j"]
    assert build_parser().parse_args([*base, "--mde-onnx", "m"]).mde == ModelSpec("onnx", "m")
    assert build_parser().parse_args([*base, "--mde", "hf:x"]).mde == ModelSpec("hf", "x")
    assert run([*base, "--mde", "hf:x", "--mde-onnx", "m"]) == 2
    assert "not allowed with" in _one_line(capsys)
    live = ["serve-live", "0", "--calib", "c", "--joints-from", "j"]
    assert run(live) == 2
    assert "--mde" in _one_line(capsys)


def test_eval_with_hf_model(tiny_hf: Path, tiny_plane_recording: Path, tmp_path: Path) -> None:
    rec = tmp_path / "rec"
    shutil.copytree(tiny_plane_recording, rec)  # the cache goes beside it: not beside the shared fixture
    out = tmp_path / "e.json"
    argv = ["eval", "--data", str(rec), "--json", str(out), "--frames", "1", "--method", "kf", "--no-oracles"]
    assert run([*argv, "--no-progress", "--mde", f"hf:{tiny_hf}"]) == 0
    key = HFDepthModel(tiny_hf).cache_key
    assert key.startswith("hf-") and len(list((tmp_path / "rec.mde-cache" / key).glob("*.npz"))) == 1
    assert "kf" in json.loads(out.read_text())["methods"]
