"""A transformers Depth Anything V2 checkpoint exported to ONNX with dynamic height and width, checked
(``kinedepth-viz export-mde``): what ``OnnxDepthModel`` runs at any image size.

Recipe: ``torch.onnx.export(..., dynamo=True, dynamic_shapes=...)`` (the ``torch.export`` exporter;
onnxscript translates the graph). Two things make the height and width stay symbolic:

- the legacy TorchScript exporter (``dynamic_axes``) records the sizes Python computes while tracing,
  so the DPT head's final resize becomes a constant: a 518x518 input comes out at the trace size;
- with ``torch.export``, transformers' head computes that size as ``int(patch_height * patch_size)``,
  and ``int()`` of a symbolic size specialises it to the trace value. During the export the head is
  swapped for ``_SymbolicSizeHead``, the same layers and operations with the size left symbolic.

The trace input is non-square and not 518x518, so DINOv2's position embeddings are always
interpolated (at 518x518 transformers skips the interpolation, a branch the trace would freeze).
Every export is then run with onnxruntime at sizes other than the trace size and compared with the
original PyTorch model; a file that does not match is never written.
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import os
import warnings
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..outputs import atomic_path
from .hf import check_model_dir, first_line, import_hf, load_checkpoint, resolve_model_dir

TRACE_SIZE = (420, 560)
"""(h, w) of the trace input: non-square, and no image's usual network input (518 on the short side),
so that a run at any real size shows whether the sizes stayed dynamic."""
CHECK_SIZES = ((518, 518), (364, 266))
"""(h, w) the export is verified at, neither the trace size: square (the position-embedding branch
the trace avoided) and a small portrait one (cheap on a large model)."""
REL_TOL = 1e-4
"""Largest |ONNX - PyTorch| accepted, relative to the largest |PyTorch| output (float32 rounding of a
different operation order is ~1e-6 relative; a wrong resize or a frozen size is O(1))."""
OPSET = 18


@dataclasses.dataclass(frozen=True)
class ExportCheck:
    """One verification run of an exported file."""

    input_hw: tuple[int, int]
    """(h, w) of the network input."""
    output_hw: tuple[int, int]
    """(h, w) of the ONNX output (equal to the input's for a Depth Anything V2 with multiple-of-14 sides)."""
    max_rel_err: float
    """max |ONNX - PyTorch| / max |PyTorch|."""


@dataclasses.dataclass(frozen=True)
class ExportResult:
    """What ``export_onnx`` wrote and how it was checked."""

    path: Path
    """The ONNX file (one file, weights inside)."""
    source: Path
    """The checkpoint folder."""
    checks: tuple[ExportCheck, ...]
    """One per verified size."""

    def to_json(self) -> dict[str, Any]:
        """JSON-ready dict."""
        return {
            "path": str(self.path),
            "source": str(self.source),
            "checks": [dataclasses.asdict(c) for c in self.checks],
        }


def _symbolic_size_head(torch: Any, head: Any) -> Any:
    """A module running ``head``'s own layers like ``DepthAnythingDepthEstimationHead.forward``, without ``int()``."""
    nn = torch.nn

    class _SymbolicSizeHead(nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.head = head

        def forward(self, hidden_states: list[Any], patch_height: Any, patch_width: Any) -> Any:
            h = self.head
            x = h.conv1(hidden_states[h.head_in_index])
            size = (patch_height * h.patch_size, patch_width * h.patch_size)
            x = nn.functional.interpolate(x, size, mode="bilinear", align_corners=True)
            x = h.activation2(h.conv3(h.activation1(h.conv2(x)))) * h.max_depth
            return x.squeeze(dim=1)

    return _SymbolicSizeHead()


@contextlib.contextmanager
def _swapped_head(torch: Any, model: Any) -> Iterator[None]:
    original = model.head
    model.head = _symbolic_size_head(torch, original)
    try:
        yield
    finally:
        model.head = original


@contextlib.contextmanager
def _quiet_exporter() -> Iterator[None]:
    """Without the exporter's notes that do not concern this model ("torchvision is not installed.
    Skipping torchvision::nms", a FutureWarning of torch's own pytree use)."""
    logger = logging.getLogger("torch.onnx._internal.exporter._registration")
    level = logger.level
    logger.setLevel(logging.ERROR)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", FutureWarning)
            yield
    finally:
        logger.setLevel(level)


def _wrapper(torch: Any, model: Any) -> Any:
    class _PixelsToDepth(torch.nn.Module):
        """``pixel_values`` (1, 3, H, W) -> ``predicted_depth`` (1, H, W): one tensor in, one out."""

        def __init__(self) -> None:
            super().__init__()
            self.model = model

        def forward(self, pixel_values: Any) -> Any:
            return self.model(pixel_values=pixel_values).predicted_depth

    return _PixelsToDepth().eval()


def _run_torch(torch: Any, model: Any, x: np.ndarray) -> np.ndarray:
    with torch.inference_mode():
        return model(pixel_values=torch.from_numpy(x)).predicted_depth.numpy()


def verify_export(
    onnx_path: str | os.PathLike[str], torch_model: Any, sizes: Sequence[tuple[int, int]] = CHECK_SIZES
) -> tuple[ExportCheck, ...]:
    """Runs the file with onnxruntime at each size and compares with the PyTorch model.

    Raises:
        ValueError: an output of the wrong size, or further than ``REL_TOL`` from PyTorch's.
    """
    import onnxruntime as ort

    torch, _ = import_hf()
    session = ort.InferenceSession(str(onnx_path), providers=["CPUExecutionProvider"])
    name = session.get_inputs()[0].name
    rng = np.random.default_rng(0)
    checks = []
    for h, w in sizes:
        x = rng.normal(size=(1, 3, h, w)).astype(np.float32)
        got = session.run(None, {name: x})[0]
        want = _run_torch(torch, torch_model, x)
        if got.shape != want.shape:
            raise ValueError(
                f"the export's output for a {w}x{h} (W x H) input is {got.shape}, PyTorch's {want.shape}: "
                "the height and width did not stay dynamic"
            )
        err = float(np.abs(got - want).max() / max(float(np.abs(want).max()), 1e-30))
        if not err <= REL_TOL:
            raise ValueError(
                f"the export differs from PyTorch at {w}x{h} (W x H) by {err:.3g} (relative; limit {REL_TOL})"
            )
        checks.append(ExportCheck((h, w), (int(got.shape[-2]), int(got.shape[-1])), err))
    return tuple(checks)


def export_onnx(
    model_dir: str | os.PathLike[str],
    out: str | os.PathLike[str],
    *,
    trace_size: tuple[int, int] = TRACE_SIZE,
    check_sizes: Sequence[tuple[int, int]] = CHECK_SIZES,
) -> ExportResult:
    """Exports a local Depth Anything V2 checkpoint to one ONNX file with dynamic height and width.

    The input is ``pixel_values`` (1, 3, H, W) float32, the output ``predicted_depth`` (1, H, W); sides
    are meant to be multiples of 14 (the preprocessing makes them so). The file is written atomically,
    only after ``verify_export`` passed; the caller checks the output path first (``io.outputs.check_output``).

    Args:
        model_dir: the checkpoint folder (``HFDepthModel``'s rules: local files only).
        out: the ONNX file to write.
        trace_size: (h, w) of the example input the graph is captured with.
        check_sizes: (h, w) sizes the file is verified at.

    Returns:
        The file and its checks.
    """
    torch, _ = import_hf()
    import onnx

    source = resolve_model_dir(model_dir)
    config = check_model_dir(source)
    model = load_checkpoint(source, torch)
    x = torch.zeros((1, 3, *trace_size), dtype=torch.float32)
    dims = {2: torch.export.Dim("height", min=28, max=8192), 3: torch.export.Dim("width", min=28, max=8192)}
    try:
        with _swapped_head(torch, model), _quiet_exporter():
            program = torch.onnx.export(
                _wrapper(torch, model),
                (x,),
                input_names=["pixel_values"],
                output_names=["predicted_depth"],
                dynamo=True,
                dynamic_shapes={"pixel_values": dims},
                opset_version=OPSET,
                verbose=False,
            )
    except Exception as e:  # torch.export's errors run over many lines: the first says what
        raise ValueError(f"{source}: ONNX export failed: {first_line(e)}") from None
    proto = program.model_proto
    meta = {
        "kinedepth_viz.source": "transformers DepthAnythingForDepthEstimation",
        "kinedepth_viz.input_size": "dynamic (multiples of 14)",
        "kinedepth_viz.output": "relative disparity, larger = nearer",
        "kinedepth_viz.backbone_hidden_size": str((config.get("backbone_config") or {}).get("hidden_size", "")),
    }
    for key, value in meta.items():
        proto.metadata_props.add(key=key, value=value)
    out = Path(out)
    with atomic_path(out) as tmp:
        onnx.save_model(proto, str(tmp))  # one file: the weights are inside (DA-V2 Large is ~1.3 GB < 2 GB)
        try:
            checks = verify_export(tmp, model, check_sizes)
        except ValueError as e:
            raise ValueError(f"{source}: {e}; nothing written") from None
    return ExportResult(out, source, checks)
