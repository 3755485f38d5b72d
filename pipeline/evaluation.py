"""Scoring de-animation: detection, labels, reconstruction, future error, time.

Errors follow the thesis: mean L1 of (x, y) in pixels (eq. 4.16) and of velocity in
pixels per frame (eq. 4.19) over matched spheres, at each future step 1..future;
reconstruction MSE of the recovered state rendered at t+q (eq. 4.20). Every
estimator (ours, the thesis's) is scored on the same windows in one pass. Reference
rollouts isolate the error sources: from the exact true state (the physics round
trip), from the true linear state with the rolling spin, and from the true state
with the estimator's labels (`gt_state_cnn_labels`: for ours, the CNN weighed by the motion,
the size and the colour).
"""

from __future__ import annotations

import numpy as np

from pipeline.metrics import DetectionTally, mean_l1, mean_sd, recon_mse
from pipeline.physics import rolling_spin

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
            self.pos[w] += mean_l1(pos[w], pos_true[:, w]).tolist()
            self.vel[w] += mean_l1(vel[w], vel_true[:, w]).tolist()

    def summary(self, steps=None) -> dict:
        steps = steps or range(1, len(self.pos))
        ok = bool(self.pos[1])
        return {
            "position_error": {str(w): mean_sd(self.pos[w]) if ok else None for w in steps},
            "velocity_error": {str(w): mean_sd(self.vel[w]) if ok else None for w in steps},
        }

    def rows(self) -> list[dict]:
        """Per-step means and SDs 1..future: the plot files."""
        curves = self.summary()
        out = []
        for w in range(1, len(self.pos)):
            pos, vel = curves["position_error"][str(w)], curves["velocity_error"][str(w)]
            out.append({"step": w, "position_error": pos and pos["mean"], "position_sd": pos and pos["sd"],
                        "velocity_error": vel and vel["mean"], "velocity_sd": vel and vel["sd"]})
        return out


class Score:
    """One estimator's tallies over the test windows."""

    def __init__(self, future: int):
        self.tally, self.errors = DetectionTally(), StepErrors(future)
        self.refs = {name: StepErrors(future) for name in REFERENCES}
        self.label_hits, self.cnn_hits, self.recon, self.timings, self.elapsed = [], [], [], [], []

    def metrics(self, mm_per_px: float) -> dict:
        return {
            "detection": self.tally.scores(),
            "label_accuracy": float(np.mean(self.label_hits)) if self.label_hits else 0.0,
            "label_accuracy_cnn": float(np.mean(self.cnn_hits)) if self.cnn_hits else 0.0,  # the CNN alone
            "recon_mse": float(np.mean(self.recon)),
            **self.errors.summary(REPORT_STEPS),
            "inference_s": {**mean_sd(self.elapsed),  # wall time; ours overlaps its flow and detection
                            "breakdown": {k: float(np.mean([t[k] for t in self.timings])) for k in self.timings[0]}},
            "windows": len(self.timings),
            "matched_spheres": len(self.label_hits),
            "mm_per_px": mm_per_px,
            "reference": {name: ref.summary(REPORT_STEPS) for name, ref in self.refs.items()},
        }


def score_window(scores: dict[str, Score], deanimators: dict, sim, frames: dict, t: int, q: int, future: int) -> None:
    """Every estimator de-animates the window of `sim` (a pipeline.dataset.Simulation) that starts at t, from
    its raw frames (index -> RGB), and is scored against the truth; the reference rollouts beside it."""
    cam, fps, last = sim.camera, sim.fps, t + q
    pos_px, vel_px = sim.positions_px(), sim.velocities_px()
    radii = np.array([b.radius for b in sim.balls])
    radii_px = cam.sphere_radius_px(radii[:, None], sim.states[:, :, 2])
    buffer = [frames[t + 1 + i] for i in range(q)]
    future_px = slice(last, last + future + 1)
    true = sim.states[:, last]
    exact = (true[:, 0:3], true[:, 7:10], true[:, 10:13], true[:, 3:7])
    flat = np.column_stack([true[:, 0:2], radii])
    linear = (flat, true[:, 7:10] * [1, 1, 0], rolling_spin(true[:, 7:10] * [1, 1, 0], radii), None)
    first = next(iter(deanimators.values()))
    shared = {ref: first.rollout(sim.balls, *start[:3], future, orientations=start[3])[0]  # estimator-free
              for ref, start in (("gt_state", exact), ("gt_linear_rolling_spin", linear))}
    for name, deanimator in deanimators.items():
        score = scores[name]
        if not score.timings:  # warm-up: first calls allocate (oneDNN, OpenCV); time the steady state
            deanimator.predict(buffer, future)
        pred = deanimator.predict(buffer, future)
        score.timings.append(pred.timings)
        score.elapsed.append(pred.elapsed)
        pairs = score.tally.add(np.column_stack([pos_px[:, last], radii_px[:, last]]), pred.circles[-1])
        if pairs:
            g = np.array([p[0] for p in pairs])
            k = np.array([p[1] for p in pairs])
            score.errors.add(cam, fps, pred.states[:, k], pos_px[g, future_px], vel_px[g, future_px])
            true_labels = np.array([sim.balls[i].label for i in g])
            score.label_hits += (pred.labels[k] == true_labels).tolist()
            score.cnn_hits += (pred.cnn_labels[k] == true_labels).tolist()
        score.recon.append(recon_mse(frames[last], deanimator.render(pred, [0])[0]))
        predicted = {int(g): int(pred.labels[k]) for g, k, _ in pairs}  # the estimator's labels
        relabelled = [deanimator.relabel(b, predicted[i]) if i in predicted else b for i, b in enumerate(sim.balls)]
        rolled = {**shared, "gt_state_cnn_labels": first.rollout(relabelled, *exact[:3], future,
                                                                  orientations=exact[3])[0]}
        for ref, states in rolled.items():
            score.refs[ref].add(cam, fps, states, pos_px[:, future_px], vel_px[:, future_px])
