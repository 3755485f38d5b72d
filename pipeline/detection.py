"""Sphere detection in a top-down frame: circles (x, y, r) in pixels (OpenCV convention).

Two detectors:

- `detect_thesis`: the thesis's proposal generator (Algorithm 1), kept literally so
  its numbers can be reproduced.
- `detect`: ours. The renderer draws flat-background frames without antialiasing,
  and from above the silhouette of a group of spheres is exactly the union of their
  discs (a larger sphere overhanging a smaller one only hides part of the smaller
  disc). So each connected foreground component is explained by a few discs whose
  union reproduces it, fitted to the component's sub-pixel boundary.
"""

from __future__ import annotations

import cv2
import numpy as np

__all__ = ["detect_thesis", "detect", "foreground", "fit_circle", "fit_union", "silhouette_points", "whole_distances"]


# ------------------------------------------------------------------ the thesis


def _thesis_detector() -> cv2.SimpleBlobDetector:
    """SimpleBlobDetector with OpenCV defaults except circularity >= 0.1 (thesis, Algorithm 1).

    The defaults that stay on (OpenCV 4.x/5.x): grayscale thresholds 50..220 step 10,
    minRepeatability 2, minDistBetweenBlobs 10; filterByColor with blobColor 0 (dark
    blobs: our spheres on white); filterByArea 25..5000 px (one sphere is 310-1670
    px at 256x256, so area drops none; at 512x512 the largest would be dropped); filterByInertia minInertiaRatio 0.1 (keeps
    any disc); filterByConvexity minConvexity 0.95, which drops touching spheres
    (their union is not convex). What it does with our frames, measured:
    - it finds dark blobs as holes in the thresholded white background, so a
      sphere that touches the image border (a sphere against a wall) is no hole,
      gets no contour and is lost: most of its misses;
    - the hole's contour runs through the background pixels around the blob, so
      r = keypoint.size / 2 comes out ~0.4 px large; centres are good (~0.04 px).
    """
    p = cv2.SimpleBlobDetector_Params()
    p.filterByCircularity = True
    p.minCircularity = 0.1
    return cv2.SimpleBlobDetector_create(p)


def detect_thesis(rgb: np.ndarray) -> np.ndarray:
    """The thesis's detector on an RGB uint8 frame -> (M, 3) float [x, y, r]."""
    gray = cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2GRAY)
    kps = _thesis_detector().detect(gray)
    return np.array([[k.pt[0], k.pt[1], k.size / 2.0] for k in kps], dtype=float).reshape(-1, 3)


# ------------------------------------------------------------------ circle fits


def fit_circle(pts: np.ndarray, init=None, iters: int = 6) -> np.ndarray:
    """Least-squares circle through points (N, 2) -> [x, y, r].

    Algebraic (Kasa) fit for a start, then Gauss-Newton on the geometric distance,
    which removes the Kasa fit's bias towards small radii on partial arcs. Both
    solve 3x3 normal equations (lstsq costs more than the rest of the frame).
    """
    x, y = pts[:, 0], pts[:, 1]
    if init is None:
        mx, my = x.mean(), y.mean()
        u, v = x - mx, y - my
        a = np.stack([u, v, np.ones_like(u)])
        sol = np.linalg.solve(a @ a.T, a @ (u * u + v * v))
        cx, cy = sol[0] / 2, sol[1] / 2
        c = np.array([cx + mx, cy + my, np.sqrt(max(sol[2] + cx * cx + cy * cy, 1e-12))])
    else:
        c = np.array(init, dtype=float)
    for _ in range(iters):
        dx, dy = x - c[0], y - c[1]
        d = np.maximum(np.hypot(dx, dy), 1e-9)
        j = np.stack([dx / d, dy / d, np.ones_like(d)])  # minus the Jacobian of d - r
        step = np.linalg.solve(j @ j.T, j @ (d - c[2]))
        c += step
        if np.abs(step).max() < 1e-4:
            break
    return c


def _cracks(m: np.ndarray) -> np.ndarray:
    """Sub-pixel boundary points of a binary mask: midpoints between 4-neighbours that differ.

    Without antialiasing a pixel is foreground iff its centre is inside the disc, so
    the true edge crosses each such pair somewhere between the two centres; the
    midpoint is unbiased on average. Pairs only exist inside the image, so points on
    the image border (where a sphere against a wall is clipped) never appear.
    """
    ys, xs = np.nonzero(m[:, 1:] != m[:, :-1])
    h = np.column_stack([xs + 0.5, ys])
    ys, xs = np.nonzero(m[1:, :] != m[:-1, :])
    v = np.column_stack([xs, ys + 0.5])
    return np.vstack([h, v]).astype(float)


EDGE_SOFTNESS = (0.1, 0.03)  # px: refine_circle's margins, down to what the tessellated outline is off a circle
_CROSS = cv2.getStructuringElement(cv2.MORPH_CROSS, (3, 3))


def refine_circle(m: np.ndarray, c: np.ndarray, iters: int = 10) -> np.ndarray:
    """The circle (x, y, r) that best puts the centres of a mask's boundary pixels on their own side: those
    in the mask inside it, their 4-neighbours outside it (soft margins EDGE_SOFTNESS, Newton from `c`).

    A pixel is foreground iff its centre is inside the outline, so each boundary pair brackets the edge,
    and together they pin it far closer than their midpoints' average (the moments or `_cracks`): on
    rendered spheres of 10 and 23 px the centre's error fell from 0.056 and 0.030 px to 0.033 and 0.021
    (random sub-pixel positions and orientations), what the tessellated outline leaves. `c` where the
    fit strays more than half a pixel from it (it never did on rendered spheres)."""
    inner = m.astype(bool) & (cv2.erode(m, _CROSS, borderValue=0) == 0)
    outer = ~m.astype(bool) & (cv2.dilate(m, _CROSS) > 0)
    (yi, xi), (yo, xo) = np.nonzero(inner), np.nonzero(outer)
    px, py = np.r_[xi, xo].astype(float), np.r_[yi, yo].astype(float)
    side = np.r_[np.ones(len(xi)), -np.ones(len(xo))]  # +1: inside
    out = np.array(c, dtype=float)
    for tau in EDGE_SOFTNESS:
        for _ in range(iters):
            dx, dy = px - out[0], py - out[1]
            d = np.maximum(np.hypot(dx, dy), 1e-9)
            z = np.clip(side * (d - out[2]) / tau, -50.0, 50.0)
            p = 1.0 / (1.0 + np.exp(-z))  # the loss sum(softplus(z))' derivative in z
            j = (side / tau)[:, None] * np.column_stack([-dx / d, -dy / d, -np.ones_like(d)])
            step = np.linalg.solve((j * (p * (1.0 - p))[:, None]).T @ j + 1e-9 * np.eye(3), j.T @ p)
            out -= step
            if np.abs(step).max() < 1e-4:
                break
    return out if np.isfinite(out).all() and np.abs(out - c).max() <= 0.5 else np.asarray(c, dtype=float)


def _signed(pts: np.ndarray, circles: np.ndarray) -> np.ndarray:
    """Signed distance (N, K) of every point from every circle (negative inside)."""
    return np.hypot(pts[:, None, 0] - circles[None, :, 0], pts[:, None, 1] - circles[None, :, 1]) - circles[None, :, 2]


def fit_union(pts: np.ndarray, circles: np.ndarray, iters: int = 5, band: float = 1.5) -> np.ndarray:
    """Refine circles (K, 3) so that the boundary of their union passes through pts (N, 2).

    A boundary point of a union of discs lies on the disc it is least inside
    (smallest |p - c| - r); each point is assigned to that disc and each disc is
    refitted to its own points. Points where two discs meet (the runner-up is
    within `band` px too) are ambiguous and left out, as are outliers.
    """
    circles = np.array(circles, dtype=float).reshape(-1, 3)
    for _ in range(iters if len(circles) else 0):
        s = _signed(pts, circles)
        own = np.argmin(s, axis=1)
        best = s[np.arange(len(pts)), own]
        if len(circles) > 1:
            runner = np.partition(s, 1, axis=1)[:, 1]
            clear = runner - best > band
        else:
            clear = np.ones(len(pts), bool)
        new = circles.copy()
        for k in range(len(circles)):
            sel = clear & (own == k) & (np.abs(best) < 2.0)
            if sel.sum() >= 8:
                try:
                    new[k] = fit_circle(pts[sel], init=circles[k], iters=3)
                except np.linalg.LinAlgError:  # degenerate (collinear) support: keep the old one
                    pass
        done = np.abs(new - circles).max() < 1e-3
        circles = new
        if done:
            break
    return circles


# ------------------------------------------------------------------ ours


def foreground(rgb: np.ndarray, background=(255, 255, 255), tol: int = 24) -> np.ndarray:
    """Pixels that differ from the plain background by more than `tol` in some channel (uint8 0/1)."""
    bg = np.asarray(background, dtype=int)
    lo, hi = np.clip(bg - tol, 0, 255).astype(np.uint8), np.clip(bg + tol, 0, 255).astype(np.uint8)
    return (cv2.inRange(np.ascontiguousarray(rgb), lo, hi) == 0).view(np.uint8)


def whole_distances(dt: np.ndarray) -> np.ndarray:
    """OpenCV's precise L2 distance transform (float32) -> the exact root of each whole squared distance.

    Its float32 roots differ by an ulp from one process to the next (with its buffers' memory
    layout), which broke ties between equal peaks either way: one frame gave two sets of seeds,
    and fit_union two centres 1e-3 px apart, so the same params wrote two proposal files.
    """
    return np.sqrt(np.rint(np.square(dt.astype(np.float64))))


def _seeds(m: np.ndarray, min_radius: float) -> np.ndarray:
    """Disc seeds (K, 3) for a component: peaks of its distance transform, strongest first.

    OpenCV's distance transform treats outside the array as foreground, so the crop
    must keep a background margin except where it meets the image border: a sphere
    against a wall then still peaks at its centre. A peak inside (or just outside)
    a stronger disc is a ridge artefact, not a sphere: a smaller sphere that touches
    a larger one has its centre 2 sqrt(r1 r2) > r1 from the larger centre.
    """
    dt = whole_distances(cv2.distanceTransform(m, cv2.DIST_L2, cv2.DIST_MASK_PRECISE))
    peak = (dt >= cv2.dilate(dt, np.ones((3, 3), np.uint8))) & (dt >= min_radius)
    ys, xs = np.nonzero(peak)
    order = np.argsort(-dt[ys, xs], kind="stable")
    kept: list[tuple[float, float, float]] = []
    for i in order:
        x, y, r = float(xs[i]), float(ys[i]), float(dt[ys[i], xs[i]])
        if all(np.hypot(x - kx, y - ky) > kr + 0.3 * r for kx, ky, kr in kept):
            kept.append((x, y, r + 0.5))
    return np.array(kept, dtype=float).reshape(-1, 3)


def _unexplained_arc(pts: np.ndarray, circles: np.ndarray, shape, min_radius: float, tol: float = 1.0):
    """A circle through the largest run of boundary points outside every disc, or None.

    A sphere deep under an overhanging (airborne) neighbour shows only a cap with
    no distance-transform peak of its own, but its visible arc is still a run of
    boundary points that no fitted disc explains. Runs are the connected groups of
    such points on a 2x grid (crack points sit on half-pixel positions).
    """
    out = pts[_signed(pts, circles).min(axis=1) > tol] if len(circles) else pts
    if len(out) < 8:
        return None
    g = np.round(out * 2).astype(int)
    grid = np.zeros((2 * shape[0] + 1, 2 * shape[1] + 1), np.uint8)
    grid[g[:, 1], g[:, 0]] = 1
    _, lab = cv2.connectedComponents(cv2.dilate(grid, np.ones((3, 3), np.uint8)), connectivity=8)
    run = lab[g[:, 1], g[:, 0]]
    counts = np.bincount(run)
    counts[0] = 0
    arc = out[run == np.argmax(counts)]
    if len(arc) < 8:
        return None
    try:
        c = fit_circle(arc)
    except np.linalg.LinAlgError:
        return None
    if not (min_radius <= c[2] < max(shape)) or _max_residual(arc, c) > tol:
        return None
    return c[None]


def _max_residual(pts: np.ndarray, c) -> float:
    """Largest distance of a point from circle c."""
    return float(np.abs(_signed(pts, np.asarray(c)[None])).max())


def detect(rgb: np.ndarray, min_radius: float = 3.0) -> np.ndarray:
    """Our sphere detector: RGB uint8 frame -> (M, 3) float [x, y, r], sub-pixel.

    Per connected foreground component (8-connected), on its sub-pixel boundary:
    - inside the image and within 1 px of the circle of its centroid and
      sqrt(area / pi): one full sphere, those moments refined by `refine_circle`;
    - else within 1 px of one fitted circle: one sphere against a wall (the image
      border clips it; border points never enter the fit);
    - else several spheres (touching, or one overhanging another): seeded from
      distance-transform peaks, refined by `fit_union`.
    Circles smaller than `min_radius` are dropped (noise).
    """
    fg = foreground(rgb)
    h, w = fg.shape
    # connectedComponents + findContours' bounding boxes cost ~0.1 ms; the
    # ...WithStats variant costs ~0.45 ms on a 256x256 frame.
    _, labels = cv2.connectedComponents(fg, connectivity=8)
    contours, _ = cv2.findContours(fg, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    out = []
    for cnt in contours:
        x, y, bw, bh = cv2.boundingRect(cnt)
        if bw < 2 * min_radius and bh < 2 * min_radius:
            continue
        x0, y0, x1, y1 = max(x - 1, 0), max(y - 1, 0), min(x + bw + 1, w), min(y + bh + 1, h)
        px, py = cnt[0, 0]
        m = (labels[y0:y1, x0:x1] == labels[py, px]).view(np.uint8)
        pts = _cracks(m)
        if x > 0 and y > 0 and x + bw < w and y + bh < h:
            mom = cv2.moments(m, binaryImage=True)
            c = refine_circle(m, np.array([mom["m10"] / mom["m00"], mom["m01"] / mom["m00"], np.sqrt(mom["m00"] / np.pi)]))
        else:
            try:
                c = fit_circle(pts)
            except np.linalg.LinAlgError:
                c = np.array([np.nan, np.nan, np.nan])
        if _max_residual(pts, c) < 1.0:
            circles = c[None]
        else:
            circles = fit_union(pts, _seeds(m, min_radius))
            for _ in range(3):  # spheres that left no distance-transform peak
                extra = _unexplained_arc(pts, circles, m.shape, min_radius)
                if extra is None:
                    break
                circles = fit_union(pts, np.vstack([circles, extra]))
        out.append(circles + (x0, y0, 0.0))
    res = np.concatenate(out) if out else np.zeros((0, 3))
    return res[np.isfinite(res).all(axis=1) & (res[:, 2] >= min_radius) & (res[:, 2] <= max(h, w))]


def silhouette_points(rgb: np.ndarray, circles: np.ndarray, band: float = 1.5) -> list[np.ndarray]:
    """Each circle's own points (M_k, 2) of the frame's sub-pixel foreground boundary: those within `band` px
    of it and clear of every other circle (where two silhouettes meet, a point belongs to neither)."""
    pts = _cracks(foreground(rgb))
    circles = np.asarray(circles, dtype=float).reshape(-1, 3)
    if not len(circles) or not len(pts):
        return [np.zeros((0, 2)) for _ in circles]
    s = _signed(pts, circles)
    own = np.argmin(s, axis=1)
    best = s[np.arange(len(pts)), own]
    clear = np.partition(s, 1, axis=1)[:, 1] - best > band if len(circles) > 1 else np.ones(len(pts), bool)
    return [pts[clear & (own == k) & (np.abs(best) < band)] for k in range(len(circles))]
