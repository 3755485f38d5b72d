"""Reading params.yaml and failing fast on impossible parameters (one line naming the parameter)."""

from __future__ import annotations

from pathlib import Path

import yaml

from pipeline.errors import ConfigError

# What the renderer draws besides the spheres (conf/camera; pipeline/physics.World): under them, nothing (white)
# or PyBullet's checker; around them, nothing or grey walls. Here, not in physics: this module loads before numpy.
FLOORS = ("plain", "checker")
WALLS = ("hidden", "shown")

PARAMS_FILE = Path("params.yaml")


class Params(dict):
    """params.yaml as nested dicts in which a missing key raises ConfigError naming its dotted path.

    A stage runs with exactly the params dvc.yaml declares for it (tests/test_dvc_deps.py), so reading
    an undeclared key fails in one line that names it, in a joblib worker as anywhere.
    """

    def __init__(self, data: dict, prefix: str = ""):
        super().__init__((k, Params(v, f"{prefix}{k}.") if isinstance(v, dict) else v) for k, v in data.items())
        self.prefix = prefix

    def __missing__(self, key):
        raise ConfigError(f"{self.prefix}{key}: missing from params")


def load_params(path: Path | str = PARAMS_FILE) -> Params:
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"{path}: params file is missing")
    try:
        params = yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path}: not valid YAML ({exc})".replace("\n", " ")) from None
    if not isinstance(params, dict):
        raise ConfigError(f"{path}: expected a mapping at the top level")
    return Params(params)


def get(params: dict, dotted: str):
    node = params
    for part in dotted.split("."):
        if not isinstance(node, dict) or part not in node:
            raise ConfigError(f"{dotted}: missing from params")
        node = node[part]
    return node


def positive(params: dict, dotted: str, kind=float):
    value = get(params, dotted)
    try:
        number = kind(value)
    except (TypeError, ValueError):
        raise ConfigError(f"{dotted}: expected a {kind.__name__}, got {value!r}") from None
    not_whole = kind is int and number != value
    if isinstance(value, bool) or not_whole or number <= 0:
        raise ConfigError(f"{dotted}: must be a positive {kind.__name__}, got {value!r}")
    return number


def non_negative(params: dict, dotted: str) -> float:
    value = get(params, dotted)
    if isinstance(value, bool) or not isinstance(value, (int, float)) or value < 0:
        raise ConfigError(f"{dotted}: must be a non-negative number, got {value!r}")
    return float(value)


def validate_world(params: dict) -> int:
    """Check the world block; returns the physics rate."""
    for key in ("box_size", "wall_height", "gravity"):
        positive(params, f"world.{key}")
    hz = positive(params, "world.physics_hz", int)
    for key in ("radii", "masses", "rolling_frictions", "palette"):
        values = get(params, f"world.{key}")
        if not isinstance(values, list) or not values:
            raise ConfigError(f"world.{key}: must be a non-empty list")
    for key in ("radii", "masses"):
        if any(not isinstance(v, (int, float)) or v <= 0 for v in get(params, f"world.{key}")):
            raise ConfigError(f"world.{key}: every value must be positive, got {get(params, f'world.{key}')}")
    if len(params["world"]["radii"]) != len(params["world"]["masses"]):
        raise ConfigError("world.masses: needs one mass per radius in world.radii")
    if any(not isinstance(v, (int, float)) or v < 0 for v in params["world"]["rolling_frictions"]):
        raise ConfigError("world.rolling_frictions: every value must be non-negative")
    n_labels = len(params["world"]["radii"]) * len(params["world"]["rolling_frictions"])
    palette = params["world"]["palette"]
    if len(palette) < n_labels or any(len(c) != 3 or not all(0 <= x <= 1 for x in c) for c in palette):
        raise ConfigError(f"world.palette: needs at least {n_labels} RGB colours in [0, 1]")
    for key in ("lateral_friction", "spinning_friction"):
        non_negative(params, f"world.{key}")
    b = non_negative(params, "world.restitution")
    if b > 1:
        raise ConfigError(f"world.restitution: must lie in [0, 1], got {b}")
    for key, n in (("fixed_radius_index", len(params["world"]["radii"])),
                   ("fixed_mass_index", len(params["world"]["masses"])),
                   ("fixed_color_index", len(palette))):
        idx = get(params, f"world.{key}")
        if not isinstance(idx, int) or not 0 <= idx < n:
            raise ConfigError(f"world.{key}: must be an index below {n}, got {idx!r}")
    return hz


def validate_camera(params: dict) -> None:
    positive(params, "camera.width", int)
    positive(params, "camera.height", int)
    distance = positive(params, "camera.distance")
    if distance <= get(params, "world.box_size"):  # the near clip plane sits box_size below the camera
        raise ConfigError(f"camera.distance: must exceed world.box_size, got {distance}")
    if get(params, "camera.view") is not None:
        positive(params, "camera.view")
    for key, options in (("floor", FLOORS), ("walls", WALLS)):
        if get(params, f"camera.{key}") not in options:
            raise ConfigError(f"camera.{key}: expected one of {', '.join(options)}, got {get(params, f'camera.{key}')!r}")
    if positive(params, "camera.sphere_segments", int) < 8:
        raise ConfigError("camera.sphere_segments: must be at least 8")


def validate_generate(params: dict) -> None:
    """Everything the generate stage reads."""
    hz = validate_world(params)
    validate_camera(params)
    fps = positive(params, "generate.fps", int)
    if hz % fps:
        raise ConfigError(f"generate.fps: {fps} does not divide world.physics_hz={hz}")
    duration = positive(params, "generate.duration_s")
    frames = duration * fps
    if abs(frames - round(frames)) > 1e-9:
        raise ConfigError(f"generate.duration_s: {duration} s is not a whole number of frames at {fps} fps")
    positive(params, "generate.num_balls", int)
    non_negative(params, "generate.max_speed")
    spin = get(params, "generate.initial_spin")
    if spin not in ("zero", "rolling"):
        raise ConfigError(f"generate.initial_spin: expected zero or rolling, got {spin!r}")
    sims = get(params, "generate.sims")
    for split in ("train", "val", "test"):
        positive(params, f"generate.sims.{split}", int)
    unknown = set(sims) - {"train", "val", "test"}
    if unknown:
        raise ConfigError(f"generate.sims: unknown splits {sorted(unknown)}")
    if not isinstance(get(params, "seed"), int):
        raise ConfigError("seed: must be an integer")
    positive(params, "parallel.n_jobs", int)
