"""Frames that are not ours: the same test scenes through the generator's camera and through a perspective
camera 2 m up over a checker floor with the walls in view (conf/camera/perspective.yaml), de-animated by ours
with the model the default profile trained on the generator's frames (no retraining).

Prints, per camera: detection F1 and mIoU (IoU > 0.8, the evaluate stage's rule) at t+q, the centre error
(px) of the matched spheres, the position error (mean L1, px and mm) 1 and 20 frames ahead, and the time per
prediction (median, p95, and its parts; putting frames on white included); the ratio of the perspective camera's step-20
error (mm) to the generator camera's on the same scenes. `--background median` estimates the background from
each clip (what `vda predict` does without --background); `rendered` gives the empty box. Last, every
window of one clip, as `vda predict --all-windows` runs them (pipeline.footage.predict_windows)
against one prediction at a time, in windows per second (the last test clip of each camera).

    .venv/bin/python benchmarks/footage.py [--setting mass] [--sims 10] [--background rendered] [--model PATH]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pipeline.config import load_params  # noqa: E402
from pipeline.cpu import pin  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def main(args: argparse.Namespace) -> None:
    import numpy as np

    from pipeline.camera import Camera
    from pipeline.cnn import load_checkpoint
    from pipeline.deanimate import Deanimator, inference_threads
    from pipeline.footage import background, crop_for, is_plain_white, on_white, predict_windows
    from pipeline.generate import render_background, simulate
    from pipeline.metrics import DetectionTally, mean_l1
    from pipeline.windows import window_starts
    from stages import paths
    from tests.conftest import composed

    base = composed()
    q, future = int(base["buffer"]["q"]), int(base["buffer"]["future"])
    model = args.model or ROOT / paths.model(args.setting, "farneback", "buffer_flow")
    cnn, meta = load_checkpoint(model, args.setting, "buffer_flow")
    inference_threads(int(base["cpu"]["threads"]))
    trained = Camera.from_params(base["camera"], base["world"])
    results = {}
    for name, overrides in (("generator", []), ("perspective", ["camera=perspective"])):
        params = composed(overrides)
        camera = Camera.from_params(params["camera"], params["world"])
        dean = Deanimator(cnn, crop_for(meta, camera, trained), params, camera, int(params["generate"]["fps"]),
                          "farneback", "ours")
        thesis = Deanimator(cnn, crop_for(meta, camera, trained), params, camera, int(params["generate"]["fps"]),
                            "farneback", "thesis") if name == "generator" else None  # the baseline of the timing
        empty = render_background(params)
        tally, centre, pos1, pos20, times, parts, baseline = DetectionTally(0.8), [], [], [], [], [], []
        for i in range(args.sims):
            info, states, frames, _ = simulate(params, args.setting, "test", i)
            bg = empty if args.background == "rendered" else background(frames)
            plain = is_plain_white(bg)
            radii = np.array([info[str(k)]["radius"] for k in range(info["num_balls"])])
            true_px = camera.project(states[:, :, 0:3])  # (n, T, 2)
            for t in window_starts(params["seed"], args.setting, "test", i, int(params["flow"]["windows"]["test"]),
                                   len(frames), q, future):
                began = time.perf_counter()
                buffer = [frames[t + 1 + j] if plain else on_white(frames[t + 1 + j], bg) for j in range(q)]
                pred = dean.predict(buffer, future)
                times.append(time.perf_counter() - began)
                parts.append(pred.timings)
                if thesis is not None:
                    baseline.append(thesis.predict(buffer, future).elapsed)
                last = t + q
                gt = np.column_stack([true_px[:, last], camera.sphere_radius_px(radii)])
                for g, k, _ in tally.add(gt, pred.circles[-1]):
                    centre.append(float(np.hypot(*(pred.circles[-1, k, :2] - gt[g, :2]))))
                    path = camera.project(pred.states[:, k, 0:3])
                    pos1.append(float(mean_l1(path[1], true_px[g, last + 1])))
                    pos20.append(float(mean_l1(path[future], true_px[g, last + future])))
        mm = 1000.0 / camera.pixels_per_metre
        results[name] = r = {**tally.scores(), "centre_px": np.mean(centre), "pos1_px": np.mean(pos1),
                             "pos20_px": np.mean(pos20), "pos20_mm": np.mean(pos20) * mm,
                             "ms_median": 1000 * np.median(times), "ms_p95": 1000 * np.percentile(times, 95)}
        print(f"{name:12s} windows {len(times):4d}  F1 {r['f1']:.4f}  mIoU {r['miou']:.4f}  "
              f"centre {r['centre_px']:.3f} px  step 1 {r['pos1_px']:.3f} px  step {future} {r['pos20_px']:.2f} px "
              f"= {r['pos20_mm']:.1f} mm  time {r['ms_median']:.1f} ms (p95 {r['ms_p95']:.1f}; "
              + ", ".join(f"{k} {1000 * np.median([p[k] for p in parts]):.1f}" for k in parts[0]) + ")")
        if baseline:
            print(f"{'':12s} the thesis's estimator on the same windows: {1000 * np.median(baseline):.1f} ms median; "
                  f"ours / thesis {np.median(times) / np.median(baseline):.2f}x")
        # A whole clip, every window, as `vda predict --all-windows` runs it (putting the frames on white
        # included), against one prediction at a time.
        bg = empty if args.background == "rendered" else background(frames)
        starts = range(len(frames) - q + 1)
        began = time.perf_counter()
        clip = frames if is_plain_white(bg) else [on_white(f, bg) for f in frames]
        shared = [p for _, p in predict_windows(dean, clip, q, future, starts)]
        t_shared = time.perf_counter() - began
        began = time.perf_counter()
        alone = [dean.predict(clip[s:s + q], future) for s in starts]
        t_alone = time.perf_counter() - began
        same = all(np.array_equal(a.states, b.states) and np.array_equal(a.labels, b.labels)
                   for a, b in zip(shared, alone))
        print(f"{'':12s} every window of a {len(clip)}-frame clip ({len(starts)} windows): "
              f"{len(starts) / t_shared:.1f} windows/s shared, {len(starts) / t_alone:.1f} one at a time "
              f"(ratio {t_alone / t_shared:.2f}x; the same labels and rollouts: {same})")
    print(f"step-{future} error, perspective / generator camera (mm): "
          f"{results['perspective']['pos20_mm'] / results['generator']['pos20_mm']:.2f}x")


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--setting", default="mass")
    ap.add_argument("--sims", type=int, default=10)
    ap.add_argument("--model", type=Path, help="default: models/<setting>/farneback/buffer_flow/model.pt (make run)")
    ap.add_argument("--background", choices=["rendered", "median"], default="rendered")
    a = ap.parse_args()
    pin(load_params(ROOT / "params.yaml")["cpu"])
    main(a)
