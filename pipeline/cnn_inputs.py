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

import math

import cv2
import numpy as np

INPUTS = ("buffer_flow", "flow", "buffer")
MAIN_INPUT = INPUTS[0]  # the thesis's input: every setting and flow method is evaluated with it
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


def _window(image: np.ndarray, x0: int, y0: int, w: int, h: int) -> np.ndarray:
    """h x w pixels from (x0, y0) on, zero outside the image."""
    ih, iw = image.shape[:2]
    out = np.zeros((h, w, *image.shape[2:]), dtype=image.dtype)
    sx0, sy0, sx1, sy1 = max(x0, 0), max(y0, 0), min(x0 + w, iw), min(y0 + h, ih)
    if sx1 > sx0 and sy1 > sy0:
        out[sy0 - y0:sy1 - y0, sx0 - x0:sx1 - x0] = image[sy0:sy1, sx0:sx1]
    return out


def disc(shape: tuple[int, int], x: float, y: float, r: float) -> np.ndarray:
    """Boolean mask of the pixels whose centres lie inside the circle (eq. 3.17)."""
    ys, xs = np.ogrid[: shape[0], : shape[1]]
    return (xs - x) ** 2 + (ys - y) ** 2 <= r * r


def _blocks(n: int, size: int) -> tuple[int, int]:
    """(input, output) pixels of the smallest blocks that INTER_AREA maps onto each other when it
    shrinks n pixels to size; (n, size) when it enlarges (it interpolates then: no local blocks)."""
    g = math.gcd(n, size) if n >= size else 1
    return n // g, size // g


def _span(centre: float, r: float, block: int, n: int) -> tuple[int, int]:
    """The whole blocks [lo, hi) of n pixels that hold every pixel centre within r of centre."""
    lo, hi = max(math.floor(centre - r), 0), min(math.floor(centre + r) + 1, n)
    if hi <= lo:
        return 0, 0
    return lo // block * block, min(-(-hi // block) * block, n)


def proposal_input(frames: list[np.ndarray], flows: list[np.ndarray], circles: np.ndarray, kind: str,
                   crop: int, size: int) -> np.ndarray:
    """One proposal's network input (C, size, size) float32.

    frames: the q buffer frames (H, W, 3) uint8; flows: the q-1 forward flows (H, W, 2);
    circles: (q, 3) the proposal's circle in each buffer frame. A plane is zero outside its
    disc, so only the whole INTER_AREA blocks under the disc are masked and resized: the same
    values as resizing the whole masked crop or frame, at a disc's cost rather than a frame's.
    """
    h, w = frames[0].shape[:2]
    if crop:
        x0 = int(round(circles[:, 0].mean() - crop / 2))
        y0 = int(round(circles[:, 1].mean() - crop / 2))
        shape = (crop, crop)
    else:
        x0 = y0 = 0
        shape = (h, w)
    (by, oy), (bx, ox) = _blocks(shape[0], size), _blocks(shape[1], size)
    planes = []
    if kind in ("buffer_flow", "buffer"):
        planes += [(frame, circle, 255.0) for frame, circle in zip(frames, circles)]
    if kind in ("buffer_flow", "flow"):
        planes += [(flow, circle, FLOW_SCALE) for flow, circle in zip(flows, circles[:-1])]
    out = np.zeros((sum(image.shape[2] for image, _, _ in planes), size, size), dtype=np.float32)
    c = 0
    for image, (x, y, r), scale in planes:
        x, y, channels = x - x0, y - y0, image.shape[2]
        (a0, a1), (b0, b1) = _span(y, r, by, shape[0]), _span(x, r, bx, shape[1])
        if a1 > a0 and b1 > b0:
            part = _window(image, x0 + b0, y0 + a0, b1 - b0, a1 - a0).astype(np.float32) / scale
            part *= disc(part.shape[:2], x - b0, y - a0, r)[..., None]
            if (by, bx) != (oy, ox):
                part = cv2.resize(part, ((b1 - b0) // bx * ox, (a1 - a0) // by * oy),
                                  interpolation=cv2.INTER_AREA).reshape(-1, (b1 - b0) // bx * ox, channels)
            out[c:c + channels, a0 // by * oy:a1 // by * oy, b0 // bx * ox:b1 // bx * ox] = part.transpose(2, 0, 1)
        c += channels
    return out


def flow_boxes(circles: np.ndarray, h: int, w: int) -> list[tuple[int, int, int, int]]:
    """(y0, y1, x0, x1) per proposal: the frame pixels its flow planes read (those under its discs in
    the first q-1 buffer frames, `proposal_input`); circles (q, N, 3)."""
    boxes = []
    for x, y, r in (circles[:-1, k].T for k in range(circles.shape[1])):
        boxes.append((max(math.floor((y - r).min()), 0), min(math.floor((y + r).max()) + 1, h),
                      max(math.floor((x - r).min()), 0), min(math.floor((x + r).max()) + 1, w)))
    return boxes
