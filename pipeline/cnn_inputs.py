"""The label classifier's inputs: masked frames and masked forward flow around a proposal.

Kept free of torch so that joblib workers building data sets start fast.

Input channels (thesis section 3.2), for buffer frames t+1 .. t+q:
    buffer_flow: M_I(t+1) .. M_I(t+q), M_V(t+1) .. M_V(t+q-1)   3q + 2(q-1)
    flow:        M_V(t+1) .. M_V(t+q-1)                          2(q-1)
    buffer:      M_I(t+1) .. M_I(t+q)                            3q
M_I is the frame (RGB in [0, 1]) inside the proposal's circle at that frame, M_V the
forward flow (pixels / FLOW_SCALE) inside it. On a CPU the input is a fixed-size
crop around the proposal's q centres (`crop` frame pixels, zero outside the
image), resized to `size`; a fixed crop keeps the image scale, so radius and speed
stay readable. crop = 0 uses the full frame, as the thesis did.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pandas as pd

INPUTS = ("buffer_flow", "flow", "buffer")
FULL_FRAME = "-fullframe"  # an input name's suffix: the full frame resized, not a crop (the crop's cost)


def parse_input(name: str) -> tuple[str, bool]:
    """'buffer_flow' -> ('buffer_flow', False); 'buffer_flow-fullframe' -> ('buffer_flow', True)."""
    kind = name.removesuffix(FULL_FRAME)
    if kind not in INPUTS:
        from pipeline.errors import ConfigError
        raise ConfigError(f"grid inputs: unknown input {name!r}; expected one of {', '.join(INPUTS)}"
                          f" (optionally with {FULL_FRAME})")
    return kind, name != kind


FLOW_SCALE = 10.0  # pixels per frame -> order-one network inputs


def flow_channels(kind: str, q: int) -> list[tuple[int, int]]:
    """The (u, v) channel pairs of the flow planes in an input of this kind (after the 3q frame channels)."""
    first = 3 * q if kind == "buffer_flow" else 0
    return [] if kind == "buffer" else [(first + 2 * i, first + 2 * i + 1) for i in range(q - 1)]


def _window(image: np.ndarray, x0: int, y0: int, crop: int) -> np.ndarray:
    """crop x crop pixels from (x0, y0) on, zero outside the image."""
    h, w = image.shape[:2]
    out = np.zeros((crop, crop, *image.shape[2:]), dtype=image.dtype)
    sx0, sy0, sx1, sy1 = max(x0, 0), max(y0, 0), min(x0 + crop, w), min(y0 + crop, h)
    if sx1 > sx0 and sy1 > sy0:
        out[sy0 - y0:sy1 - y0, sx0 - x0:sx1 - x0] = image[sy0:sy1, sx0:sx1]
    return out


def disc(shape: tuple[int, int], x: float, y: float, r: float) -> np.ndarray:
    """Boolean mask of the pixels whose centres lie inside the circle (eq. 3.17)."""
    ys, xs = np.ogrid[: shape[0], : shape[1]]
    return (xs - x) ** 2 + (ys - y) ** 2 <= r * r


def proposal_input(frames: list[np.ndarray], flows: list[np.ndarray], circles: np.ndarray, kind: str,
                   crop: int, size: int) -> np.ndarray:
    """One proposal's network input (C, size, size) float32.

    frames: the q buffer frames (H, W, 3) uint8; flows: the q-1 forward flows (H, W, 2);
    circles: (q, 3) the proposal's circle in each buffer frame. Cropping first, then
    masking in crop coordinates, costs a crop's pixels rather than a frame's.
    """
    h, w = frames[0].shape[:2]
    if crop:
        x0 = int(round(circles[:, 0].mean() - crop / 2))
        y0 = int(round(circles[:, 1].mean() - crop / 2))
        view, shape = (lambda image: _window(image, x0, y0, crop)), (crop, crop)
    else:
        x0 = y0 = 0
        view, shape = (lambda image: image), (h, w)
    resize = (lambda a: a) if shape[0] == size else \
        (lambda a: cv2.resize(a, (size, size), interpolation=cv2.INTER_AREA).reshape(size, size, -1))
    planes = []
    if kind in ("buffer_flow", "buffer"):
        for frame, (x, y, r) in zip(frames, circles):
            planes.append(resize(view(frame).astype(np.float32) / 255.0 * disc(shape, x - x0, y - y0, r)[..., None]))
    if kind in ("buffer_flow", "flow"):
        for flow, (x, y, r) in zip(flows, circles[:-1]):
            planes.append(resize(view(flow).astype(np.float32) / FLOW_SCALE * disc(shape, x - x0, y - y0, r)[..., None]))
    return np.ascontiguousarray(np.concatenate(planes, axis=-1).transpose(2, 0, 1))


def sim_inputs(sim_dir: Path, flow_path: Path, rows: pd.DataFrame, q: int, kind: str, crop: int, size: int):
    """Network inputs and labels of one simulation's matched proposals, in (window, proposal) order."""
    from pipeline.dataset import load_simulation
    from pipeline.flow import FlowFile

    rows = rows.sort_values(["window", "proposal", "frame"])
    ids = sorted(set(rows["frame"].tolist()))
    sim = load_simulation(sim_dir, frame_ids=ids, with_masks=False)
    frames = dict(zip(ids, sim.frames))
    flows = FlowFile(flow_path) if kind != "buffer" else None
    xs, ys = [], []
    for (t, _), group in rows.groupby(["window", "proposal"], sort=True):
        circles = group[["x", "y", "r"]].to_numpy()
        buf = [frames[int(t) + 1 + i] for i in range(q)]
        fl = [flows.forward(int(t) + 1 + i) for i in range(q - 1)] if flows else []
        xs.append(proposal_input(buf, fl, circles, kind, crop, size))
        ys.append(sim.balls[int(group["gt_ball"].iloc[0])].label)
    return xs, ys
