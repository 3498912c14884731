"""Depth Anything V2 through Hugging Face ``transformers`` (the ``[hf]`` extra), from local files only
(stage "RelativeDepthModel" of the data flow, beside ``onnx``).

A checkpoint is a folder as ``save_pretrained`` writes it and ``hf download NAME --local-dir DIR``
fetches it: ``config.json`` (``model_type`` ``depth_anything``, ``depth_estimation_type`` ``relative``),
``model.safetensors`` (or sharded ``model.safetensors.index.json``) and, usually,
``preprocessor_config.json``. Nothing is ever downloaded: a folder is read as it is; a hub name
(``depth-anything/Depth-Anything-V2-Small-hf``) is looked up in the local Hugging Face cache only
(``local_files_only=True`` everywhere, the semantics of ``HF_HUB_OFFLINE=1``), and a clear error says
how to fetch it on a connected machine when it is not there.

Processing (docs/depth_models.md):

- with ``preprocessor_config.json``: the checkpoint's own image processor (``AutoImageProcessor``,
  PIL backend: the reference implementation, and the same numbers whether or not torchvision is
  installed). Its resize rule is DPT's "scale as little as possible", which differs from the
  official ``lower_bound`` rule of ``base.official_input_size`` for images smaller than 518 on one
  side (a 333x250 image is fed at 518x392, not 686x518) and it resizes in uint8;
- without one: the official Depth Anything V2 preprocessing of ``base`` (as ``OnnxDepthModel``).

The output is resized back to the image with the official bilinear ``align_corners=True`` upsampling
(``base.resize_align_corners``), as in ``OnnxDepthModel``; transformers' own
``post_process_depth_estimation`` uses bicubic ``align_corners=False`` instead.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from .base import official_input_size, official_preprocess, resize_align_corners, timed_stages

HF_EXTRA = "needs the 'hf' extra: pip install 'kinedepth-viz[hf]'"
"""The one-line hint when torch / transformers are missing."""
WEIGHT_FILES = ("model.safetensors", "model.safetensors.index.json")
"""Weight files accepted in a checkpoint folder (safetensors only: pickled ``pytorch_model.bin`` is refused)."""
PREPROCESSOR_FILE = "preprocessor_config.json"


def import_hf() -> tuple[Any, Any]:
    """``(torch, transformers)``, or an ImportError naming the ``[hf]`` extra."""
    try:
        import torch
        import transformers
    except ImportError as e:
        raise ImportError(f"the transformers depth model {HF_EXTRA} ({e})") from None
    return torch, transformers


def _looks_like_hub_name(text: str) -> bool:
    parts = text.split("/")
    return len(parts) == 2 and all(parts) and not text.startswith((".", "~")) and "\\" not in text


def resolve_model_dir(path_or_name: str | os.PathLike[str], *, cache_dir: str | os.PathLike[str] | None = None) -> Path:
    """The checkpoint folder: ``path_or_name`` itself, or a hub name's snapshot in the local cache.

    Args:
        path_or_name: a folder, or a hub name such as ``depth-anything/Depth-Anything-V2-Small-hf``.
        cache_dir: the Hugging Face cache to look a name up in (default: huggingface_hub's, ``HF_HUB_CACHE``).

    Raises:
        FileNotFoundError: no such folder and no such name in the local cache (never downloaded).
        NotADirectoryError: ``path_or_name`` is a file.
    """
    text = str(path_or_name)
    path = Path(text).expanduser()
    if path.is_dir():
        return path
    if path.exists():
        raise NotADirectoryError(
            f"{path}: not a folder; a transformers checkpoint is a folder with config.json and model.safetensors"
        )
    if _looks_like_hub_name(text):
        try:
            from huggingface_hub import snapshot_download

            # local_files_only: the cache or nothing; no request leaves the machine.
            return Path(snapshot_download(text, cache_dir=cache_dir, local_files_only=True))
        except Exception:  # not cached (LocalEntryNotFoundError), or no huggingface_hub: the error below
            pass
        raise FileNotFoundError(
            f"{text}: no such folder, and not in the local Hugging Face cache; models are read from local "
            f"files only, never downloaded: on a connected machine run "
            f"'hf download {text} --local-dir DIR' (older huggingface_hub: huggingface-cli download), "
            "copy DIR here and pass hf:DIR"
        )
    raise FileNotFoundError(f"{text}: no such folder (a transformers checkpoint folder was expected)")


def check_model_dir(model_dir: Path) -> dict[str, Any]:
    """The checkpoint's ``config.json``, after checking it is a relative Depth Anything model with safetensors weights.

    Raises:
        FileNotFoundError: no ``config.json`` or no weights file (the message names the file).
        ValueError: another model type, a metric model, pickle-only weights, a config that is not JSON.
    """
    config_path = model_dir / "config.json"
    if not config_path.is_file():
        raise FileNotFoundError(f"{config_path}: no such file (not a transformers checkpoint folder)")
    try:
        config = json.loads(config_path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise ValueError(f"{config_path}: cannot read ({e})") from None
    if not isinstance(config, dict):
        raise ValueError(f"{config_path}: not a JSON object")
    model_type = config.get("model_type")
    if model_type != "depth_anything":
        raise ValueError(f"{config_path}: model_type {model_type!r}, expected 'depth_anything' (Depth Anything V2)")
    kind = config.get("depth_estimation_type", "relative")
    if kind != "relative":
        raise ValueError(
            f"{config_path}: depth_estimation_type {kind!r}; only relative models (disparity, larger = nearer) "
            "are taken, the metric ones output depth in metres"
        )
    if not any((model_dir / name).is_file() for name in WEIGHT_FILES):
        if (model_dir / "pytorch_model.bin").is_file():
            raise ValueError(
                f"{model_dir / 'pytorch_model.bin'}: pickled weights are not loaded; use the checkpoint's "
                "model.safetensors (the -hf repositories ship it)"
            )
        raise FileNotFoundError(f"{model_dir / WEIGHT_FILES[0]}: no such file (the checkpoint's weights)")
    return config


def resolve_device(torch: Any, device: str) -> Any:
    """``"auto"``: CUDA when available, else the CPU; otherwise the named device (checked)."""
    if device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        dev = torch.device(device)
    except (RuntimeError, TypeError) as e:
        raise ValueError(f"device {device!r}: {e}") from None
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise ValueError(f"device {device!r}: CUDA is not available here (use 'auto' or 'cpu')")
    return dev


def first_line(exc: BaseException) -> str:
    """The first line of an exception's message (a library's error can run over many)."""
    return (str(exc).strip().splitlines() or [type(exc).__name__])[0]


def load_checkpoint(model_dir: Path, torch: Any) -> Any:
    """``DepthAnythingForDepthEstimation`` from a checked folder, in eval mode on the CPU.

    Every weight of the architecture must come from the file: a checkpoint of another architecture,
    which transformers would fill up with random weights and a warning, is an error here.
    """
    from transformers import DepthAnythingForDepthEstimation

    try:
        model, info = DepthAnythingForDepthEstimation.from_pretrained(
            model_dir, local_files_only=True, use_safetensors=True, output_loading_info=True
        )
    except Exception as e:  # transformers raises OSError, ValueError, safetensors errors...
        raise ValueError(f"cannot load {model_dir}: {first_line(e)}") from None
    missing = list(info.get("missing_keys") or ()) + [str(m) for m in info.get("mismatched_keys") or ()]
    if missing:
        raise ValueError(
            f"{model_dir}: the weights do not fit the config ({len(missing)} missing or mismatched, e.g. "
            f"{missing[0]}): not a Depth Anything V2 checkpoint?"
        )
    return model.eval()


class HFDepthModel:
    """Depth Anything V2 run through ``transformers`` on a local checkpoint (``RelativeDepthModel``).

    Attributes:
        path: the checkpoint folder (a cached snapshot when a hub name was given).
        device: the torch device the network runs on.
        uses_processor: True when the checkpoint's ``preprocessor_config.json`` preprocesses, False
            when the official Depth Anything V2 preprocessing of ``base`` does.
        last_timings_ms: per-stage wall times of the last ``predict`` call, in milliseconds:
            keys ``preprocess``, ``inference``, ``postprocess``, ``total``.
    """

    def __init__(
        self,
        path_or_dir: str | os.PathLike[str],
        device: str = "auto",
        *,
        cache_dir: str | os.PathLike[str] | None = None,
    ) -> None:
        """Loads and checks the checkpoint.

        Args:
            path_or_dir: a checkpoint folder, or a hub name already in the local cache.
            device: ``"auto"`` (CUDA when available, else CPU), ``"cpu"``, ``"cuda"``, ``"cuda:1"``...
            cache_dir: the Hugging Face cache a hub name is looked up in (default: huggingface_hub's).

        Raises:
            ImportError: torch or transformers missing (the message names the ``[hf]`` extra).
            FileNotFoundError: no folder, no ``config.json`` or no weights (the message names what).
            ValueError: not a relative Depth Anything checkpoint, unloadable weights, a bad device.
        """
        torch, _ = import_hf()
        self._torch = torch
        self.path = resolve_model_dir(path_or_dir, cache_dir=cache_dir)
        self.config = check_model_dir(self.path)
        self.device = resolve_device(torch, device)
        self._model = load_checkpoint(self.path, torch).to(self.device)
        self.uses_processor = (self.path / PREPROCESSOR_FILE).is_file()
        self._processor = None
        if self.uses_processor:
            from transformers import AutoImageProcessor

            try:
                self._processor = AutoImageProcessor.from_pretrained(self.path, local_files_only=True, backend="pil")
            except Exception as e:
                raise ValueError(f"{self.path / PREPROCESSOR_FILE}: cannot load ({first_line(e)})") from None
        self._key: str | None = None
        self.last_timings_ms: dict[str, float] = {}

    @property
    def cache_key(self) -> str:
        """``hf-`` and 13 hex digits of a SHA-256 over the config, the preprocessor config and the weights.

        Computed once, on first use; it differs from the ONNX export's key of the same weights, whose
        preprocessing (and so whose maps) can differ.
        """
        if self._key is None:
            digest = hashlib.sha256()
            names = ["config.json", PREPROCESSOR_FILE, *WEIGHT_FILES]
            names += sorted(p.name for p in self.path.glob("model-*.safetensors"))  # shards of an index
            for name in names:
                file = self.path / name
                if not file.is_file():
                    continue
                digest.update(name.encode() + b"\0")
                with open(file, "rb") as f:
                    for block in iter(lambda: f.read(1 << 20), b""):
                        digest.update(block)
            self._key = "hf-" + digest.hexdigest()[:13]
        return self._key

    def preprocess(self, rgb: np.ndarray) -> np.ndarray:
        """(H, W, 3) uint8 RGB -> (1, 3, h_in, w_in) float32 network input (the checkpoint's processor, or the official one)."""
        rgb = np.asarray(rgb)
        if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
            raise ValueError(f"rgb must be (H, W, 3) uint8, got {rgb.shape} {rgb.dtype}")
        if self._processor is None:
            return official_preprocess(rgb, *official_input_size(rgb.shape[0], rgb.shape[1]))
        out = self._processor(images=rgb, return_tensors="np", input_data_format="channels_last")
        return np.ascontiguousarray(out["pixel_values"], dtype=np.float32)

    def infer(self, x: np.ndarray) -> np.ndarray:
        """Runs the network on a preprocessed (1, 3, h_in, w_in) input; returns its raw (1, h, w) output."""
        torch = self._torch
        with torch.inference_mode():
            out = self._model(pixel_values=torch.from_numpy(x).to(self.device)).predicted_depth
        return out.float().cpu().numpy()

    def postprocess(self, out: np.ndarray, size: tuple[int, int]) -> np.ndarray:
        """Network output (1, h, w) -> (H, W) float32 at the image ``size`` = (H, W), checked finite."""
        out = np.asarray(out)
        if out.ndim != 3 or out.shape[0] != 1:
            raise ValueError(f"{self.path}: model output has shape {out.shape}, expected (1, h, w)")
        if not np.isfinite(out).all():
            raise ValueError(f"{self.path}: model output has non-finite values")
        return resize_align_corners(out[0].astype(np.float32, copy=False), int(size[0]), int(size[1]))

    def predict(self, rgb: np.ndarray) -> np.ndarray:
        """(H, W, 3) uint8 RGB -> (H, W) float32 relative depth (disparity, larger = nearer).

        Per-stage times are left in ``last_timings_ms`` (``inference`` includes the copies to and from the device).
        """
        depth_rel, self.last_timings_ms = timed_stages(self, rgb)
        return depth_rel

    def __repr__(self) -> str:
        pre = PREPROCESSOR_FILE if self.uses_processor else "official preprocessing"
        return f"HFDepthModel({str(self.path)!r}, device={str(self.device)!r}, {pre})"
