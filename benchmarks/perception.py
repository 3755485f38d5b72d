"""Perception cost at 256x256: milliseconds per flow pair for each method, and per detected frame.

SpyNet also runs as our estimator runs it in evaluate: its finest level only in the boxes the CNN
reads around the spheres our detector finds in the pair's first frame (`flow_boxes`).

Baselines measured in the same run: Farnebäck on full-size frames for flow (the thesis's) and the
thesis's SimpleBlobDetector for detection; ratios are against them. `--isa` pins the arithmetic as
the stages do (avx2, the default) or not (native).

    .venv/bin/python benchmarks/perception.py [--pairs 20] [--isa avx2]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pipeline.config import load_params  # noqa: E402
from pipeline.cpu import ISAS, pin  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def per_call_ms(fn, items) -> float:
    fn(items[0])  # warm-up
    start = time.perf_counter()
    for item in items:
        fn(item)
    return 1e3 * (time.perf_counter() - start) / len(items)


def main(args: argparse.Namespace) -> None:
    import numpy as np
    import torch

    from pipeline.cnn_inputs import flow_boxes
    from pipeline.detection import detect, detect_thesis
    from pipeline.flow import farneback, gray, spynet_flows
    from pipeline.generate import simulate
    from pipeline.spynet import SpyNet
    from tests.conftest import composed

    params = composed(["camera.width=256", "camera.height=256"])
    _, _, frames, _ = simulate(params, "mass", "val", 0)
    g = gray(np.stack(frames))
    pairs = [(g[i], g[i + 1]) for i in range(args.pairs)]
    model = SpyNet(levels=int(params["flow"]["spynet"]["levels"])).eval()
    scale = float(params["flow"]["spynet"]["scale"])
    fb = params["flow"]["farneback"]
    rows = [(f"farneback scale {s}", per_call_ms(lambda p: farneback(p[0], p[1], {**fb, "scale": s}), pairs))
            for s in (1.0, float(fb["scale"]))]
    for s in (1.0, scale):
        rows.append((f"spynet scale {s}", per_call_ms(lambda p: spynet_flows(model, p[0][None], p[1][None], s), pairs)))
    boxed = [(*p, flow_boxes(np.stack([detect(frames[i])] * 2), *g.shape[1:])) for i, p in enumerate(pairs)]
    rows.append((f"spynet scale {scale}, boxes", per_call_ms(
        lambda p: spynet_flows(model, p[0][None], p[1][None], scale, boxes=p[2]), boxed)))
    base = rows[0][1]
    print(f"flow, ms per pair at 256x256 ({args.pairs} pairs, cpu.isa {args.isa}, {torch.get_num_threads()} torch threads;"
          f" boxes: {np.mean([sum((y1 - y0) * (x1 - x0) for y0, y1, x0, x1 in p[2]) for p in boxed]):.0f} px a pair)")
    for name, ms in rows:
        print(f"  {name:22s} {ms:8.1f} ms   ratio to farneback at full size (the thesis's) {ms / base:6.2f}")
    thesis = per_call_ms(detect_thesis, list(frames))
    ours = per_call_ms(detect, list(frames))
    print(f"detection, ms per frame ({len(frames)} frames)")
    print(f"  thesis (SimpleBlobDetector) {thesis:6.2f} ms   ratio 1.00")
    print(f"  ours                        {ours:6.2f} ms   ratio {ours / thesis:.2f}")


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--pairs", type=int, default=20)
    parser.add_argument("--isa", default="avx2", choices=ISAS)
    options = parser.parse_args()
    # Before numpy, OpenCV and torch load, as `python -m stages` does.
    pin({**load_params(ROOT / "params.yaml")["cpu"], "isa": options.isa})
    main(options)
