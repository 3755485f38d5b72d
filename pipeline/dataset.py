"""Simulation folders on disk: write one, load and validate one.

    sim-NNNNN/         one simulation (the stages keep them in data/sims/<setting>/<split>/)
        info.json          fps, sizes, dynamics, camera block, per-ball intrinsics ("0", "1", ...)
        ball-<i>.csv       one row per frame: timestep + physics.STATE_COLUMNS (SI, world frame)
        timestep-<j>.png   RGB frame j (j from 0)
        mask-<j>.png       instance ids: 0 background, i + 1 for ball i
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import pandas as pd

from pipeline.atomic import atomic_dir
from pipeline.camera import Camera
from pipeline.errors import DataError
from pipeline.physics import STATE_COLUMNS, Ball

CSV_COLUMNS = ["timestep", *STATE_COLUMNS]
# Fast deflate with run-length matching: the frames are flat colour on white.
PNG_PARAMS = [cv2.IMWRITE_PNG_COMPRESSION, 1, cv2.IMWRITE_PNG_STRATEGY, cv2.IMWRITE_PNG_STRATEGY_RLE]


def sim_name(index: int) -> str:
    return f"sim-{index:05d}"


def sim_dirs(root: Path | str) -> list[Path]:
    """The simulation folders of one split, in index order."""
    root = Path(root)
    if not root.is_dir():
        raise DataError(f"{root}: split folder is missing")
    return sorted(d for d in root.iterdir() if d.is_dir() and d.name.startswith("sim-"))


def write_png(path: Path, image: np.ndarray) -> None:
    img = cv2.cvtColor(image, cv2.COLOR_RGB2BGR) if image.ndim == 3 else image
    if not cv2.imwrite(str(path), img, PNG_PARAMS):
        raise DataError(f"{path}: could not write PNG")


def read_png(path: Path, color: bool) -> np.ndarray:
    if not path.is_file():
        raise DataError(f"{path}: missing")
    img = cv2.imread(str(path), cv2.IMREAD_COLOR if color else cv2.IMREAD_UNCHANGED)
    if img is None:
        raise DataError(f"{path}: corrupt or unreadable PNG")
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB) if color else img


def write_simulation(folder: Path, info: dict, states: np.ndarray, frames, masks) -> None:
    """Write a simulation folder whole or not at all."""
    with atomic_dir(folder) as tmp:
        (tmp / "info.json").write_text(json.dumps(info, indent=2))
        steps = np.arange(states.shape[1])
        for i, ball_states in enumerate(states):
            table = pd.DataFrame(ball_states, columns=STATE_COLUMNS)
            table.insert(0, "timestep", steps)
            table.to_csv(tmp / f"ball-{i}.csv", index=False, float_format="%.17g")
        for j, (frame, mask) in enumerate(zip(frames, masks)):
            write_png(tmp / f"timestep-{j}.png", frame)
            write_png(tmp / f"mask-{j}.png", mask)


@dataclass
class Simulation:
    path: Path
    info: dict
    camera: Camera
    balls: list[Ball]
    states: np.ndarray  # (n, T, 13) physics.STATE_COLUMNS per frame
    frames: np.ndarray | None  # (T, H, W, 3) uint8 RGB
    masks: np.ndarray | None  # (T, H, W) uint8

    @property
    def fps(self) -> int:
        return int(self.info["fps"])

    @property
    def num_frames(self) -> int:
        return self.states.shape[1]

    def positions_px(self) -> np.ndarray:
        """(n, T, 2) projected sphere centres."""
        return self.camera.project(self.states[..., 0:3])

    def velocities_px(self) -> np.ndarray:
        """(n, T, 2) instantaneous image velocities (pixels per frame)."""
        return self.camera.velocity_to_pixels(self.states[..., 0:3], self.states[..., 7:10], self.fps)


INFO_KEYS = ("fps", "num_balls", "num_frames", "width", "height", "physics_hz", "camera")


def load_info(folder: Path) -> dict:
    path = Path(folder) / "info.json"
    if not path.is_file():
        raise DataError(f"{path}: missing")
    try:
        info = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise DataError(f"{path}: corrupt JSON ({exc})") from None
    missing = [k for k in INFO_KEYS if k not in info] + [str(i) for i in range(int(info.get("num_balls", 0))) if str(i) not in info]
    if missing:
        raise DataError(f"{path}: missing keys {', '.join(missing)}")
    return info


def load_states(folder: Path, num_balls: int, num_frames: int) -> np.ndarray:
    states = np.empty((num_balls, num_frames, len(STATE_COLUMNS)))
    for i in range(num_balls):
        path = Path(folder) / f"ball-{i}.csv"
        if not path.is_file():
            raise DataError(f"{path}: missing")
        try:
            table = pd.read_csv(path)
        except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as exc:
            raise DataError(f"{path}: corrupt CSV ({exc})") from None
        if list(table.columns) != CSV_COLUMNS:
            raise DataError(f"{path}: columns {list(table.columns)} differ from {CSV_COLUMNS}")
        if len(table) != num_frames:
            raise DataError(f"{path}: {len(table)} rows, expected {num_frames} (one per frame)")
        values = table[STATE_COLUMNS].to_numpy(dtype=float)
        if not np.isfinite(values).all() or not (table["timestep"].to_numpy() == np.arange(num_frames)).all():
            raise DataError(f"{path}: NaN, infinite or out-of-order rows")
        states[i] = values
    return states


def load_simulation(folder: Path | str, images: bool = True, frame_ids=None, with_masks: bool = True) -> Simulation:
    """Load and validate one simulation folder; any defect raises DataError naming the file.

    frame_ids: only these frames (`frames[k]` is frame `frame_ids[k]`); with_masks=False skips the masks.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise DataError(f"{folder}: simulation folder is missing")
    info = load_info(folder)
    n, T = int(info["num_balls"]), int(info["num_frames"])
    camera = Camera.from_json(info["camera"])
    balls = [Ball.from_json(info[str(i)]) for i in range(n)]
    states = load_states(folder, n, T)
    frames = masks = None
    if images:
        ids = range(T) if frame_ids is None else frame_ids
        shape = (int(info["height"]), int(info["width"]))
        frames, masks = [], []
        kinds = (("timestep", frames), ("mask", masks)) if with_masks else (("timestep", frames),)
        for j in ids:
            for kind, out in kinds:
                path = folder / f"{kind}-{j}.png"
                img = read_png(path, color=kind == "timestep")
                if img.shape[:2] != shape or (kind == "mask" and img.ndim != 2):
                    raise DataError(f"{path}: size {img.shape} differs from {shape[1]}x{shape[0]} in info.json")
                out.append(img)
        frames = np.stack(frames)
        masks = np.stack(masks) if with_masks else None
        if masks is not None and masks.max(initial=0) > n:
            raise DataError(f"{folder}: masks hold ids above num_balls={n}")
    return Simulation(folder, info, camera, balls, states, frames, masks)
