"""A bad frame is skipped alone by eval: one log line per bad frame, no traceback, the numbers of the
recording with that frame removed, the skipped frames in the JSON; nothing left to score is an error."""

from __future__ import annotations

import json
import logging
from pathlib import Path

import numpy as np
import pytest
from support import CORRUPTIONS, assert_one_bad_frame_line, copy_recording, damaged_copy, make_recording

N, K = 8, 3
"""Frames of the test recording, and the one damaged."""


@pytest.fixture(scope="module")
def intact(tmp_path_factory) -> Path:
    return make_recording(tmp_path_factory.mktemp("adv") / "intact", frames=N, width=64, height=48)


@pytest.fixture(scope="module")
def without_k(intact, tmp_path_factory) -> Path:
    return copy_recording(intact, tmp_path_factory.mktemp("adv") / "without_k", drop=(K,))


def eval_json(rec: Path, out: Path, *extra: str) -> tuple[int, dict | None]:
    from kinedepth_viz.cli.main import run

    code = run(["eval", "--data", str(rec), "--json", str(out), "--method", "kf", "--no-progress", *extra])
    return code, json.loads(out.read_text()) if out.exists() else None


@pytest.fixture(scope="module")
def reference_eval(without_k, tmp_path_factory) -> dict:
    code, d = eval_json(without_k, tmp_path_factory.mktemp("adv") / "ref.json")
    assert code == 0
    return d


@pytest.mark.parametrize("kind", CORRUPTIONS)
def test_eval_skips_a_bad_frame_alone(kind, intact, reference_eval, tmp_path, caplog, capsys, monkeypatch):
    monkeypatch.delenv("KINEDEPTH_VIZ_DEBUG", raising=False)
    caplog.set_level(logging.WARNING)
    code, d = eval_json(damaged_copy(intact, tmp_path / "rec", kind, (K,)), tmp_path / "e.json")
    assert code == 0 and "Traceback" not in capsys.readouterr().err
    assert_one_bad_frame_line(caplog.records, K, kind)
    field, reason = CORRUPTIONS[kind]
    assert (d["frames"], d["scored_frames"], d["skipped_frames"]) == (N - 1, N - 1, 1)
    assert d["skipped"][0]["frame"] == K and d["skipped"][0]["reason"].startswith(f"{field}: {reason}")
    for name, m in reference_eval["methods"].items():  # every number as without frame K
        got = d["methods"][name]
        for key in ("final_beta", "scene_error_m", "keypoint_error_m", "keypoint_frames", "scene_coverage"):
            np.testing.assert_allclose(
                np.array(got[key], dtype=float), np.array(m[key], dtype=float), rtol=1e-9, err_msg=f"{name} {key}"
            )


@pytest.mark.parametrize(
    "case, args, message",
    [
        ("every depth_rel NaN", (), f"no frame scored ({N} of {N} frames could not be read)"),
        ("--skip-frames 100", ("--skip-frames", "100"), f"skipping 100 frames leaves none of its {N} frames to score"),
    ],
)
def test_eval_with_nothing_to_score_is_an_error(case, args, message, intact, tmp_path, capsys):
    rec = damaged_copy(intact, tmp_path / "rec", "nan_depth_rel", tuple(range(N))) if not args else intact
    code, d = eval_json(rec, tmp_path / "e.json", *args)
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 1 and d is None
    assert err[-1] == f"kinedepth-viz: error: {rec}: {message}", err
    assert not any("Traceback" in line for line in err)


def test_fit_table_skips_a_bad_frame_alone(intact, without_k, tmp_path, caplog):
    from kinedepth_viz.eval.recording_eval import fit_table

    caplog.set_level(logging.WARNING)
    got = fit_table(damaged_copy(intact, tmp_path / "rec", "directory", (K,)), families=("poly2", "inverse_affine"))
    assert_one_bad_frame_line(caplog.records, K, "directory")
    want = fit_table(without_k, families=("poly2", "inverse_affine"))
    assert (got.frames, got.samples, got.skipped) == (N - 1, want.samples, ((K, got.skipped[0][1]),))
    assert {f: v.to_json() for f, v in got.families.items()} == {f: v.to_json() for f, v in want.families.items()}
    assert got.to_json()["skipped_frames"] == 1
