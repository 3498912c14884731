"""``eval`` with an anchored preset reports the anchoring of every frame in its JSON (and only then)."""

from __future__ import annotations

from kinedepth_viz.eval.recording_eval import evaluate_recording
from kinedepth_viz.eval.schema_recording import RecordingEvaluation


def test_eval_json_has_the_anchoring_of_every_frame(tiny_sim_recording) -> None:
    res = evaluate_recording(tiny_sim_recording, ["kf_disparity_anchored"], oracles=False)
    a = res.anchoring
    assert a is not None and len(a["status"]) == res.frames == 4
    assert a["status"][0] == "reference" and set(a["status"][1:]) <= {"anchored", "reanchored"}
    assert a["scale"][0] == 1.0 and all(0.8 < s < 1.25 for s in a["scale"])
    assert "re-anchored at" in a["summary"]
    again = RecordingEvaluation.from_json(res.to_json())
    assert again.anchoring == a
    assert "anchoring" not in evaluate_recording(tiny_sim_recording, ["kf"], oracles=False).to_json()
