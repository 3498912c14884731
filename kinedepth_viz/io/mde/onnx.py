"""Depth Anything V2 exported to ONNX, run with onnxruntime (stage "RelativeDepthModel" of the data flow):
a Frame that arrives without ``depth_rel`` gets one here, with the official processing of ``base``."""

from __future__ import annotations

import hashlib
import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from .base import official_input_size, official_preprocess, resize_align_corners, timed_stages

_KNOWN_OUTPUT_NAMES = ("depth", "predicted_depth")


def _dim(value: object) -> int | None:
    """A fixed ONNX dimension as int; None for symbolic / unknown ones."""
    return value if isinstance(value, int) and value > 0 else None


class OnnxDepthModel:
    """Depth Anything V2 (or any model with its signature) exported to ONNX.

    Accepted signature: exactly one input, a float tensor (N, 3, H, W) with N fixed to 1 or
    dynamic and H, W both fixed or both dynamic; an output (N, H, W) or (N, 1, H, W). The input and
    output names are read from the session (``image``/``depth``, ``pixel_values``/``predicted_depth``
    or anything else).

    Attributes:
        path: the model file.
        input_name, output_name: tensor names in the graph.
        fixed_size: (h_in, w_in) for a model with fixed spatial axes, else None.
        last_timings_ms: per-stage wall times of the last ``predict`` call, in milliseconds:
            keys ``preprocess``, ``inference``, ``postprocess``, ``total``.
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        providers: Sequence[str] | None = None,
        session_options: object | None = None,
    ) -> None:
        """Loads and validates the model.

        Args:
            path: an ONNX file.
            providers: onnxruntime execution providers, in order of preference; default CUDA when
                onnxruntime offers it, else CPU.
            session_options: an ``onnxruntime.SessionOptions`` (threads, graph optimisation level).

        Raises:
            FileNotFoundError: no file at ``path``.
            ValueError: the file is not a loadable ONNX model, or its signature is not the one above.
        """
        import onnxruntime as ort  # heavy import kept out of ``import kinedepth_viz``

        self.path = Path(path)
        if not self.path.is_file():
            raise FileNotFoundError(f"ONNX model not found: {self.path}")
        if providers is None:
            available = ort.get_available_providers()
            providers = ["CPUExecutionProvider"]
            if "CUDAExecutionProvider" in available:
                providers = ["CUDAExecutionProvider", "CPUExecutionProvider"]
        try:
            self._session = ort.InferenceSession(
                str(self.path), sess_options=session_options, providers=list(providers)
            )
        except Exception as e:  # onnxruntime raises its own pybind exception types
            first = (str(e).strip().splitlines() or [type(e).__name__])[0]
            raise ValueError(f"cannot load ONNX model {self.path}: {first}") from e
        self._sha256: str | None = None
        self.last_timings_ms: dict[str, float] = {}
        try:
            self._validate_signature()
        except ValueError as e:  # a file of another architecture: the message names the file
            raise ValueError(f"{self.path}: {e} (not a Depth Anything V2 export?)") from None

    def _validate_signature(self) -> None:
        inputs = self._session.get_inputs()
        if len(inputs) != 1:
            names = ", ".join(repr(i.name) for i in inputs)
            raise ValueError(f"model has {len(inputs)} inputs ({names}), expected exactly 1 image input")
        inp = inputs[0]
        self.input_name: str = inp.name
        if inp.type not in ("tensor(float)", "tensor(float16)"):
            raise ValueError(f"model input {inp.name!r} has type {inp.type}, expected tensor(float)")
        self._input_dtype = np.float16 if inp.type == "tensor(float16)" else np.float32
        shape = list(inp.shape)
        if len(shape) != 4:
            raise ValueError(f"model input {inp.name!r} has {len(shape)} dimensions {shape}, expected 4 (N, 3, H, W)")
        n, c, h, w = (_dim(s) for s in shape)
        if c is not None and c != 3:
            raise ValueError(f"model input {inp.name!r} has {c} channel{'s' if c != 1 else ''}, expected 3")
        if n is not None and n != 1:
            raise ValueError(f"model input {inp.name!r} has fixed batch size {n}, expected 1 or dynamic")
        if (h is None) != (w is None):
            raise ValueError(
                f"model input {inp.name!r} has shape {shape}: height and width must be both fixed or both dynamic"
            )
        self.fixed_size: tuple[int, int] | None = (h, w) if h is not None and w is not None else None

        outputs = self._session.get_outputs()
        if len(outputs) == 1:
            out = outputs[0]
        else:
            named = [o for o in outputs if o.name in _KNOWN_OUTPUT_NAMES]
            if len(named) != 1:
                names = ", ".join(repr(o.name) for o in outputs)
                raise ValueError(
                    f"model has {len(outputs)} outputs ({names}) and none unambiguously named "
                    f"{' or '.join(_KNOWN_OUTPUT_NAMES)}"
                )
            out = named[0]
        self.output_name: str = out.name
        oshape = list(out.shape)
        if len(oshape) == 4:
            oc = _dim(oshape[1])
            if oc is not None and oc != 1:
                raise ValueError(
                    f"model output {out.name!r} has shape {oshape} with {oc} channels, expected (N, H, W) or (N, 1, H, W)"
                )
        elif len(oshape) != 3:
            raise ValueError(
                f"model output {out.name!r} has {len(oshape)} dimensions {oshape}, expected (N, H, W) or (N, 1, H, W)"
            )

    @property
    def sha256(self) -> str:
        """Hex SHA-256 of the model file (computed once, on first use)."""
        if self._sha256 is None:
            digest = hashlib.sha256()
            with open(self.path, "rb") as f:
                for block in iter(lambda: f.read(1 << 20), b""):
                    digest.update(block)
            self._sha256 = digest.hexdigest()
        return self._sha256

    @property
    def cache_key(self) -> str:
        """First 16 hex digits of the model file's SHA-256."""
        return self.sha256[:16]

    def input_size_for(self, height: int, width: int) -> tuple[int, int]:
        """Network input size (h_in, w_in) for an image: the model's own if fixed, else the official rule."""
        if self.fixed_size is not None:
            return self.fixed_size
        return official_input_size(height, width)

    def preprocess(self, rgb: np.ndarray) -> np.ndarray:
        """(H, W, 3) uint8 RGB -> (1, 3, h_in, w_in) float32 normalised network input."""
        rgb = np.asarray(rgb)
        if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
            raise ValueError(f"rgb must be (H, W, 3) uint8, got {rgb.shape} {rgb.dtype}")
        return official_preprocess(rgb, *self.input_size_for(rgb.shape[0], rgb.shape[1]))

    def postprocess(self, out: np.ndarray, size: tuple[int, int]) -> np.ndarray:
        """Network output (1, h, w) or (1, 1, h, w) -> (H, W) float32 at the image ``size`` = (H, W)."""
        out = np.asarray(out)
        if out.ndim == 4 and out.shape[:2] == (1, 1):
            d = out[0, 0]
        elif out.ndim == 3 and out.shape[0] == 1:
            d = out[0]
        else:
            raise ValueError(
                f"model output {self.output_name!r} has shape {out.shape}, expected (1, h, w) or (1, 1, h, w)"
            )
        return resize_align_corners(d.astype(np.float32, copy=False), int(size[0]), int(size[1]))

    def infer(self, x: np.ndarray) -> np.ndarray:
        """Runs the network on a preprocessed (1, 3, h_in, w_in) input; returns its raw output."""
        return self._session.run([self.output_name], {self.input_name: x.astype(self._input_dtype, copy=False)})[0]

    def predict(self, rgb: np.ndarray) -> np.ndarray:
        """(H, W, 3) uint8 RGB -> (H, W) float32 relative depth (disparity, larger = nearer).

        Per-stage times are left in ``last_timings_ms``.
        """
        depth_rel, self.last_timings_ms = timed_stages(self, rgb)
        return depth_rel

    def __repr__(self) -> str:
        size = "dynamic" if self.fixed_size is None else f"{self.fixed_size[0]}x{self.fixed_size[1]}"
        return (
            f"OnnxDepthModel({str(self.path)!r}, input={self.input_name!r} ({size}), "
            f"output={self.output_name!r}, providers={self._session.get_providers()})"
        )
