"""Benchmark of `kinedepth-viz generate`: frames per second of render + simulated MDE + encode/write.

Prints one JSON object: per mesh kind and image size, the per-frame loop rate with the mean time
of each stage (stages in sequence), ``generate_fps`` of the command's own path (``sim.generate.generate``:
setup included, each frame's write overlapping the next frame's render), and the setup time (scene build, trajectory). With visual meshes it also runs a
few frames with the renderer's rebuild-per-pose BVH (``MeshScene(bvh="merged")``, the strategy
before per-part BVHs) and reports the speed-up in the same run. Targets on 2 cores (issue 11):
>= 10 fps at 320x240 (the default recording) and >= 5 fps at 640x480 with visual meshes.
Default scenario otherwise (the room, 8 objects, 2 see-through). The targets are judged on ``generate_fps``. ``cpu_ms_per_frame`` is the process's CPU
time (all threads) per frame of the loop: on a shared machine it moves less than ``fps`` with the
load of other processes; alone on 2 cores, fps lies between 1000 / cpu_ms and 2000 / cpu_ms.

    .venv/bin/python benchmarks/generate.py [--frames 40] [--mesh-kind both|collision|visual] [--merged-frames 6]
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
from kinedepth_viz.sim.generate import Simulation, generate
from kinedepth_viz.sim.scenario import default_scenario, with_overrides

SIZES = ((320, 240), (640, 480))
TARGET_FPS = {"320x240": 10.0, "640x480": 5.0}


def bench(width: int, height: int, frames: int, robot: RobotModel, out_dir: Path, *, bvh: str = "per_part") -> dict:
    """Time ``frames`` frames of the default scenario at one size (``bvh``: the MeshScene strategy)."""
    scenario = with_overrides(default_scenario(), frames=frames, width=width, height=height)
    scenario = dataclasses.replace(scenario, robot=dataclasses.replace(scenario.robot, mesh_kind=robot.mesh_kind))
    t0 = time.perf_counter()
    sim = Simulation(scenario, robot=robot)
    if bvh != "per_part":
        sim.scene.mesh_scene = sim.scene.mesh_scene.copy(bvh=bvh)
    setup_s = time.perf_counter() - t0
    stages = {"render": [], "mde": [], "write": []}
    with RecordingWriter(
        out_dir / f"bench_{robot.mesh_kind}_{bvh}_{width}x{height}", sim.meta(source="benchmark")
    ) as writer:
        t_loop, cpu_loop = time.perf_counter(), time.process_time()
        for i in range(len(sim)):
            tr = sim.trajectory
            a = time.perf_counter()
            out = sim.renderer.render(tr.q[i], {k: v[i] for k, v in tr.object_poses.items()})
            b = time.perf_counter()
            rel = sim.mde.predict(
                out.depth_m,
                seg=out.seg,
                transparent_mask=out.see_through_mask,
                behind_depth_m=out.behind_depth_m,
                rgb=out.rgb,
            )
            c = time.perf_counter()
            writer.append(
                Frame(
                    index=i,
                    t=float(tr.t[i]),
                    rgb=out.rgb,
                    q=tr.q[i],
                    camera=sim.camera,
                    depth_rel=rel,
                    depth_gt_m=out.depth_m,
                    seg=out.seg,
                )
            )
            d = time.perf_counter()
            stages["render"].append(b - a)
            stages["mde"].append(c - b)
            stages["write"].append(d - c)
        loop_s, cpu_s = time.perf_counter() - t_loop, time.process_time() - cpu_loop
    # The command's own path (writes overlap the next render on a second thread), setup included.
    t_gen = time.perf_counter()
    generate(out_dir / f"gen_{robot.mesh_kind}_{bvh}_{width}x{height}", sim.scenario, robot=robot, progress=False)
    gen_s = time.perf_counter() - t_gen
    return {
        "mesh_kind": robot.mesh_kind,
        "bvh": bvh,
        "size": f"{width}x{height}",
        "frames": frames,
        "fps": round(frames / loop_s, 2),
        "generate_fps": round(frames / gen_s, 2),
        "cpu_ms_per_frame": round(1e3 * cpu_s / frames, 1),
        "setup_s": round(setup_s, 2),
        **{f"{k}_ms_mean": round(1e3 * float(np.mean(v)), 1) for k, v in stages.items()},
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=40, help="frames at 320x240 (half as many at 640x480)")
    parser.add_argument("--mesh-kind", choices=("both", "collision", "visual"), default="both")
    parser.add_argument(
        "--merged-frames",
        type=int,
        default=6,
        help="frames per size with the rebuild-per-pose BVH (visual meshes; 0: skip)",
    )
    args = parser.parse_args()
    kinds = ("collision", "visual") if args.mesh_kind == "both" else (args.mesh_kind,)
    results, speedup = [], []
    with tempfile.TemporaryDirectory() as tmp:
        for kind in kinds:
            robot = RobotModel.load(mesh_kind=kind)
            for w, h in SIZES:
                new = bench(w, h, args.frames if w <= 320 else max(args.frames // 2, 5), robot, Path(tmp))
                results.append(new)
                if kind == "visual" and args.merged_frames > 0:
                    old = bench(w, h, args.merged_frames, robot, Path(tmp), bvh="merged")
                    results.append(old)
                    speedup.append(
                        {
                            "mesh_kind": kind,
                            "size": new["size"],
                            "fps_ratio_per_part_over_merged": round(new["fps"] / old["fps"], 2),
                            "render_ms_ratio_merged_over_per_part": round(
                                old["render_ms_mean"] / new["render_ms_mean"], 2
                            ),
                        }
                    )
    targets = [
        {
            "mesh_kind": r["mesh_kind"],
            "size": r["size"],
            "generate_fps": r["generate_fps"],
            "target_fps": TARGET_FPS[r["size"]],
            "met": r["generate_fps"] >= TARGET_FPS[r["size"]],
        }
        for r in results
        if r["bvh"] == "per_part"
    ]
    print(
        json.dumps(
            {
                "benchmark": "generate",
                "cpu_count": os.cpu_count(),
                "load_avg_1min": round(os.getloadavg()[0], 2),
                "results": results,
                "speedup": speedup,
                "targets": targets,
            },
            indent=1,
        )
    )


if __name__ == "__main__":
    main()
