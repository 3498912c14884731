"""Are two ``kinedepth-viz pick-place --json`` results the same, apart from timing? Exit 0 if so, else 1
and the first differences (a speed-up must give every trial's result to the bit: docs/pickplace.md "Time").

Compares the two JSON documents value by value (floats exactly, as stored), ignoring the timing keys
``wall_s`` and ``stage_s`` wherever they occur.

Usage: ``.venv/bin/python benchmarks/pickplace_same.py BEFORE.json AFTER.json``.
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

TIMING_KEYS = frozenset({"wall_s", "stage_s"})


def differences(a: Any, b: Any, path: str = "") -> list[str]:
    """Paths where ``a`` and ``b`` differ (timing keys ignored)."""
    if isinstance(a, dict) and isinstance(b, dict):
        out = []
        for k in sorted(set(a) | set(b)):
            if k in TIMING_KEYS:
                continue
            if k not in a or k not in b:
                out.append(f"{path}/{k}: only in {'after' if k not in a else 'before'}")
            else:
                out += differences(a[k], b[k], f"{path}/{k}")
        return out
    if isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            return [f"{path}: {len(a)} vs {len(b)} items"]
        return [d for i, (x, y) in enumerate(zip(a, b, strict=True)) for d in differences(x, y, f"{path}[{i}]")]
    return [] if a == b and type(a) is type(b) else [f"{path}: {a!r} vs {b!r}"]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("before")
    ap.add_argument("after")
    args = ap.parse_args()
    with open(args.before) as fa, open(args.after) as fb:
        diff = differences(json.load(fa), json.load(fb))
    for d in diff[:20]:
        print(d)
    print(f"{len(diff)} differences" if diff else "identical apart from timing")
    sys.exit(1 if diff else 0)


if __name__ == "__main__":
    main()
