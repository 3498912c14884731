"""Scenario files: one TOML file that fully determines a simulated recording.

A scenario holds the camera (a named preset or intrinsics and size, and its pose), the table,
the room around it, the light, the objects, the simulated monocular-depth error parameters, the
trajectory and the frame count, rate and seed.
``kinedepth-viz generate --dump-scenario`` prints the commented default
(``default_scenario.toml`` next to this module); every key is optional and falls back to the
values in the code, which equal the default file's.

Parsing uses ``tomllib`` and validates every key, raising :class:`ScenarioError` with one line
that names the file and the key, e.g. ``scenario.toml: camera.fx: must be > 0``.

The parts: ``scenario_spec.py`` holds the dataclasses (:class:`Scenario`, :class:`CameraSpec`, ...),
:class:`ScenarioError` and :func:`pose_matrix`; ``scenario_parse.py`` the TOML reader
(:func:`parse_scenario`), with ``scenario_section.py`` (one table, read key by key) and
``scenario_room.py`` (the ``[room]`` and ``[light]`` sections). This module loads files and holds the
default scenario text and overrides.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

from ..core.limits import MIN_SIM_IMAGE_SIDE_PX, LimitError, check_frame_count, check_image_size
from ..observe.sources import SupportPlane
from .mde_profiles import DEFAULT_PROFILE, PROFILE_NAMES, resolve_profile
from .mde_sim import MdeErrorParams
from .scenario_parse import parse_scenario
from .scenario_spec import CAMERA_PRESETS, Scenario, ScenarioError

DEFAULT_SCENARIO_PATH = Path(__file__).with_name("default_scenario.toml")


def load_scenario(path: str | Path | None = None) -> Scenario:
    """Read a scenario file (None: the bundled default). Raises ScenarioError or OSError."""
    p = DEFAULT_SCENARIO_PATH if path is None else Path(path)
    try:
        text = default_scenario_text() if path is None else p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ScenarioError(f"{p}: no such file") from None
    except UnicodeDecodeError:
        raise ScenarioError(f"{p}: not UTF-8 text") from None
    return parse_scenario(text, source=p.name if path is None else str(p), path=p.resolve())


_MDE_MARKER = "# @MDE_DEFAULTS@"
_PRESET_MARKER = "# @CAMERA_PRESETS@"
_MDE_COMMENTS = {
    "scale_init": "raw units per 1/m",
    "log_scale_walk_std": "per-frame random walk of log(scale)",
    "shift_walk_std": "per-frame random walk of the shift",
    "jump_prob": "per-frame probability of a scale/shift jump",
    "gamma": "d -> d_ref (d / d_ref)^gamma",
    "near_bias_frac": "near objects over-estimated (fraction of disparity)",
    "flicker_log_scale_std": "per-frame flicker of log(scale), not accumulated",
    "segment_scale_std": "frozen per-object disparity error",
    "bias_field_amp": "smooth 'wobbly surface' field",
    "textureless_gain": "more wobble where the image has no texture",
    "void_depth_m": "what no-surface pixels read (0 = infinitely far)",
    "patch_px": "ViT patch grid: edge smoothing, flying pixels",
    "thin_kernel_frac": "thin structures smeared into the background",
    "transparent_strength": "transparent/reflective pixels take the depth behind them",
    "noise_std": "spatially correlated multiplicative noise",
}


def _mde_lines() -> str:
    """The ``profile`` line, then every numeric MdeErrorParams field at the default profile's value,
    commented out (an explicit key overrides the profile; never drifts from the code)."""
    profile_line = f'profile = "{DEFAULT_PROFILE}"'
    names = " or ".join(f'"{n}"' for n in PROFILE_NAMES)
    lines = [
        f"{profile_line:<34}# {names}",
        f"# The {DEFAULT_PROFILE} profile's values; uncomment a key to override it:",
    ]
    params = resolve_profile(DEFAULT_PROFILE)
    for field in dataclasses.fields(MdeErrorParams):
        value = getattr(params, field.name)
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            continue
        line = f"# {field.name} = {value!r}"
        if field.name in _MDE_COMMENTS:
            line = f"{line:<34}# {_MDE_COMMENTS[field.name]}"
        lines.append(line)
    return "\n".join(lines)


def _preset_lines() -> str:
    """One comment line per camera preset: name, size, focal length and what it stands for."""
    return "\n".join(
        f"#   {name!r:<17} {p.width}x{p.height}, fx = fy = {p.fx:.2f}: {p.doc}" for name, p in CAMERA_PRESETS.items()
    )


def default_scenario_text() -> str:
    """The commented default scenario file, as ``--dump-scenario`` prints it.

    Its ``[mde]`` section is filled from the default profile (``mde_profiles.py``) and its list of camera
    presets from :data:`CAMERA_PRESETS`, so neither drifts from the code.
    """
    lines = DEFAULT_SCENARIO_PATH.read_text(encoding="utf-8").splitlines()
    fill = {_MDE_MARKER: _mde_lines, _PRESET_MARKER: _preset_lines}
    out = [next((f() for m, f in fill.items() if line.startswith(m)), line) for line in lines]
    return "\n".join(out) + "\n"


def with_overrides(
    scenario: Scenario,
    *,
    frames: int | None = None,
    seed: int | None = None,
    width: int | None = None,
    height: int | None = None,
) -> Scenario:
    """The scenario with frame count, seed or image size replaced.

    A new size scales both focal lengths by one factor, ``width / old width`` (``height / old
    height`` when only the height is given), and keeps the principal point's offset from the
    image centre in scaled pixels: the same lens, with the sensor cropped or extended where the
    aspect ratio changes (pixels stay square). The trajectory's pixel margin scales too. From the
    default camera (320x240, fx 201.67), ``--width 640 --height 480`` doubles everything.
    """
    out = scenario
    if frames is not None:
        if frames <= 0:
            raise ScenarioError(f"--frames: must be > 0, got {frames}")
        bump = out.camera.bump
        if bump is not None and not bump.frame < frames:
            raise ScenarioError(
                f"--frames: {frames} frames end before the camera bump (camera.bump.frame = {bump.frame})"
            )
        out = dataclasses.replace(out, frames=frames)
    if seed is not None:
        if seed < 0:
            raise ScenarioError(f"--seed: must be >= 0, got {seed}")
        out = dataclasses.replace(out, seed=seed)
    if width is not None or height is not None:
        c = out.camera
        w, h = width or c.width, height or c.height
        k = w / c.width if width is not None else h / c.height
        # offset of the principal point from the image centre, scaled; centre of the new image
        cx = (c.cx - (c.width - 1) / 2) * k + (w - 1) / 2
        cy = (c.cy - (c.height - 1) / 2) * k + (h - 1) / 2
        out = dataclasses.replace(
            out,
            camera=dataclasses.replace(c, width=w, height=h, fx=c.fx * k, fy=c.fy * k, cx=cx, cy=cy),
            trajectory=dataclasses.replace(out.trajectory, margin_px=out.trajectory.margin_px * k),
        )
    try:  # the limits, before anything is rendered or allocated
        if frames is not None:
            check_frame_count(frames, "--frames")
        if width is not None or height is not None:
            check_image_size(out.camera.width, out.camera.height, "--width/--height", min_side=MIN_SIM_IMAGE_SIDE_PX)
    except LimitError as e:
        raise ScenarioError(str(e)) from None
    return out


def default_scenario() -> Scenario:
    """The bundled default scenario (``default_scenario.toml``)."""
    return load_scenario(None)


def recording_support_plane(scenario_toml: str | None, *, source: str = "recording") -> SupportPlane:
    """The table top of the scenario a simulator recording stores in its meta, as a support plane.

    Raises:
        ValueError: no scenario (a real recording): the plane must then be declared by hand.
    """
    if not scenario_toml:
        raise ValueError(
            f"{source}: no scenario in the recording to take the support plane from; "
            "declare it (eval --support-plane TOP_Z X0 X1 Y0 Y1)"
        )
    return SupportPlane.from_table(parse_scenario(scenario_toml, source=source).table)
