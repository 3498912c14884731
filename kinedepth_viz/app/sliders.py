"""Slider helpers of the control panel: clamping what a client sends, log10 sliders of the variances."""

from __future__ import annotations

import math

import viser

from .config import EstimatorConfig


def in_range(handle: viser.GuiSliderHandle) -> float:
    """The slider's value clamped to [min, max] (min if not a finite number), written back if it was outside.

    viser checks no range on a value a client sends, and shares it with every other client before any
    callback runs. It casts the value to the type of the slider's current one: every slider here holds a
    float (``float(i)`` for a whole number), so a forged 1e308 stays a float that a message can carry,
    where int(1e308) could not and dropped every client that connected after it.
    """
    v, lo, hi = handle.value, handle.min, handle.max
    finite = isinstance(v, (int, float)) and math.isfinite(v)
    clamped = float(min(max(v, lo), hi) if finite else lo)  # a float: see above
    if not finite or clamped != v:
        handle.value = clamped  # runs the callbacks again (client None) with a value in range
    return clamped


def variances_markdown(cfg: EstimatorConfig) -> str:
    """The actual variances behind the log10 sliders (one line)."""
    return (
        f"variances: Σ0 = {cfg.sigma0:.3g}, Σt = {cfg.sigma_t:.3g}, Σo = {cfg.sigma_o:.3g} m², "
        f"LSTM lr = {cfg.lstm_lr:.3g}"
    )


def pow10(x: float) -> float:
    try:
        return 10.0 ** float(x)
    except (TypeError, ValueError, OverflowError):
        return float("nan")  # clamped to the default by EstimatorConfig.clamped
