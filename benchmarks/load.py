"""Under load: `vda predict --all-windows` over a long clip in one process (pipeline.footage.predict_windows):
the memory after warm-up and the time per window, at 200 windows and at the end.

The clip is one simulation of `--windows` + q - 1 frames (spheres that come to rest still count: every
window is de-animated, its CNN pass and rollout run). The model is an untrained ResNet18 of the default
input (time and memory do not depend on its weights). Prints the resident memory (RSS, MiB) and the
ms per window over the first and the last 200 windows; their ratios are what should stay ~1.

    .venv/bin/python benchmarks/load.py [--windows 2000]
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


def rss_mib() -> float:
    """This process's resident memory now (Linux /proc)."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def main(args: argparse.Namespace) -> None:
    from pipeline.camera import Camera
    from pipeline.cnn import build_model
    from pipeline.deanimate import Deanimator, inference_threads
    from pipeline.footage import predict_windows
    from pipeline.generate import simulate
    from pipeline.scene import label_table
    from tests.conftest import composed

    params = composed()
    q, future, tr = int(params["buffer"]["q"]), int(params["buffer"]["future"]), params["train"]
    fps = int(params["generate"]["fps"])
    params["generate"]["duration_s"] = (args.windows + q - 1) / fps
    began = time.perf_counter()
    info, _, frames, _ = simulate(params, "mass", "test", 0)
    print(f"a clip of {len(frames)} frames, simulated and rendered in {time.perf_counter() - began:.1f} s; "
          f"RSS {rss_mib():.0f} MiB")
    inference_threads(int(params["cpu"]["threads"]))
    labels = label_table("mass", params["world"])
    meta = {"kind": "buffer_flow", "crop": int(tr["crop"]), "size": int(tr["size"]), "labels": labels}
    cnn = build_model(3 * q + 2 * (q - 1), len(labels)).eval()
    dean = Deanimator(cnn, meta, params, Camera.from_json(info["camera"]), fps, "farneback", "ours")
    stamps, rss = [time.perf_counter()], {}
    for n, _ in enumerate(predict_windows(dean, frames, q, future, range(len(frames) - q + 1)), start=1):
        stamps.append(time.perf_counter())
        if n in (200, args.windows) or n % 500 == 0:
            rss[n] = rss_mib()
    n = len(stamps) - 1
    first = (stamps[200] - stamps[0]) / 200 * 1000  # windows arrive in CNN batches: time spans, not medians
    last = (stamps[n] - stamps[n - 200]) / 200 * 1000
    print(f"{n} windows in {stamps[-1] - stamps[0]:.1f} s ({n / (stamps[-1] - stamps[0]):.1f} windows/s)")
    print("RSS (MiB) after " + ", ".join(f"{k} windows {v:.0f}" for k, v in rss.items()))
    print(f"RSS at {n} / at 200 windows: {rss[n] / rss[200]:.3f}")
    print(f"ms per window: first 200 {first:.1f}, last 200 {last:.1f} (ratio {last / first:.2f})")


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--windows", type=int, default=2000)
    a = ap.parse_args()
    pin(load_params(ROOT / "params.yaml")["cpu"])
    main(a)
