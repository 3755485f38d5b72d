"""Simulate and render one simulation from its own seed."""

from __future__ import annotations

import numpy as np

from pipeline.camera import Camera
from pipeline.physics import World, rolling_spin
from pipeline.scene import sample_scene, sim_seed


def scenery_params(camera: dict) -> dict:
    """What the renderer draws besides the spheres (conf/camera: floor, walls), as World takes it."""
    return {"floor": camera.get("floor", "plain"), "walls": camera.get("walls", "hidden")}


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
    scenery = scenery_params(params["camera"])
    with World(world, camera, balls, int(gen["fps"]), int(params["camera"]["sphere_segments"]), **scenery) as sim:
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
        "camera": {**camera.to_json(), **scenery},
    }
    for i, ball in enumerate(balls):
        info[str(i)] = ball.to_json()
    return info, states, frames, masks


def render_background(params: dict) -> np.ndarray:
    """The empty box as the generator's camera sees it (what a user photographs before the spheres roll)."""
    camera = Camera.from_params(params["camera"], params["world"])
    with World(params["world"], camera, [], int(params["generate"]["fps"]), int(params["camera"]["sphere_segments"]),
               **scenery_params(params["camera"])) as sim:
        return sim.render()[0]
