"""Evaluation metrics of the thesis (section 4.3, eqs. 4.14-4.35).

- circle IoU (eqs. 4.25-4.31) and the proposal <-> ground-truth matching rule,
- detection accuracy / recall / precision / F1 (eqs. 4.32-4.35) and mean IoU,
- position and velocity L1 errors (eqs. 4.16, 4.19), reconstruction MSE (eq. 4.20),
- mean and standard deviation of an error series.

numpy only; every function is NaN- and warning-free on valid input.
"""

from __future__ import annotations

from typing import Iterable

import numpy as np

__all__ = [
    "circle_iou",
    "iou_matrix",
    "match",
    "detection_scores",
    "DetectionTally",
    "mean_l1",
    "recon_mse",
    "mean_sd",
]

Match = tuple[int, int, float]  # (gt_index, proposal_index, iou)


# --------------------------------------------------------------------------- IoU


def circle_iou(c1, c2) -> np.ndarray:
    """Exact IoU of circles (x, y, r); inputs broadcast to (..., 3), result has shape (...).

    Proposals are circles, so the exact area beats a bounding-box IoU. Cases:
    - disjoint or tangent (d >= r1 + r2): intersection 0;
    - one inside the other (d <= |r1 - r2|, identical circles included):
      intersection pi min(r)^2, so identical circles give exactly 1;
    - otherwise the lens of eqs. 4.28-4.30,
      I = r1^2 acos((d^2+r1^2-r2^2)/(2 d r1)) + r2^2 acos((d^2+r2^2-r1^2)/(2 d r2)) - g/2,
      with the acos arguments clipped to [-1, 1] and g^2 clipped at 0 so rounding
      near tangency/containment cannot produce NaN;
    union = pi (r1^2 + r2^2) - I (eq. 4.31). A zero union (both radii 0) gives IoU 0.
    Inputs are meant to be finite; negative radii raise ValueError, a NaN in a
    circle gives NaN for that pair.
    """
    c1 = np.asarray(c1, dtype=float)
    c2 = np.asarray(c2, dtype=float)
    if c1.shape[-1:] != (3,) or c2.shape[-1:] != (3,):
        raise ValueError(
            f"circle_iou: circles must have shape (..., 3) as (x, y, r), got {c1.shape} and {c2.shape}"
        )
    x1, y1, r1 = np.moveaxis(c1, -1, 0)
    x2, y2, r2 = np.moveaxis(c2, -1, 0)
    if np.any(r1 < 0) or np.any(r2 < 0):
        raise ValueError("circle_iou: circle radius must be >= 0")
    x1, y1, r1, x2, y2, r2 = np.broadcast_arrays(x1, y1, r1, x2, y2, r2)

    d = np.hypot(x2 - x1, y2 - y1)  # eq. 4.28
    disjoint = d >= r1 + r2
    contained = ~disjoint & (d <= np.abs(r1 - r2))
    lens = ~disjoint & ~contained  # here d > 0, r1 > 0, r2 > 0

    # Evaluate the lens formula on safe stand-ins where it does not apply, so no
    # division by zero happens anywhere; np.where then keeps only the valid branch.
    ds = np.where(lens, d, 1.0)
    r1s = np.where(lens, r1, 1.0)
    r2s = np.where(lens, r2, 1.0)
    a1 = np.clip((ds**2 + r1s**2 - r2s**2) / (2.0 * ds * r1s), -1.0, 1.0)
    a2 = np.clip((ds**2 + r2s**2 - r1s**2) / (2.0 * ds * r2s), -1.0, 1.0)
    g2 = (-ds + r1s + r2s) * (ds + r1s - r2s) * (ds - r1s + r2s) * (ds + r1s + r2s)  # eq. 4.29
    g = np.sqrt(np.maximum(g2, 0.0))
    lens_area = r1s**2 * np.arccos(a1) + r2s**2 * np.arccos(a2) - 0.5 * g  # eq. 4.30

    inter = np.where(lens, lens_area, 0.0)
    inter = np.where(contained, np.pi * np.minimum(r1, r2) ** 2, inter)
    inter = np.maximum(inter, 0.0)
    union = np.pi * (r1**2 + r2**2) - inter  # eq. 4.31
    safe_union = np.where(union > 0, union, 1.0)
    iou = np.where(union > 0, inter / safe_union, 0.0)
    undefined = np.isnan(d) | np.isnan(r1) | np.isnan(r2)
    iou = np.where(undefined, np.nan, np.clip(iou, 0.0, 1.0))
    return iou[()] if iou.ndim == 0 else iou


def _circles(a, name: str) -> np.ndarray:
    a = np.asarray(a, dtype=float)
    if a.size == 0:
        return a.reshape(0, 3)
    if a.ndim != 2 or a.shape[1] != 3:
        raise ValueError(f"{name}: expected shape (N, 3) as (x, y, r), got {a.shape}")
    return a


def iou_matrix(gt, proposals) -> np.ndarray:
    """IoU of every ground-truth circle (N, 3) with every proposal (M, 3) -> (N, M).

    Empty inputs give an empty (N, 0) or (0, M) matrix.
    """
    gt = _circles(gt, "gt")
    proposals = _circles(proposals, "proposals")
    if gt.shape[0] == 0 or proposals.shape[0] == 0:
        return np.zeros((gt.shape[0], proposals.shape[0]))
    return np.asarray(circle_iou(gt[:, None, :], proposals[None, :, :])).reshape(
        gt.shape[0], proposals.shape[0]
    )


# --------------------------------------------------------------------- matching


def match(gt, proposals, threshold: float = 0.8, greedy: bool = False) -> list[Match]:
    """Match proposals to ground truth; returns [(gt_index, proposal_index, iou), ...] by gt index.

    greedy=False (default) is the thesis's rule (section 4.3): go through the
    ground-truth circles in order; for each, take its single best-IoU proposal
    (ties -> lowest proposal index). It is a true positive iff that IoU is
    strictly greater than `threshold` AND that proposal was not already matched to
    an earlier ground truth. If the best proposal is already taken, this ground
    truth is a false negative: there is NO fall back to its second-best proposal.
    That is the thesis's rule as written ("the highest IoU ... from a proposal that
    has not already been selected"), kept literally so the numbers compare.
    With threshold >= 0.5 and non-overlapping ground-truth circles the "taken"
    case cannot happen (IoU > 1/2 with a circle needs more than half of the
    proposal's area inside it), so the rule only matters for overlapping
    ground truth or threshold < 0.5.

    greedy=True: global greedy assignment instead: all pairs with IoU > threshold,
    highest IoU first (ties by gt index, then proposal index), each circle used once.

    Unmatched ground truths are false negatives, unmatched proposals false positives.
    """
    ious = iou_matrix(gt, proposals)
    n, m = ious.shape
    if n == 0 or m == 0:
        return []
    out: list[Match] = []
    if not greedy:
        taken: set[int] = set()
        for i in range(n):
            j = int(np.argmax(ious[i]))
            v = float(ious[i, j])
            if v > threshold and j not in taken:
                taken.add(j)
                out.append((i, j, v))
        return out
    gi, pj = np.nonzero(ious > threshold)
    order = np.lexsort((pj, gi, -ious[gi, pj]))  # last key is primary: IoU descending
    used_g: set[int] = set()
    used_p: set[int] = set()
    for k in order:
        i, j = int(gi[k]), int(pj[k])
        if i in used_g or j in used_p:
            continue
        used_g.add(i)
        used_p.add(j)
        out.append((i, j, float(ious[i, j])))
    out.sort()
    return out


# ------------------------------------------------------------------ detection


def detection_scores(tp: int, fp: int, fn: int, ious: Iterable[float]) -> dict[str, float]:
    """Accuracy, recall, precision, F1 (eqs. 4.32-4.35) and mean IoU of the matched pairs.

    accuracy = TP/(TP+FP+FN), recall = TP/(TP+FN), precision = TP/(TP+FP),
    f1 = 2PR/(P+R), miou = mean of `ious` (one IoU per true positive).
    Zero denominators, so the result is never NaN:
    - nothing expected and nothing proposed (TP = FP = FN = 0): every score is 1.0
      (vacuously perfect; miou also 1.0 so the empty tally reads consistently);
    - otherwise a 0/0 ratio is 0.0 (e.g. precision when nothing was proposed but
      something was expected), f1 is 0.0 when P + R = 0, and miou is 0.0 when
      nothing matched.
    """
    tp, fp, fn = int(tp), int(fp), int(fn)
    if min(tp, fp, fn) < 0:
        raise ValueError(f"detection_scores: counts must be >= 0, got tp={tp} fp={fp} fn={fn}")
    ious = np.asarray(list(ious), dtype=float)
    if ious.size != tp:
        raise ValueError(f"detection_scores: need one IoU per true positive, got {ious.size} for tp={tp}")
    if tp + fp + fn == 0:
        return dict(accuracy=1.0, recall=1.0, precision=1.0, f1=1.0, miou=1.0)

    def ratio(num: int, den: int) -> float:
        return num / den if den > 0 else 0.0

    precision = ratio(tp, tp + fp)
    recall = ratio(tp, tp + fn)
    f1 = 2 * precision * recall / (precision + recall) if precision + recall > 0 else 0.0
    return dict(
        accuracy=ratio(tp, tp + fp + fn),
        recall=recall,
        precision=precision,
        f1=f1,
        miou=float(ious.mean()) if tp > 0 else 0.0,
    )


class DetectionTally:
    """Accumulates TP/FP/FN and matched IoUs over many frames; scores are pooled, not per-frame means."""

    def __init__(self, threshold: float = 0.8, greedy: bool = False):
        self.threshold = float(threshold)
        self.greedy = bool(greedy)
        self.tp = self.fp = self.fn = 0
        self.frames = 0
        self.ious: list[float] = []

    def add(self, gt, proposals) -> list[Match]:
        """Match one frame's proposals to its ground truth, count it, return the matches."""
        n = _circles(gt, "gt").shape[0]
        m = _circles(proposals, "proposals").shape[0]
        matches = match(gt, proposals, threshold=self.threshold, greedy=self.greedy)
        self.tp += len(matches)
        self.fn += n - len(matches)
        self.fp += m - len(matches)
        self.ious.extend(v for _, _, v in matches)
        self.frames += 1
        return matches

    def scores(self) -> dict[str, float]:
        """detection_scores over everything added so far."""
        return detection_scores(self.tp, self.fp, self.fn, self.ious)


# ------------------------------------------------------------- state / image


def mean_l1(pred, true) -> np.ndarray:
    """Per-row Manhattan distance |dx| + |dy| of (..., 2) arrays -> shape (...).

    The summand of eqs. 4.16 (position, in pixels) and 4.19 (velocity); the
    thesis's error at a time step is its mean over spheres: mean_l1(p, q).mean(),
    and mean_sd() of the rows gives the reported mean and spread.
    """
    pred = np.asarray(pred, dtype=float)
    true = np.asarray(true, dtype=float)
    if pred.shape[-1:] != (2,) or true.shape[-1:] != (2,):
        raise ValueError(f"mean_l1: expected (..., 2) arrays of (x, y), got {pred.shape} and {true.shape}")
    return np.abs(pred - true).sum(axis=-1)


def _image01(img, name: str) -> np.ndarray:
    img = np.asarray(img)
    if img.dtype == np.uint8:
        return img.astype(float) / 255.0
    if not np.issubdtype(img.dtype, np.floating):
        raise ValueError(f"recon_mse: {name} must be uint8 or float in [0, 1], got dtype {img.dtype}")
    img = img.astype(float)
    if not np.all(np.isfinite(img)) or img.min(initial=0.0) < 0.0 or img.max(initial=0.0) > 1.0:
        raise ValueError(f"recon_mse: {name} float values must lie in [0, 1]")
    return img


def recon_mse(img_true, img_pred) -> float:
    """Reconstruction pixel MSE (eq. 4.20): mean over pixels of ||I*[x,y] - I'[x,y]||^2.

    Images are (H, W, C) (RGB: C = 3), uint8 (divided by 255) or float in [0, 1];
    the squared difference is summed over channels and averaged over the H*W
    pixels (not over H*W*C), as the equation's norm says.
    """
    a = _image01(img_true, "img_true")
    b = _image01(img_pred, "img_pred")
    if a.ndim != 3 or a.shape != b.shape:
        raise ValueError(f"recon_mse: expected two (H, W, C) images of one shape, got {a.shape} and {b.shape}")
    return float(((a - b) ** 2).sum(axis=-1).mean())


def mean_sd(values) -> dict[str, float]:
    """Mean and population standard deviation (ddof=0) of all values, as plain floats.

    The thesis reports errors as mean and SD; an empty or non-finite series is a
    bug upstream, so it raises ValueError instead of returning NaN.
    """
    v = np.asarray(values, dtype=float).ravel()
    if v.size == 0:
        raise ValueError("mean_sd: no values")
    if not np.all(np.isfinite(v)):
        raise ValueError("mean_sd: values must be finite")
    return {"mean": float(v.mean()), "sd": float(v.std(ddof=0))}


def spread(values) -> dict[str, float]:
    """mean_sd with the median and the 10th and 90th percentiles: the future errors have a heavy tail (a few
    windows fail badly), which a mean and an SD alone hide."""
    v = np.asarray(values, dtype=float).ravel()
    out = mean_sd(v)
    p10, median, p90 = np.percentile(v, [10, 50, 90]).tolist()
    return {**out, "median": median, "p10": p10, "p90": p90}
