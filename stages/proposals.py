"""DVC stage `proposals@<setting>-<flow>`: data/proposals/<setting>/<flow>/<split>.parquet + metrics, for the
splits with stored flows (FLOW_SPLITS: the CNN trains on train and is validated on val; evaluate detects its own).

Rows: one per proposal per buffer frame, both detectors (ours only in a split without backward
flows: the thesis's backtracking reads them); the schema is PROPOSAL_COLUMNS (and the README).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd

from pipeline.atomic import atomic_dir, write_text
from pipeline.dataset import load_info, load_simulation, sim_dirs
from pipeline.errors import DataError
from pipeline.flow import FlowFile
from pipeline.metrics import DetectionTally, circle_iou, match, mean_l1
from pipeline.motion import Replay
from pipeline.proposals import DETECTORS, window_proposals
from pipeline.scene import FLOW_SPLITS, SCORED_SPLITS, check_setting, label_table
from stages import paths
from stages.common import parallel_map, stage_args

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


def sim_proposals(sim_dir: Path, flow_path: Path, q: int, world: dict):
    """All windows of one simulation, both detectors (ours only without backward flows): (columns, records)."""
    flows = FlowFile(flow_path)
    info = load_info(sim_dir)
    ids = sorted({int(t) + i for t in flows.starts for i in range(1, q + 1)})
    sim = load_simulation(sim_dir, frame_ids=ids, with_masks=False)
    frames = dict(zip(ids, sim.frames))
    centres, vel = sim.positions_px(), sim.velocities_px()  # (n, T, 2)
    radii_px = sim.camera.sphere_radius_px(np.array([b.radius for b in sim.balls])[:, None], sim.states[:, :, 2])
    replay = Replay(sim.camera, world, sim.fps, [row["rolling_friction"] for row in label_table(info["setting"], world)])
    columns, records = [], []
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
    """Detection, centre and velocity errors at t+q for each detector the records hold (the stage's metrics)."""
    out = {}
    for detector in (d for d in DETECTORS if any(r["detector"] == d for r in records)):
        tally = DetectionTally()
        centre, radius, v_ours, v_flow = [], [], [], []
        for rec in (r for r in records if r["detector"] == detector):
            tally.add(rec["gt"], rec["proposals"])
            ok = rec["gt_ball"] >= 0
            g = rec["gt_ball"][ok]
            centre += np.hypot(*(rec["proposals"][ok, :2] - rec["gt"][g, :2]).T).tolist()
            radius += np.abs(rec["proposals"][ok, 2] - rec["gt"][g, 2]).tolist()
            v_ours += mean_l1(rec["v_ours"][ok], rec["v_true"][g]).tolist()
            v_flow += mean_l1(rec["v_flow"][ok], rec["v_true"][g]).tolist()
        stat = lambda xs: {"mean": float(np.mean(xs)) if xs else None,  # noqa: E731
                           "median": float(np.median(xs)) if xs else None}
        v_flow = [v for v in v_flow if np.isfinite(v)]  # NaN without backward flows: no flow velocity to score
        out[detector] = {"detection": tally.scores(), "centre_error_px": stat(centre),
                         "radius_error_px": stat(radius),
                         "velocity_l1": {"ours": stat(v_ours), "flow": stat(v_flow)}}
    return out


def proposals_split(sims_root: Path, flow_root: Path, q: int, params: dict, progress: bool = True):
    """One split: (DataFrame of PROPOSAL_COLUMNS, scoring records), simulations in parallel."""
    dirs = sim_dirs(sims_root)
    if not dirs:
        raise DataError(f"{sims_root}: no simulations")
    jobs = [(d, Path(flow_root) / f"{d.name}.npz", q, params["world"]) for d in dirs]
    columns, records = [], []
    for cols, recs in parallel_map(sim_proposals, jobs, params["parallel"], f"proposals {sims_root}", progress):
        columns += cols
        records += recs
    merged = {k: np.concatenate([c[k] for c in columns]) if columns else np.array([]) for k in PROPOSAL_COLUMNS}
    return pd.DataFrame(merged).astype(PROPOSAL_COLUMNS), records


def main(argv: list[str]) -> None:
    args, params = stage_args(__doc__, argv, "setting", "flow")
    check_setting(args.setting)
    q = int(params["buffer"]["q"])
    metrics = {}
    with atomic_dir(paths.proposals(args.setting, args.flow)) as tmp:
        for split in FLOW_SPLITS:
            table, records = proposals_split(paths.sims(args.setting, split), paths.flows(args.setting, args.flow, split),
                                             q, params)
            table.to_parquet(tmp / f"{split}.parquet", index=False)
            if split in SCORED_SPLITS:
                metrics[split] = score(records)
    write_text(paths.proposal_metrics(args.setting, args.flow), json.dumps(metrics, indent=2) + "\n")
    print(json.dumps(metrics))
