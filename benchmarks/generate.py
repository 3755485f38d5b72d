"""Generate throughput: frames per second (simulate + render + write), n_jobs = 1 and 2, at 256x256.

The baseline, measured in the same run, is the naive single-process loop a first
generator would be: PyBullet's own sphere and a visible floor, render every frame,
PIL to save, a pandas row per frame to CSV. Also prints the disk size estimate at
paper scale (4 settings x 1400 simulations).

    .venv/bin/python benchmarks/generate.py [--sims 8]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd
from PIL import Image

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pipeline.camera import Camera  # noqa: E402
from pipeline.generate import num_frames  # noqa: E402
from pipeline.physics import p  # noqa: E402
from pipeline.scene import sample_scene, sim_seed  # noqa: E402
from stages.generate import generate_setting  # noqa: E402
from tests.conftest import composed  # noqa: E402


def naive_loop(params: dict, sims: int, out: Path) -> int:
    world, gen = params["world"], params["generate"]
    cam = Camera.from_params(params["camera"], world)
    T = num_frames(params)
    for index in range(sims):
        rng = np.random.default_rng(sim_seed(params["seed"], "mass", "train", index))
        balls, pos, vel = sample_scene(rng, "mass", world, gen["num_balls"], gen["max_speed"])
        c = p.connect(p.DIRECT)
        p.setGravity(0, 0, -9.81, physicsClientId=c)
        p.setTimeStep(1 / 240, physicsClientId=c)
        floor = p.createCollisionShape(p.GEOM_BOX, halfExtents=[0.55, 0.55, 0.05], physicsClientId=c)
        floor_vis = p.createVisualShape(p.GEOM_BOX, halfExtents=[0.55, 0.55, 0.05], rgbaColor=[0.9, 0.9, 0.9, 1], physicsClientId=c)
        p.createMultiBody(0, floor, floor_vis, [0, 0, -0.05], physicsClientId=c)
        ids = []
        for b, x, v in zip(balls, pos, vel):
            col = p.createCollisionShape(p.GEOM_SPHERE, radius=b.radius, physicsClientId=c)
            vis = p.createVisualShape(p.GEOM_SPHERE, radius=b.radius, rgbaColor=[*b.color, 1], physicsClientId=c)
            body = p.createMultiBody(b.mass, col, vis, x.tolist(), physicsClientId=c)
            p.resetBaseVelocity(body, v.tolist(), [0, 0, 0], physicsClientId=c)
            ids.append(body)
        folder = out / f"naive-{index}"
        folder.mkdir()
        rows = {i: pd.DataFrame() for i in range(len(ids))}
        for j in range(T):
            for _ in range(8):
                p.stepSimulation(physicsClientId=c)
            _, _, rgba, _, seg = p.getCameraImage(cam.width, cam.height, cam.view_matrix, cam.projection_matrix,
                                                  renderer=p.ER_TINY_RENDERER, physicsClientId=c)
            Image.fromarray(np.asarray(rgba, np.uint8).reshape(cam.height, cam.width, 4)[..., :3]).save(folder / f"timestep-{j}.png")
            Image.fromarray(np.asarray(seg, np.int32).reshape(cam.height, cam.width).astype(np.uint8)).save(folder / f"mask-{j}.png")
            for i, body in enumerate(ids):
                pos_j, orn = p.getBasePositionAndOrientation(body, physicsClientId=c)
                lin, ang = p.getBaseVelocity(body, physicsClientId=c)
                rows[i] = pd.concat([rows[i], pd.DataFrame([[j, *pos_j, *orn, *lin, *ang]])])
        for i, table in rows.items():
            table.to_csv(folder / f"ball-{i}.csv", index=False)
        p.disconnect(c)
    return sims * T


def ours(params: dict, sims: int, out: Path, n_jobs: int) -> int:
    params = {**params, "generate": {**params["generate"], "sims": {"train": sims, "val": 0, "test": 0}},
              "parallel": {**params["parallel"], "n_jobs": n_jobs}}
    generate_setting(params, "mass", out / f"ours-{n_jobs}", progress=False)
    return sims * num_frames(params)


def timed(fn, *args) -> float:
    start = time.perf_counter()
    frames = fn(*args)
    return frames / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--sims", type=int, default=8)
    args = parser.parse_args()
    params = composed(["camera.width=256", "camera.height=256"])
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp)
        ours(params, 2, out, 2)  # warm-up: worker start, imports
        base = timed(naive_loop, params, args.sims, out)
        one = timed(ours, params, args.sims, out, 1)
        two = timed(ours, params, args.sims, out, 2)
        sim_dir = next((out / "ours-2" / "train").iterdir())
        per_sim = sum(f.stat().st_size for f in sim_dir.iterdir())
    print(f"naive loop (1 process):  {base:7.1f} frames/s   ratio 1.00")
    print(f"ours n_jobs=1:           {one:7.1f} frames/s   ratio {one / base:.2f}")
    print(f"ours n_jobs=2:           {two:7.1f} frames/s   ratio {two / base:.2f}   (target >= 200 frames/s)")
    paper = 4 * 1400 * per_sim
    print(f"disk: {per_sim / 1e3:.0f} kB per simulation -> paper scale (4 x 1400 sims) ~ {paper / 1e9:.1f} GB")


if __name__ == "__main__":
    main()
