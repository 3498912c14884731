"""Output paths: every file a command writes is checked before the work starts and written atomically.

The rules (README, "Command line"), for every output of every command:

- never an input, never inside an input (a recording folder, a model, a scenario), never a folder
  that holds an input; compared as resolved paths, so a symlink or ``..`` does not get around it;
- an existing file is replaced only with ``force`` (``--force``); a folder where a file is expected (or
  a file where a folder is expected) is refused even then;
- the folder it goes into must be writable: a probe file is created and removed there, which also
  catches read-only mounts and ``/proc`` (a permission bit check would not, as root);
- the file appears complete or not at all: it is written to a temporary file beside it (a dot file,
  which recording readers skip) and renamed over the target (``os.replace``), so a write that fails
  midway leaves the old file as it was.

``check_output`` / ``check_outputs`` run the checks, ``write_atomic`` writes bytes or text and
``atomic_path`` hands a temporary path to writers that want a file name (matplotlib's ``savefig``,
``np.savez``). Errors are one-line ``OutputError``s naming the flag (``--json``) or, from Python, the path.
"""

from __future__ import annotations

import contextlib
import os
import secrets
from collections.abc import Iterable, Iterator, Mapping
from pathlib import Path
from typing import Literal

PathLike = str | os.PathLike[str]


class OutputError(ValueError):
    """An output path that must not be written; the message is one line naming the flag and the path."""


def output_label(flag: str | None, path: PathLike) -> str:
    """How a message names an output: ``--json out.json`` (a flag and its value) or the path alone."""
    return f"{flag} {path}" if flag else str(path)


def _force_hint(flag: str | None) -> str:
    # A command-line flag is answered in the command line's words, a Python argument in Python's.
    return "--force" if flag and flag.startswith("--") else "force=True"


def _check_inputs(resolved: Path, label: str, inputs: Mapping[str, PathLike | None], *, holds: bool) -> None:
    for in_flag, in_path in inputs.items():
        if in_path is None or str(in_path) == "":
            continue
        src = Path(in_path).expanduser().resolve()
        what = f"the input {in_flag} {in_path}"
        if resolved == src:
            raise OutputError(f"{label}: is {what}; inputs are never written, choose another path")
        if resolved.is_relative_to(src):
            raise OutputError(f"{label}: inside {what}; inputs are never written, choose a path outside it")
        if holds and src.is_relative_to(resolved):
            raise OutputError(f"{label}: holds {what}; inputs are never written, choose another path")


def _probe(folder: Path, label: str) -> None:
    """Create and remove a file in the nearest existing folder of ``folder``: can the writer write there?"""
    existing = folder
    while not os.path.lexists(existing) and existing != existing.parent:
        existing = existing.parent
    if not existing.is_dir():
        raise OutputError(f"{label}: {existing} exists and is not a folder")
    probe = existing / f".kinedepth-probe-{os.getpid()}-{secrets.token_hex(4)}"
    try:
        os.close(os.open(probe, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o600))
        os.unlink(probe)
    except OSError as e:
        raise OutputError(f"{label}: cannot write in {existing} ({e.strerror or e})") from None


def check_output(
    path: PathLike,
    *,
    flag: str | None = None,
    inputs: Mapping[str, PathLike | None] | None = None,
    force: bool = False,
    kind: Literal["file", "folder", "tree"] = "file",
) -> Path:
    """Check one output path before the work that produces it (the rules of the module docstring).

    Args:
        path: the file (or, with ``folder``, the folder) to be written.
        flag: how messages name it: the command-line flag (``--json``), or None from Python (the path alone).
        inputs: label -> path of everything the command reads (``{"--data": "rec"}``); None values are skipped.
        force: an existing file (or ``tree``) may be replaced.
        kind: "file"; "folder": a folder that files are written into (it may exist: each of its files
            is checked on its own); "tree": a folder written as a whole and replaced as a whole with
            ``force`` (a recording), which must not hold an input either.

    Returns:
        ``Path(path)``.

    Raises:
        OutputError: one line, e.g. ``--json rec/meta.json: inside the input --data rec; ...``.
    """
    label = output_label(flag, path)
    if str(path) == "":
        raise OutputError(f"{flag or 'output path'}: empty path")
    p = Path(path).expanduser()
    _check_inputs(p.resolve(), label, inputs or {}, holds=kind != "folder")
    if kind == "folder":
        if os.path.lexists(p) and not p.is_dir():
            raise OutputError(f"{label}: exists and is not a folder")
        _probe(p, label)
        return Path(path)
    if kind == "file" and p.is_dir():
        raise OutputError(f"{label}: is a folder; give the path of a file")
    if os.path.lexists(p) and not force:
        raise OutputError(f"{label}: exists; pass {_force_hint(flag)} to replace it")
    _probe(p.parent, label)
    return Path(path)


def check_outputs(
    outputs: Iterable[tuple[str | None, PathLike]],
    *,
    inputs: Mapping[str, PathLike | None] | None = None,
    force: bool = False,
) -> list[Path]:
    """``check_output`` on each ``(flag, file path)``, and no two of them the same file.

    Returns:
        The paths, in order.
    """
    seen: dict[Path, str] = {}
    out = []
    for flag, path in outputs:
        p = check_output(path, flag=flag, inputs=inputs, force=force)
        key = p.expanduser().resolve()
        if key in seen:
            raise OutputError(f"{output_label(flag, path)}: is also {seen[key]}; give each output its own path")
        seen[key] = output_label(flag, path)
        out.append(p)
    return out


@contextlib.contextmanager
def atomic_path(path: PathLike) -> Iterator[Path]:
    """A temporary path beside ``path`` (same suffix); renamed over ``path`` when the block succeeds.

    The parent folders are created. If the block raises, the temporary file is removed and ``path``
    is left as it was.

    Example::

        with atomic_path("fig.png") as tmp:
            fig.savefig(tmp)
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.tmp-{os.getpid()}-{secrets.token_hex(4)}{path.suffix}")
    try:
        yield tmp
        fd = os.open(tmp, os.O_RDONLY)
        try:
            os.fsync(fd)  # the content is on disk before the name points at it
        finally:
            os.close(fd)
        os.replace(tmp, path)
    finally:
        if os.path.lexists(tmp):
            os.unlink(tmp)


def write_atomic(path: PathLike, data: bytes | str) -> Path:
    """Write ``data`` (text as UTF-8) to ``path`` through ``atomic_path``; returns ``Path(path)``."""
    blob = data.encode("utf-8") if isinstance(data, str) else data
    with atomic_path(path) as tmp, open(tmp, "xb") as f:
        f.write(blob)
    return Path(path)
