"""Simulate and render one simulation; generate whole splits in parallel (joblib)."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import numpy as np
from joblib import Parallel, delayed
from tqdm import tqdm

from pipeline.camera import Camera
from pipeline.dataset import sim_name, write_simulation
from pipeline.physics import World, rolling_spin
from pipeline.scene import SPLITS, check_placement, check_setting, sample_scene, sim_seed


def num_frames(params: dict) -> int:
    return int(round(params["generate"]["duration_s"] * params["generate"]["fps"]))


def simulate(params: dict, setting: str, split: str, index: int):
    """One simulation from its own seed: (info, states (n, T, 13), frames, masks)."""
    gen, world = params["generate"], params["world"]
    camera = Camera.from_params(params["camera"], world)
    rng = np.random.default_rng(sim_seed(params["seed"], setting, split, index))
    balls, positions, velocities = sample_scene(rng, setting, world, int(gen["num_balls"]), float(gen["max_speed"]))
    radii = np.array([b.radius for b in balls])
    spins = rolling_spin(velocities, radii) if gen["initial_spin"] == "rolling" else np.zeros_like(velocities)
    T = num_frames(params)
    states = np.empty((len(balls), T, 13))
    frames, masks = [], []
    with World(world, camera, balls, int(gen["fps"]), int(params["camera"]["sphere_segments"])) as sim:
        sim.reset(positions, velocities, spins)
        for j in range(T):
            if j:
                sim.step_frame()
            states[:, j] = sim.state()
            rgb, mask = sim.render()
            frames.append(rgb)
            masks.append(mask)
    info = {
        "setting": setting,
        "split": split,
        "index": index,
        "fps": int(gen["fps"]),
        "num_balls": len(balls),
        "num_frames": T,
        "width": camera.width,
        "height": camera.height,
        "physics_hz": int(world["physics_hz"]),
        "gravity": float(world["gravity"]),
        "box_size": float(world["box_size"]),
        "initial_spin": gen["initial_spin"],
        "lateral_friction": float(world["lateral_friction"]),
        "spinning_friction": float(world["spinning_friction"]),
        "restitution": float(world["restitution"]),
        "camera": camera.to_json(),
    }
    for i, ball in enumerate(balls):
        info[str(i)] = ball.to_json()
    return info, states, frames, masks


def _write_one(params: dict, setting: str, split: str, index: int, out: Path) -> None:
    info, states, frames, masks = simulate(params, setting, split, index)
    write_simulation(out / split / sim_name(index), info, states, frames, masks)


def generate_setting(params: dict, setting: str, out: Path | str, n_jobs: int | None = None,
                     progress: bool = True) -> None:
    """All splits of one setting into `out` (written to `out`.tmp, renamed into place at the end)."""
    check_setting(setting)
    gen = params["generate"]
    check_placement(setting, params["world"], int(gen["num_balls"]))
    out = Path(out)
    tmp = out.with_name(out.name + ".tmp")
    if tmp.exists():
        shutil.rmtree(tmp)
    jobs = [(split, i) for split in SPLITS for i in range(int(gen["sims"][split]))]
    for split in SPLITS:
        (tmp / split).mkdir(parents=True)
    n_jobs = int(params["parallel"]["n_jobs"]) if n_jobs is None else n_jobs
    tasks = (delayed(_write_one)(params, setting, split, i, tmp) for split, i in jobs)
    runner = Parallel(n_jobs=n_jobs, backend=params["parallel"].get("backend", "loky"), return_as="generator")
    for _ in tqdm(runner(tasks), total=len(jobs), desc=f"generate {setting}", unit="sim", disable=not progress):
        pass
    if out.exists():
        shutil.rmtree(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    os.replace(tmp, out)
