"""The depth-model flags that several ``kinedepth-viz`` subcommands share: ``--mde SPEC`` (alias ``--mde-onnx``) for a
real relative-depth model, ``--profile`` / ``--mde-set`` for the simulated one. Same rules as ``common``: one
``add_*`` function per flag, values checked while parsing.
"""

from __future__ import annotations

import argparse
from typing import Any

from .common import PROG, CliError


# ----------------------------------------------------------------------------- --mde (--mde-onnx)
def _mde_spec(value: str) -> Any:  # -> io.mde.spec.ModelSpec
    from ..io.mde.spec import parse_model_spec

    try:
        return parse_model_spec(value)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def _mde_onnx_spec(value: str) -> Any:  # -> io.mde.spec.ModelSpec
    from ..io.mde.spec import ModelSpec

    if not value:
        raise argparse.ArgumentTypeError("expected an ONNX file, got ''")
    return ModelSpec("onnx", value)


def add_mde(p: argparse.ArgumentParser, *, required: bool = False, help: str | None = None) -> None:
    """``--mde hf:DIR | onnx:FILE`` (``--mde-onnx FILE``: the ONNX alias) -> ``args.mde``: a
    ``io.mde.spec.ModelSpec`` or None. Only the syntax is checked while parsing; ``args.mde.load()`` opens it (its errors name the file)."""
    what = help or (
        "replaces the recording's depth_rel, cached in <recording>.mde-cache/ beside it (the recording is never written)"
    )
    group = p.add_mutually_exclusive_group(required=required)
    group.add_argument(
        "--mde",
        type=_mde_spec,
        default=None,
        metavar="SPEC",
        help="relative-depth model (Depth Anything V2): hf:DIR, a transformers checkpoint folder (the 'hf' "
        "extra; local files only), or onnx:FILE, an ONNX export (kinedepth-viz export-mde); a plain path: a "
        f"folder is hf, a file onnx (docs/depth_models.md); {what}",
    )
    group.add_argument(
        "--mde-onnx", dest="mde", type=_mde_onnx_spec, metavar="MODEL", help="the same as --mde onnx:MODEL"
    )


def mde_input(spec: Any) -> dict[str, str | None]:
    """The ``inputs`` entry of ``io.outputs.check_output`` for ``--mde`` (its file or folder is never written)."""
    return {"--mde": None if spec is None else spec.path}


def mde_source(data: str, spec: Any) -> Any:  # -> io.live.RelativeDepthSource | None
    """The recording with the model's relative depth, or None without --mde (checked to have its own)."""
    from ..io.recording.meta import RecordingError
    from ..io.recording.reader import Recording

    try:
        rec = Recording.open(data)
    except RecordingError:
        return None  # the subcommand opens it again and reports the problem in its own words
    if spec is None:
        if not rec.meta.has_rel:
            raise ValueError(f"{data}: recording has no relative depth: pass --mde hf:DIR or --mde onnx:FILE")
        return None
    from ..io.live import RelativeDepthSource

    return RelativeDepthSource(rec, spec.load())


# ----------------------------------------------------------------------------- --profile, --mde-set
def _profile_name(value: str) -> str:
    from ..sim.mde_profiles import PROFILE_NAMES

    if value not in PROFILE_NAMES:
        raise argparse.ArgumentTypeError(f"must be one of {', '.join(map(repr, PROFILE_NAMES))}, got {value!r}")
    return value


_MDE_KEYS_HINT = f"the [mde] keys of a scenario: {PROG} generate --dump-scenario"
"""Where ``--mde-set``'s keys are listed, for its error messages."""


def _mde_assignment(value: str) -> tuple[str, float]:
    key, eq, number = value.partition("=")
    try:
        if not eq or not key.strip():
            raise ValueError
        return key.strip(), float(number)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected KEY=NUMBER ({_MDE_KEYS_HINT}), got {value!r}") from None


def add_mde_profile(p: argparse.ArgumentParser, *, what: str) -> None:
    """``--profile NAME`` (a depth-model profile) and ``--mde-set KEY=NUMBER ...`` (``mde_choice`` checks them)."""
    p.add_argument(
        "--profile",
        type=_profile_name,
        default=None,
        metavar="NAME",
        help=f"depth-model profile of {what}: calibrated or harsh (docs/simulator.md)",
    )
    p.add_argument(
        "--mde-set",
        type=_mde_assignment,
        nargs="+",
        action="extend",  # repeated flags add up (the last one does not silently win)
        default=None,
        metavar="KEY=NUMBER",
        help=f"depth-model numbers of {what} replacing the profile's, e.g. bias_field_amp=0.03",
    )


def mde_choice(args: argparse.Namespace) -> tuple[str | None, dict[str, float] | None]:
    """(profile, overrides) of ``--profile`` / ``--mde-set``; a bad key or value is a one-line ``--mde-set`` error."""
    from ..eval.mde_variants import mde_params
    from ..sim.mde_sim import MdeErrorParams, MdeParamError

    overrides = dict(args.mde_set) if args.mde_set else None
    try:
        mde_params(MdeErrorParams(), args.profile, overrides)
    except MdeParamError as e:
        if e.reason == "unknown key":
            raise CliError(f"--mde-set: {e.key!r} is not a depth-model number ({_MDE_KEYS_HINT})") from None
        raise CliError(f"--mde-set: {e}") from None
    return args.profile, overrides
