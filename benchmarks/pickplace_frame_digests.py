"""Digests of every frame of pick-place trials: rendered images, the depth model's output, β_t; prints JSON.

A speed-up must leave every frame the same to the bit, not only the trial results (which are rounded):
run this on the code before and after and compare the two outputs (``cmp`` or ``diff``). For each frame:
sha256 of the renderer's rgb, depth, seg, see-through mask and depth behind (``sim.render.Renderer.render``),
of the simulated MDE's output (``SimulatedMde.predict``), and and of q, β_t and the state estimate after each frame.

Usage: ``PYTHONPATH=. .venv/bin/python benchmarks/pickplace_frame_digests.py [--trials 0 1] [--method kf oracle]``.
"""

from __future__ import annotations

import argparse
import hashlib
import json

import numpy as np


def _digest(*arrays: np.ndarray | None) -> str:
    h = hashlib.sha256()
    for a in arrays:
        h.update(b"none" if a is None else repr((a.dtype.str, a.shape)).encode() + np.ascontiguousarray(a).tobytes())
    return h.hexdigest()[:16]


def main() -> None:
    import torch

    from kinedepth_viz.pickplace import episode as episode_mod
    from kinedepth_viz.pickplace.config import TaskConfig
    from kinedepth_viz.pickplace.run import run_trial, trial_placements
    from kinedepth_viz.sim.mde_sim import SimulatedMde
    from kinedepth_viz.sim.render import Renderer

    ap = argparse.ArgumentParser()
    ap.add_argument("--trials", type=int, nargs="+", default=[0, 1])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--method", nargs="+", default=["kf", "oracle"])
    args = ap.parse_args()
    torch.set_num_threads(1)  # as in a pool worker
    log: list[str] = []
    render, predict = Renderer.render, SimulatedMde.predict

    def rec_render(self, *a, **k):
        f = render(self, *a, **k)
        log.append("render " + _digest(f.rgb, f.depth_m, f.seg, f.see_through_mask, f.behind_depth_m))
        return f

    def rec_predict(self, *a, **k):
        out = predict(self, *a, **k)
        log.append("mde " + _digest(out))
        return out

    Renderer.render, SimulatedMde.predict = rec_render, rec_predict
    frame = episode_mod.Episode._frame

    def rec_frame(self, *a, **k):
        out = frame(self, *a, **k)
        beta, x_hat = getattr(self, "beta", None), self.x_hat
        log.append(
            "q beta x_hat "
            + _digest(self.q, None if beta is None else np.asarray(beta), None if x_hat is None else np.asarray(x_hat))
        )
        return out

    episode_mod.Episode._frame = rec_frame
    plan = trial_placements(max(args.trials) + 1, args.seed)
    out = {}
    for m in args.method:
        for k in args.trials:
            log.clear()
            res = run_trial(m, *plan[k], TaskConfig(), trial=k).to_json()
            res = {key: v for key, v in res.items() if key not in ("wall_s", "stage_s")}
            out[f"{m}/{k}"] = {"frames": list(log), "result": res}
    print(json.dumps(out, indent=0))


if __name__ == "__main__":
    main()
