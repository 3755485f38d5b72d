"""Object proposals for a buffer window: detect at t+q, backtrack to t+1, colour, velocity.

Two detectors run on every window (`DETECTORS`):
- `thesis`: the thesis's pipeline: SimpleBlobDetector at t+q, backtracking by the
  backward flow read at the rounded centre pixel (eq. 3.11-3.12).
- `ours`: our detector at t+q and in every buffer frame; each sphere is followed back
  from t+q through its detections, without flow: to t+q-1 by the chain of same-size
  detections at t+q-1 and t+q-2 that moves most uniformly, then to the detection
  nearest to where constant velocity puts it. Sub-pixel centres in every buffer
  frame; a sphere not detected in a frame keeps the prediction.

Two velocity estimators at t+q for both: the thesis's eq. 3.14-3.15, minus the backward flow at
the centre pixel (nan without the backward flows), and ours from the buffer centres
(pipeline.motion.our_velocity).
"""

from __future__ import annotations

import numpy as np

from pipeline.detection import detect, detect_thesis, silhouette_points
from pipeline.motion import Replay, our_velocity

DETECTORS = ("thesis", "ours")


def sample_bilinear(field: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """field (H, W, C) at sub-pixel points (N, 2), clamped to the image."""
    h, w = field.shape[:2]
    x = np.clip(xy[:, 0], 0, w - 1)
    y = np.clip(xy[:, 1], 0, h - 1)
    x0, y0 = np.minimum(np.floor(x).astype(int), w - 2), np.minimum(np.floor(y).astype(int), h - 2)
    fx, fy = (x - x0)[:, None], (y - y0)[:, None]
    return ((1 - fx) * (1 - fy) * field[y0, x0] + fx * (1 - fy) * field[y0, x0 + 1]
            + (1 - fx) * fy * field[y0 + 1, x0] + fx * fy * field[y0 + 1, x0 + 1])


def sample_pixel(field: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """field at the pixel nearest each point: the thesis indexes the flow with the centre."""
    h, w = field.shape[:2]
    x = np.clip(np.rint(xy[:, 0]).astype(int), 0, w - 1)
    y = np.clip(np.rint(xy[:, 1]).astype(int), 0, h - 1)
    return field[y, x]


def mean_colour(rgb: np.ndarray, circles: np.ndarray) -> np.ndarray:
    """Mean RGB in [0, 1] of the pixels whose centres lie inside each circle (eq. 3.17-3.18)."""
    h, w = rgb.shape[:2]
    out = np.zeros((len(circles), 3))
    for k, (x, y, r) in enumerate(circles):
        x0, x1 = max(int(np.floor(x - r)), 0), min(int(np.ceil(x + r)) + 1, w)
        y0, y1 = max(int(np.floor(y - r)), 0), min(int(np.ceil(y + r)) + 1, h)
        ys, xs = np.mgrid[y0:y1, x0:x1]
        inside = (xs - x) ** 2 + (ys - y) ** 2 <= r * r
        if inside.any():
            out[k] = rgb[y0:y1, x0:x1][inside].mean(axis=0) / 255.0
    return out


def greedy_pairs(cost: np.ndarray) -> list[tuple[int, int]]:
    """One-to-one (row, column) pairs, cheapest first, of the finite entries of a cost matrix."""
    cost = cost.copy()
    pairs = []
    for _ in range(min(cost.shape)):
        i, j = np.unravel_index(np.argmin(cost), cost.shape)
        if not np.isfinite(cost[i, j]):
            break
        pairs.append((int(i), int(j)))
        cost[i, :] = np.inf
        cost[:, j] = np.inf
    return pairs


def same_size(radii_a: np.ndarray, radii_b: np.ndarray) -> np.ndarray:
    """(len(a), len(b)): radii close enough to be one sphere (detections vary ~1 px and ~25% at overlaps)."""
    return np.abs(radii_b[None, :] - radii_a[:, None]) <= 0.25 * radii_a[:, None] + 1.0


def associate(points: np.ndarray, radii: np.ndarray, detections: np.ndarray, gate: float) -> np.ndarray:
    """Each predicted point (N, 2) -> the detection of the same size nearest to it (greedy, one-to-one), as
    (N, 3) circles.

    A point with no detection of its size within `gate` pixels keeps its prediction, with a nan radius
    (a sphere hidden or merged in that frame).
    """
    out = np.column_stack([points, np.full(len(points), np.nan)])
    if len(detections) == 0 or len(points) == 0:
        return out
    d = np.hypot(*(points[:, None, :] - detections[None, :, :2]).transpose(2, 0, 1))
    for i, j in greedy_pairs(np.where(same_size(radii, detections[:, 2]) & (d <= gate), d, np.inf)):
        out[i] = detections[j]
    return out


def chain_last_frames(found: np.ndarray, earlier: list[np.ndarray], gate: float) -> np.ndarray:
    """Each sphere at t+q -> its detection at t+q-1, chosen with the one at t+q-2 (greedy, one-to-one).

    found (N, 3) at t+q; earlier: the detections at t+q-1 and t+q-2. A chain of same-size
    detections within `gate` of each other costs its second difference |c - 2 d1 + d2|:
    motion is nearly uniform over two frames, so the right chain costs the least even when
    spheres of one size pass close by. Returns (N, 3) the circles at t+q-1, nan where no chain.
    """
    d1, d2 = earlier
    out = np.full((len(found), 3), np.nan)
    if len(found) == 0 or len(d1) == 0 or len(d2) == 0:
        return out
    near = lambda a, b: np.hypot(*(a[:, None, :2] - b[None, :, :2]).transpose(2, 0, 1)) <= gate  # noqa: E731
    link = lambda a, b: same_size(a[:, 2], b[:, 2]) & near(a, b)  # noqa: E731
    ok = link(found, d1)[:, :, None] & link(d1, d2)[None]
    second = np.linalg.norm(found[:, None, None, :2] - 2 * d1[None, :, None, :2] + d2[None, None, :, :2], axis=-1)
    for i, j in greedy_pairs(np.where(ok, second, np.inf).min(axis=2)):  # cost (N, len(d1))
        out[i] = d1[j]
    return out


def backtrack_ours(found: np.ndarray, frames: dict, t: int, q: int, gate: float, known: dict | None = None) -> np.ndarray:
    """Circles (q, N, 3) in frames t+1..t+q of the spheres found at t+q (N, 3), through our detections
    (those `known` already, by frame index, are not detected again): each frame's own detection, or where
    a sphere has none there, the centre predicted with a nan radius."""
    n = len(found)
    circles = np.zeros((q, n, 3))
    circles[-1] = found
    known = known or {}
    detections = {a: known[a] if a in known else detect(frames[a]) for a in range(t + 1, t + q)}
    for k in range(q - 2, -1, -1):  # frame t+1+k
        a = t + 1 + k
        centres = circles[..., :2]
        if k == q - 2:  # one later centre known: the detection chain that moves most uniformly
            chained = chain_last_frames(found, [detections[a], detections[a - 1]], gate) if q >= 3 else \
                np.full((n, 3), np.nan)
            still = associate(centres[k + 1], found[:, 2], detections[a], gate)  # fallback: nearest
            circles[k] = np.where(np.isnan(chained[:, :1]), still, chained)
        else:  # two later centres known: constant velocity predicts, the nearest detection corrects
            circles[k] = associate(2 * centres[k + 1] - centres[k + 2], found[:, 2], detections[a], gate)
    return circles


def backtrack_thesis(found: np.ndarray, backward: dict, t: int, q: int) -> np.ndarray:
    """Centres (q, N, 2): frame t+1+k from t+2+k with the flow t+2+k -> t+1+k at the centre pixel (eq. 3.11-3.12)."""
    n = len(found)
    centres = np.zeros((q, n, 2))
    centres[-1] = found[:, :2]
    for k in range(q - 2, -1, -1):
        centres[k] = centres[k + 1] + (sample_pixel(backward[t + 1 + k], centres[k + 1]) if n else 0.0)
    return centres


def sphere_circles(rgb: np.ndarray, found: np.ndarray, camera) -> np.ndarray:
    """The image circles (N, 3) of the spheres whose silhouettes were found as circles `found` (N, 3): the
    projected centre and the radius on the optical axis (pipeline.camera), from each silhouette's boundary."""
    out = found.copy()
    for k, pts in enumerate(silhouette_points(rgb, found)):
        if len(pts) >= 8:
            centre, radius = camera.sphere_from_silhouette(pts, found[k])
            out[k] = [*camera.project(centre), camera.sphere_radius_px(radius)]
    return out


def window_proposals(frames: dict, backward: dict, t: int, q: int, detector: str, replay: Replay | None = None,
                     camera=None, known: dict | None = None, fit: bool = False):
    """Proposals of one window: circles (q, N, 3) for frames t+1..t+q, colours (N, 3), velocities.

    frames: frame index -> RGB uint8; backward: a -> flow (a+1 -> a) float32 (H, W, 2), the
    pairs the thesis's backtracking reads (ours reads none: it follows its detections;
    v_flow is nan without the last pair); replay: the physics our velocity uses (None: without it).
    camera: where perspective shows (`Camera.wide`), the silhouettes at t+q give each sphere's circle
    (`sphere_circles`), and the buffer centres move by the same shift (it varies by ~0.001 px per px).
    known: frame index -> our detections there, already made (ours).
    fit (our detector): each sphere's radius and colour from every buffer frame it was detected in (the mean),
    not from t+q alone; without it (the proposals stage, the CNN's training) the radius at t+q in every frame.
    """
    last = t + q
    known = known or {}
    found = (known[last] if last in known else detect(frames[last])) if detector == "ours" else \
        detect_thesis(frames[last])
    n = len(found)
    gate = 0.15 * max(frames[last].shape[:2])  # ~ the fastest start speed's displacement per frame
    if detector == "ours":
        tracked = backtrack_ours(found, frames, t, q, gate, known)
        centres = tracked[..., :2]
    else:
        centres = backtrack_thesis(found, backward, t, q)
    fit = fit and detector == "ours" and n > 0
    if fit:  # every frame's silhouette: where a sphere was not detected, nothing
        seen_in = ~np.isnan(tracked[..., 2])  # (q, N); t+q always
        inside = [np.where(seen_in[k][:, None], tracked[k], found) for k in range(q)]
        colours = sum(np.where(seen_in[k][:, None], mean_colour(frames[t + 1 + k], inside[k]), 0.0)
                      for k in range(q)) / seen_in.sum(axis=0)[:, None]
        radius = np.nanmean(tracked[..., 2], axis=0)
    if camera is not None and camera.wide and n:
        seen, found = found, sphere_circles(frames[last], found, camera)
        centres = centres + (found[:, :2] - seen[:, :2])[None]
    elif fit:  # (a wide camera's silhouettes change size across the frame: its radius is t+q's sphere's)
        found = np.column_stack([found[:, :2], radius])
    if not fit:
        colours = mean_colour(frames[last], found)
    radii = np.broadcast_to(found[:, 2], (q, n))
    circles = np.concatenate([centres, radii[..., None]], axis=-1)
    if not n:
        v_flow = np.zeros((0, 2))
    elif last - 1 in backward:
        v_flow = -(sample_bilinear if detector == "ours" else sample_pixel)(backward[last - 1], found[:, :2])
    else:
        v_flow = np.full((n, 2), np.nan)
    if replay is not None:
        replay.radii_px = found[:, 2]
    v_ours = our_velocity(centres, replay) if n else np.zeros((0, 2))
    return circles, colours, v_ours, v_flow
