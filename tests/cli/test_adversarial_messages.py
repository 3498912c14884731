"""Bad input to the command line: each message is one line that names the user's file, frame or field.

One case per message an adversarial run found wrong (a Python-worded, doubled or misplaced message, or
a crash after the work), run through ``cli.main.run``: the exit code, exactly one stderr line
``kinedepth-viz: error: ...``, no traceback, the user's file and field named, no path the user did not
give (a temporary file of the program's own), no path twice.
"""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import pytest
from support import TEST_ARM_URDF

from kinedepth_viz.cli.main import run

TEMP_NAME = re.compile(r"/tmp[a-z0-9_]{8}(/|\b)")
"""A ``tempfile`` name (``tmp`` + 8 characters): a file of the program's own, not the user's."""


def _one_error(capsys, argv: list[str], code: int) -> str:
    assert run(argv) == code
    err = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    assert len(err) == 1, err
    line = err[0]
    assert line.startswith("kinedepth-viz: error: ") and "Traceback" not in line, line
    assert not TEMP_NAME.search(line), line
    return line


def _copy(rec: Path, dest: Path, **meta) -> Path:
    shutil.copytree(rec, dest)
    m = json.loads((dest / "meta.json").read_text())
    m.update(meta)
    (dest / "meta.json").write_text(json.dumps(m))
    return dest


# ----------------------------------------------------------------------------- recordings
@pytest.mark.parametrize(
    "field, value, expect",
    [
        ("robot", "/nonexistent.urdf", "meta.json robot: URDF /nonexistent.urdf does not exist"),
        ("keypoints_toml", "not [[[ toml", "meta.json keypoints_toml: not valid TOML"),
    ],
)
@pytest.mark.parametrize("command", ["eval", "fit-table", "serve", "export"])
def test_a_bad_meta_field_names_the_recording_once_and_the_field(
    tiny_plane_recording, tmp_path, capsys, command, field, value, expect
):
    rec = _copy(tiny_plane_recording, tmp_path / "rec", **{field: value})
    out = {"eval": ["--json"], "fit-table": ["--json"], "export": ["--out"], "serve": ["--port"]}[command]
    argv = [command, "--data", str(rec), *out, "0" if command == "serve" else str(tmp_path / "out")]
    line = _one_error(capsys, argv, 1)
    assert f"{rec}: {expect}" in line and line.count(str(rec)) == 1, line
    assert not (tmp_path / "out").exists()


def test_a_reader_error_inside_the_app_does_not_repeat_the_recording(tiny_plane_recording, tmp_path, capsys):
    """A frame the app opens with (the first) that does not decode: its path once, if anything is printed."""
    rec = _copy(tiny_plane_recording, tmp_path / "rec")
    first = sorted((rec / "rgb").iterdir())[0]
    first.write_bytes(first.read_bytes()[:40])
    run(["export", "--data", str(rec), "--out", str(tmp_path / "x.viser"), "--frames", "2"])
    err = capsys.readouterr().err
    assert "Traceback" not in err
    assert all(line.count(str(rec)) <= 1 for line in err.splitlines()), err


def test_the_prefix_helper_never_doubles():
    from kinedepth_viz.core.errors import with_prefix

    assert with_prefix("R", ValueError("R: frame 0: bad")) == "R: frame 0: bad"
    assert with_prefix("R", ValueError("frame 0: bad")) == "R: frame 0: bad"
    assert with_prefix("R", ValueError("Rx: bad")) == "R: Rx: bad"


# ----------------------------------------------------------------------------- fit-table, eval counts
def test_fit_table_stride_too_large_fails_before_writing(tiny_plane_recording, tmp_path, capsys):
    out = tmp_path / "fit.json"
    argv = ["fit-table", "--data", str(tiny_plane_recording), "--json", str(out), "--no-progress"]
    line = _one_error(capsys, [*argv, "--stride", "100000"], 1)
    assert str(tiny_plane_recording) in line and "stride 100000 leaves 1x1 pixels" in line
    assert not out.exists()
    line = _one_error(capsys, [*argv, "--stride", "30"], 1)  # 6x4 pixels: the task region keeps too few
    assert "too few to fit any family" in line and not out.exists()
    assert _one_error(capsys, [*argv, "--stride", "0"], 2) == "kinedepth-viz: error: --stride: must be > 0"


@pytest.mark.parametrize(
    "args, expect",
    [(["--frames", "0"], "--frames: must be > 0"), (["--skip-frames", "-1"], "--skip-frames: must be >= 0")],
)
def test_eval_counts_are_named_by_their_flag(tiny_plane_recording, tmp_path, capsys, args, expect):
    argv = ["eval", "--data", str(tiny_plane_recording), "--json", str(tmp_path / "e.json"), *args]
    assert _one_error(capsys, argv, 2) == f"kinedepth-viz: error: {expect}"


# ----------------------------------------------------------------------------- scenarios
@pytest.mark.parametrize(
    "text, expect",
    [
        ('[robot]\nkeypoints = "nope.toml"\n', "robot.keypoints: {dir}/nope.toml does not exist"),
        ('[robot]\nurdf = "nope.urdf"\n', "robot.urdf: {dir}/nope.urdf does not exist"),
        ('[mde]\n"" = 1\n', 'mde."": unknown key'),
        ('[mde.""]\n', 'mde."": unknown key'),
    ],
)
def test_a_bad_scenario_key_is_named_with_its_file(tmp_path, capsys, text, expect):
    scenario = tmp_path / "s.toml"
    scenario.write_text(text)
    argv = ["generate", "--scenario", str(scenario), "--out", str(tmp_path / "rec"), "--no-progress"]
    line = _one_error(capsys, argv, 1)
    assert f"{scenario}: {expect.format(dir=tmp_path)}" in line, line
    assert "Errno" not in line and not (tmp_path / "rec").exists()


@pytest.mark.parametrize(
    "value, expect",
    [
        ("=1", "--mde-set: expected KEY=NUMBER"),
        ("gamma=x", "--mde-set: expected KEY=NUMBER"),
        ("foo=1", "--mde-set: 'foo' is not a depth-model number"),
    ],
)
def test_mde_set_speaks_the_cli_s_words(tiny_plane_recording, tmp_path, capsys, value, expect):
    argv = ["fit-table", "--data", str(tiny_plane_recording), "--json", str(tmp_path / "f.json"), "--mde-set", value]
    line = _one_error(capsys, argv, 2)
    assert expect in line and "generate --dump-scenario" in line
    assert "MdeErrorParams" not in line and ": :" not in line


# ----------------------------------------------------------------------------- --robot, --keypoints
LIVE = ["serve-live", "0", "--calib", "c.toml", "--mde-onnx", "m.onnx", "--joints-from", "j.csv"]
ROSBAG = ["import-rosbag", "b.bag", "--image-topic", "i", "--joint-topic", "j", "--extrinsics", "e", "--out", "o"]
LEROBOT = [
    "import-lerobot",
    "ds",
    "--episode",
    "0",
    "--camera",
    "k",
    "--state-joints",
    "j",
    "--calib",
    "c",
    "--out",
    "o",
]


@pytest.mark.parametrize("command", [LIVE, ROSBAG, LEROBOT], ids=["serve-live", "import-rosbag", "import-lerobot"])
def test_robot_files_are_checked_first_and_named_by_their_flag(tmp_path, capsys, command):
    argv = [*command, "--robot", "/nonexistent.urdf"]
    line = _one_error(capsys, argv, 2)
    assert "--robot /nonexistent.urdf: no such file" in line and "keypoint" not in line
    line = _one_error(capsys, [*command, "--robot", str(TEST_ARM_URDF)], 2)
    assert "--keypoints FILE" in line and "keypoints=FILE" not in line
    line = _one_error(capsys, [*command, "--keypoints", str(tmp_path / "nope.toml")], 2)
    assert f"--keypoints {tmp_path / 'nope.toml'}: no such file" in line


def test_counts_and_files_of_the_live_and_import_commands_are_named_by_their_flag(tmp_path, capsys):
    assert _one_error(capsys, [*ROSBAG, "--stride", "0"], 2) == "kinedepth-viz: error: --stride: must be > 0"
    assert _one_error(capsys, [*ROSBAG, "--max-frames", "0"], 2) == "kinedepth-viz: error: --max-frames: must be > 0"
    calib = tmp_path / "nope.toml"
    line = _one_error(capsys, ["serve-live", "0", "--calib", str(calib), "--mde-onnx", "m", "--joints-from", "j"], 1)
    assert f"{calib}: cannot read" in line and "extrinsics" not in line  # it is a --calib file
