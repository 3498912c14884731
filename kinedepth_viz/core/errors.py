"""The one-line error rule: every user-facing failure is reported as one line, never a traceback."""

from __future__ import annotations

import os


def one_line(exc: BaseException) -> str:
    """``exc``'s message on one line (whitespace collapsed; a KeyError's quotes dropped; the type if empty)."""
    text = str(exc).strip() or type(exc).__name__
    if isinstance(exc, KeyError) and text.startswith(("'", '"')):
        text = text[1:-1]
    return " ".join(text.split())


DEBUG_ENV = "KINEDEPTH_VIZ_DEBUG"
"""Set this environment variable (to anything but "" or "0") to see tracebacks behind one-line errors."""


def debug_enabled() -> bool:
    """Whether ``KINEDEPTH_VIZ_DEBUG`` asks for tracebacks."""
    return os.environ.get(DEBUG_ENV, "") not in ("", "0")


def with_prefix(where: object, exc: BaseException) -> str:
    """``"<where>: <exc on one line>"``, or the message alone when it already starts with ``where``
    (a reader error names its recording already: no ``REC: REC: frame 0 ...``)."""
    text, prefix = one_line(exc), str(where)
    return text if text == prefix or text.startswith(prefix + ":") else f"{prefix}: {text}"
