"""``--mde-onnx`` wiring: an RGB-only recording evaluated and replayed with model relative depth.

Truth another way: the same recording written *with* the model's depth stored in it (float32,
lossless) must give the identical evaluation; the cache beside the recording is filled and the
recording's bytes are unchanged (hashed before and after).
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("onnx")

from support import PANDA_JOINTS, build_mean_model, plane_depth  # noqa: E402

from kinedepth_viz.cli.main import run
from kinedepth_viz.core.camera import PinholeCamera
from kinedepth_viz.core.types import Frame
from kinedepth_viz.eval.recording_eval import evaluate_recording
from kinedepth_viz.io.live import RelativeDepthSource
from kinedepth_viz.io.mde.cache import default_cache_dir
from kinedepth_viz.io.mde.onnx import OnnxDepthModel
from kinedepth_viz.io.recording.meta import RecordingMeta
from kinedepth_viz.io.recording.reader import Recording
from kinedepth_viz.io.recording.writer import RecordingWriter
from kinedepth_viz.robot.keypoint_spec import DEFAULT_KEYPOINT_SPEC
from kinedepth_viz.robot.model import PANDA_HOME_Q

N, W, H = 5, 80, 60


def write(path: Path, *, rel_model: OnnxDepthModel | None = None, rel_const: bool = False) -> Path:
    """Panda recording with GT; RGB a gradient; depth_rel absent, from ``rel_model``, or constant."""
    cam = PinholeCamera.look_at([1.6, 0.6, 0.9], [0.3, 0.0, 0.35], width=W, height=H, fx=0.9 * W)
    has_rel = rel_model is not None or rel_const
    meta = RecordingMeta(
        camera=cam,
        fps=10.0,
        joint_names=PANDA_JOINTS,
        robot="panda",
        keypoints_toml=DEFAULT_KEYPOINT_SPEC.read_text(),
        seg_labels={0: "background"},
        has_rel=has_rel,
        has_gt=True,
        has_seg=False,
    )
    depth = np.minimum(plane_depth(cam), 4.0)  # the table plane z = 0, capped at 4 m
    with RecordingWriter(path, meta, rel_precision="float32") as w:
        for i in range(N):
            rgb = np.zeros((H, W, 3), np.uint8)
            rgb[..., 0] = np.clip(255 / depth, 0, 255).astype(np.uint8)  # brighter = nearer
            rgb[..., 1] = np.linspace(0, 255, W)[None]
            rgb[..., 2] = 10 * i
            rel = None
            if rel_model is not None:
                rel = rel_model.predict(rgb)
            elif rel_const:
                rel = np.ones((H, W), np.float32)
            q = PANDA_HOME_Q + 0.2 * np.sin(0.3 * i + np.arange(8)) * np.r_[np.ones(7), 0.0]
            w.append(Frame(index=i, t=i / 10.0, rgb=rgb, q=q, camera=cam, depth_rel=rel, depth_gt_m=depth))
    return path


def tree_hash(path: Path) -> str:
    h = hashlib.sha256()
    for f in sorted(p for p in path.rglob("*")):
        h.update(str(f.relative_to(path)).encode())
        if f.is_file():
            h.update(f.read_bytes())
    return h.hexdigest()


@pytest.fixture(scope="module")
def setup(tmp_path_factory: pytest.TempPathFactory) -> dict:
    d = tmp_path_factory.mktemp("wiring")
    model_path = build_mean_model(d / "mean.onnx")
    model = OnnxDepthModel(model_path)
    return {
        "d": d,
        "model_path": model_path,
        "model": model,
        "rgb_only": write(d / "rgb_only"),
        "with_rel": write(d / "with_rel", rel_model=model),
    }


def _strip(res: dict) -> dict:
    res = json.loads(json.dumps(res))
    res.pop("data")
    for m in res["methods"].values():
        m.pop("ms_per_frame")
    return res


def test_eval_cli_on_rgb_only_fills_cache_and_leaves_recording(setup, capsys) -> None:
    rec, d = setup["rgb_only"], setup["d"]
    before = tree_hash(rec)
    out = d / "eval.json"
    code = run(
        [
            "eval",
            "--data",
            str(rec),
            "--mde-onnx",
            str(setup["model_path"]),
            "--method",
            "kf",
            "affine",
            "--json",
            str(out),
            "--no-progress",
        ]
    )
    assert code == 0, capsys.readouterr().err
    assert tree_hash(rec) == before
    cache = default_cache_dir(rec) / setup["model"].cache_key
    assert sorted(p.name for p in cache.glob("*.npz")) == [f"{i:06d}.npz" for i in range(N)]
    # Same numbers as the recording that stores the model's depth itself.
    want = evaluate_recording(setup["with_rel"], ["kf", "affine"]).to_json()
    assert _strip(json.loads(out.read_text())) == _strip(want)


def test_source_equals_stored_depth_and_cache_is_reused(setup) -> None:
    src = RelativeDepthSource(Recording.open(setup["rgb_only"]), setup["model"])
    assert src.meta.has_rel and len(src) == N
    ref = Recording.open(setup["with_rel"])
    for i in range(N):
        np.testing.assert_array_equal(src[i].depth_rel, ref[i].depth_rel)
    again = RelativeDepthSource(Recording.open(setup["rgb_only"]), setup["model"])
    for i in range(N):
        np.testing.assert_array_equal(again[i].depth_rel, ref[i].depth_rel)
    assert again.cache.misses == 0 and again.cache.hits == N  # the network ran once per frame, ever


def test_override_replaces_stored_depth(setup) -> None:
    rec = Recording.open(write(setup["d"] / "const_rel", rel_const=True))
    before = tree_hash(rec.path)
    over = RelativeDepthSource(rec, setup["model"])
    keep = RelativeDepthSource(rec, setup["model"], override=False)
    np.testing.assert_array_equal(over[0].depth_rel, Recording.open(setup["with_rel"])[0].depth_rel)
    np.testing.assert_array_equal(keep[0].depth_rel, np.ones((H, W), np.float32))
    assert tree_hash(rec.path) == before


def test_missing_rel_error_one_line(setup, capsys) -> None:
    rec = setup["rgb_only"]
    for argv in (
        ["eval", "--data", str(rec), "--json", str(setup["d"] / "x.json")],
        ["serve", "--data", str(rec), "--port", "0"],
    ):
        code = run(argv)
        err = capsys.readouterr().err.strip().splitlines()
        assert code == 1 and len(err) == 1
        assert err[0].endswith("recording has no relative depth: pass --mde hf:DIR or --mde onnx:FILE")


def test_replay_session_takes_source(setup) -> None:
    from kinedepth_viz.app.session import ReplaySession

    rec = setup["rgb_only"]
    src = RelativeDepthSource(Recording.open(rec), setup["model"])
    session = ReplaySession.open(rec, source=src)
    try:
        res = session.result(1)
        ref = Recording.open(setup["with_rel"])[1].depth_rel
        np.testing.assert_array_equal(res.depth_rel, ref[:: res.stride, :: res.stride])
        assert res.estimate is not None and res.scene_error_m is not None
    finally:
        session.close()


def test_replay_session_overrides_stored_depth(setup) -> None:
    """A recording with its own depth_rel replayed with --mde-onnx shows the model's, not the stored one."""
    from kinedepth_viz.app.session import ReplaySession

    path = setup["d"] / "const_rel"
    if not path.exists():
        write(path, rel_const=True)
    session = ReplaySession.open(path, source=RelativeDepthSource(Recording.open(path), setup["model"]))
    try:
        for i in (0, 1, 2):
            res = session.result(i)
            ref = Recording.open(setup["with_rel"])[i].depth_rel
            np.testing.assert_array_equal(res.depth_rel, ref[:: res.stride, :: res.stride])
    finally:
        session.close()


def test_fit_table_cli_on_rgb_only_equals_stored_depth(setup, capsys) -> None:
    from kinedepth_viz.eval.recording_eval import fit_table

    rec, d = setup["rgb_only"], setup["d"]
    before = tree_hash(rec)
    out = d / "fit.json"
    code = run(
        [
            "fit-table",
            "--data",
            str(rec),
            "--mde-onnx",
            str(setup["model_path"]),
            "--stride",
            "2",
            "--json",
            str(out),
            "--no-progress",
        ]
    )
    assert code == 0, capsys.readouterr().err
    assert tree_hash(rec) == before
    got = json.loads(out.read_text())
    want = fit_table(setup["with_rel"], stride=2).to_json()
    assert got["families"] == want["families"] and got["samples"] == want["samples"]
