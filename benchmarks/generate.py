"""Benchmark of `kinedepth-viz generate`: frames per second of render + simulated MDE + encode/write.

Prints one JSON object: per image size, the setup time (robot load, scene build, trajectory) and
the per-frame loop rate, with the mean time of each stage. Targets on 2 cores: >= 10 fps at
320x240 and >= 3 fps at 640x480 (default scenario: collision meshes, 6 objects, 2 see-through).

    .venv/bin/python benchmarks/generate.py [--frames 40] [--mesh-kind collision|visual]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import tempfile
import time
from pathlib import Path

import numpy as np

from kinedepth_viz.core.types import Frame
from kinedepth_viz.io.recording.writer import RecordingWriter
from kinedepth_viz.robot.model import RobotModel
from kinedepth_viz.sim.generate import Simulation
from kinedepth_viz.sim.scenario import default_scenario, with_overrides


def bench(width: int, height: int, frames: int, robot: RobotModel, out_dir: Path) -> dict:
    scenario = with_overrides(default_scenario(), frames=frames, width=width, height=height)
    scenario = dataclasses.replace(scenario, robot=dataclasses.replace(scenario.robot, mesh_kind=robot.mesh_kind))
    t0 = time.perf_counter()
    sim = Simulation(scenario, robot=robot)
    setup_s = time.perf_counter() - t0
    stages = {"render": [], "mde": [], "write": []}
    with RecordingWriter(out_dir / f"bench_{width}x{height}", sim.meta(source="benchmark")) as writer:
        t_loop = time.perf_counter()
        for i in range(len(sim)):
            tr = sim.trajectory
            a = time.perf_counter()
            out = sim.renderer.render(tr.q[i], {k: v[i] for k, v in tr.object_poses.items()})
            b = time.perf_counter()
            rel = sim.mde.predict(out.depth_m, seg=out.seg, transparent_mask=out.see_through_mask,
                                  behind_depth_m=out.behind_depth_m, rgb=out.rgb)
            c = time.perf_counter()
            writer.append(Frame(index=i, t=float(tr.t[i]), rgb=out.rgb, q=tr.q[i], camera=sim.camera,
                                depth_rel=rel, depth_gt_m=out.depth_m, seg=out.seg))
            d = time.perf_counter()
            stages["render"].append(b - a)
            stages["mde"].append(c - b)
            stages["write"].append(d - c)
        loop_s = time.perf_counter() - t_loop
    return {
        "size": f"{width}x{height}",
        "frames": frames,
        "fps": round(frames / loop_s, 2),
        "setup_s": round(setup_s, 2),
        **{f"{k}_ms_mean": round(1e3 * float(np.mean(v)), 1) for k, v in stages.items()},
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=40)
    parser.add_argument("--mesh-kind", choices=("collision", "visual"), default="collision")
    args = parser.parse_args()
    robot = RobotModel.load(mesh_kind=args.mesh_kind)
    with tempfile.TemporaryDirectory() as tmp:
        results = [bench(w, h, args.frames if w <= 320 else max(args.frames // 2, 5), robot, Path(tmp))
                   for w, h in ((320, 240), (640, 480))]
    print(json.dumps({"benchmark": "generate", "mesh_kind": args.mesh_kind, "cpu_count": os.cpu_count(),
                      "results": results}, indent=1))


if __name__ == "__main__":
    main()
