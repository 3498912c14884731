"""A method and its options in one TOML file: what ``tune --best-config`` writes and ``--config`` loads.

    [method]
    name = "kf_tuned"      # the name it is reported under
    preset = "kf"          # a preset of presets.METHODS: its estimator, observation and other options
    [method.options]       # options of the preset's estimator, replacing the preset's own
    sigma0 = 0.21
    sigma_t = 3.1e-05
    sigma_o = 0.0012

``serve``, ``eval`` and ``benchmark`` take ``--config FILE`` and run that method (``load_method_file``
returns the name and its ``presets.MethodSpec``).
"""

from __future__ import annotations

import dataclasses
import json
import math
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from ..presets import METHODS, MethodSpec

__all__ = ["load_method_file", "method_file_text"]


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf") if math.isinf(v) else repr(v)
    if isinstance(v, str):
        return json.dumps(v)  # a JSON string is a TOML basic string
    if isinstance(v, (tuple, list)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise ValueError(f"cannot write {v!r} to TOML")


def method_file_text(name: str, preset: str, options: Mapping[str, Any], *, comments: tuple[str, ...] = ()) -> str:
    """The TOML text of a method file (``comments``: lines written as ``# ...`` at the top)."""
    lines = [f"# {c}" for c in comments]
    lines += ["[method]", f"name = {_toml_value(name)}", f"preset = {_toml_value(preset)}", "", "[method.options]"]
    lines += [f"{k} = {_toml_value(v)}" for k, v in options.items() if v is not None]
    return "\n".join(lines) + "\n"


def load_method_file(path: str | Path) -> tuple[str, MethodSpec]:
    """(name, spec) of a method file; the estimator is built once to check the options.

    Raises:
        ValueError: not a file, not TOML, a missing or unknown key, an unknown preset, or options the
            estimator rejects (one line naming the file).
    """
    from ..core.estimators.registry import make_estimator

    p = Path(path).expanduser()
    if not p.is_file():
        raise ValueError(f"--config {path}: no such file")
    try:
        doc = tomllib.loads(p.read_text(encoding="utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise ValueError(f"--config {path}: not a TOML file ({e})") from None
    unknown = sorted(set(doc) - {"method"})
    table = doc.get("method")
    if unknown or not isinstance(table, dict):
        raise ValueError(f"--config {path}: expected one [method] table" + (f", got {unknown[0]!r}" if unknown else ""))
    extra = sorted(set(table) - {"name", "preset", "options"})
    if extra:
        raise ValueError(f"--config {path}: [method] has no key {extra[0]!r} (name, preset, options)")
    preset = table.get("preset")
    if preset not in METHODS:
        raise ValueError(f"--config {path}: [method] preset {preset!r} is not a preset; valid: {', '.join(METHODS)}")
    name = table.get("name", f"{preset}_tuned")
    if not isinstance(name, str) or not name or name in METHODS:
        raise ValueError(f"--config {path}: [method] name must be a new name, not {name!r}")
    options = table.get("options", {})
    if not isinstance(options, dict):
        raise ValueError(f"--config {path}: [method.options] must be a table")
    base = METHODS[preset]
    opts = dict(base.options)
    opts.update({k: tuple(v) if isinstance(v, list) else v for k, v in options.items()})
    spec = dataclasses.replace(
        base,
        options=tuple(opts.items()),
        description=f"{preset} with "
        + ", ".join(f"{k}={v:.3g}" if isinstance(v, float) else f"{k}={v}" for k, v in options.items()),
    )
    try:
        make_estimator(spec.estimator, **opts)
    except (ValueError, TypeError) as e:
        raise ValueError(f"--config {path}: {e}") from None
    return name, spec
