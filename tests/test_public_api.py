"""The README's snippet works as written, and the core imports no viser or simulator."""

from __future__ import annotations

import subprocess
import sys

import numpy as np


def test_readme_snippet_recovers_metric_depth() -> None:
    import kinedepth_viz as kd

    beta_true = np.array([0.05, -0.6, 2.4])  # Z = 0.05 r^2 - 0.6 r + 2.4
    rng = np.random.default_rng(0)
    est = kd.make_estimator("kf", sigma0=1.0, sigma_t=1e-6, sigma_o=1e-4)
    for _ in range(50):
        r = rng.uniform(1.0, 3.0, size=7)
        o = kd.get_regressor("poly2").apply(r, beta_true) + rng.normal(0, 0.01, size=7)
        b = est.step(kd.Observation(rel=r, depth_m=o))
    assert b.mean.shape == (3,) and b.cov.shape == (3, 3)
    rel_map = np.linspace(1.0, 3.0, 100).reshape(10, 10)
    depth_m = kd.get_regressor("poly2").apply(rel_map, b.mean)
    truth = kd.get_regressor("poly2").apply(rel_map, beta_true)
    assert np.max(np.abs(depth_m - truth)) < 0.01


def test_core_does_not_import_viser_or_simulator() -> None:
    code = (
        "import sys, kinedepth_viz, kinedepth_viz.robot.model, kinedepth_viz.observe.keypoints, kinedepth_viz.io.recording.reader;"
        "bad = [m for m in sys.modules if m.startswith(('viser', 'kinedepth_viz.sim', 'kinedepth_viz.app'))];"
        "print(','.join(bad))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == ""


def test_readme_robot_snippet_runs_on_the_demo_recording(monkeypatch) -> None:
    """The README's "With a robot and a camera" block, run as written on the bundled recording."""
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    monkeypatch.chdir(root)  # the snippet names demo_data/ relative to the checkout
    readme = (root / "README.md").read_text()
    block = readme.split("With a robot and a camera:")[1].split("```python")[1].split("```")[0]
    import kinedepth_viz as kd

    scope: dict = {"kd": kd}
    exec(compile(block, "README.md", "exec"), scope)  # noqa: S102 - our own README
    assert scope["p_base"].shape[1] == 3 and len(scope["p_base"]) > 1000
    assert np.isfinite(scope["b"].mean).all()
