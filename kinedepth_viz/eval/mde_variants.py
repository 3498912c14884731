"""The simulated depth model of an evaluation, replaced: a named profile and/or some of its numbers.

Where it sits: between ``sim`` (scenarios, ``Simulation``, the profiles of ``sim.mde_profiles``) and the
evaluations that simulate (``benchmark.run_benchmark``'s ``mde_profile`` / ``mde_overrides``,
``sensitivity.run_sensitivity``, ``fit-table --profile``). Nothing here changes how a frame is
rendered: a trajectory's seed fixes the same robot motion and the same random streams of the depth
model, so two runs that differ only by their depth model see the same frames.

- :func:`mde_params`: a scenario's ``MdeErrorParams`` with a profile and overrides applied (one-line
  ``MdeParamError`` naming the key for an unknown profile, field or a value out of range);
- :func:`scenario_with_mde`: the scenario with that depth model;
- :class:`SimulatedRecording`: a ``Simulation`` as a recording-like frame source (``len``, ``[i]``,
  ``meta``), for ``recording_eval.fit_table``; :func:`resimulated_recording` re-simulates the scenario
  a simulator recording stores, with another depth model.

The two parameters of the sensitivity study (``docs/simulator.md``, "Sensitivity study"):
``SPATIAL_BIAS_FIELD`` (the spatial-bias amplitude) and ``FLICKER_FIELDS`` (the flicker strength,
its two fields scaled together).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from ..core.types import Frame
    from ..io.recording.meta import RecordingMeta
    from ..sim.generate import Simulation
    from ..sim.mde_sim import MdeErrorParams
    from ..sim.scenario_spec import Scenario

__all__ = [
    "FLICKER_FIELDS",
    "SPATIAL_BIAS_FIELD",
    "SimulatedRecording",
    "mde_label",
    "mde_params",
    "resimulated_recording",
    "scenario_with_mde",
]

SPATIAL_BIAS_FIELD = "bias_field_amp"
"""The spatial-bias amplitude: std of the smooth multiplicative field on disparity (the harsh profile's
9 % drifting field; the calibrated profile's 1 % frozen planar-surface wobble, doubled on texture-less
pixels)."""

FLICKER_FIELDS: tuple[str, ...] = ("flicker_log_scale_std", "flicker_shift_std")
"""The flicker strength: the per-frame, non-accumulating offsets of log(scale) and of the shift; a
flicker factor k multiplies both of the profile's values."""


def mde_params(
    base: MdeErrorParams, profile: str | None = None, overrides: Mapping[str, float] | None = None
) -> MdeErrorParams:
    """``base`` (a scenario's depth model), or profile ``profile`` if given, with ``overrides`` applied.

    Raises:
        MdeParamError: ``key`` "profile" for an unknown profile, else the unknown or out-of-range field.
    """
    from ..sim.mde_profiles import resolve_profile
    from ..sim.mde_sim import MdeParamError

    if profile is not None:
        return resolve_profile(profile, overrides)
    fields = {f.name for f in dataclasses.fields(base)}
    for key in overrides or {}:
        if key not in fields:
            raise MdeParamError(key, "unknown key")
    return dataclasses.replace(base, **dict(overrides or {}))  # __post_init__ checks the ranges


def mde_label(profile: str | None, overrides: Mapping[str, float] | None = None) -> str:
    """``"harsh"``, ``"calibrated, bias_field_amp=0.03"``; ``"stored"`` stands for no profile (the scenario's own)."""
    return ", ".join([profile or "stored"] + [f"{k}={v:g}" for k, v in (overrides or {}).items()])


def scenario_with_mde(
    scenario: Scenario, profile: str | None = None, overrides: Mapping[str, float] | None = None
) -> Scenario:
    """The scenario with its depth model replaced (``mde_params``); unchanged when both are None.

    The TOML text of a changed scenario is dropped (``text = ""``): it no longer describes the depth
    model, and a recording written from it must not claim it does.
    """
    if profile is None and not overrides:
        return scenario
    return dataclasses.replace(scenario, mde=mde_params(scenario.mde, profile, overrides), text="")


class SimulatedRecording:
    """A ``Simulation`` seen as a recording: ``len``, ``[i]`` (in order 0, 1, ...) and ``meta``.

    Frames are rendered when asked for, never written. ``[0]`` restarts the depth model, so the source
    can be read again from the start; any other index must be the one after the last.
    """

    def __init__(self, sim: Simulation, *, frames: int | None = None, label: str = "") -> None:
        self.sim = sim
        self.meta: RecordingMeta = sim.meta(source=label)
        self._len = len(sim) if frames is None else min(int(frames), len(sim))
        self._next = 0

    def __len__(self) -> int:
        return self._len

    def __getitem__(self, i: int) -> Frame:
        if not 0 <= i < self._len:
            raise IndexError(f"frame {i} out of range 0..{self._len - 1}")
        if i == 0:
            self.sim.mde.reset()
        elif i != self._next:
            raise ValueError(f"a simulated recording is read in order: asked for frame {i}, next is {self._next}")
        self._next = i + 1
        return self.sim.frame(i)


def resimulated_recording(
    data: str | Path,
    profile: str | None = None,
    overrides: Mapping[str, float] | None = None,
    *,
    max_frames: int | None = None,
) -> SimulatedRecording:
    """The scenario stored in simulator recording ``data``, simulated again with another depth model.

    Same camera, scene, trajectory and seed as the recording (its ``meta.json`` scenario, with the
    recording's frame count); its depth model replaced by ``mde_params`` (a profile drops the stored
    ``[mde]`` numbers). Nothing is written. Checked to reproduce the recording's camera, joint angles
    and frame 0's ground-truth depth before it is returned.

    Raises:
        ValueError: the recording stores no scenario (not from the simulator) or its scenario does not
            reproduce it; MdeParamError: a bad profile or override.
    """
    from ..io.recording.reader import Recording
    from ..sim.generate import Simulation
    from ..sim.scenario import with_overrides
    from ..sim.scenario_parse import parse_scenario

    rec = Recording.open(data)
    if not rec.meta.scenario_toml:
        raise ValueError(f"{data}: no scenario in the recording to re-simulate (not a simulator recording)")
    stored = parse_scenario(rec.meta.scenario_toml, source=f"{data}: meta.json scenario_toml")
    # the frame count may have come from the command line (the stored text is the file's)
    scenario = scenario_with_mde(with_overrides(stored, frames=len(rec)), profile, overrides)
    out = SimulatedRecording(
        Simulation(scenario),
        frames=max_frames,
        label=f"{data} re-simulated, depth model {mde_label(profile, overrides)}",
    )
    _check_reproduces(out, rec, str(data))
    return out


def _check_reproduces(sim: SimulatedRecording, rec, data: str) -> None:
    """Raise ValueError unless the re-simulation shows what the recording shows: same camera, same joint
    angles, and frame 0's ground-truth depth within 1 mm (a recording generated with ``--seed`` or
    ``--frames`` on the command line, or by an older simulator, does not reproduce from its scenario)."""
    import numpy as np

    a, b = sim.sim.camera, rec.meta.camera
    if (a.width, a.height) != (b.width, b.height) or not (
        np.allclose(a.K, b.K) and np.allclose(a.T_cam_base, b.T_cam_base)
    ):
        raise ValueError(f"{data}: its stored scenario does not reproduce its camera; cannot re-simulate it")
    n = min(len(sim), len(rec))
    if not np.allclose(sim.sim.trajectory.q[:n], rec.joint_trajectory()[:n], atol=1e-6):
        raise ValueError(
            f"{data}: its stored scenario does not reproduce its joint angles (generated with another "
            "--seed or --frames?); cannot re-simulate it"
        )
    z_sim, z_rec = sim[0].depth_gt_m, rec[0].depth_gt_m
    both = np.isfinite(z_sim) & np.isfinite(z_rec)
    same = (np.isfinite(z_sim) == np.isfinite(z_rec)) & (~both | (np.abs(np.where(both, z_sim - z_rec, 0)) < 1e-3))
    if same.mean() < 0.99:
        raise ValueError(
            f"{data}: its stored scenario renders another frame 0 ({100 * (1 - same.mean()):.0f} % of the "
            "pixels' depth differ by >= 1 mm: an older simulator?); regenerate the recording"
        )
