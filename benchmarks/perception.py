"""Perception cost at 256x256: milliseconds per flow pair for each method, and per detected frame.

Baselines measured in the same run: Farnebäck on full-size frames for flow (the thesis's) and the
thesis's SimpleBlobDetector for detection; ratios are against them.

    .venv/bin/python benchmarks/perception.py [--pairs 20]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pipeline.detection import detect, detect_thesis  # noqa: E402
from pipeline.flow import farneback, gray, spynet_flows  # noqa: E402
from pipeline.generate import simulate  # noqa: E402
from pipeline.spynet import SpyNet  # noqa: E402
from tests.conftest import composed  # noqa: E402


def per_call_ms(fn, items) -> float:
    fn(items[0])  # warm-up
    start = time.perf_counter()
    for item in items:
        fn(item)
    return 1e3 * (time.perf_counter() - start) / len(items)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--pairs", type=int, default=20)
    args = parser.parse_args()
    params = composed(["camera.width=256", "camera.height=256"])
    torch.set_num_threads(int(params["parallel"]["n_jobs"]))
    _, _, frames, _ = simulate(params, "mass", "test", 0)
    g = gray(np.stack(frames))
    pairs = [(g[i], g[i + 1]) for i in range(args.pairs)]
    model = SpyNet(levels=int(params["flow"]["spynet"]["levels"])).eval()
    scale = float(params["flow"]["spynet"]["scale"])
    fb = params["flow"]["farneback"]
    rows = [(f"farneback scale {s}", per_call_ms(lambda p: farneback(p[0], p[1], {**fb, "scale": s}), pairs))
            for s in (1.0, float(fb["scale"]))]
    for s in (1.0, scale):
        rows.append((f"spynet scale {s}", per_call_ms(lambda p: spynet_flows(model, p[0][None], p[1][None], s), pairs)))
    base = rows[0][1]
    print(f"flow, ms per pair at 256x256 ({args.pairs} pairs, {torch.get_num_threads()} torch threads)")
    for name, ms in rows:
        print(f"  {name:22s} {ms:8.1f} ms   ratio to farneback at full size (the thesis's) {ms / base:6.2f}")
    thesis = per_call_ms(detect_thesis, list(frames))
    ours = per_call_ms(detect, list(frames))
    print(f"detection, ms per frame ({len(frames)} frames)")
    print(f"  thesis (SimpleBlobDetector) {thesis:6.2f} ms   ratio 1.00")
    print(f"  ours                        {ours:6.2f} ms   ratio {ours / thesis:.2f}")


if __name__ == "__main__":
    main()
