"""Inference time per prediction (q frames -> 20 predicted frames of state), without visualization, at 256x256.

The baseline, measured in the same run on the same windows, is the thesis's estimator
(SimpleBlobDetector, flow backtracking, all four flows of the window) with the same
CNN; the ratio is ours / thesis. The CNN is an untrained ResNet18 of the default
input and size (timing does not depend on its weights), so no pipeline run is needed.
`--isa` pins the arithmetic as the stages do (avx2, the default: what the pipeline scores)
or not (native); `--precision bfloat16` is the speed option where the CPU has bf16.

    .venv/bin/python benchmarks/inference.py [--sims 4] [--flow farneback] [--isa avx2] [--precision float32]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pipeline.config import load_params  # noqa: E402
from pipeline.cpu import ISAS, pin  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def main(args: argparse.Namespace) -> None:
    import numpy as np
    import torch

    from pipeline.camera import Camera
    from pipeline.cnn import build_model
    from pipeline.deanimate import ESTIMATORS, Deanimator, inference_threads
    from pipeline.generate import simulate
    from pipeline.scene import label_table
    from pipeline.spynet import SpyNet
    from tests.conftest import composed

    params = composed([f"evaluate.precision={args.precision}", f"cpu.isa={args.isa}"])
    inference_threads(int(params["cpu"]["threads"]))
    q, future, tr = int(params["buffer"]["q"]), int(params["buffer"]["future"]), params["train"]
    labels = label_table("mass", params["world"])
    meta = {"kind": "buffer_flow", "crop": int(tr["crop"]), "size": int(tr["size"]), "labels": labels}
    cnn = build_model(3 * q + 2 * (q - 1), len(labels)).eval()
    spynet = SpyNet(levels=int(params["flow"]["spynet"]["levels"])).eval() if args.flow == "spynet" else None
    runs = [simulate(params, "mass", "val", i) for i in range(args.sims)]
    camera = Camera.from_json(runs[0][0]["camera"])
    fps = int(runs[0][0]["fps"])
    # each window with its first frame's index since the launch, as the evaluate stage times them (`first`)
    windows = [([frames[t + 1 + i] for i in range(q)], t + 1) for _, _, frames, _ in runs for t in range(0, 36, 6)]
    times = {}
    for est in ESTIMATORS:
        d = Deanimator(cnn, meta, params, camera, fps, args.flow, est, spynet)
        d.predict(windows[0][0], future, first=windows[0][1])  # warm-up
        preds = [d.predict(w, future, first=first) for w, first in windows]
        parts = [p.timings for p in preds]
        times[est] = {k: 1e3 * float(np.median([p[k] for p in parts])) for k in parts[0]}
        times[est]["total"] = 1e3 * float(np.median([p.elapsed for p in preds]))  # wall: ours overlaps flow and detection
    print(f"inference, median ms per prediction ({len(windows)} windows, {args.flow}, cpu.isa {args.isa}, "
          f"{torch.get_num_threads()} torch threads, CNN input {tr['size']} px, precision {args.precision})")
    for est, t in times.items():
        parts = ", ".join(f"{k} {v:.1f}" for k, v in t.items() if k != "total")
        print(f"  {est:7s} {t['total']:7.1f} ms  ({parts})   ratio to thesis {t['total'] / times['thesis']['total']:.2f}")


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--sims", type=int, default=4)
    parser.add_argument("--flow", default="farneback", choices=("farneback", "spynet"))
    parser.add_argument("--isa", default="avx2", choices=ISAS)
    parser.add_argument("--precision", default="float32", help="float32 or bfloat16 (where the CPU has it)")
    options = parser.parse_args()
    # Before numpy, OpenCV and torch load, as `python -m stages` does.
    pin({**load_params(ROOT / "params.yaml")["cpu"], "isa": options.isa})
    main(options)
