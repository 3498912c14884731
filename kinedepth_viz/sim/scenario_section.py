"""One table of a scenario file, read key by key with one-line errors that name the file and the key."""

from __future__ import annotations

import math
from typing import Any

from .scenario_spec import ScenarioError


class Section:
    """Reads keys of one TOML table, checks them and remembers which were used."""

    def __init__(self, data: Any, prefix: str, source: str) -> None:
        self.prefix, self.source = prefix, source
        if not isinstance(data, dict):
            self.fail("", "must be a table")
        self.data: dict[str, Any] = data
        self.used: set[str] = set()

    def fail(self, key: str, reason: str) -> None:
        where = f"{self.prefix}{key}" if key else self.prefix.rstrip(".")  # "camera", not "camera."
        raise ScenarioError(f"{self.source}: {where}: {reason}")

    def sub(self, key: str) -> Section:
        self.used.add(key)
        return Section(self.data.get(key, {}), f"{self.prefix}{key}.", self.source)

    def number(
        self,
        key: str,
        default: float | None,
        *,
        gt: float | None = None,
        ge: float | None = None,
        le: float | None = None,
        integer: bool = False,
    ) -> Any:
        self.used.add(key)
        if key not in self.data and default is None:
            self.fail(key, "is required")
        value = self.data.get(key, default)
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            self.fail(key, f"must be a number, got {value!r}")
        if integer and not isinstance(value, int):
            self.fail(key, f"must be an integer, got {value!r}")
        if not math.isfinite(value):
            self.fail(key, "must be finite")
        if gt is not None and not value > gt:
            self.fail(key, f"must be > {gt:g}")
        if ge is not None and not value >= ge:
            self.fail(key, f"must be >= {ge:g}")
        if le is not None and not value <= le:
            self.fail(key, f"must be <= {le:g}")
        return int(value) if integer else float(value)

    def vector(
        self,
        key: str,
        default: tuple[float, ...] | None,
        length: int | None,
        *,
        gt: float | None = None,
        ge: float | None = None,
        le: float | None = None,
        integer: bool = False,
    ) -> tuple[float, ...]:
        self.used.add(key)
        if key not in self.data and default is None:
            self.fail(key, "is required")
        value = self.data.get(key, default)
        if not isinstance(value, (list, tuple)) or not all(
            isinstance(v, (int, float)) and not isinstance(v, bool) for v in value
        ):
            self.fail(key, f"must be a list of numbers, got {value!r}")
        if length is not None and len(value) != length:
            self.fail(key, f"must have {length} numbers, got {len(value)}")
        if integer and not all(isinstance(v, int) for v in value):
            self.fail(key, f"must be a list of integers, got {value!r}")
        for v in value:
            if not math.isfinite(v):
                self.fail(key, "must be finite")
            if gt is not None and not v > gt:
                self.fail(key, f"every entry must be > {gt:g}")
            if ge is not None and not v >= ge:
                self.fail(key, f"every entry must be >= {ge:g}")
            if le is not None and not v <= le:
                self.fail(key, f"every entry must be <= {le:g}")
        return tuple(int(v) if integer else float(v) for v in value)

    def string(self, key: str, default: str | None, choices: tuple[str, ...] | None = None) -> str:
        self.used.add(key)
        if key not in self.data and default is None:
            self.fail(key, "is required")
        value = self.data.get(key, default)
        if not isinstance(value, str):
            self.fail(key, f"must be a string, got {value!r}")
        if choices is not None and value not in choices:
            self.fail(key, f"must be one of {', '.join(repr(c) for c in choices)}, got {value!r}")
        return value

    def flag(self, key: str, default: bool) -> bool:
        self.used.add(key)
        value = self.data.get(key, default)
        if not isinstance(value, bool):
            self.fail(key, f"must be true or false, got {value!r}")
        return value

    def finish(self) -> None:
        unknown = sorted(set(self.data) - self.used)
        if unknown:
            self.fail(unknown[0] or '""', "unknown key")  # an empty key as TOML writes it: mde.""
