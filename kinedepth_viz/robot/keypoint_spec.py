"""Keypoint specs: named points fixed in link frames (paper eq. observation, offsets p^i), read from TOML."""

from __future__ import annotations

import dataclasses
import tomllib
from pathlib import Path

import numpy as np

from ..core.limits import check_keypoint_count
from .urdf import config_dir

DEFAULT_KEYPOINT_SPEC = config_dir() / "panda_keypoints.toml"
"""The 7 DREAM/CtRNet Panda keypoints (link-frame origins)."""


@dataclasses.dataclass(frozen=True)
class KeypointSpec:
    """One robot keypoint: a point fixed in a link frame (paper eq. observation, offset p^i)."""

    name: str
    """Unique keypoint name."""
    link: str
    """Name of the URDF link the keypoint is attached to."""
    offset_m: np.ndarray
    """(3,) float64 position of the keypoint in the link frame, metres."""

    def __post_init__(self) -> None:
        off = np.asarray(self.offset_m, dtype=np.float64)
        if off.shape != (3,) or not np.all(np.isfinite(off)):
            raise ValueError(f"keypoint {self.name!r}: offset_m must be 3 finite numbers, got {self.offset_m!r}")
        object.__setattr__(self, "offset_m", off)


def load_keypoint_spec(path: str | Path, *, link_names: tuple[str, ...] | None = None) -> tuple[KeypointSpec, ...]:
    """Read keypoints from a TOML file with ``[[keypoint]]`` tables (name, link, offset_m).

    Args:
        path: the TOML file.
        link_names: if given, every keypoint's link must be one of these.

    Raises:
        FileNotFoundError: no such file. ValueError: not a regular file, or a malformed one, naming the bad entry.
    """
    return read_keypoint_spec(path, link_names=link_names)[1]


def read_keypoint_spec(
    path: str | Path, *, link_names: tuple[str, ...] | None = None
) -> tuple[str, tuple[KeypointSpec, ...]]:
    """The text of a keypoint-spec file and its keypoints, parsed and checked: the only text a
    recording may embed as its ``keypoints_toml`` (a file that does not parse is never copied).

    Args:
        path: the TOML file: a regular file (not a device or a pipe, which could be endless).
        link_names: if given, every keypoint's link must be one of these.

    Raises:
        FileNotFoundError: no such file. ValueError: not a regular file, not UTF-8, or malformed.
    """
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"keypoint spec {path} does not exist")
    if not path.is_file():
        raise ValueError(f"keypoint spec {path}: not a regular file")
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise ValueError(f"keypoint spec {path}: not UTF-8 text") from None
    return text, parse_keypoint_spec(text, source=str(path), link_names=link_names)


def parse_keypoint_spec(
    text: str, *, source: str = "keypoint spec", link_names: tuple[str, ...] | None = None
) -> tuple[KeypointSpec, ...]:
    """Parse keypoint-spec TOML text (e.g. the copy a recording carries in its ``meta.json``).

    Args:
        text: the TOML text.
        source: how errors name where the text came from.
        link_names: if given, every keypoint's link must be one of these.

    Raises:
        ValueError: malformed text, naming the bad entry.
    """
    path = source
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ValueError(f"{path}: not valid TOML ({e})") from None
    entries = data.get("keypoint")
    if not isinstance(entries, list) or not entries:
        raise ValueError(f"{path}: needs at least one [[keypoint]] table")
    check_keypoint_count(len(entries), str(path))
    specs: list[KeypointSpec] = []
    for i, e in enumerate(entries):
        label = f"{path}: keypoint #{i}" + (f" ({e['name']!r})" if isinstance(e, dict) and "name" in e else "")
        for key in ("name", "link"):
            if not isinstance(e.get(key), str) or not e[key]:
                raise ValueError(f"{label}: missing or non-string field {key!r}")
        off = e.get("offset_m", [0.0, 0.0, 0.0])
        if (
            not isinstance(off, list)
            or len(off) != 3
            or not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in off)
        ):
            raise ValueError(f"{label}: offset_m must be a list of 3 numbers, got {off!r}")
        if link_names is not None and e["link"] not in link_names:
            raise ValueError(f"{label}: unknown link {e['link']!r}")
        unknown = set(e) - {"name", "link", "offset_m"}
        if unknown:
            raise ValueError(f"{label}: unknown field(s) {sorted(unknown)}")
        specs.append(KeypointSpec(name=e["name"], link=e["link"], offset_m=np.array(off, dtype=np.float64)))
    names = [s.name for s in specs]
    dupes = {n for n in names if names.count(n) > 1}
    if dupes:
        raise ValueError(f"{path}: duplicate keypoint name(s) {sorted(dupes)}")
    return tuple(specs)
