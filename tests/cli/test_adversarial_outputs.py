"""Outputs under attack (issue 17, item 1): every writer x every bad output path, and writes that fail midway.

Each writer of the CLI is driven with an output path that is inside its input, an existing file without
``--force``, in a folder that cannot be written (``/proc``, also for root) and of the wrong kind (a folder
where a file goes, a file where a folder goes). Every call must end with the usage exit code 2 and one line
naming the flag and the path, in the CLI's words, before any work: the inputs are byte-identical afterwards
and nothing new (no partial output, no temporary file) is left anywhere under the test's folder.
"""

from __future__ import annotations

import dataclasses
import errno
import hashlib
import json
from collections.abc import Callable
from pathlib import Path

import pytest
from support import make_recording

from kinedepth_viz.cli.main import run
from kinedepth_viz.io.outputs import OutputError, atomic_path, check_output, write_atomic

UNWRITABLE = Path("/proc/kinedepth-viz-test")
"""A folder nobody can create files in, root included (a chmod'ed folder would not stop root)."""


@pytest.fixture(scope="module")
def rec(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The input recording of eval, fit-table, export and results (3 frames, 64x48)."""
    return make_recording(tmp_path_factory.mktemp("adv_out") / "rec", frames=3, width=64, height=48)


@dataclasses.dataclass(frozen=True)
class Ctx:
    """The inputs of one test: the recording, a bag folder and a scenario file, and the test's folder."""

    rec: Path
    tmp: Path

    @property
    def bag(self) -> Path:
        return self.tmp / "bag"

    @property
    def scenario(self) -> Path:
        return self.tmp / "scen" / "s.toml"


@dataclasses.dataclass(frozen=True)
class Writer:
    """One output of one command."""

    name: str
    flag: str
    kind: str
    """"file", "folder" (files go into it) or "recording" (written and replaced as a whole)."""
    argv: Callable[[Ctx, str], list[str]]
    """The command line writing to the given output path."""
    inside: Callable[[Ctx], Path] | None = None
    """An output path inside (or holding) the command's input; None: the command has no input."""
    inner: str = ""
    """For a folder output: a file the command writes inside it."""


def _eval(c: Ctx, out: str) -> list[str]:
    return ["eval", "--data", str(c.rec), "--method", "kf", "--no-oracles", "--no-progress", "--json", out]


def _bench(*extra: str) -> list[str]:
    return ["benchmark", "--trajectories", "1", "--frames", "2", "--width", "64", "--height", "48", *extra]


def _results(c: Ctx, *extra: str) -> list[str]:
    return ["results", "--parts", "fit", "--fit-data", str(c.rec), "--fit-frames", "2", "--no-progress", *extra]


def _rosbag(c: Ctx, out: str) -> list[str]:
    # the extrinsics file does not exist: the output is checked before anything is read
    argv = ["import-rosbag", str(c.bag), "--image-topic", "/i", "--joint-topic", "/j"]
    return [*argv, "--extrinsics", str(c.tmp / "none.toml"), "--out", out, "--no-progress"]


WRITERS = [
    Writer("eval", "--json", "file", _eval, lambda c: c.rec / "meta.json"),
    Writer(
        "fit-table",
        "--json",
        "file",
        lambda c, out: ["fit-table", "--data", str(c.rec), "--no-progress", "--json", out],
        lambda c: c.rec / "meta.json",
    ),
    Writer(
        "pick-place",
        "--json",
        "file",
        lambda c, out: ["pick-place", "--trials", "1", "--method", "oracle", "--no-progress", "--json", out],
    ),
    Writer(
        "export",
        "--out",
        "file",
        lambda c, out: ["export", "--data", str(c.rec), "--frames", "1", "--out", out],
        lambda c: c.rec / "meta.json",
    ),
    Writer(
        "export-client-dir",
        "--client-dir",
        "folder",
        lambda c, out: ["export", "--data", str(c.rec), "--out", str(c.tmp / "x.viser"), "--client-dir", out],
        lambda c: c.rec,
        inner="index.html",
    ),
    Writer(
        "benchmark-out",
        "--out",
        "folder",
        lambda c, out: _bench("--method", "kf", "--no-progress", "--out", out),
        inner="benchmark.json",
    ),
    Writer(
        "benchmark-markdown",
        "--markdown",
        "file",
        lambda c, out: _bench("--method", "kf", "--no-progress", "--out", str(c.tmp / "b"), "--markdown", out),
    ),
    Writer(
        "results-markdown",
        "--markdown",
        "file",
        lambda c, out: _results(c, "--figures", str(c.tmp / "fig"), "--markdown", out),
        lambda c: c.rec / "meta.json",
    ),
    Writer(
        "results-figures",
        "--figures",
        "folder",
        lambda c, out: _results(c, "--markdown", str(c.tmp / "r.md"), "--figures", out),
        lambda c: c.rec / "rgb",
        inner="fit_table.json",
    ),
    Writer(
        "generate",
        "--out",
        "recording",
        lambda c, out: ["generate", "--scenario", str(c.scenario), "--frames", "2", "--no-progress", "--out", out],
        lambda c: c.scenario.parent,  # the folder holding the scenario: replacing it would delete it
    ),
    Writer("import-rosbag", "--out", "recording", _rosbag, lambda c: c.bag / "rec"),
]

CASES = ("inside_input", "exists", "unwritable", "wrong_kind")
EXPECTED = {
    "inside_input": "the input",
    "exists": "exists; pass --force to replace it",
    "unwritable": f"cannot write in {UNWRITABLE.parent}",
    ("wrong_kind", "file"): "is a folder; give the path of a file",
    ("wrong_kind", "folder"): "exists and is not a folder",
    ("wrong_kind", "recording"): "exists and is not a recording",
}


def _tree(*roots: Path) -> dict[str, str]:
    """Every file under ``roots`` -> its SHA-256 (links by their target: a new link counts too)."""
    out = {}
    for root in roots:
        for p in sorted([root, *root.rglob("*")]):
            if p.is_symlink():
                out[str(p)] = f"-> {p.readlink()}"
            elif p.is_file():
                out[str(p)] = hashlib.sha256(p.read_bytes()).hexdigest()
            elif p.is_dir():
                out[str(p)] = "dir"
    return out


def _one_error_line(capsys) -> str:
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("kinedepth-viz: error: "), err
    assert "Traceback" not in err and "force=True" not in err  # the CLI's words, not Python's
    return lines[0]


def _prepare(w: Writer, case: str, c: Ctx) -> Path:
    """The inputs, and the bad output path of ``case``, made on disk."""
    c.bag.mkdir()
    (c.bag / "metadata.yaml").write_text("rosbag2_bagfile_information: {}\n")
    c.scenario.parent.mkdir()
    c.scenario.write_text("# the default scenario\n")
    if case == "inside_input":
        return w.inside(c)
    if case == "unwritable":
        return UNWRITABLE / ("x.json" if w.kind == "file" else "out")
    if case == "exists":
        if w.kind == "recording":
            return make_recording(c.tmp / "old_rec", frames=1, width=32, height=24)
        target = c.tmp / "old"
        if w.kind == "folder":
            target.mkdir()
            (target / w.inner).write_text("old results\n")
        else:
            target.write_text("old results\n")
        return target
    if w.kind == "file":
        (c.tmp / "a_folder").mkdir()
        return c.tmp / "a_folder"
    (c.tmp / "a_file").write_text("a file\n")
    return c.tmp / "a_file"


@pytest.mark.parametrize(
    ("writer", "case"),
    [
        pytest.param(w, case, id=f"{w.name}-{case}")
        for w in WRITERS
        for case in CASES
        if not (case == "inside_input" and w.inside is None)
    ],
)
def test_bad_output_is_refused_before_the_work(writer: Writer, case: str, rec: Path, tmp_path: Path, capsys) -> None:
    c = Ctx(rec, tmp_path)
    out = _prepare(writer, case, c)
    before = _tree(rec, tmp_path)
    assert run(writer.argv(c, str(out))) == 2
    line = _one_error_line(capsys)
    expected = EXPECTED.get(case) or EXPECTED[(case, writer.kind)]
    assert f"{writer.flag} {out}" in line and expected in line, line
    assert _tree(rec, tmp_path) == before  # inputs byte-identical; no partial output, no temporary file


@pytest.mark.parametrize(
    "inside",
    [
        "meta.json",  # the case: eval --data R --json R/meta.json
        "",  # the recording folder itself
        "rgb/000000.png",
        "rgb/new.json",  # a new file inside
        "new/deeper/x.json",  # a new folder inside
        "../rec/joints.npz",  # spelled around
        "link",  # a symlink (outside the recording) to its meta.json
    ],
)
@pytest.mark.parametrize("force", [False, True])
def test_an_input_is_never_written_even_with_force(inside: str, force: bool, rec: Path, tmp_path: Path, capsys) -> None:
    out = rec / inside if inside != "link" else tmp_path / "out.json"
    if inside == "link":
        out.symlink_to(rec / "meta.json")
    before = _tree(rec, tmp_path)
    argv = _eval(Ctx(rec, tmp_path), str(out)) + (["--force"] if force else [])
    assert run(argv) == 2
    assert "inputs are never written" in _one_error_line(capsys)
    assert _tree(rec, tmp_path) == before


def test_outputs_of_one_command_are_distinct(tmp_path: Path, capsys) -> None:
    """``benchmark --markdown OUT/benchmark.json`` would overwrite its own JSON."""
    out = tmp_path / "b"
    assert run(_bench("--no-progress", "--out", str(out), "--markdown", str(out / "benchmark.json"))) == 2
    assert "is also --out" in _one_error_line(capsys)
    assert not out.exists()


def test_force_replaces_atomically(rec: Path, tmp_path: Path, capsys) -> None:
    out = tmp_path / "fit.json"
    out.write_text("old\n")
    argv = ["fit-table", "--data", str(rec), "--frames", "2", "--no-progress", "--json", str(out)]
    assert run(argv) == 2
    assert out.read_text() == "old\n"
    capsys.readouterr()
    assert run([*argv, "--force"]) == 0
    assert json.loads(out.read_text())["frames"] == 2
    assert sorted(p.name for p in tmp_path.iterdir()) == ["fit.json"]  # no temporary file left


def test_serialiser_failing_keeps_the_old_file(rec: Path, tmp_path: Path, monkeypatch, capsys) -> None:
    from kinedepth_viz.eval.schema_recording import FitTable

    def boom(self):
        raise RuntimeError("serialiser failed")

    monkeypatch.setattr(FitTable, "to_json", boom)
    out = tmp_path / "fit.json"
    out.write_text("old\n")
    argv = ["fit-table", "--data", str(rec), "--frames", "1", "--no-progress", "--json", str(out), "--force"]
    assert run(argv) == 1
    assert "serialiser failed" in _one_error_line(capsys)
    assert out.read_text() == "old\n" and sorted(p.name for p in tmp_path.iterdir()) == ["fit.json"]


def _json(path: Path) -> None:
    from kinedepth_viz.eval.recording_eval import write_json

    write_json({"new": 1}, path)


def _png(path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig = plt.figure()
    with atomic_path(path) as tmp:
        fig.savefig(tmp)
    plt.close(fig)


@pytest.mark.parametrize(
    ("name", "write"),
    [
        ("out.json", _json),
        ("page.md", lambda p: write_atomic(p, "# new page\n")),
        ("scene.viser", lambda p: write_atomic(p, b"\x00" * 100_000)),
        ("figure.png", _png),
    ],
)
def test_write_failing_midway_keeps_the_old_file(name: str, write, tmp_path: Path, monkeypatch) -> None:
    """The disk fills up after the new content is written, before it is renamed over the old file."""
    import kinedepth_viz.io.outputs as outputs

    def full(fd: int) -> None:
        raise OSError(errno.ENOSPC, "No space left on device")

    path = tmp_path / name
    path.write_bytes(b"old content")
    monkeypatch.setattr(outputs.os, "fsync", full)
    with pytest.raises(OSError, match="No space left"):
        write(path)
    assert path.read_bytes() == b"old content"
    assert [p.name for p in tmp_path.iterdir()] == [name]


def test_savefig_failing_midway_keeps_the_old_figure(tmp_path: Path) -> None:
    path = tmp_path / "fig.png"
    path.write_bytes(b"old figure")
    with pytest.raises(RuntimeError), atomic_path(path) as tmp:
        tmp.write_bytes(b"\x89PNG half a figure")
        raise RuntimeError("renderer crashed")
    assert path.read_bytes() == b"old figure" and [p.name for p in tmp_path.iterdir()] == ["fig.png"]


def test_library_writers_check_before_the_work(rec: Path, tmp_path: Path) -> None:
    """From Python the same rules hold, in Python's words (``force=True``)."""
    from kinedepth_viz.app.export import export_static
    from kinedepth_viz.sim.generate import generate
    from kinedepth_viz.sim.scenario import default_scenario

    before = _tree(rec)
    with pytest.raises(OutputError, match="inside the input recording"):
        export_static(rec, rec / "meta.json")
    (tmp_path / "old.viser").write_text("old")
    with pytest.raises(OutputError, match=r"exists; pass force=True to replace it"):
        export_static(rec, tmp_path / "old.viser")
    with pytest.raises(OutputError, match="exists and is not a recording"):
        generate(tmp_path / "old.viser", default_scenario(), progress=False)
    assert _tree(rec) == before and sorted(p.name for p in tmp_path.iterdir()) == ["old.viser"]
    with pytest.raises(OutputError, match="empty path"):
        check_output("")


def test_a_hard_link_to_an_input_is_replaced_not_written_through(rec: Path, tmp_path: Path, capsys) -> None:
    """An output that is another name of an input's file: ``--force`` replaces the name, the input keeps its bytes."""
    before = _tree(rec)
    out = tmp_path / "fit.json"
    out.hardlink_to(rec / "meta.json")
    argv = ["fit-table", "--data", str(rec), "--frames", "1", "--no-progress", "--json", str(out), "--force"]
    assert run(argv) == 0
    assert _tree(rec) == before and json.loads(out.read_text())["frames"] == 1
