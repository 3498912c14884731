"""Benchmark MeshScene.render: Panda + table + 3 objects, a new robot pose every render.

Prints JSON: median ms per render after a pose change and per render of the same pose, at
320x240 and 640x480, for collision and visual meshes, with the per-part BVHs (default) and with
one merged BVH rebuilt at every pose change (``MeshScene(bvh="merged")``), and their ratio.

    .venv/bin/python benchmarks/raycast.py [--repeats 10]
"""

from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np
import trimesh

from kinedepth_viz.core.camera import PinholeCamera
from kinedepth_viz.robot.model import RobotModel
from kinedepth_viz.robot.raycast import MeshScene, add_robot, update_robot


def _scene(robot: RobotModel, bvh: str) -> MeshScene:
    scene = MeshScene(bvh=bvh)
    add_robot(scene, robot, robot.home_q)
    T_table = trimesh.transformations.translation_matrix([0.4, 0.0, -0.025])
    scene.add("table", trimesh.creation.box((1.6, 1.2, 0.05)), seg_id=100, T_base_part=T_table)
    for i in range(3):
        T = trimesh.transformations.translation_matrix([0.55, -0.25 + 0.25 * i, 0.04])
        scene.add(f"object{i}", trimesh.creation.icosphere(3, 0.04), seg_id=101 + i, T_base_part=T)
    return scene


def _time(scene: MeshScene, robot: RobotModel, cam: PinholeCamera, qs: np.ndarray) -> tuple[float, float, float]:
    """(median ms after a pose change, median ms for the same pose, hit fraction)."""
    scene.render(cam)  # warm-up: BVHs, ray cache, thread pool
    moved, same = [], []
    for q in qs:
        update_robot(scene, robot, q)
        t0 = time.perf_counter()
        hits = scene.render(cam)
        moved.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        scene.render(cam)
        same.append(time.perf_counter() - t0)
    return 1e3 * float(np.median(moved)), 1e3 * float(np.median(same)), float(np.isfinite(hits.depth_m).mean())


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=10)
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    out: dict = {"cpu_count": os.cpu_count(), "load_avg_1min": round(os.getloadavg()[0], 2), "results": []}
    for kind in ("collision", "visual"):
        robot = RobotModel.load(mesh_kind=kind)
        qs = robot.random_configuration(rng, args.repeats)
        for w, h in ((320, 240), (640, 480)):
            cam = PinholeCamera.look_at([1.6, 0.9, 1.1], [0.35, 0.0, 0.35], width=w, height=h, fx=0.9 * w)
            row: dict = {
                "mesh_kind": kind,
                "size": f"{w}x{h}",
                "triangles": int(sum(len(m.faces) for m in robot.link_meshes().values())),
            }
            for bvh in ("per_part", "merged"):
                moved, same, frac = _time(_scene(robot, bvh), robot, cam, qs)
                row[f"{bvh}_ms_new_pose"] = round(moved, 1)
                row[f"{bvh}_ms_same_pose"] = round(same, 1)
            row["new_pose_ratio_merged_over_per_part"] = round(
                row["merged_ms_new_pose"] / row["per_part_ms_new_pose"], 2
            )
            row["hit_fraction"] = round(frac, 3)
            out["results"].append(row)
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
