"""SpyNet optical flow (Ranjan & Black 2017), after sniklaus/pytorch-spynet.

A spatial pyramid of small convnets: at each level, coarse to fine, one `Basic`
net looks at image 1, image 2 warped by the current flow, and that flow, and
predicts the residual flow. Level 0 is the coarsest.

Conventions: images are RGB floats in [0, 1], (B, 3, H, W); flow is (B, 2, H, W)
in pixels, channel 0 = u (x, right), channel 1 = v (y, down), from image 1 to
image 2: img1[y, x] ~ img2[y + v, x + u] (as OpenCV's Farneback(prev, next)).

Public weights (network-sintel-final.pytorch etc.): their run.py reads RGB,
flips it to BGR, and its Preprocess flips it back, so the convs see ImageNet-
normalised RGB, which is what this module feeds them: pass RGB, no flag needed.
Those checkpoints hold six Basic nets (sniklaus builds `range(6)`, strict load),
hence the default `levels=6` (the paper used 5; `SpyNet(levels=5)` is that).
Two deliberate differences from sniklaus: the pyramid always has `levels` levels
(he stops pooling at 32 px, so small images skip his finest nets), and warping
is pixel-exact (align_corners=True, as in one version of his run.py; another uses
align_corners=False with the same (W-1)/2 flow scale, W/(W-1) off at coarse levels).
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn
from tqdm import tqdm

from pipeline.atomic import atomic_file
from pipeline.conv import portable
from pipeline.errors import DataError

MEAN = (0.485, 0.456, 0.406)
STD = (0.229, 0.224, 0.225)


def backward_warp(image: torch.Tensor, flow: torch.Tensor) -> torch.Tensor:
    """image sampled at (x + u, y + v): brings image 2 onto image 1 for flow 1 -> 2.

    Coordinates and sampling are float32 whatever the network's dtype: in bfloat16 a pixel
    coordinate of 64-255 would round to 0.5-1 px.
    """
    _, _, h, w = flow.shape
    flow = flow.float()
    ys, xs = torch.meshgrid(torch.arange(h, dtype=flow.dtype, device=flow.device),
                            torch.arange(w, dtype=flow.dtype, device=flow.device), indexing="ij")
    gx = (xs + flow[:, 0]) / max((w - 1) / 2, 1e-9) - 1  # align_corners=True: pixel i -> 2i/(W-1) - 1
    gy = (ys + flow[:, 1]) / max((h - 1) / 2, 1e-9) - 1
    return F.grid_sample(image.float(), torch.stack([gx, gy], dim=-1), mode="bilinear",
                         padding_mode="border", align_corners=True).to(image.dtype)


def resized_boxes(boxes, size: tuple[int, int], source: tuple[int, int]) -> list[tuple[int, int, int, int]]:
    """Boxes (y0, y1, x0, x1) of a bilinear resize's output of `size`, as the pixels of its `source` size
    that they read (half-pixel centres, as cv2.INTER_LINEAR and F.interpolate without align_corners do),
    a pixel more each side for rounding."""
    def span(lo: int, hi: int, n: int, m: int) -> tuple[int, int]:
        first = lambda i: math.floor((i + 0.5) * m / n - 0.5)  # noqa: E731  the first of the two it reads
        return max(first(lo) - 1, 0), min(first(hi - 1) + 3, m)
    (h, w), (sh, sw) = size, source
    return [(*span(y0, y1, h, sh), *span(x0, x1, w, sw)) for y0, y1, x0, x1 in boxes]


MIN_BOX = 8  # pixels: a narrower box's last convolution, 1 px wide, summed in another order under AVX-512


def _grown(span, n: int, size: int) -> tuple[int, int]:
    """The span [lo, hi) grown evenly to n pixels (at least its length) inside 0 .. size, or all of it."""
    lo, hi = int(span[0]), int(span[1])
    grow = max(n - (hi - lo), 0)
    lo = max(min(lo - grow // 2, size - n), 0)
    return lo, min(max(hi, lo + n), size)


class Basic(nn.Module):
    """One pyramid level: 8 channels (img1, warped img2, flow) -> residual flow."""

    def __init__(self):
        super().__init__()
        chans = [8, 32, 64, 32, 16, 2]
        layers: list[nn.Module] = []
        for c_in, c_out in zip(chans[:-1], chans[1:]):
            layers += [nn.Conv2d(c_in, c_out, kernel_size=7, stride=1, padding=3), nn.ReLU()]
        self.netBasic = nn.Sequential(*layers[:-1])  # convs at 0, 2, 4, 6, 8, as in the checkpoints
        # Init for training from scratch: He for the hidden convs (PyTorch's default shrinks the
        # signal ~2.4x a layer and training idles longer), and zero on the input-flow channels:
        # level 0 never sees a nonzero flow, so a level warm-started from it ignores them at first.
        convs = list(self.netBasic)[::2]
        for conv in convs[:-1]:
            nn.init.kaiming_normal_(conv.weight, nonlinearity="relu")
            nn.init.zeros_(conv.bias)
        with torch.no_grad():
            convs[0].weight[:, 6:].zero_()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.netBasic(x)


class SpyNet(nn.Module):
    def __init__(self, levels: int = 6):
        super().__init__()
        self.levels = levels
        self.netBasic = nn.ModuleList([Basic() for _ in range(levels)])
        # The coarsest level run: the coarser ones pass a zero flow on (`learned_levels`, set by the train_spynet
        # stage where they learned nothing). Saved with the weights; a public checkpoint runs every level.
        self.first = 0
        # Not persistent: the public state dicts hold only the convs.
        self.register_buffer("mean", torch.tensor(MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(STD).view(1, 3, 1, 1), persistent=False)
        portable(self)  # its convolutions computed the same on every CPU (pipeline.conv)

    def pyramid(self, image: torch.Tensor, top: int | None = None) -> list[torch.Tensor]:
        """Normalised image at levels 0 .. top (coarse to fine, level k at 1/2^(levels-1-k))."""
        top = self.levels - 1 if top is None else top
        out = [(image - self.mean) / self.std]
        for _ in range(self.levels - 1):
            out.insert(0, F.avg_pool2d(out[0], kernel_size=2, stride=2))
        return out[: top + 1]

    def refine(self, k: int, one: torch.Tensor, two: torch.Tensor, flow: torch.Tensor | None,
               boxes=None) -> torch.Tensor:
        """Level k: upsample the coarser flow (x2 in size and magnitude), add the residual; with boxes
        (y0, y1, x0, x1) of level k's pixels, the residual only inside them and the upsampled flow
        elsewhere. A box's convolutions run on its pixels and the 3 px around them that the next 7 x 7
        convolution reads, zero beyond the image as the full level's padding: inside the boxes the same
        values, bit for bit (tests/test_spynet.py), at the boxes' cost rather than the level's."""
        if flow is None:
            up = one.new_zeros(one.shape[0], 2, *one.shape[2:])
        else:
            up = F.interpolate(flow, size=one.shape[2:], mode="bilinear", align_corners=True) * 2.0
        x = torch.cat([one, backward_warp(two, up), up], dim=1)
        if boxes is None:
            return up + self.netBasic[k](x)
        if not boxes:
            return up
        convs = list(self.netBasic[k].netBasic)[::2]
        reach = 3 * len(convs)
        h, w = one.shape[2:]
        x = F.pad(x, (reach,) * 4)
        # One size for all boxes (the largest, at least MIN_BOX), so they run as one batch: one call a
        # convolution, as many as for the whole level.
        bh = max(MIN_BOX, *(y1 - y0 for y0, y1, _, _ in boxes))
        bw = max(MIN_BOX, *(x1 - x0 for _, _, x0, x1 in boxes))
        spans = [(_grown(box[:2], bh, h), _grown(box[2:], bw, w)) for box in boxes]
        out, n = up.clone(), x.shape[0]
        t = torch.cat([x[..., y0:y1 + 2 * reach, x0:x1 + 2 * reach] for (y0, y1), (x0, x1) in spans])
        for i, conv in enumerate(convs):
            t = F.conv2d(t, conv.weight, conv.bias)
            if i + 1 < len(convs):
                m = reach - 3 * (i + 1)  # a box's t covers rows y0 - m .. y1 + m, columns x0 - m .. x1 + m
                t = F.relu(t)
                for j, ((y0, _), (x0, _)) in enumerate(spans):
                    part = t[j * n:(j + 1) * n]
                    part[..., :max(m - y0, 0), :] = 0
                    part[..., max(h - y0 + m, 0):, :] = 0
                    part[..., :max(m - x0, 0)] = 0
                    part[..., max(w - x0 + m, 0):] = 0
        for j, ((y0, y1), (x0, x1)) in enumerate(spans):
            out[..., y0:y1, x0:x1] = up[..., y0:y1, x0:x1] + t[j * n:(j + 1) * n]
        return out

    def coarse_to_fine(self, ones: list[torch.Tensor], twos: list[torch.Tensor], boxes=None) -> torch.Tensor | None:
        """Flow at the finest of the given levels (None when none are given or run); `boxes` for the finest.
        Levels below `first` are not run: their flow is zero."""
        flow = None
        for k, (one, two) in enumerate(zip(ones, twos)):
            if k >= self.first:
                flow = self.refine(k, one, two, flow, boxes if k == len(ones) - 1 else None)
        return flow

    def forward(self, one: torch.Tensor, two: torch.Tensor, boxes=None) -> torch.Tensor:
        """Flow 1 -> 2 at the input size; inputs are resized to a multiple of 2^(levels-1) and back.

        boxes: (y0, y1, x0, x1) input pixels where the flow is wanted, or None for everywhere. The
        finest level, three quarters of the work, then refines only around them (`refine`): there
        the same flow, elsewhere the coarser levels' alone."""
        if one.shape != two.shape or one.ndim != 4 or one.shape[1] != 3:
            raise ValueError(f"SpyNet wants two (B, 3, H, W) images of one shape, got {tuple(one.shape)}"
                             f" and {tuple(two.shape)}")
        h, w = one.shape[2:]
        m = 2 ** (self.levels - 1)
        hh, ww = math.ceil(h / m) * m, math.ceil(w / m) * m  # rounding up, as sniklaus does
        if (hh, ww) != (h, w):
            one = F.interpolate(one, size=(hh, ww), mode="bilinear", align_corners=False)
            two = F.interpolate(two, size=(hh, ww), mode="bilinear", align_corners=False)
            if boxes is not None:  # the pixels of the resized flow that its resizing back reads
                boxes = resized_boxes(boxes, (h, w), (hh, ww))
        flow = self.coarse_to_fine(self.pyramid(one), self.pyramid(two), boxes)
        if (hh, ww) != (h, w):
            flow = F.interpolate(flow, size=(h, w), mode="bilinear", align_corners=False)
            flow = flow * flow.new_tensor([w / ww, h / hh]).view(1, 2, 1, 1)
        return flow


def load_weights(model: SpyNet, source: str | os.PathLike) -> SpyNet:
    """Load a sniklaus-format state dict (path or http(s) URL), strictly; bad files raise DataError."""
    source = str(source)
    try:
        if source.startswith(("http://", "https://")):
            state = torch.hub.load_state_dict_from_url(source, map_location="cpu", weights_only=True)
        elif not os.path.isfile(source):
            raise DataError(f"{source}: SpyNet weights file is missing")
        else:
            state = torch.load(source, map_location="cpu", weights_only=True)
    except DataError:
        raise
    except Exception as e:  # unpickling, zip and I/O errors all mean the same thing here
        raise DataError(f"{source}: not a readable SpyNet state dict ({type(e).__name__})") from e
    if isinstance(state, dict) and isinstance(state.get("state_dict"), dict):
        state = state["state_dict"]  # a checkpoint wrapping the state dict, as torch.save({...}) writes
    if not isinstance(state, dict) or not all(isinstance(v, torch.Tensor) for v in state.values()):
        raise DataError(f"{source}: not a SpyNet state dict (expected a dict of tensors)")
    state = {k.replace("module", "net"): v for k, v in state.items()}  # older checkpoints: moduleBasic.*
    want = model.state_dict()
    missing = sorted(set(want) - set(state))
    unexpected = sorted(set(state) - set(want))
    shapes = sorted(k for k in set(want) & set(state) if want[k].shape != state[k].shape)
    if missing or unexpected or shapes:
        n = len({k.split(".")[1] for k in state if k.startswith("netBasic.")})
        raise DataError(f"{source}: does not fit SpyNet(levels={model.levels}) (file has {n} levels):"
                        f" missing {missing[:3]}, unexpected {unexpected[:3]}, wrong shape {shapes[:3]}")
    model.load_state_dict(state, strict=True)
    return model


def save_checkpoint(path: Path | str, model: SpyNet, scale: float) -> None:
    """The weights, their level count, the coarsest level run and the frame scale they were trained at, written
    whole or not at all."""
    with atomic_file(path) as tmp:
        torch.save({"state_dict": model.state_dict(), "levels": model.levels, "first": model.first,
                    "scale": float(scale)}, tmp)


def load_checkpoint(path: Path | str) -> SpyNet:
    """A SpyNet written by save_checkpoint, in eval mode; a missing or unreadable file raises DataError."""
    path = Path(path)
    if not path.is_file():
        raise DataError(f"{path}: SpyNet model is missing (run the train_spynet stage)")
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=True)
        model = SpyNet(levels=int(ckpt["levels"]))
        model.load_state_dict(ckpt["state_dict"])
        model.first = int(ckpt.get("first", 0))  # written before 2026-12-24: every level
    except Exception as exc:  # unpickling, key and shape errors all mean a bad checkpoint
        raise DataError(f"{path}: not a SpyNet checkpoint ({type(exc).__name__}: {exc})".splitlines()[0]) from None
    return model.eval()


def _images(frames: np.ndarray, device: torch.device) -> torch.Tensor:
    """uint8 (N, H, W, 3) RGB -> float (N, 3, H, W) in [0, 1]."""
    return torch.from_numpy(np.ascontiguousarray(frames)).to(device).permute(0, 3, 1, 2).float() / 255.0


def _check_frames(frames1: np.ndarray, frames2: np.ndarray) -> None:
    if frames1.shape != frames2.shape or frames1.ndim != 4 or frames1.shape[-1] != 3 or frames1.dtype != np.uint8:
        raise ValueError(f"want two uint8 (N, H, W, 3) RGB arrays of one shape, got {frames1.shape}"
                         f" {frames1.dtype} and {frames2.shape} {frames2.dtype}")


def flow_pairs(model: SpyNet, frames1: np.ndarray, frames2: np.ndarray, batch_size: int = 16,
               boxes=None) -> np.ndarray:
    """Flow from each frames1[i] to frames2[i]: uint8 RGB (N, H, W, 3) -> float32 (N, H, W, 2); `boxes`
    as SpyNet.forward's, for every pair."""
    _check_frames(frames1, frames2)
    device = next(model.parameters()).device
    model.eval()
    out = np.empty((*frames1.shape[:3], 2), dtype=np.float32)
    with torch.no_grad():
        for i in range(0, len(frames1), batch_size):
            flow = model(_images(frames1[i:i + batch_size], device), _images(frames2[i:i + batch_size], device),
                         boxes=boxes)
            out[i:i + batch_size] = flow.permute(0, 2, 3, 1).cpu().numpy()
    return out


SCHEDULES = ("constant", "cosine")  # the learning rate within a level (train_spynet)


def learned_levels(levels: list[dict]) -> list[int]:
    """The levels whose loss ended below 0.9x that of the coarser levels' flow alone (train.json's `levels`). On
    the default data only the two finest (32 and 64 px) ever do; where neither does, SpyNet's flow is about zero
    (on val: twice the default iterations, or the cosine schedule)."""
    return [k for k, lv in enumerate(levels) if lv["loss"] is not None and lv["loss"] < 0.9 * lv["coarser_flow_alone"]]


def _level_batch(model: SpyNet, k: int, images1, images2, flows, weights, idx, device, crop: int, gen):
    """Level k's training inputs for the pairs idx: image 1, image 2 warped by the coarser levels' flow
    (upsampled), that flow, the truth at level k's scale and the loss weights, cut to a random crop
    of `crop` pixels where the level is larger."""
    scale = 2 ** (model.levels - 1 - k)
    ones = model.pyramid(_images(images1[idx], device), top=k)
    twos = model.pyramid(_images(images2[idx], device), top=k)
    with torch.no_grad():
        coarse = model.coarse_to_fine(ones[:k], twos[:k])
        size = ones[k].shape[2:]
        up = (ones[k].new_zeros(len(idx), 2, *size) if coarse is None else
              F.interpolate(coarse, size=size, mode="bilinear", align_corners=True) * 2.0)
        warped = backward_warp(twos[k], up)
    target = torch.from_numpy(flows[idx]).to(device).permute(0, 3, 1, 2).float()
    target = F.avg_pool2d(target, scale) / scale if scale > 1 else target
    wt = None
    if weights is not None:
        wt = torch.from_numpy(weights[idx]).to(device).float()[:, None]
        wt = F.avg_pool2d(wt, scale) if scale > 1 else wt
    parts = [ones[k], warped, up, target, wt]
    if crop and max(size) > crop:
        y0 = int(torch.randint(size[0] - crop + 1, (1,), generator=gen))
        x0 = int(torch.randint(size[1] - crop + 1, (1,), generator=gen))
        parts = [None if t is None else t[:, :, y0:y0 + crop, x0:x0 + crop] for t in parts]
    return parts


def _weighted(epe: torch.Tensor, wt: torch.Tensor | None) -> torch.Tensor:
    """The mean end-point error, weighted per pixel by wt (N, 1, H, W) if given."""
    return epe.mean() if wt is None else (wt[:, 0] * epe).sum() / wt.sum().clamp_min(1e-8)


def train_spynet(model: SpyNet, images1: np.ndarray, images2: np.ndarray, flows: np.ndarray,
                 levels_iterations: list[int], batch_size: int, lr: float, seed: int,
                 progress: bool = True, weights: np.ndarray | None = None,
                 warm_start: bool = True, crop: int = 0, schedule: str = "constant",
                 passthrough: list[float] | None = None) -> list[float]:
    """Train level by level, coarse to fine, as the paper did; returns the per-iteration loss.

    Level k's Basic learns alone (coarser levels frozen, finer ones not run) at its own
    resolution, against the ground truth avg-pooled and divided by the pooling factor.
    The loss is the mean end-point error, weighted per pixel by `weights` (N, H, W) if given
    (so moving-object pixels can count more). A level with 0 iterations is left as it is.
    warm_start: a level starts from the coarser level's trained weights (the same residual
    task at another scale), so the expensive fine levels need few iterations; pass False
    to fine-tune loaded weights. Measured on 64x64 shifted textures, batch 8: from scratch
    the coarsest level idles ~100-400 iterations before its loss falls, lr 3e-4 learned
    fastest (1e-3 often stalled), and with under ~1000 pairs it memorises them.
    crop: a level larger than this trains on a random crop of it (after the coarser levels
    ran on the whole image, so large motions still come from full-image context): the
    fine levels cost the most and learn a local correction.
    schedule: "constant" keeps lr for a whole level; "cosine" decays it to 0 over the level's
    iterations.
    passthrough: if a list, gets each iteration's loss of the coarser levels' flow alone (the level's
    residual zero) on the same batch: a level whose loss ends no lower learned nothing.
    """
    if schedule not in SCHEDULES:
        raise ValueError(f"schedule: expected one of {', '.join(SCHEDULES)}, got {schedule!r}")
    _check_frames(images1, images2)
    n, h, w = images1.shape[:3]
    if flows.shape != (n, h, w, 2):
        raise ValueError(f"flows must be (N, H, W, 2) = {(n, h, w, 2)}, got {flows.shape}")
    if weights is not None and weights.shape != (n, h, w):
        raise ValueError(f"weights must be (N, H, W) = {(n, h, w)}, got {weights.shape}")
    if len(levels_iterations) != model.levels:
        raise ValueError(f"levels_iterations has {len(levels_iterations)} entries, the model {model.levels} levels")
    m = 2 ** (model.levels - 1)
    if h % m or w % m:
        raise ValueError(f"training images must be a multiple of {m} px ({model.levels} levels), got {h}x{w}")

    torch.manual_seed(seed)
    gen = torch.Generator().manual_seed(seed)
    device = next(model.parameters()).device
    history: list[float] = []
    model.train()
    for k, iterations in enumerate(levels_iterations):
        if warm_start and k > 0 and iterations > 0:
            model.netBasic[k].load_state_dict(model.netBasic[k - 1].state_dict())
        model.requires_grad_(False)
        basic = model.netBasic[k].requires_grad_(True)
        optimiser = torch.optim.Adam(basic.parameters(), lr=lr)
        decay = (torch.optim.lr_scheduler.CosineAnnealingLR(optimiser, T_max=iterations)
                 if schedule == "cosine" else None)
        for _ in tqdm(range(iterations), desc=f"spynet level {k}", disable=not progress):
            idx = torch.randint(n, (batch_size,), generator=gen).numpy()
            one, warped, up, target, wt = _level_batch(model, k, images1, images2, flows, weights, idx, device,
                                                       crop, gen)
            pred = up + basic(torch.cat([one, warped, up], dim=1))
            epe = torch.sqrt(((pred - target) ** 2).sum(dim=1) + 1e-8)  # eps: finite gradient at 0
            loss = _weighted(epe, wt)
            if passthrough is not None:
                with torch.no_grad():
                    passthrough.append(_weighted(torch.sqrt(((up - target) ** 2).sum(dim=1) + 1e-8), wt).item())
            optimiser.zero_grad()
            loss.backward()
            optimiser.step()
            if decay is not None:
                decay.step()
            history.append(loss.item())
    model.requires_grad_(True)
    model.eval()
    return history
