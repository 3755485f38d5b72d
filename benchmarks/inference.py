"""Inference time per prediction (q frames -> 20 predicted frames of state), without visualization, at 256x256.

The baseline, measured in the same run on the same windows, is the thesis's estimator
(SimpleBlobDetector, flow backtracking, all four flows of the window) with the same
CNN; the ratio is ours / thesis. The CNN is an untrained ResNet18 of the default
input and size (timing does not depend on its weights), so no pipeline run is needed.

    .venv/bin/python benchmarks/inference.py [--sims 4] [--flow farneback]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pipeline.camera import Camera  # noqa: E402
from pipeline.cnn import build_model  # noqa: E402
from pipeline.deanimate import ESTIMATORS, Deanimator, inference_threads  # noqa: E402
from pipeline.generate import simulate  # noqa: E402
from pipeline.scene import label_table  # noqa: E402
from pipeline.spynet import SpyNet  # noqa: E402
from tests.conftest import composed  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--sims", type=int, default=4)
    parser.add_argument("--flow", default="farneback", choices=("farneback", "spynet"))
    args = parser.parse_args()
    params = composed()
    inference_threads(int(params["parallel"]["n_jobs"]))
    q, future, tr = int(params["buffer"]["q"]), int(params["buffer"]["future"]), params["train"]
    labels = label_table("mass", params["world"])
    meta = {"kind": "buffer_flow", "crop": int(tr["crop"]), "size": int(tr["size"]), "labels": labels}
    cnn = build_model(3 * q + 2 * (q - 1), len(labels)).eval()
    spynet = SpyNet(levels=int(params["flow"]["spynet"]["levels"])).eval() if args.flow == "spynet" else None
    runs = [simulate(params, "mass", "test", i) for i in range(args.sims)]
    camera = Camera.from_json(runs[0][0]["camera"])
    fps = int(runs[0][0]["fps"])
    windows = [[frames[t + 1 + i] for i in range(q)] for _, _, frames, _ in runs for t in range(0, 36, 6)]
    times = {}
    for est in ESTIMATORS:
        d = Deanimator(cnn, meta, params, camera, fps, args.flow, est, spynet)
        d.predict(windows[0], future)  # warm-up
        preds = [d.predict(w, future) for w in windows]
        parts = [p.timings for p in preds]
        times[est] = {k: 1e3 * float(np.median([p[k] for p in parts])) for k in parts[0]}
        times[est]["total"] = 1e3 * float(np.median([p.elapsed for p in preds]))  # wall: ours overlaps flow and detection
    print(f"inference, median ms per prediction ({len(windows)} windows, {args.flow}, "
          f"{torch.get_num_threads()} torch threads, CNN input {tr['size']} px, precision {params['evaluate']['precision']})")
    for est, t in times.items():
        parts = ", ".join(f"{k} {v:.1f}" for k, v in t.items() if k != "total")
        print(f"  {est:7s} {t['total']:7.1f} ms  ({parts})   ratio to thesis {t['total'] / times['thesis']['total']:.2f}")


if __name__ == "__main__":
    main()
