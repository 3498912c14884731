"""Recordings as closed worlds (issue 17, item 2): nothing outside a recording is read through it, and a
recording embeds only a keypoint spec that parsed and fits the robot.

The files a link points at hold a marker (or are valid frames): a leak would show as the marker in an
error, an output or a recording, or as a frame read without complaint.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from support import make_recording

from kinedepth_viz.cli.main import run
from kinedepth_viz.io.recording.meta import RecordingError
from kinedepth_viz.io.recording.reader import Recording
from kinedepth_viz.robot.keypoint_spec import DEFAULT_KEYPOINT_SPEC

SECRET = "kinedepth-secret-7f3a9c: do not copy me"
"""The content of the files outside: it must appear nowhere."""


@pytest.fixture(scope="module")
def source(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A clean recording (3 frames, 64x48) that each test copies before breaking it."""
    return make_recording(tmp_path_factory.mktemp("adv_rec") / "rec", frames=3, width=64, height=48)


@pytest.fixture
def rec(source: Path, tmp_path: Path) -> Path:
    return Path(shutil.copytree(source, tmp_path / "rec"))


def _link_out(rec: Path, rel: str, tmp_path: Path) -> Path:
    """Move ``rec/rel`` outside the recording and leave a link to it: the content is valid, only its place is not."""
    outside = tmp_path / "outside" / rel.replace("/", "_")
    outside.parent.mkdir(exist_ok=True)
    shutil.move(rec / rel, outside)
    (rec / rel).symlink_to(outside)
    return outside


@pytest.mark.parametrize(
    ("rel", "field"),
    [("rgb/000001.png", "rgb"), ("depth_rel/000001.npz", "depth_rel"), ("depth_gt/000001.png", "depth_gt")],
)
def test_frame_file_linked_outside_is_refused(rel: str, field: str, rec: Path, tmp_path: Path) -> None:
    _link_out(rec, rel, tmp_path)
    r = Recording.open(rec)
    r[0], r[2]  # the other frames read as before
    with pytest.raises(RecordingError) as exc:
        r[1]
    assert str(exc.value) == (
        f"{rec}: frame 1: {field}: {rel} is a link that leaves the recording; a recording reads only its own files"
    )


@pytest.mark.parametrize("rel", ["rgb", "depth_rel", "meta.json", "joints.npz"])
def test_stream_folder_or_metadata_linked_outside_is_refused(rel: str, rec: Path, tmp_path: Path) -> None:
    _link_out(rec, rel, tmp_path)
    with pytest.raises(RecordingError, match=rf"^{rec}: {rel}: is a link that leaves the recording"):
        Recording.open(rec)


def test_a_link_to_a_secret_is_never_read(rec: Path, tmp_path: Path) -> None:
    secret = tmp_path / "secret.txt"
    secret.write_text(SECRET)
    (rec / "rgb" / "000002.png").unlink()
    (rec / "rgb" / "000002.png").symlink_to(secret)
    with pytest.raises(RecordingError) as exc:
        Recording.open(rec)[2]
    assert "kinedepth-secret" not in str(exc.value) and "link that leaves the recording" in str(exc.value)


def test_links_inside_the_recording_still_read(rec: Path) -> None:
    (rec / "rgb" / "000001.png").unlink()
    (rec / "rgb" / "000001.png").symlink_to("000000.png")  # relative, stays inside
    r = Recording.open(rec)
    np.testing.assert_array_equal(r[1].rgb, r[0].rgb)
    linked = rec.parent / "linked_rec"
    linked.symlink_to(rec)  # the recording folder itself may be a link
    assert len(Recording.open(linked)) == 3


def test_eval_on_a_recording_with_a_link_out(rec: Path, tmp_path: Path, capsys, caplog) -> None:
    """The CLI: no traceback, the frame skipped alone with its field named, the secret nowhere (stderr, log, JSON)."""
    secret = tmp_path / "secret.txt"
    secret.write_text(SECRET)
    (rec / "rgb" / "000001.png").unlink()
    (rec / "rgb" / "000001.png").symlink_to(secret)
    out = tmp_path / "e.json"
    code = run(["eval", "--data", str(rec), "--method", "kf", "--no-oracles", "--no-progress", "--json", str(out)])
    err = capsys.readouterr().err
    assert code == 0 and "Traceback" not in err and "kinedepth-secret" not in err + caplog.text
    assert "frame 1: rgb: rgb/000001.png is a link that leaves the recording" in caplog.text
    text = out.read_text()
    assert "kinedepth-secret" not in text and json.loads(text)["skipped_frames"] == 1


# ----------------------------------------------------------------------------- keypoint specs
def _kp_case(case: str, tmp_path: Path) -> tuple[str, str]:
    """(the scenario's robot.keypoints, expected part of the error) of ``case``, its files made."""
    (tmp_path / "secret.txt").write_text(SECRET + "\n")
    (tmp_path / "wrong_link.toml").write_text('[[keypoint]]\nname = "tip"\nlink = "no_such_link"\n')
    (tmp_path / "not_utf8.toml").write_bytes(b"\xff\xfe" + SECRET.encode())
    (tmp_path / "a_folder").mkdir()
    return {
        "etc_passwd": ("/etc/passwd", "/etc/passwd: not valid TOML"),
        "secret": (str(tmp_path / "secret.txt"), "not valid TOML"),
        "wrong_link": ("wrong_link.toml", "unknown link 'no_such_link'"),
        "not_utf8": ("not_utf8.toml", "not UTF-8 text"),
        "device": ("/dev/zero", "not a regular file"),  # would never end if read
        "folder": ("a_folder", "not a regular file"),
        "missing": ("missing.toml", "does not exist"),
    }[case]


@pytest.mark.parametrize("case", ["etc_passwd", "secret", "wrong_link", "not_utf8", "device", "folder", "missing"])
def test_generate_embeds_only_a_validated_keypoint_spec(case: str, tmp_path: Path, capsys) -> None:
    keypoints, expected = _kp_case(case, tmp_path)
    scenario = tmp_path / "scen.toml"
    scenario.write_text(f"[robot]\nkeypoints = {json.dumps(keypoints)}\n")
    before = sorted(tmp_path.rglob("*"))
    out = tmp_path / "out"
    code = run(["generate", "--scenario", str(scenario), "--out", str(out), "--frames", "2", "--no-progress"])
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert code == 1 and len(lines) == 1 and "Traceback" not in err, err
    assert lines[0].startswith(f"kinedepth-viz: error: {scenario}: robot.keypoints: ") and expected in lines[0]
    # refused before any frame is rendered: no recording, no partial one, nothing new anywhere to copy text into
    assert sorted(tmp_path.rglob("*")) == before
    passwd = Path("/etc/passwd").read_text(errors="replace").splitlines()
    assert SECRET not in err and not any(line and line in err for line in passwd)


def test_a_valid_keypoint_spec_is_embedded_as_is(tmp_path: Path) -> None:
    spec = tmp_path / "kp.toml"
    text = DEFAULT_KEYPOINT_SPEC.read_text() + "# my copy\n"
    spec.write_text(text)
    (tmp_path / "scen.toml").write_text('[robot]\nkeypoints = "kp.toml"\n')
    argv = ["generate", "--scenario", str(tmp_path / "scen.toml"), "--out", str(tmp_path / "out")]
    assert run([*argv, "--frames", "1", "--width", "64", "--height", "48", "--no-progress"]) == 0
    assert Recording.open(tmp_path / "out").meta.keypoints_toml == text


def test_import_rosbag_embeds_only_a_validated_keypoint_spec(tmp_path: Path, capsys) -> None:
    """The spec is read and checked before the bag is opened (the bag here is not even a bag)."""
    (tmp_path / "secret.txt").write_text(SECRET + "\n")
    (tmp_path / "ext.json").write_text(json.dumps({"T_cam_base": np.eye(4).tolist()}))
    (tmp_path / "bag").mkdir()
    argv = ["import-rosbag", str(tmp_path / "bag"), "--image-topic", "/i", "--joint-topic", "/j"]
    argv += ["--extrinsics", str(tmp_path / "ext.json"), "--keypoints", str(tmp_path / "secret.txt")]
    assert run([*argv, "--out", str(tmp_path / "out"), "--no-progress"]) == 1
    line = capsys.readouterr().err.strip()
    assert line.startswith("kinedepth-viz: error: keypoints: ") and "not valid TOML" in line
    assert "kinedepth-secret" not in line and not (tmp_path / "out").exists()
