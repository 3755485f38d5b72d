"""Scoring de-animation on the test split: detection, labels, reconstruction, future error, time.

Errors follow the thesis: mean L1 of (x, y) in pixels (eq. 4.16) and of velocity in
pixels per frame (eq. 4.19) over matched spheres, at each future step 1..future;
reconstruction MSE of the recovered state rendered at t+q (eq. 4.20). Reference
rollouts isolate the error sources: from the exact true state (the physics
round trip), from the true linear state with the rolling spin, and from the
true state with the CNN's labels.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from tqdm import tqdm

from pipeline.dataset import load_simulation, sim_dirs
from pipeline.deanimate import Deanimator
from pipeline.metrics import DetectionTally, match, mean_sd, recon_mse
from pipeline.physics import Ball, rolling_spin
from pipeline.windows import window_starts

REPORT_STEPS = (1, 5, 10, 20)
REFERENCES = ("gt_state", "gt_linear_rolling_spin", "gt_state_cnn_labels")


class StepErrors:
    """Per-sphere L1 errors at each future step, pooled over windows."""

    def __init__(self, future: int):
        self.pos = [[] for _ in range(future + 1)]
        self.vel = [[] for _ in range(future + 1)]

    def add(self, camera, fps, states_pred, pos_true, vel_true) -> None:
        """states_pred (steps + 1, N, 13) against true pixels pos/vel (N, steps + 1, 2)."""
        pos = camera.project(states_pred[..., 0:3])  # (steps+1, N, 2)
        vel = camera.velocity_to_pixels(states_pred[..., 0:3], states_pred[..., 7:10], fps)
        for w in range(1, len(self.pos)):
            self.pos[w] += np.abs(pos[w] - pos_true[:, w]).sum(axis=1).tolist()
            self.vel[w] += np.abs(vel[w] - vel_true[:, w]).sum(axis=1).tolist()

    def summary(self, steps=None) -> dict:
        steps = steps or range(1, len(self.pos))
        ok = bool(self.pos[1])
        return {
            "position_error": {str(w): mean_sd(self.pos[w]) if ok else None for w in steps},
            "velocity_error": {str(w): mean_sd(self.vel[w]) if ok else None for w in steps},
        }


def evaluate(params: dict, setting: str, deanimator: Deanimator, sims_root: Path, progress: bool = True) -> tuple[dict, list]:
    """(metrics dict, per-step rows for the plots) over the test windows of one setting."""
    q, future = int(params["buffer"]["q"]), int(params["buffer"]["future"])
    tally = DetectionTally()
    ours, refs = StepErrors(future), {name: StepErrors(future) for name in REFERENCES}
    label_hits, recon, timings = [], [], []
    dirs = sim_dirs(sims_root)
    for sim_dir in tqdm(dirs, desc=f"evaluate {setting}", unit="sim", disable=not progress):
        sim = load_simulation(sim_dir)
        cam, fps = sim.camera, sim.fps
        pos_px, vel_px = sim.positions_px(), sim.velocities_px()
        radii = np.array([b.radius for b in sim.balls])
        radii_px = cam.sphere_radius_px(radii[:, None], sim.states[:, :, 2])
        starts = window_starts(params["seed"], setting, "test", int(sim.info["index"]),
                               int(params["flow"]["windows"]["test"]), sim.num_frames, q, future)
        for t in map(int, starts):
            last = t + q
            buffer = [sim.frames[t + 1 + i] for i in range(q)]
            if not timings:  # warm-up: first calls allocate (oneDNN, OpenCV); time the steady state
                deanimator.predict(buffer, future)
            pred = deanimator.predict(buffer, future)
            timings.append(pred.timings)
            gt_circles = np.column_stack([pos_px[:, last], radii_px[:, last]])
            pairs = tally.add(gt_circles, pred.circles[-1])
            future_px = slice(last, last + future + 1)
            if pairs:
                g = np.array([p[0] for p in pairs])
                k = np.array([p[1] for p in pairs])
                ours.add(cam, fps, pred.states[:, k], pos_px[g, future_px], vel_px[g, future_px])
                label_hits += (pred.labels[k] == np.array([sim.balls[i].label for i in g])).tolist()
            recon.append(recon_mse(sim.frames[last], deanimator.render(pred, [0])[0]))

            true = sim.states[:, last]
            spin = rolling_spin(true[:, 7:10] * [1, 1, 0], radii)
            flat = np.column_stack([true[:, 0:2], radii])
            cnn_labels = {int(g): int(pred.labels[k]) for g, k, _ in pairs}
            table = deanimator.meta["labels"]
            relabelled = [Ball(**{**b.__dict__, "label": cnn_labels.get(i, b.label),
                                  "mass": float(table[cnn_labels.get(i, b.label)]["mass"]),
                                  "rolling_friction": float(table[cnn_labels.get(i, b.label)]["rolling_friction"])})
                          for i, b in enumerate(sim.balls)]
            for name, balls, start in (
                    ("gt_state", sim.balls, (true[:, 0:3], true[:, 7:10], true[:, 10:13], true[:, 3:7])),
                    ("gt_linear_rolling_spin", sim.balls, (flat, true[:, 7:10] * [1, 1, 0], spin, None)),
                    ("gt_state_cnn_labels", relabelled, (true[:, 0:3], true[:, 7:10], true[:, 10:13], true[:, 3:7]))):
                states, _ = deanimator.rollout(balls, *start[:3], future, orientations=start[3])
                refs[name].add(cam, fps, states, pos_px[:, future_px], vel_px[:, future_px])
    if not timings:
        from pipeline.errors import DataError
        raise DataError(f"{sims_root}: no test windows to evaluate")
    total = [sum(t.values()) for t in timings]
    summary = ours.summary(REPORT_STEPS)
    metrics = {
        "detection": tally.scores(),
        "label_accuracy": float(np.mean(label_hits)) if label_hits else 0.0,
        "recon_mse": float(np.mean(recon)),
        **summary,
        "inference_s": {**mean_sd(total), "breakdown": {k: float(np.mean([t[k] for t in timings])) for k in timings[0]}},
        "windows": len(timings),
        "matched_spheres": len(label_hits),
        "mm_per_px": 1000.0 / cam.pixels_per_metre,
        "reference": {name: ref.summary(REPORT_STEPS) for name, ref in refs.items()},
    }
    curves = ours.summary()
    rows = []
    for w in range(1, future + 1):
        pos, vel = curves["position_error"][str(w)], curves["velocity_error"][str(w)]
        rows.append({"step": w, "position_error": pos and pos["mean"], "position_sd": pos and pos["sd"],
                     "velocity_error": vel and vel["mean"], "velocity_sd": vel and vel["sd"]})
    return metrics, rows
