"""The app's settings as a JSON file: estimator and display choices, saved from the GUI, loaded by ``serve --settings``.

No viser here, no pickle: a flat JSON object ``{"estimator": {...}, "display": {...}}`` of the dataclass fields of
``config.EstimatorConfig`` and ``config.DisplayConfig``. Loading goes through their ``clamped()`` (an edited file
with a bad value gives the nearest valid setting); an unknown key or a file that is not JSON is a one-line error.
Picks are not saved (they are pixels of one recording's frames).
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

from .config import DisplayConfig, EstimatorConfig, fit_regressor

VERSION = 1


class SettingsError(ValueError):
    """A settings file that cannot be used (one line)."""


def to_json(config: EstimatorConfig, display: DisplayConfig) -> str:
    """The settings file's text."""
    disp = {k: v for k, v in dataclasses.asdict(display).items() if k != "picks"}
    return json.dumps({"version": VERSION, "estimator": dataclasses.asdict(config), "display": disp}, indent=1) + "\n"


def _fields(cls: type, data: Any, what: str, path: str) -> dict[str, Any]:
    if not isinstance(data, dict):
        raise SettingsError(f"{path}: '{what}' must be an object")
    names = {f.name for f in dataclasses.fields(cls)} - {"picks"}
    unknown = sorted(set(data) - names)
    if unknown:
        raise SettingsError(f"{path}: unknown {what} setting {', '.join(unknown)}; valid: {', '.join(sorted(names))}")
    return data


def from_json(text: str, *, has_gt: bool, path: str = "settings") -> tuple[EstimatorConfig, DisplayConfig]:
    """(estimator, display) of a settings file's text, clamped to valid values."""
    try:
        data = json.loads(text)
    except json.JSONDecodeError as e:
        raise SettingsError(f"{path}: not JSON ({e.msg} at line {e.lineno})") from None
    if not isinstance(data, dict):
        raise SettingsError(f"{path}: must be a JSON object")
    est = _fields(EstimatorConfig, data.get("estimator", {}), "estimator", path)
    disp = _fields(DisplayConfig, data.get("display", {}), "display", path)
    try:
        config = fit_regressor(EstimatorConfig(**est).clamped())
        display = DisplayConfig(**disp).clamped(has_gt=has_gt)
    except (TypeError, ValueError) as e:
        raise SettingsError(f"{path}: {e}") from None
    return config, display


def load(path: str | Path, *, has_gt: bool) -> tuple[EstimatorConfig, DisplayConfig]:
    """Read a settings file (``from_json``). Raises SettingsError: missing, unreadable or invalid."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise SettingsError(f"{p}: no such settings file") from None
    except (OSError, UnicodeDecodeError) as e:
        raise SettingsError(f"{p}: cannot read ({type(e).__name__})") from None
    return from_json(text, has_gt=has_gt, path=str(p))
