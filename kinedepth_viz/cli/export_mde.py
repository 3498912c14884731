"""``kinedepth-viz export-mde``: a local transformers Depth Anything V2 checkpoint to one ONNX file with
dynamic height and width, verified against PyTorch before it is written (``io.mde.export``)."""

from __future__ import annotations

import argparse
import sys

from .common import Subcommand, add_force


def add_args(p: argparse.ArgumentParser) -> None:
    """Declares the flags of ``export-mde``."""
    p.add_argument(
        "--hf",
        required=True,
        metavar="DIR",
        help="transformers checkpoint folder (config.json, model.safetensors, preprocessor_config.json), e.g. "
        "from 'hf download depth-anything/Depth-Anything-V2-Small-hf --local-dir DIR'; "
        "local files only (docs/depth_models.md)",
    )
    p.add_argument("--out", required=True, metavar="FILE", help="the .onnx file to write (use it as --mde onnx:FILE)")
    add_force(p, what="--out")


def run(args: argparse.Namespace) -> int:
    """Runs ``export-mde``."""
    from ..io.outputs import check_output

    check_output(args.out, flag="--out", inputs={"--hf": args.hf}, force=args.force)
    from ..io.mde.export import export_onnx

    res = export_onnx(args.hf, args.out)
    checks = ", ".join(f"{w}x{h} (max rel. err {c.max_rel_err:.1g})" for c in res.checks for h, w in [c.input_hw])
    print(f"wrote {res.path}: dynamic height and width, checked against PyTorch at {checks}", file=sys.stderr)
    return 0


COMMAND = Subcommand(
    "export a transformers Depth Anything V2 checkpoint to ONNX (dynamic size, checked)", add_args, run
)
