"""The browser app (viser): replay a recording, watch metric depth, tune the estimator live.

The only package that imports viser. ``ReplaySession`` (``session.py``) is the viser-free core;
``App``/``serve`` (``server.py``) the loop; ``export_static`` (``export.py``) the offline ``.viser`` file.
Importing this package does not import viser; the names below load their module on first use.
"""

from __future__ import annotations

from typing import Any

from .config import DisplayConfig as DisplayConfig
from .config import EstimatorConfig as EstimatorConfig
from .session import FrameResult as FrameResult
from .session import ReplaySession as ReplaySession
from .session import SessionError as SessionError

_LAZY = {"App": "server", "serve": "server", "export_static": "export", "Tuner": "tuning", "TuningResult": "tuning"}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
    raise AttributeError(name)


__all__ = ["App", "DisplayConfig", "EstimatorConfig", "FrameResult", "ReplaySession", "SessionError",
           "Tuner", "TuningResult", "export_static", "serve"]
