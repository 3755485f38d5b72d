"""Detection quality and speed: the thesis's blob detector against ours, on rendered test sims.

    .venv/bin/python benchmarks/detection_quality.py [--sims 20] [--stride 3]

For each setting (and 7 balls on mass and friction) it renders `--sims` test
simulations in memory, runs both detectors on every `--stride`-th frame and prints
the thesis's detection scores (matching: best IoU > 0.8, not already matched),
centre error (mean / max over matched detections, px), mean absolute radius error
(px), milliseconds per frame and that time as a ratio to the thesis's detector
on the same frames (the baseline, measured in the same run).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pipeline.camera import Camera  # noqa: E402
from pipeline.detection import detect, detect_thesis  # noqa: E402
from pipeline.generate import simulate  # noqa: E402
from pipeline.metrics import DetectionTally  # noqa: E402
from tests.conftest import composed  # noqa: E402

CASES = [("mass", 3), ("friction", 3), ("material", 3), ("mass_friction", 3), ("mass", 7), ("friction", 7)]
DETECTORS = {"thesis": detect_thesis, "ours": detect}


def ground_truth(info: dict, states: np.ndarray) -> np.ndarray:
    """(T, n, 3) true circles: projected centre, image radius of the sphere."""
    cam = Camera.from_json(info["camera"])
    radii = np.array([info[str(i)]["radius"] for i in range(info["num_balls"])])
    xy = cam.project(states[:, :, 0:3])  # (n, T, 2)
    r = np.broadcast_to(cam.sphere_radius_px(radii)[:, None, None], xy.shape[:2] + (1,))
    return np.concatenate([xy, r], axis=2).transpose(1, 0, 2)


def evaluate(frames_gt, detector) -> dict:
    tally = DetectionTally()
    centre, radius = [], []
    seconds = 0.0
    for rgb, gt in frames_gt:
        t0 = time.perf_counter()
        prop = detector(rgb)
        seconds += time.perf_counter() - t0
        for i, j, _ in tally.add(gt, prop):
            centre.append(np.hypot(*(prop[j, :2] - gt[i, :2])))
            radius.append(abs(prop[j, 2] - gt[i, 2]))
    s = tally.scores()
    s["centre_mean"] = float(np.mean(centre)) if centre else float("nan")
    s["centre_max"] = float(np.max(centre)) if centre else float("nan")
    s["radius_mean"] = float(np.mean(radius)) if radius else float("nan")
    s["ms"] = 1000.0 * seconds / max(len(frames_gt), 1)
    s["frames"] = len(frames_gt)
    return s


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sims", type=int, default=20)
    ap.add_argument("--stride", type=int, default=3)
    args = ap.parse_args()
    cols = ["accuracy", "recall", "precision", "f1", "miou"]
    print(f"{args.sims} test sims per row, every frame with index % {args.stride} == 0; centre/radius errors in px over matched")
    print("| setting | balls | detector | frames | " + " | ".join(cols)
          + " | centre mean | centre max | radius mean | ms/frame | time vs thesis |")
    print("|" + " --- |" * (len(cols) + 9))
    for setting, n in CASES:
        params = composed([f"generate.num_balls={n}"])
        data = []
        for i in range(args.sims):
            info, states, frames, _ = simulate(params, setting, "val", i)
            gt = ground_truth(info, states)
            data.extend((frames[j], gt[j]) for j in range(0, len(frames), args.stride))
        base = None
        for name, fn in DETECTORS.items():
            s = evaluate(data, fn)
            base = base or s["ms"]
            print(f"| {setting} | {n} | {name} | {s['frames']} | " + " | ".join(f"{s[c]:.4f}" for c in cols)
                  + f" | {s['centre_mean']:.3f} | {s['centre_max']:.3f} | {s['radius_mean']:.3f} | {s['ms']:.2f}"
                  + f" | {s['ms'] / base:.2f}x |", flush=True)


if __name__ == "__main__":
    main()
