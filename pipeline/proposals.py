"""Object proposals for a buffer window: detect at t+q, backtrack to t+1 with flow, colour, velocity.

Two detectors run on every window (the `detector` column):
- `thesis`: the thesis's pipeline: SimpleBlobDetector at t+q, backtracking by the
  backward flow read at the rounded centre pixel (eq. 3.11-3.12).
- `ours`: our detector at t+q and in every buffer frame; each sphere is followed back
  from t+q through its detections, without flow: to t+q-1 by the chain of same-size
  detections at t+q-1 and t+q-2 that moves most uniformly, then to the detection
  nearest to where constant velocity puts it. Sub-pixel centres in every buffer
  frame; a sphere not detected in a frame keeps the prediction.

Two velocity estimators at t+q are stored for both:
- `vx_flow, vy_flow`: the thesis's eq. 3.14-3.15, minus the backward flow at the centre pixel
  (nan in a split without backward flows, where only `ours` rows exist: flow.backward_splits).
- `vx, vy`: ours, from the buffer centres c(t+1) .. c(t+q): while a sphere rolls,
  the central difference (c(t+q) - c(t+q-2)) / 2 (the velocity at t+q-1, its error
  the centres' noise halved) advanced one frame by the rolling deceleration of the
  world's rolling friction that best explains the second difference; the
  quadratic-fit slope at t+q while it slides (after the start); and the last
  displacement, or a one-frame physics replay, when the second difference is too
  large for friction (a collision inside the buffer).

Rows: one per proposal per buffer frame (schema in PROPOSAL_COLUMNS / README).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from pipeline.detection import detect, detect_thesis
from pipeline.metrics import circle_iou, match

PROPOSAL_COLUMNS = {
    "sim": "int32",        # simulation index
    "window": "int32",     # window start t (buffer frames t+1 .. t+q)
    "frame": "int32",      # the buffer frame this row describes
    "proposal": "int32",   # proposal index within the window and detector
    "x": "float64", "y": "float64", "r": "float64",   # circle in pixels at `frame`
    "red": "float64", "green": "float64", "blue": "float64",  # mean RGB in [0, 1] inside the circle at t+q
    "vx": "float64", "vy": "float64",            # our velocity at t+q (pixels per frame)
    "vx_flow": "float64", "vy_flow": "float64",  # thesis velocity at t+q (pixels per frame)
    "detector": "string",  # thesis | ours
    "gt_ball": "int32",    # matched ground-truth ball at t+q (-1: false positive)
    "iou": "float64",      # IoU with that ball's true circle at `frame` (0 if unmatched)
}

# Second differences (pixels per frame^2) that separate the regimes of our estimator.
SMOOTH = 0.25     # rolling deceleration is ~0.02 px/frame^2; centre noise gives ~0.1
COLLISION = 3.0   # sliding friction decelerates by at most mu_l g (~1.4 px/frame^2 at 256 px/m)
REPLAY_AGREEMENT = 1.5  # pixels (L1) between the replayed and the seen centre at t+q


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


class Motion(NamedTuple):
    """What the last three buffer centres say, per sphere: the one reading our velocity and our labels
    (pipeline.evidence) share."""
    second: np.ndarray   # (N, 2) second difference c3 - 2 c2 + c1
    central: np.ndarray  # (N, 2) central difference (c3 - c1) / 2: the velocity at t+q-1
    size: np.ndarray     # (N, 1) the second difference's largest component
    speed: np.ndarray    # (N,) |central|
    along: np.ndarray    # (N, 2) the direction of motion
    seen: np.ndarray     # (N,) deceleration along the motion


def buffer_motion(centres: np.ndarray) -> Motion:
    """centres (q >= 3, N, 2) -> Motion of the last three."""
    c1, c2, c3 = centres[-3], centres[-2], centres[-1]
    second = c3 - 2 * c2 + c1
    central = (c3 - c1) / 2
    speed = np.linalg.norm(central, axis=1)
    along = central / np.maximum(speed, 1e-12)[:, None]
    return Motion(second, central, np.abs(second).max(axis=1, keepdims=True), speed, along,
                  -(second * along).sum(axis=1))


def our_velocity(centres: np.ndarray, replay=None) -> np.ndarray:
    """Velocity at the last buffer frame from centres (q, N, 2); q >= 2.

    `replay(centres)`, if given, runs one frame of physics from t+q-1 and returns the
    simulated (velocity, centre) at t+q: a sphere whose second difference says it
    collided takes the simulated velocity when the simulation lands within
    REPLAY_AGREEMENT pixels of where it was seen.
    """
    last = centres[-1] - centres[-2]
    if len(centres) < 3:
        return last
    m = buffer_motion(centres)
    collision = COLLISION if replay is None else replay.sliding
    v = np.where(m.size <= SMOOTH, m.central, np.where(m.size <= collision, m.central + m.second, last))
    if replay is not None:  # rolling: the world's rolling decelerations, one of which acts
        decel = replay.rolling_decelerations()  # (N, K) px / frame^2
        rolling = replay.rolling(m.size[:, 0], decel)
        a = decel[np.arange(len(decel)), np.abs(decel - m.seen[:, None]).argmin(axis=1)]
        v[rolling] = (np.maximum(m.speed - a, 0.0)[:, None] * m.along)[rolling]
    collided = m.size[:, 0] > collision
    if replay is not None and collided.any():
        v_sim, c_sim = replay(centres)
        agree = collided & (np.abs(c_sim - centres[-1]).sum(axis=1) <= REPLAY_AGREEMENT)
        v[agree] = v_sim[agree]
    return v


class Replay:
    """What our velocity knows of the world's physics (set `radii_px` per window).

    The rolling decelerations of the world's rolling frictions, the sliding one (above
    it, a change of velocity is a collision), and one frame of PyBullet from t+q-1 with
    every sphere at its centre there (`__call__`). The state at t+q-1 is the last one
    before a collision inside the last frame: its velocity is the displacement from t+q-2, the spin that of rolling, the mass the
    one the world's sets tie to the nearest radius, the rolling friction the mean.
    """

    def __init__(self, camera, world: dict, fps: int, rolling_frictions=None):
        """rolling_frictions: those a setting's spheres can have (default: all of the world's)."""
        self.camera, self.world, self.fps = camera, world, fps
        self.rolling_frictions = np.asarray(world["rolling_frictions"] if rolling_frictions is None
                                            else sorted(set(rolling_frictions)), dtype=float)
        self.px = camera.pixels_per_metre / fps**2  # m/s^2 -> px/frame^2
        self.sliding = float(world["lateral_friction"]) * float(world["gravity"]) * self.px  # mu_l g
        self.radii_px = np.zeros(0)

    def rolling_decelerations(self, radii_px: np.ndarray | None = None) -> np.ndarray:
        """(N, K): a solid sphere rolling against rolling friction c decelerates by (5/7) c g / r
        (radii in pixels, default the window's `radii_px`)."""
        radii = self.camera.sphere_radius_m(self.radii_px if radii_px is None else radii_px)
        return 5.0 / 7.0 * self.rolling_frictions[None, :] * float(self.world["gravity"]) / radii[:, None] * self.px

    def rolling(self, size: np.ndarray, decel: np.ndarray) -> np.ndarray:
        """(N,) whether a second difference of this size (N,) is rolling, not sliding: nearer to the
        largest rolling deceleration (N, K) than to the sliding one."""
        return size <= (decel.max(axis=1) + self.sliding) / 2

    def __call__(self, centres: np.ndarray):
        from pipeline.physics import Ball, World, rolling_spin

        cam, w = self.camera, self.world
        radii = cam.sphere_radius_m(self.radii_px)
        pos = cam.sphere_centre(centres[-2], radii)
        vel = cam.velocity_to_world(centres[-2], centres[-2] - centres[-3], radii, self.fps)
        sets = np.asarray(w["radii"])
        balls = [Ball(label=0, color=(0.5, 0.5, 0.5), radius=float(r),
                      mass=float(w["masses"][int(np.argmin(np.abs(sets - r)))]),
                      rolling_friction=float(np.mean(w["rolling_frictions"])),
                      lateral_friction=float(w["lateral_friction"]), spinning_friction=float(w["spinning_friction"]),
                      restitution=float(w["restitution"])) for r in radii]
        with World(w, cam, balls, self.fps, sphere_segments=0) as sim:
            sim.reset(pos, vel, rolling_spin(vel, radii))
            sim.step_frame()
            state = sim.state()
        return (cam.velocity_to_pixels(state[:, 0:3], state[:, 7:10], self.fps), cam.project(state[:, 0:3]))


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
    """Each predicted point -> the detection of the same size nearest to it (greedy, one-to-one).

    A point with no detection of its size within `gate` pixels keeps its prediction
    (a sphere hidden or merged in that frame).
    """
    out = points.copy()
    if len(detections) == 0 or len(points) == 0:
        return out
    d = np.hypot(*(points[:, None, :] - detections[None, :, :2]).transpose(2, 0, 1))
    for i, j in greedy_pairs(np.where(same_size(radii, detections[:, 2]) & (d <= gate), d, np.inf)):
        out[i] = detections[j, :2]
    return out


def chain_last_frames(found: np.ndarray, earlier: list[np.ndarray], gate: float) -> np.ndarray:
    """Each sphere at t+q -> its detection at t+q-1, chosen with the one at t+q-2 (greedy, one-to-one).

    found (N, 3) at t+q; earlier: the detections at t+q-1 and t+q-2. A chain of same-size
    detections within `gate` of each other costs its second difference |c - 2 d1 + d2|:
    motion is nearly uniform over two frames, so the right chain costs the least even when
    spheres of one size pass close by. Returns (N, 2) centres at t+q-1, nan where no chain.
    """
    d1, d2 = earlier
    out = np.full((len(found), 2), np.nan)
    if len(found) == 0 or len(d1) == 0 or len(d2) == 0:
        return out
    near = lambda a, b: np.hypot(*(a[:, None, :2] - b[None, :, :2]).transpose(2, 0, 1)) <= gate  # noqa: E731
    link = lambda a, b: same_size(a[:, 2], b[:, 2]) & near(a, b)  # noqa: E731
    ok = link(found, d1)[:, :, None] & link(d1, d2)[None]
    second = np.linalg.norm(found[:, None, None, :2] - 2 * d1[None, :, None, :2] + d2[None, None, :, :2], axis=-1)
    for i, j in greedy_pairs(np.where(ok, second, np.inf).min(axis=2)):  # cost (N, len(d1))
        out[i] = d1[j, :2]
    return out


def window_proposals(frames: dict, backward: dict, t: int, q: int, detector: str, replay: Replay | None = None):
    """Proposals of one window: circles (q, N, 3) for frames t+1..t+q, colours (N, 3), velocities.

    frames: frame index -> RGB uint8; backward: a -> flow (a+1 -> a) float32 (H, W, 2), the
    pairs the thesis's backtracking reads (ours reads none: it follows its detections;
    v_flow is nan without the last pair); replay: the physics our velocity uses (None: without it).
    """
    last = t + q
    found = detect(frames[last]) if detector == "ours" else detect_thesis(frames[last])
    n = len(found)
    centres = np.zeros((q, n, 2))
    centres[-1] = found[:, :2]
    gate = 0.15 * max(frames[last].shape[:2])  # ~ the fastest start speed's displacement per frame
    if detector == "ours":
        detections = {a: detect(frames[a]) for a in range(t + 1, last)}
        for k in range(q - 2, -1, -1):  # frame t+1+k
            a = t + 1 + k
            if k == q - 2:  # one later centre known: the detection chain that moves most uniformly
                chained = chain_last_frames(found, [detections[a], detections[a - 1]], gate) if q >= 3 else \
                    np.full((n, 2), np.nan)
                still = associate(centres[k + 1], found[:, 2], detections[a], gate)  # fallback: nearest
                centres[k] = np.where(np.isnan(chained), still, chained)
            else:  # two later centres known: constant velocity predicts, the nearest detection corrects
                centres[k] = associate(2 * centres[k + 1] - centres[k + 2], found[:, 2], detections[a], gate)
    else:
        for k in range(q - 2, -1, -1):  # frame t+1+k from t+2+k with the flow t+2+k -> t+1+k (eq. 3.11-3.12)
            a = t + 1 + k
            centres[k] = centres[k + 1] + (sample_pixel(backward[a], centres[k + 1]) if n else 0.0)
    radii = np.broadcast_to(found[:, 2], (q, n))
    circles = np.concatenate([centres, radii[..., None]], axis=-1)
    colours = mean_colour(frames[last], found)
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


def proposal_rows(sim_index: int, t: int, q: int, detector: str, circles, colours, v_ours, v_flow,
                  gt_circles: np.ndarray) -> dict:
    """Columns of the rows of one window; gt_circles (q, n_gt, 3) are the true circles per buffer frame."""
    n = circles.shape[1]
    gt_ball = np.full(n, -1)
    for g, k, _ in match(gt_circles[-1], circles[-1]):
        gt_ball[k] = g
    iou = np.zeros((q, n))
    for k in np.flatnonzero(gt_ball >= 0):
        iou[:, k] = circle_iou(circles[:, k], gt_circles[:, gt_ball[k]])
    frames = np.repeat(np.arange(t + 1, t + q + 1), n)
    tile = lambda a: np.tile(a, q)  # noqa: E731  per-proposal values, repeated for each frame
    return {
        "sim": np.full(q * n, sim_index), "window": np.full(q * n, t), "frame": frames,
        "proposal": tile(np.arange(n)),
        "x": circles[..., 0].ravel(), "y": circles[..., 1].ravel(), "r": circles[..., 2].ravel(),
        "red": tile(colours[:, 0]), "green": tile(colours[:, 1]), "blue": tile(colours[:, 2]),
        "vx": tile(v_ours[:, 0]), "vy": tile(v_ours[:, 1]),
        "vx_flow": tile(v_flow[:, 0]), "vy_flow": tile(v_flow[:, 1]),
        "detector": np.full(q * n, detector, dtype=object), "gt_ball": tile(gt_ball), "iou": iou.ravel(),
    }


DETECTORS = ("thesis", "ours")


def sim_proposals(sim_dir, flow_path, q: int, world: dict):
    """All windows of one simulation, both detectors (ours only without backward flows): (columns, records)."""
    from pipeline.dataset import load_info, load_simulation
    from pipeline.flow import FlowFile
    from pipeline.scene import label_table

    flows = FlowFile(flow_path)
    info = load_info(sim_dir)
    ids = sorted({int(t) + i for t in flows.starts for i in range(1, q + 1)})
    sim = load_simulation(sim_dir, frame_ids=ids, with_masks=False)
    frames = dict(zip(ids, sim.frames))
    centres, vel = sim.positions_px(), sim.velocities_px()  # (n, T, 2)
    radii_px = sim.camera.sphere_radius_px(np.array([b.radius for b in sim.balls])[:, None], sim.states[:, :, 2])  # (n, T)
    replay = Replay(sim.camera, world, sim.fps, [row["rolling_friction"] for row in label_table(info["setting"], world)])
    columns, records = [], []
    # The thesis's detector needs the backward flows, which only flow.backward_splits store (the test split).
    detectors = DETECTORS if flows.has_backward else ("ours",)
    for t in map(int, flows.starts):
        backward = {a: flows.backward(a) for a in range(t + 1, t + q)} if flows.has_backward else {}
        span = slice(t + 1, t + q + 1)
        gt = np.concatenate([centres[:, span], radii_px[:, span, None]], axis=-1).transpose(1, 0, 2)  # (q, n, 3)
        for detector in detectors:
            circles, colours, v_ours, v_flow = window_proposals(frames, backward, t, q, detector, replay)
            cols = proposal_rows(int(info["index"]), t, q, detector, circles, colours, v_ours, v_flow, gt)
            columns.append(cols)
            records.append({"detector": detector, "gt": gt[-1], "proposals": circles[-1],
                            "gt_ball": cols["gt_ball"][: circles.shape[1]], "v_true": vel[:, t + q],
                            "v_ours": v_ours, "v_flow": v_flow})
    return columns, records


def score(records: list[dict]) -> dict:
    """Detection, centre and velocity errors at t+q for each detector (the stage's metrics)."""
    from pipeline.metrics import DetectionTally

    out = {}
    for detector in DETECTORS:
        tally = DetectionTally()
        centre, radius, v_ours, v_flow = [], [], [], []
        for rec in (r for r in records if r["detector"] == detector):
            tally.add(rec["gt"], rec["proposals"])
            ok = rec["gt_ball"] >= 0
            g = rec["gt_ball"][ok]
            centre += np.hypot(*(rec["proposals"][ok, :2] - rec["gt"][g, :2]).T).tolist()
            radius += np.abs(rec["proposals"][ok, 2] - rec["gt"][g, 2]).tolist()
            v_ours += np.abs(rec["v_ours"][ok] - rec["v_true"][g]).sum(axis=1).tolist()
            v_flow += np.abs(rec["v_flow"][ok] - rec["v_true"][g]).sum(axis=1).tolist()
        stat = lambda xs: {"mean": float(np.mean(xs)) if xs else None,  # noqa: E731
                           "median": float(np.median(xs)) if xs else None}
        out[detector] = {"detection": tally.scores(), "centre_error_px": stat(centre),
                         "radius_error_px": stat(radius),
                         "velocity_l1": {"ours": stat(v_ours), "flow": stat(v_flow)}}
    return out


def proposals_split(sims_root, flow_root, q: int, world: dict, n_jobs: int, progress: bool = True):
    """One split: (DataFrame of PROPOSAL_COLUMNS, scoring records), simulations in parallel."""
    from pathlib import Path

    import pandas as pd
    from joblib import Parallel, delayed
    from tqdm import tqdm

    from pipeline.dataset import sim_dirs
    from pipeline.errors import DataError

    dirs = sim_dirs(sims_root)
    if not dirs:
        raise DataError(f"{sims_root}: no simulations")
    jobs = (delayed(sim_proposals)(d, Path(flow_root) / f"{d.name}.npz", q, world) for d in dirs)
    results = Parallel(n_jobs=n_jobs, return_as="generator")(jobs)
    columns, records = [], []
    for cols, recs in tqdm(results, total=len(dirs), desc=f"proposals {sims_root}", unit="sim", disable=not progress):
        columns += cols
        records += recs
    merged = {k: np.concatenate([c[k] for c in columns]) if columns else np.array([]) for k in PROPOSAL_COLUMNS}
    table = pd.DataFrame(merged).astype(PROPOSAL_COLUMNS)
    return table, records
