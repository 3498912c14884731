"""Relative monocular depth: Depth Anything V2 exported to ONNX, run with onnxruntime.

Stage "RelativeDepthModel" of the data flow (DESIGN.md): a Frame that arrives without ``depth_rel``
gets one here. The pre- and post-processing replicate the official pipeline of Depth-Anything-V2
(``DepthAnythingV2.image2tensor`` / ``infer_image`` and ``util/transform.py``):

1. RGB uint8 -> float, /255;
2. resize with cubic interpolation keeping the aspect ratio so that both sides are >= 518 and
   multiples of 14 (``Resize(518, 518, keep_aspect_ratio=True, ensure_multiple_of=14,
   resize_method='lower_bound')``); a model exported with fixed spatial axes is fed its own size;
3. normalise with the ImageNet mean/std, HWC -> CHW float32, batch of 1;
4. the network output (1, h, w) is resized bilinearly (``align_corners=True``, as the official
   ``F.interpolate`` call) back to the image size.

The output is affine-invariant disparity (larger = nearer), named ``depth_rel``.

``DepthCache`` / ``cached_relative_depth`` store the per-frame output beside a recording, keyed by
the model file's SHA-256, so a recording with only RGB pays for the network once.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import tempfile
import time
from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path
from typing import Protocol, runtime_checkable

import cv2
import numpy as np

from ...core.types import Frame

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
INPUT_SIZE = 518
"""Target lower bound of the network input's sides (the official ``input_size``)."""
PATCH = 14
"""ViT patch size: the network input's sides must be multiples of it."""

_KNOWN_OUTPUT_NAMES = ("depth", "predicted_depth")
_CACHE_FORMAT = 1


@runtime_checkable
class RelativeDepthModel(Protocol):
    """Anything that maps an RGB image to relative depth (disparity, larger = nearer)."""

    @property
    def cache_key(self) -> str:
        """Short string identifying the model's weights (used as the cache folder name)."""
        ...

    def predict(self, rgb: np.ndarray) -> np.ndarray:
        """(H, W, 3) uint8 RGB -> (H, W) float32 relative depth."""
        ...


def official_input_size(
    height: int, width: int, *, target: int = INPUT_SIZE, multiple: int = PATCH
) -> tuple[int, int]:
    """Network input size (h_in, w_in) for an image, per the official ``Resize`` rule.

    ``lower_bound`` with ``keep_aspect_ratio``: one scale ``max(target/h, target/w)`` for both sides,
    then each side rounded to the nearest multiple (numpy's round, half to even), and rounded up
    instead when rounding would fall below ``target``.

    Args:
        height: image height in pixels.
        width: image width in pixels.
        target: lower bound of both sides.
        multiple: both sides are multiples of it.

    Returns:
        (h_in, w_in) in pixels.
    """
    if height <= 0 or width <= 0:
        raise ValueError(f"image size must be positive, got {height}x{width}")
    scale = max(target / height, target / width)

    def constrain(x: float) -> int:
        y = int(np.round(x / multiple) * multiple)
        if y < target:
            y = int(np.ceil(x / multiple) * multiple)
        return y

    return constrain(scale * height), constrain(scale * width)


def _resize_bilinear_align_corners(d: np.ndarray, height: int, width: int) -> np.ndarray:
    """Bilinear resize of a (h, w) map with ``align_corners=True`` (torch's F.interpolate).

    cv2.resize uses half-pixel centres (align_corners=False) and cv2.remap quantises the
    sub-pixel weights to 1/32, so neither reproduces the official postprocessing; this separable
    gather is exact and costs about as much.
    """
    h, w = d.shape
    if (h, w) == (height, width):
        return d.astype(np.float32, copy=True)

    def axis(n_in: int, n_out: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if n_out == 1 or n_in == 1:
            src = np.zeros(n_out, dtype=np.float64)
        else:
            src = np.arange(n_out, dtype=np.float64) * ((n_in - 1) / (n_out - 1))
        i0 = np.clip(np.floor(src).astype(np.intp), 0, max(n_in - 2, 0))
        i1 = np.minimum(i0 + 1, n_in - 1)
        return i0, i1, (src - i0).astype(np.float32)

    y0, y1, wy = axis(h, height)
    x0, x1, wx = axis(w, width)
    d = d.astype(np.float32, copy=False)
    rows = d[y0] * (1.0 - wy)[:, None] + d[y1] * wy[:, None]
    return rows[:, x0] * (1.0 - wx) + rows[:, x1] * wx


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
            self._session = ort.InferenceSession(str(self.path), sess_options=session_options, providers=list(providers))
        except Exception as e:  # onnxruntime raises its own pybind exception types
            first = (str(e).strip().splitlines() or [type(e).__name__])[0]
            raise ValueError(f"cannot load ONNX model {self.path}: {first}") from e
        self._sha256: str | None = None
        self.last_timings_ms: dict[str, float] = {}
        self._validate_signature()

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
            raise ValueError(
                f"model input {inp.name!r} has {c} channel{'s' if c != 1 else ''}, expected 3"
            )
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
                raise ValueError(f"model output {out.name!r} has shape {oshape} with {oc} channels, expected (N, H, W) or (N, 1, H, W)")
        elif len(oshape) != 3:
            raise ValueError(f"model output {out.name!r} has {len(oshape)} dimensions {oshape}, expected (N, H, W) or (N, 1, H, W)")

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
        h_in, w_in = self.input_size_for(rgb.shape[0], rgb.shape[1])
        # Cubic resize overshoots, so it runs on floats (as the official code, after /255). float64 as
        # there: OpenCV's float32 cubic path differs by up to ~0.01 grey levels, for ~2 ms less at
        # 640x480. Scaling and normalisation are affine per channel and commute with the resize (its
        # weights sum to 1), so they are folded into one multiply-add after it.
        img = rgb.astype(np.float64)
        if (h_in, w_in) != rgb.shape[:2]:
            img = cv2.resize(img, (w_in, h_in), interpolation=cv2.INTER_CUBIC)
        std = np.asarray(IMAGENET_STD, dtype=np.float64)
        gain = 1.0 / (255.0 * std)
        offset = -np.asarray(IMAGENET_MEAN, dtype=np.float64) / std
        chw = np.empty((1, 3, h_in, w_in), dtype=np.float32)
        for c in range(3):
            chw[0, c] = img[:, :, c] * gain[c] + offset[c]
        return chw

    def postprocess(self, out: np.ndarray, size: tuple[int, int]) -> np.ndarray:
        """Network output (1, h, w) or (1, 1, h, w) -> (H, W) float32 at the image ``size`` = (H, W)."""
        out = np.asarray(out)
        if out.ndim == 4 and out.shape[:2] == (1, 1):
            d = out[0, 0]
        elif out.ndim == 3 and out.shape[0] == 1:
            d = out[0]
        else:
            raise ValueError(f"model output {self.output_name!r} has shape {out.shape}, expected (1, h, w) or (1, 1, h, w)")
        return _resize_bilinear_align_corners(d.astype(np.float32, copy=False), int(size[0]), int(size[1]))

    def infer(self, x: np.ndarray) -> np.ndarray:
        """Runs the network on a preprocessed (1, 3, h_in, w_in) input; returns its raw output."""
        return self._session.run([self.output_name], {self.input_name: x.astype(self._input_dtype, copy=False)})[0]

    def predict(self, rgb: np.ndarray) -> np.ndarray:
        """(H, W, 3) uint8 RGB -> (H, W) float32 relative depth (disparity, larger = nearer).

        Per-stage times are left in ``last_timings_ms``.
        """
        t0 = time.perf_counter()
        x = self.preprocess(rgb)
        t1 = time.perf_counter()
        out = self.infer(x)
        t2 = time.perf_counter()
        depth_rel = self.postprocess(out, rgb.shape[:2])
        t3 = time.perf_counter()
        self.last_timings_ms = {
            "preprocess": (t1 - t0) * 1e3,
            "inference": (t2 - t1) * 1e3,
            "postprocess": (t3 - t2) * 1e3,
            "total": (t3 - t0) * 1e3,
        }
        return depth_rel

    def __repr__(self) -> str:
        size = "dynamic" if self.fixed_size is None else f"{self.fixed_size[0]}x{self.fixed_size[1]}"
        return (
            f"OnnxDepthModel({str(self.path)!r}, input={self.input_name!r} ({size}), "
            f"output={self.output_name!r}, providers={self._session.get_providers()})"
        )


# --- Cache of per-frame relative depth -------------------------------------------------------


def default_cache_dir(recording_dir: str | os.PathLike[str]) -> Path:
    """``<recording>.mde-cache``: beside the recording, so the recording itself is never modified."""
    rec = Path(recording_dir)
    return rec.parent / f"{rec.name}.mde-cache"


def _rgb_digest(rgb: np.ndarray) -> str:
    # Guards against a recording regenerated in place: a cached map is reused only for the same pixels.
    h = hashlib.blake2b(digest_size=16)
    h.update(repr(rgb.shape).encode())
    h.update(np.ascontiguousarray(rgb).tobytes())
    return h.hexdigest()


class DepthCache:
    """Relative depth per frame, stored as ``<cache_dir>/<model.cache_key>/<index:06d>.npz``.

    Each file holds ``depth_rel`` (H, W) float32 and a digest of the RGB it came from; a file whose
    digest, shape or content does not match is recomputed and overwritten. Writes are atomic
    (temporary file + rename), so an interrupted run leaves no half-written entry.

    Attributes:
        root: the model's folder inside ``cache_dir``.
        hits, misses: counts of frames served from disk / computed by the model.
    """

    def __init__(self, cache_dir: str | os.PathLike[str], model: RelativeDepthModel) -> None:
        """Args:
        cache_dir: the cache folder (e.g. ``default_cache_dir(recording_dir)``); created on demand.
        model: the model; its ``cache_key`` names the sub-folder, so another model never reuses it.
        """
        self.model = model
        self.root = Path(cache_dir) / model.cache_key
        self.hits = 0
        self.misses = 0

    def path_for(self, index: int) -> Path:
        """File of frame ``index``."""
        return self.root / f"{int(index):06d}.npz"

    def _load(self, index: int, digest: str, shape: tuple[int, int]) -> np.ndarray | None:
        path = self.path_for(index)
        if not path.is_file():
            return None
        try:
            with np.load(path, allow_pickle=False) as f:
                if str(f["rgb_digest"]) != digest:
                    return None
                depth_rel = f["depth_rel"]
        except Exception:  # a corrupt entry is a miss, not an error: it gets rewritten
            return None
        if depth_rel.shape != shape or depth_rel.dtype != np.float32:
            return None
        return depth_rel

    def _store(self, index: int, digest: str, depth_rel: np.ndarray) -> None:
        if not self.root.is_dir():
            self.root.mkdir(parents=True, exist_ok=True)
            meta = {
                "format": _CACHE_FORMAT,
                "model": str(getattr(self.model, "path", type(self.model).__name__)),
                "sha256": getattr(self.model, "sha256", None),
                "cache_key": self.model.cache_key,
            }
            (self.root / "meta.json").write_text(json.dumps(meta, indent=2) + "\n")
        fd, tmp = tempfile.mkstemp(dir=self.root, prefix=".tmp-", suffix=".npz")
        try:
            with os.fdopen(fd, "wb") as f:
                np.savez(f, depth_rel=depth_rel, rgb_digest=np.array(digest))
            os.replace(tmp, self.path_for(index))
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise

    def get(self, index: int, rgb: np.ndarray) -> np.ndarray:
        """(H, W) float32 relative depth of frame ``index`` with image ``rgb``: from disk, else computed and stored."""
        rgb = np.asarray(rgb)
        digest = _rgb_digest(rgb)
        cached = self._load(index, digest, rgb.shape[:2])
        if cached is not None:
            self.hits += 1
            return cached
        depth_rel = np.asarray(self.model.predict(rgb), dtype=np.float32)
        if depth_rel.shape != rgb.shape[:2]:
            raise ValueError(f"frame {index}: model returned shape {depth_rel.shape}, expected {rgb.shape[:2]}")
        self._store(index, digest, depth_rel)
        self.misses += 1
        return depth_rel


def cached_relative_depth(
    frames: Iterable[tuple[int, np.ndarray]],
    model: RelativeDepthModel,
    *,
    cache_dir: str | os.PathLike[str],
) -> Iterator[tuple[int, np.ndarray]]:
    """Relative depth of each frame, computed once per model and re-used from ``cache_dir`` afterwards.

    Args:
        frames: (index, rgb (H, W, 3) uint8) pairs, e.g. from a recording with only RGB.
        model: the relative depth model (e.g. ``OnnxDepthModel``).
        cache_dir: the cache folder, typically ``default_cache_dir(recording_dir)``.

    Yields:
        (index, depth_rel (H, W) float32), lazily, in the order of ``frames``.
    """
    cache = DepthCache(cache_dir, model)
    for index, rgb in frames:
        yield index, cache.get(index, rgb)


def with_relative_depth(frame: Frame, cache: DepthCache) -> Frame:
    """``frame`` itself if it has ``depth_rel``, else a copy with it filled in from ``cache``."""
    if frame.depth_rel is not None:
        return frame
    return dataclasses.replace(frame, depth_rel=cache.get(frame.index, frame.rgb))


def recording_relative_depth(
    recording_dir: str | os.PathLike[str],
    model: RelativeDepthModel,
    *,
    cache_dir: str | os.PathLike[str] | None = None,
) -> Iterator[tuple[int, np.ndarray]]:
    """Model relative depth of every frame of a recording (``kinedepth_viz.io.recording.reader``), cached.

    The recording is read, never written; any stored ``depth_rel`` is ignored (this is the model's).

    Args:
        recording_dir: a recording directory.
        model: the relative depth model.
        cache_dir: default ``default_cache_dir(recording_dir)`` (``<recording>.mde-cache``).

    Yields:
        (index, depth_rel (H, W) float32) for each frame in order.
    """
    from ..recording.reader import Recording

    rec = Recording.open(recording_dir)
    frames = ((i, rec[i].rgb) for i in range(len(rec)))
    yield from cached_relative_depth(
        frames, model, cache_dir=default_cache_dir(recording_dir) if cache_dir is None else cache_dir
    )
