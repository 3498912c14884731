"""Time per frame of the relative-depth paths, stage by stage, printed as JSON.

Two networks, as no weights can be downloaded here:

- a 3x3-conv stand-in (3->1 + ReLU, the ONNX test model's signature): ``inference`` is close to zero,
  so the numbers show the overhead of everything else (preprocessing to the 14-multiple input,
  onnxruntime's call, the upsampling back to the image); also times a cached frame (read from disk);
- the real Depth Anything V2 architecture at a tiny size (``kinedepth_viz.io.mde.tiny``: DINOv2 with 4
  layers of width 32, DPT head; seeded random weights) through both backends at 640x480:
  ``HFDepthModel`` (transformers) and ``OnnxDepthModel`` on its ``export-mde`` export. Its
  ``inference`` is dominated by the DPT head's full-resolution convolutions, not by the ViT, so it
  says little about ViT-S/B/L; pre- and postprocessing are the real ones.

Run: ``.venv/bin/python benchmarks/mde.py [--runs 20] [--threads N] [--no-real-arch]``
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import tempfile
import time
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import onnx
import onnxruntime
from onnx import TensorProto, helper, numpy_helper

from kinedepth_viz.io.mde.cache import DepthCache
from kinedepth_viz.io.mde.onnx import OnnxDepthModel
from kinedepth_viz.io.mde.tiny import build_tiny_depth_anything

if TYPE_CHECKING:
    from kinedepth_viz.io.mde.hf import HFDepthModel


def build_tiny_model(path: Path, *, hw: tuple[int, int] | None = None) -> Path:
    """Conv(3x3, 3->1, pad 1) -> ReLU -> Squeeze: input ``image`` (N,3,H,W), output ``depth`` (N,H,W)."""
    h, w = hw if hw is not None else ("height", "width")
    rng = np.random.default_rng(0)
    inits = [
        numpy_helper.from_array(rng.normal(size=(1, 3, 3, 3)).astype(np.float32) * 0.2, "W"),
        numpy_helper.from_array(np.array([0.3], np.float32), "B"),
        numpy_helper.from_array(np.array([1], np.int64), "axes"),
    ]
    nodes = [
        helper.make_node("Conv", ["image", "W", "B"], ["conv"], pads=[1, 1, 1, 1]),
        helper.make_node("Relu", ["conv"], ["relu"]),
        helper.make_node("Squeeze", ["relu", "axes"], ["depth"]),
    ]
    graph = helper.make_graph(
        nodes,
        "tiny_depth",
        [helper.make_tensor_value_info("image", TensorProto.FLOAT, ["batch", 3, h, w])],
        [helper.make_tensor_value_info("depth", TensorProto.FLOAT, ["batch", h, w])],
        initializer=inits,
    )
    onnx.save(helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)], ir_version=8), str(path))
    return path


def real_architecture_rows(d: Path, rgb: np.ndarray, runs: int, opts: object) -> list[dict]:
    """Both backends on the tiny real-architecture model at ``rgb``'s size (the export's time included)."""
    import torch

    from kinedepth_viz.io.mde.export import export_onnx
    from kinedepth_viz.io.mde.hf import HFDepthModel

    folder = build_tiny_depth_anything(d / "tiny-da-v2")
    t0 = time.perf_counter()
    export_onnx(folder, d / "tiny-da-v2.onnx")
    export_s = time.perf_counter() - t0
    rows = []
    for name, model in [
        ("tiny DA-V2, transformers (HFDepthModel)", HFDepthModel(folder, device="cpu")),
        ("tiny DA-V2, ONNX export (OnnxDepthModel)", OnnxDepthModel(d / "tiny-da-v2.onnx", session_options=opts)),
    ]:
        x = model.preprocess(rgb)
        row = {"model": name, "image": f"{rgb.shape[1]}x{rgb.shape[0]}", "network_input": f"{x.shape[3]}x{x.shape[2]}"}
        row.update(time_predict(model, rgb, runs))
        if isinstance(model, OnnxDepthModel):
            row["export_s"] = round(export_s, 1)
        else:
            row["torch_threads"] = torch.get_num_threads()
        rows.append(row)
    return rows


def time_predict(model: OnnxDepthModel | HFDepthModel, rgb: np.ndarray, runs: int) -> dict[str, float]:
    """Median per-stage times (ms) over ``runs`` calls, after two warm-up calls."""
    for _ in range(2):
        model.predict(rgb)
    samples: dict[str, list[float]] = {}
    for _ in range(runs):
        model.predict(rgb)
        for k, v in model.last_timings_ms.items():
            samples.setdefault(k, []).append(v)
    return {f"{k}_ms": round(statistics.median(v), 3) for k, v in samples.items()}


def time_cache_hit(model: OnnxDepthModel, rgb: np.ndarray, cache_dir: Path, runs: int) -> float:
    """Median ms to serve one frame from the cache (hash of the RGB + npz read)."""
    cache = DepthCache(cache_dir, model)
    cache.get(0, rgb)
    times = []
    for _ in range(runs):
        t0 = time.perf_counter()
        cache.get(0, rgb)
        times.append((time.perf_counter() - t0) * 1e3)
    return round(statistics.median(times), 3)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=20, help="timed calls per case (median reported)")
    parser.add_argument("--threads", type=int, default=0, help="onnxruntime intra-op threads (0: its default)")
    parser.add_argument(
        "--no-real-arch", action="store_true", help="skip the tiny real-architecture model (needs the 'hf' extra)"
    )
    parser.add_argument("--real-arch-runs", type=int, default=5, help="timed calls of the real-architecture model")
    args = parser.parse_args()
    opts = onnxruntime.SessionOptions()
    opts.intra_op_num_threads = args.threads
    rng = np.random.default_rng(0)
    load_before = os.getloadavg()[0]  # other processes on a shared machine inflate the medians
    results = []
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        dynamic = OnnxDepthModel(build_tiny_model(d / "dynamic.onnx"), session_options=opts)
        fixed = OnnxDepthModel(build_tiny_model(d / "fixed.onnx", hw=(518, 518)), session_options=opts)
        for name, model, (h, w) in [
            ("dynamic axes", dynamic, (480, 640)),
            ("fixed 518x518", fixed, (480, 640)),
            ("dynamic axes", dynamic, (1080, 1920)),
        ]:
            rgb = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
            h_in, w_in = model.input_size_for(h, w)
            row = {"model": name, "image": f"{w}x{h}", "network_input": f"{w_in}x{h_in}"}
            row.update(time_predict(model, rgb, args.runs))
            if (h, w) == (480, 640) and model is dynamic:
                row["cache_hit_ms"] = time_cache_hit(model, rgb, d / "cache", args.runs)
            results.append(row)
        if not args.no_real_arch:
            rgb = rng.integers(0, 256, (480, 640, 3), dtype=np.uint8)
            results += real_architecture_rows(d, rgb, args.real_arch_runs, opts)
    print(
        json.dumps(
            {
                "benchmark": "mde_onnx_overhead",
                "runs": args.runs,
                "ort_intra_op_threads": args.threads,
                "statistic": "median",
                "note": "3x3-conv stand-in: the overhead around a real Depth Anything V2; tiny DA-V2: the real "
                "architecture at 4 layers of width 32 (random weights), both backends",
                "onnxruntime": onnxruntime.__version__,
                "providers": dynamic._session.get_providers(),
                "cpu": platform.processor() or platform.machine(),
                "cpu_count": os.cpu_count(),
                "load_average_1min_before_after": [round(load_before, 2), round(os.getloadavg()[0], 2)],
                "results": results,
            },
            indent=2,
        )
    )


if __name__ == "__main__":
    main()
