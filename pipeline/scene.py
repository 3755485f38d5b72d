"""Scene sampling for the four settings (thesis section 4.2) and the label <-> parameter maps.

Labels are 0-based. With i indexing R/M (radius, mass) and k indexing F (rolling
friction): `mass` label = i, `friction` label = k, `material` and `mass_friction`
label = 3 k + i, which for `material` is also the palette index C(3(k-1)+(i-1)).
"""

from __future__ import annotations

import math
import zlib

import numpy as np

from pipeline.errors import ConfigError
from pipeline.physics import Ball

SETTINGS = ("mass", "friction", "material", "mass_friction")
SPLITS = ("train", "val", "test")
SCORED_SPLITS = ("val", "test")  # val chooses every tuned constant, test reports
# The splits whose flows the flow stage stores: what a later stage reads (train: the CNN's inputs; val: its val
# accuracy and the thesis's proposals). evaluate computes every flow from the raw frames, so test stores none.
FLOW_SPLITS = ("train", "val")

# Random sequential placement jams at ~0.547 of the area; stay well below it.
MAX_COVERAGE = 0.45


def check_setting(setting: str) -> None:
    if setting not in SETTINGS:
        raise ConfigError(f"setting: unknown setting {setting!r}; expected one of {', '.join(SETTINGS)}")


def label_table(setting: str, world: dict) -> list[dict]:
    """Every label of a setting -> the intrinsic parameters it stands for."""
    check_setting(setting)
    radii, masses, frictions, palette = world["radii"], world["masses"], world["rolling_frictions"], world["palette"]
    fr, fm, fc = world["fixed_radius_index"], world["fixed_mass_index"], world["fixed_color_index"]
    rows = []
    if setting == "mass":
        for i in range(len(radii)):
            rows.append(dict(radius=radii[i], mass=masses[i], rolling_friction=frictions[0], color=palette[fc]))
    elif setting == "friction":
        for k in range(len(frictions)):
            rows.append(dict(radius=radii[fr], mass=masses[fm], rolling_friction=frictions[k], color=palette[fc]))
    else:
        for k in range(len(frictions)):
            for i in range(len(radii)):
                color = palette[3 * k + i] if setting == "material" else palette[fc]
                rows.append(dict(radius=radii[i], mass=masses[i], rolling_friction=frictions[k], color=color))
    return [dict(label=n, **row) for n, row in enumerate(rows)]


def sim_seed(seed: int, setting: str, split: str, index: int) -> np.random.SeedSequence:
    """A simulation's own seed: regenerable alone, in any order, on any worker."""
    return np.random.SeedSequence([int(seed), zlib.crc32(setting.encode()), zlib.crc32(split.encode()), int(index)])


def check_placement(setting: str, world: dict, num_balls: int) -> None:
    """Refuse, before simulating, a placement that cannot succeed (too many or too large spheres)."""
    r_max = max(row["radius"] for row in label_table(setting, world))
    box = float(world["box_size"])
    if 2 * r_max >= box:
        raise ConfigError(f"world.radii: a sphere of radius {r_max} does not fit in a box of size {box}")
    coverage = num_balls * math.pi * r_max**2 / (box - 2 * r_max) ** 2
    if coverage > MAX_COVERAGE:
        raise ConfigError(
            f"generate.num_balls: {num_balls} spheres of radius up to {r_max} cover {coverage:.2f} of the "
            f"free floor; random placement needs at most {MAX_COVERAGE}"
        )


def sample_scene(rng: np.random.Generator, setting: str, world: dict, num_balls: int, max_speed: float,
                 max_tries: int = 10000):
    """Sample balls and their start state: positions (n, 3), velocities (n, 3)."""
    table = label_table(setting, world)
    n_r, n_f = len(world["radii"]), len(world["rolling_frictions"])
    balls = []
    for _ in range(num_balls):
        if setting == "mass":
            label = int(rng.integers(n_r))
        elif setting == "friction":
            label = int(rng.integers(n_f))
        else:
            i, k = int(rng.integers(n_r)), int(rng.integers(n_f))
            label = n_r * k + i
        row = table[label]
        balls.append(Ball(
            label=label, color=tuple(float(c) for c in row["color"]), radius=float(row["radius"]),
            mass=float(row["mass"]), rolling_friction=float(row["rolling_friction"]),
            lateral_friction=float(world["lateral_friction"]), spinning_friction=float(world["spinning_friction"]),
            restitution=float(world["restitution"]),
        ))
    half = float(world["box_size"]) / 2.0
    positions = []
    for ball in balls:
        for _ in range(max_tries):
            xy = rng.uniform(-half + ball.radius, half - ball.radius, size=2)
            if all(np.hypot(*(xy - q[:2])) > ball.radius + other.radius for q, other in zip(positions, balls)):
                positions.append(np.array([xy[0], xy[1], ball.radius]))
                break
        else:
            raise ConfigError(f"generate.num_balls: could not place {num_balls} spheres without overlap in {max_tries} tries")
    velocities = np.zeros((num_balls, 3))
    velocities[:, :2] = rng.uniform(-max_speed, max_speed, size=(num_balls, 2))
    return balls, np.array(positions), velocities
