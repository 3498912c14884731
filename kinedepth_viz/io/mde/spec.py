"""Which relative-depth model a command runs: ``hf:DIR`` (``hf.HFDepthModel``) or ``onnx:FILE``
(``onnx.OnnxDepthModel``), parsed from one string (the CLI's ``--mde``) and loaded on demand."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Literal

from .base import RelativeDepthModel

ModelKind = Literal["onnx", "hf"]
KINDS: tuple[ModelKind, ...] = ("onnx", "hf")


@dataclasses.dataclass(frozen=True)
class ModelSpec:
    """A relative-depth model named by its backend and its file or folder (nothing opened yet)."""

    kind: ModelKind
    """``"onnx"``: an ONNX file; ``"hf"``: a transformers checkpoint folder (or a cached hub name)."""
    path: str
    """The file, folder or name as given."""

    def __str__(self) -> str:
        return f"{self.kind}:{self.path}"

    def load(self, *, device: str = "auto") -> RelativeDepthModel:
        """Opens the model (errors name the file or folder).

        Args:
            device: for ``hf``, ``HFDepthModel``'s device (``"auto"``: CUDA when available); ONNX picks
                its provider the same way.
        """
        if self.kind == "hf":
            from .hf import HFDepthModel

            return HFDepthModel(self.path, device=device)
        from .onnx import OnnxDepthModel

        return OnnxDepthModel(self.path)


def parse_model_spec(text: str) -> ModelSpec:
    """``hf:DIR`` / ``onnx:FILE``; without a prefix, a folder is ``hf`` and anything else ``onnx``.

    Only the syntax is checked here; ``ModelSpec.load`` finds out whether the file is there.

    Raises:
        ValueError: an empty path.
    """
    kind, sep, rest = text.partition(":")
    if sep and kind in KINDS:
        if not rest:
            raise ValueError(f"expected {kind}:PATH, got {text!r}")
        return ModelSpec(kind, rest)  # type: ignore[arg-type]
    if not text:
        raise ValueError("expected hf:DIR or onnx:FILE, got ''")
    # No prefix (a plain path, or C:\\... on Windows): what is on disk decides.
    return ModelSpec("hf" if Path(text).expanduser().is_dir() else "onnx", text)
