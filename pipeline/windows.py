"""Buffer windows: which q frames a prediction sees, drawn deterministically per simulation.

A window starting at t holds the buffer frames t+1 .. t+q and must leave `future`
frames after t+q, so every window can be scored 1..future frames ahead.
"""

from __future__ import annotations

import zlib

import numpy as np

from pipeline.errors import ConfigError


def valid_starts(num_frames: int, q: int, future: int) -> np.ndarray:
    """All t with t+1 >= 1 and t+q+future <= num_frames-1."""
    return np.arange(0, num_frames - q - future)


def window_starts(seed: int, setting: str, split: str, index: int, count: int, num_frames: int,
                  q: int, future: int) -> np.ndarray:
    """`count` distinct starts drawn uniformly from the valid ones, sorted; the same for every flow method."""
    if q < 2:
        raise ConfigError(f"buffer.q: needs at least 2 buffer frames (a velocity), got {q}")
    if future < 1:
        raise ConfigError(f"buffer.future: needs at least 1 frame to predict, got {future}")
    starts = valid_starts(num_frames, q, future)
    if len(starts) == 0:
        raise ConfigError(f"buffer.q: {q} buffer + {future} future frames do not fit in {num_frames} frames")
    rng = np.random.default_rng(np.random.SeedSequence(
        [int(seed), zlib.crc32(setting.encode()), zlib.crc32(split.encode()), int(index), zlib.crc32(b"windows")]))
    return np.sort(rng.choice(starts, size=min(count, len(starts)), replace=False))


def buffer_pairs(starts: np.ndarray, q: int) -> np.ndarray:
    """First frames a of the consecutive pairs (a, a+1) that the windows' buffers span, sorted, unique."""
    return np.unique([t + i for t in starts for i in range(1, q)]).astype(np.int64)
