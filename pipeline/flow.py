"""Dense optical flow for the buffer windows: Farnebäck (OpenCV), SpyNet (PyTorch), ground truth.

Flow convention (OpenCV's): flow[y, x] = (u, v) such that image1[y, x] ~ image2[y + v, x + u].
For each pair of consecutive frames (a, a+1) a window needs, the flow stage stores the
forward flow a -> a+1 (the CNN's input) and the backward flow a+1 -> a (backtracking
and velocity, thesis eq. 3.11-3.15) in the splits `flow.backward_splits` names, on
grayscale frames, as float16, one npz per simulation (`save_flow`, `load_flow`):

    sim-NNNNN.npz
        starts    (W,)          window starts t (buffer frames t+1 .. t+q)
        pairs     (P,)          first frame a of each stored pair
        forward   (P, H, W, 2)  flow a -> a+1
        backward  (P, H, W, 2)  flow a+1 -> a; (0, H, W, 2) in a split without backward flows

Only the thesis's estimator reads backward flows (ours follows its detections) and it
is scored on the test split, so by default the train and val splits store none: half
the flow stage's work.
"""

from __future__ import annotations

import zipfile
from pathlib import Path

import cv2
import numpy as np

from pipeline.atomic import atomic_file
from pipeline.errors import DataError

FLOW_METHODS = ("farneback", "spynet")


def gray(frames: np.ndarray) -> np.ndarray:
    """RGB uint8 (..., H, W, 3) -> grayscale uint8 (..., H, W): the thesis's G(i)."""
    flat = frames.reshape(-1, *frames.shape[-3:])
    return np.stack([cv2.cvtColor(f, cv2.COLOR_RGB2GRAY) for f in flat]).reshape(frames.shape[:-1])


def downscale(gray: np.ndarray, scale: float) -> np.ndarray:
    """Grayscale frames (N, H, W) resized by `scale` (area averaging); as they are at scale 1."""
    if scale == 1.0:
        return gray
    size = _scaled_size(*gray.shape[-2:], scale)
    return np.stack([cv2.resize(g, size, interpolation=cv2.INTER_AREA) for g in gray])


def _scaled_size(h: int, w: int, scale: float) -> tuple[int, int]:
    """cv2's (width, height) of an image resized by `scale`, at least 8 px a side."""
    return max(int(round(w * scale)), 8), max(int(round(h * scale)), 8)


def downscale_flow(flow: np.ndarray, scale: float) -> np.ndarray:
    """A flow (H, W, 2) in full-size pixels at the size `downscale` gives its frames, in their pixels (area
    averaging: SpyNet's training target)."""
    return cv2.resize(flow, _scaled_size(*flow.shape[:2], scale), interpolation=cv2.INTER_AREA) * np.float32(scale)


def upscale_flows(flows: np.ndarray, h: int, w: int) -> np.ndarray:
    """Flows (N, h', w', 2) of downscaled frames -> (N, H, W, 2) in full-size pixels."""
    if flows.shape[1:3] == (h, w):
        return flows
    sx, sy = w / flows.shape[2], h / flows.shape[1]
    flows = np.stack([cv2.resize(f, (w, h), interpolation=cv2.INTER_LINEAR) for f in flows])
    flows[..., 0] *= sx
    flows[..., 1] *= sy
    return flows


def farneback(gray1: np.ndarray, gray2: np.ndarray, params: dict) -> np.ndarray:
    """cv2.calcOpticalFlowFarneback(prev=gray1, next=gray2) with the configured parameters, on the
    frames resized by params["scale"] (flow returned at full size).

    At 0.5 a sphere's displacement of up to ~20 px a frame halves, within reach of the
    pyramid: on the default profile's test split the EPE on the spheres falls from
    0.75-1.52 px to 0.20-0.23 px at ~40% of the time, while the flow spreads onto the
    still background (EPE over the frame 0.31-0.49 -> 0.66-0.98 px).
    """
    h, w = gray1.shape
    scale = float(params["scale"])
    a, b = downscale(gray1[None], scale)[0], downscale(gray2[None], scale)[0]
    flow = cv2.calcOpticalFlowFarneback(
        a, b, None, float(params["pyr_scale"]), int(params["levels"]), int(params["winsize"]),
        int(params["iterations"]), int(params["poly_n"]), float(params["poly_sigma"]), int(params["flags"]),
    )
    return upscale_flows(flow[None], h, w)[0]


def endpoint_errors(flow: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """Per-pixel end-point error (pixels) of flows (..., 2) against the truth, in float32."""
    return np.linalg.norm(flow.astype(np.float32) - truth, axis=-1)


def ground_truth_flow(mask_src: np.ndarray, centres_src: np.ndarray, centres_dst: np.ndarray) -> np.ndarray:
    """A sphere's pixels move with its projected centre; the background does not move.

    mask_src (H, W) holds i + 1 for ball i in the source frame; centres (n, 2) in pixels.
    """
    lut = np.zeros((len(centres_src) + 1, 2), dtype=np.float32)
    lut[1:] = centres_dst - centres_src
    return lut[mask_src]


def spynet_flows(model, gray_a: np.ndarray, gray_b: np.ndarray, scale: float, batch_size: int = 8,
                 boxes=None) -> np.ndarray:
    """SpyNet on grayscale frames (replicated to 3 channels), optionally at a reduced scale.

    At scale s < 1 the frames are resized by s, and the flow resized back and divided by s.
    boxes: (y0, y1, x0, x1) frame pixels where the flow will be read, or None for all of it: elsewhere
    SpyNet's finest level is skipped (`SpyNet.forward`), inside them the flow is the same.
    """
    from pipeline.spynet import flow_pairs, resized_boxes

    h, w = gray_a.shape[-2:]
    gray_a, gray_b = downscale(gray_a, scale), downscale(gray_b, scale)
    if boxes is not None:  # the resized frames' pixels that upscale_flows reads for each box
        boxes = resized_boxes(boxes, (h, w), gray_a.shape[-2:])
    rgb_a = np.repeat(gray_a[..., None], 3, axis=-1)
    rgb_b = np.repeat(gray_b[..., None], 3, axis=-1)
    flows = upscale_flows(flow_pairs(model, rgb_a, rgb_b, batch_size=batch_size, boxes=boxes), h, w)
    return flows.astype(np.float32)


def save_flow(path: Path, starts: np.ndarray, pairs: np.ndarray, forward: np.ndarray, backward: np.ndarray) -> None:
    """Compressed npz (flows are zero on the background), written whole or not at all."""
    with atomic_file(path) as tmp, open(tmp, "wb") as fh:  # a file object: savez adds no suffix to it
        np.savez_compressed(fh, starts=starts.astype(np.int64), pairs=pairs.astype(np.int64),
                            forward=forward.astype(np.float16), backward=backward.astype(np.float16))


FLOW_KEYS = ("starts", "pairs", "forward", "backward")


def load_flow(path: Path | str) -> dict:
    """Read and validate one npz; a missing or corrupt file raises DataError naming it."""
    path = Path(path)
    if not path.is_file():
        raise DataError(f"{path}: missing")
    try:
        with np.load(path) as data:
            missing = [k for k in FLOW_KEYS if k not in data.files]
            if missing:
                raise DataError(f"{path}: missing arrays {', '.join(missing)}")
            out = {k: data[k] for k in FLOW_KEYS}
    except (zipfile.BadZipFile, ValueError, OSError, EOFError) as exc:
        raise DataError(f"{path}: corrupt npz ({exc})") from None
    P = len(out["pairs"])
    fwd, bwd = out["forward"], out["backward"]
    if fwd.shape[0] != P or fwd.shape[-1:] != (2,) or (bwd.shape != fwd.shape and bwd.shape != (0, *fwd.shape[1:])):
        raise DataError(f"{path}: flow arrays do not match {P} pairs")
    return out


class FlowFile:
    """Look up the stored flows of one simulation by frame pair."""

    def __init__(self, path: Path | str):
        self.path = Path(path)
        data = load_flow(self.path)
        self.starts = data["starts"]
        self._index = {int(a): k for k, a in enumerate(data["pairs"])}
        self._forward, self._backward = data["forward"], data["backward"]

    def _row(self, a: int) -> int:
        if a not in self._index:
            raise DataError(f"{self.path}: no flow stored for frames {a} -> {a + 1}")
        return self._index[a]

    def forward(self, a: int) -> np.ndarray:
        """Flow a -> a+1 as float32 (H, W, 2)."""
        return self._forward[self._row(a)].astype(np.float32)

    @property
    def has_backward(self) -> bool:
        return len(self._backward) > 0

    def backward(self, a: int) -> np.ndarray:
        """Flow a+1 -> a as float32 (H, W, 2)."""
        if not self.has_backward:
            raise DataError(f"{self.path}: holds no backward flows (flow.backward_splits)")
        return self._backward[self._row(a)].astype(np.float32)
