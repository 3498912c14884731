"""The house rules of docs/architecture.md, read from the source (AST), so a change that breaks one fails here.

- rooms (subpackages) import only downward, in the order of ``LAYERS``; the named rules of the layout
  issue are spelled out on their own so a failure says which one;
- no import cycles between modules (module-level imports);
- no re-export shims: an imported name is defined in the module it is imported from;
- private names (``_x``) are not imported across modules;
- every module-level third-party import is a declared dependency, every lazy one a dependency or an
  extra (checked against ``pyproject.toml`` and the installed distributions' import names);
- no module over 400 lines, at most 12 modules directly under ``kinedepth_viz/``.
"""

from __future__ import annotations

import ast
import importlib.metadata
import re
import sys
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PKG = ROOT / "kinedepth_viz"

LAYERS = ("core", "robot", "observe", "io", "sim", "presets", "eval", "pickplace", "tune", "app", "results", "cli")
"""The rooms from the bottom up: a room may import only rooms to its left (and itself)."""


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _resolve(module: str, is_package: bool, level: int, name: str | None) -> str:
    base = module.split(".") if is_package else module.split(".")[:-1]
    base = base[: len(base) - (level - 1)] if level > 1 else base
    return ".".join(base + ([name] if name else []))


class _Module:
    def __init__(self, path: Path) -> None:
        self.path = path
        self.name = _module_name(path)
        self.is_package = path.name == "__init__.py"
        self.tree = ast.parse(path.read_text(encoding="utf-8"))
        self.lines = len(path.read_text(encoding="utf-8").splitlines())

    @property
    def room(self) -> str:
        parts = self.name.split(".")
        return parts[1] if len(parts) > 1 else ""

    def imports(self, *, module_level_only: bool = False):
        """(absolute target module, imported names, lineno, is_module_level) of every ``from`` import."""
        nodes = self.tree.body if module_level_only else ast.walk(self.tree)
        top = set(map(id, self.tree.body))
        for node in nodes:
            if isinstance(node, ast.ImportFrom):
                target = (
                    _resolve(self.name, self.is_package, node.level, node.module) if node.level else node.module or ""
                )
                yield target, [a.name for a in node.names], node.lineno, id(node) in top
            elif isinstance(node, ast.Import):
                for a in node.names:
                    yield a.name, [], node.lineno, id(node) in top

    def defined(self) -> set[str]:
        out: set[str] = set()
        for node in self.tree.body:
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
                out.add(node.name)
            elif isinstance(node, ast.Assign):
                out |= {t.id for t in node.targets if isinstance(t, ast.Name)}
            elif isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name):
                out.add(node.target.id)
        return out


MODULES = {m.name: m for m in map(_Module, sorted(PKG.rglob("*.py")))}


def _room_of(target: str) -> str | None:
    parts = target.split(".")
    return parts[1] if parts[0] == "kinedepth_viz" and len(parts) > 1 else None


def _internal_imports():
    for m in MODULES.values():
        for target, names, line, top in m.imports():
            if _room_of(target) is not None:
                yield m, target, names, line, top


def test_rooms_import_only_downward() -> None:
    bad = []
    for m, target, _, line, _ in _internal_imports():
        src, dst = m.room, _room_of(target)
        if not src or src == dst:
            continue
        assert src in LAYERS and dst in LAYERS, f"{m.path}: room {src!r} or {dst!r} is not in LAYERS"
        if LAYERS.index(dst) > LAYERS.index(src):
            bad.append(f"{m.path.relative_to(ROOT)}:{line} {src} imports {dst}")
    assert not bad, "imports that run upward:\n" + "\n".join(bad)


@pytest.mark.parametrize(
    ("room", "forbidden"),
    [("core", set(LAYERS) - {"core"}), ("observe", {"sim", "io", "eval"}), ("app", {"sim", "pickplace"})],
)
def test_named_import_rules(room: str, forbidden: set[str]) -> None:
    bad = [
        f"{m.path.relative_to(ROOT)}:{line} imports {target}"
        for m, target, _, line, _ in _internal_imports()
        if m.room == room and _room_of(target) in forbidden
    ]
    assert not bad, "\n".join(bad)


def test_no_import_cycles() -> None:
    graph = {name: set() for name in MODULES}
    for m, target, names, _, top in _internal_imports():
        if not top:
            continue
        for t in [f"{target}.{n}" for n in names if f"{target}.{n}" in MODULES] or [target]:
            if t in MODULES and t != m.name:
                graph[m.name].add(t)
    state: dict[str, int] = {}

    def visit(node: str, path: list[str]) -> None:
        state[node] = 1
        for nxt in sorted(graph[node]):
            if state.get(nxt) == 1:
                raise AssertionError("import cycle: " + " -> ".join(path[path.index(nxt) :] + [node, nxt]))
            if nxt not in state:
                visit(nxt, path + [node] if nxt not in path else path)
        state[node] = 2

    for name in sorted(graph):
        if name not in state:
            visit(name, [])


def test_no_reexports_and_no_private_imports() -> None:
    shims, private = [], []
    for m, target, names, line, _ in _internal_imports():
        if m.name == "kinedepth_viz":  # the public API is the one file that re-exports
            continue
        src = MODULES.get(target)
        for n in names:
            where = f"{m.path.relative_to(ROOT)}:{line} {target}.{n}"
            if n.startswith("_"):
                private.append(where)
            if src is not None and f"{target}.{n}" not in MODULES and n not in src.defined():
                shims.append(where)
    assert not private, "private names imported across modules:\n" + "\n".join(private)
    assert not shims, "names imported from a module that does not define them:\n" + "\n".join(shims)


def _dist_name(req: str) -> str:
    return re.split(r"[\s<>=!~\[;]", req, maxsplit=1)[0].lower().replace("_", "-")


def test_third_party_imports_are_declared() -> None:
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    required = {_dist_name(r) for r in project["dependencies"]}
    extras = {_dist_name(r) for reqs in project.get("optional-dependencies", {}).values() for r in reqs}
    dists_of = {
        k: {d.lower().replace("_", "-") for d in v} for k, v in importlib.metadata.packages_distributions().items()
    }
    undeclared = []
    for m in MODULES.values():
        for target, _, line, top in m.imports():
            name = target.split(".")[0]
            if not name or name in sys.stdlib_module_names or name == "kinedepth_viz":
                continue
            dists = dists_of.get(name, {name.lower()})
            allowed = required if top else required | extras
            if not dists & allowed:
                kind = "module-level" if top else "lazy"
                undeclared.append(
                    f"{m.path.relative_to(ROOT)}:{line} {kind} import {name} ({', '.join(sorted(dists))})"
                )
    assert not undeclared, "imports not declared in pyproject.toml:\n" + "\n".join(undeclared)


def test_test_imports_are_declared() -> None:
    """What the tests import is installed by ``make test`` (``.[test]``): a dependency or an extra."""
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    declared = {_dist_name(r) for r in project["dependencies"]}
    declared |= {_dist_name(r) for reqs in project.get("optional-dependencies", {}).values() for r in reqs}
    dists_of = {
        k: {d.lower().replace("_", "-") for d in v} for k, v in importlib.metadata.packages_distributions().items()
    }
    local = {p.stem for p in (ROOT / "tests").rglob("*.py")} | {
        p.name for p in (ROOT / "tests").iterdir() if p.is_dir()
    }
    undeclared = []
    for path in sorted((ROOT / "tests").rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            names = (
                [a.name for a in node.names]
                if isinstance(node, ast.Import)
                else ([node.module] if isinstance(node, ast.ImportFrom) and not node.level and node.module else [])
            )
            for name in (n.split(".")[0] for n in names):
                if name in sys.stdlib_module_names or name in local or name == "kinedepth_viz":
                    continue
                if not dists_of.get(name, {name.lower()}) & declared:
                    undeclared.append(f"{path.relative_to(ROOT)}:{node.lineno} {name}")
    assert not undeclared, "test imports not declared in pyproject.toml:\n" + "\n".join(undeclared)


def test_module_size_and_top_level_count() -> None:
    long = [f"{m.path.relative_to(ROOT)} ({m.lines} lines)" for m in MODULES.values() if m.lines > 400]
    assert not long, "modules over 400 lines:\n" + "\n".join(long)
    top_level = sorted(p.name for p in PKG.glob("*.py"))
    assert len(top_level) <= 12, top_level


def test_every_room_says_what_it_is_for() -> None:
    for room in LAYERS:
        init = PKG / room / "__init__.py"
        if init.exists():
            doc = ast.get_docstring(ast.parse(init.read_text()))
            assert doc, f"{init} has no docstring"
