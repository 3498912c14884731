"""Named profiles of the simulated MDE, and the resolution of a scenario's ``[mde]`` section.

A profile is a complete :class:`~kinedepth_viz.sim.mde_sim.MdeErrorParams`; a scenario names one
(``mde.profile``, default ``calibrated``) and may override any of its numbers:

- ``calibrated``: the defaults of ``MdeErrorParams``, anchored to published figures and user
  reports (``docs/simulator.md``, "Depth model"; ``benchmarks/mde_calibration.py`` checks them);
- ``harsh``: the error model the simulator had before the calibration, kept as a stress test: a
  9 % low-frequency field that drifts regardless of content, strong thin-structure smear, no
  flicker, no content-tied error. It reproduces that model's output bit for bit for a seed.

:func:`resolve_profile` is what ``scenario_parse`` calls; an unknown name or a value out of range
raises :class:`~kinedepth_viz.sim.mde_sim.MdeParamError`, whose ``key`` names the culprit.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping

from .mde_sim import MdeErrorParams, MdeParamError

DEFAULT_PROFILE = "calibrated"
"""The profile of a scenario that names none."""

HARSH: dict[str, float] = {
    "scale_init": 2.5,
    "shift_init": 0.3,
    "log_scale_walk_std": 0.01,
    "shift_walk_std": 0.01,
    "affine_reversion_frames": 300.0,
    "flicker_log_scale_std": 0.0,
    "flicker_shift_std": 0.0,
    "jump_prob": 0.01,
    "jump_log_scale_std": 0.15,
    "jump_shift_std": 0.15,
    "gamma": 1.05,
    "gamma_ref_depth_m": 1.0,
    "near_bias_frac": 0.04,
    "near_bias_ref_m": 0.5,
    "near_bias_decay_m": 0.3,
    "segment_scale_std": 0.0,
    "bias_field_amp": 0.09,
    "bias_field_corr_frac": 0.3,
    "bias_field_tau_frames": 150.0,
    "textureless_gain": 0.0,
    "textureless_contrast": 0.04,
    "texture_window_frac": 0.02,
    "patch_px": 14.0,
    "network_short_side_px": 518.0,
    "head_upsample": 4.0,
    "void_depth_m": 0.0,
    "thin_kernel_frac": 0.025,
    "thin_strength": 0.7,
    "thin_rel_threshold": 0.02,
    "transparent_strength": 1.0,
    "transparent_ring_px": 4,
    "detail_std": 0.0,
    "noise_std": 0.025,
    "noise_corr_frac": 0.015,
}
"""Every field of the ``harsh`` profile: the pre-calibration model; the effects it did not have
(flicker, segment error, texture-less gain, frozen detail error, a finite void depth) are off."""

PROFILES: dict[str, MdeErrorParams] = {"calibrated": MdeErrorParams(), "harsh": MdeErrorParams(**HARSH)}
"""Profile name -> its complete parameters."""

PROFILE_NAMES: tuple[str, ...] = tuple(PROFILES)


def resolve_profile(name: str = DEFAULT_PROFILE, overrides: Mapping[str, float] | None = None) -> MdeErrorParams:
    """The parameters of profile ``name`` with ``overrides`` replacing some of its fields.

    Args:
        name: a profile name (``PROFILE_NAMES``).
        overrides: field name -> value; every key must be a field of ``MdeErrorParams``.

    Raises:
        MdeParamError: ``key`` is "profile" for an unknown name, else the field that is unknown or
            out of range.
    """
    if name not in PROFILES:
        raise MdeParamError("profile", f"must be one of {', '.join(repr(n) for n in PROFILE_NAMES)}, got {name!r}")
    fields = {f.name for f in dataclasses.fields(MdeErrorParams)}
    overrides = dict(overrides or {})
    for key in overrides:
        if key not in fields:
            raise MdeParamError(key, "unknown key")
    return dataclasses.replace(PROFILES[name], **overrides)
