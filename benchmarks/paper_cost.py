"""What `profile=paper` would cost, from a scaled-down run of each stage's unit of work here at paper settings.

Each stage's work is per simulation (generate, flow, proposals), per iteration (train) or per window
(evaluate); this times a few units of each in one process with the paper profile's parameters (full
256 px frames into the CNN, flows at full resolution, both flow methods) and multiplies by the paper's
counts over its grid (4 settings, 1000/200/200 simulations, 11 trained and evaluated cells). It prints
core-hours per stage (one core: the unit's time with 1 thread; train with `cpu.threads`), the training
on a CPU, and the disk per setting. The networks are untrained (their cost does not depend on the
weights). GPU time is not measured here (no GPU on this machine).

    .venv/bin/python benchmarks/paper_cost.py [--sims 4] [--iterations 3]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pipeline.config import load_params  # noqa: E402
from pipeline.cpu import pin  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def folder_bytes(path: Path) -> int:
    return sum(p.stat().st_size for p in path.rglob("*") if p.is_file())


def main(args: argparse.Namespace) -> None:
    import numpy as np
    import torch

    from pipeline.camera import Camera
    from pipeline.cnn import build_model
    from pipeline.dataset import load_simulation, sim_dirs
    from pipeline.deanimate import ESTIMATORS, Deanimator, inference_threads
    from pipeline.scene import label_table
    from pipeline.spynet import SpyNet
    from pipeline.training import train_classifier
    from pipeline.windows import window_starts
    from stages.flow import sim_flow_file
    from stages.generate import write_one
    from stages.proposals import sim_proposals
    from tests.conftest import composed

    params = composed(["profile=paper"])
    settings, sims = params["grid"]["settings"], params["generate"]["sims"]
    q, future, tr = int(params["buffer"]["q"]), int(params["buffer"]["future"]), params["train"]
    cells = len(settings) * len(params["grid"]["flows"]) + 3  # buffer_flow everywhere + the ablation + variant
    rows, disk = [], {}
    torch.set_num_threads(1)
    inference_threads(1)
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp) / "mass"
        for split in ("train", "val", "test"):
            (root / split).mkdir(parents=True)
        began = time.perf_counter()
        for split in ("train", "val", "test"):
            for i in range(args.sims):
                write_one(params, "mass", split, i, root)
        per_sim = (time.perf_counter() - began) / (3 * args.sims)
        n_sims = sum(sims.values())
        rows.append(("generate", "simulation", per_sim, n_sims * len(settings)))
        disk["sims"] = folder_bytes(root) / (3 * args.sims) * n_sims

        spynet = SpyNet(levels=int(params["flow"]["spynet"]["levels"])).eval()
        for method, model in (("farneback", None), ("spynet", spynet)):
            out = Path(tmp) / "flow" / method
            for split in ("train", "val"):
                (out / split).mkdir(parents=True)
                began = time.perf_counter()
                for d in sim_dirs(root / split):
                    sim_flow_file(d, out / split / f"{d.name}.npz", "mass", split, params, method, model)
                per_sim = (time.perf_counter() - began) / args.sims
                rows.append((f"flow {method} ({split})", "simulation", per_sim, sims[split] * len(settings)))
                disk[f"flow {method} {split}"] = folder_bytes(out / split) / args.sims * sims[split]
        for split in ("train", "val"):
            began = time.perf_counter()
            for d in sim_dirs(root / split):
                sim_proposals(d, Path(tmp) / "flow" / "farneback" / split / f"{d.name}.npz", q, params["world"])
            per_sim = (time.perf_counter() - began) / args.sims
            rows.append((f"proposals ({split})", "simulation", per_sim, sims[split] * len(settings) * 2))

        labels = label_table("mass", params["world"])
        channels = 3 * q + 2 * (q - 1)
        x = np.random.default_rng(0).random((64, channels, int(tr["size"]), int(tr["size"])), dtype=np.float32)
        y = np.arange(64) % len(labels)
        torch.set_num_threads(int(params["cpu"]["threads"]))
        few = dict(tr, epochs=1, iterations=args.iterations)
        train_classifier(x, y, x[:8], y[:8], len(labels), dict(few, iterations=1), 0, flows=[], progress=False)
        began = time.perf_counter()
        train_classifier(x, y, x[:8], y[:8], len(labels), few, 0, flows=[], progress=False)
        per_it = (time.perf_counter() - began) / args.iterations
        iterations = int(tr["epochs"]) * int(tr["iterations"])
        rows.append((f"train ({params['cpu']['threads']} threads)", "iteration", per_it * int(params["cpu"]["threads"]),
                     iterations * cells))
        torch.set_num_threads(1)

        cnn = build_model(channels, len(labels)).eval()
        meta = {"kind": "buffer_flow", "crop": int(tr["crop"]), "size": int(tr["size"]), "labels": labels}
        camera = Camera.from_params(params["camera"], params["world"])
        n_windows = sum(sims[s] * int(params["flow"]["windows"][s]) for s in ("val", "test"))
        grid = params["grid"]
        for method, model in (("farneback", None), ("spynet", spynet)):
            n_cells = len(settings) + sum(method in block["flows"] for block in (grid["ablation"], grid["variants"]))
            deans = {est: Deanimator(cnn, meta, params, camera, int(params["generate"]["fps"]), method, est, model)
                     for est in ESTIMATORS}
            windows, began = 0, time.perf_counter()
            for d in sim_dirs(root / "test"):
                sim = load_simulation(d)
                for t in window_starts(params["seed"], "mass", "test", int(sim.info["index"]),
                                       int(params["flow"]["windows"]["test"]), len(sim.frames), q, future):
                    buffer = [sim.frames[t + 1 + i] for i in range(q)]
                    for dean in deans.values():  # both estimators, and each one's reconstruction drawn
                        dean.render(dean.predict(buffer, future), [0])
                    windows += 1
            rows.append((f"evaluate ({method})", "window", (time.perf_counter() - began) / windows, n_windows * n_cells))

    print(f"profile=paper: {len(settings)} settings, {sims} simulations each, {cells} trained and evaluated cells, "
          f"CNN input {tr['size']} px, {int(tr['epochs'])} x {int(tr['iterations'])} iterations")
    print(f"{'stage':28s} {'unit':>10s} {'s per unit':>11s} {'units':>9s} {'core-hours':>11s}")
    total = 0.0
    for name, unit, seconds, count in rows:
        hours = seconds * count / 3600
        total += hours
        print(f"{name:28s} {unit:>10s} {seconds:11.3f} {count:9d} {hours:11.1f}")
    print(f"{'all':28s} {'':>10s} {'':>11s} {'':>9s} {total:11.1f}   (on 2 cores: {total / 2:.1f} h)")
    print("disk per setting: " + ", ".join(f"{k} {v / 1e9:.2f} GB" for k, v in disk.items())
          + f"; in all {sum(disk.values()) / 1e9:.2f} GB a setting, {len(settings) * sum(disk.values()) / 1e9:.1f} GB")


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sims", type=int, default=4, help="simulations per split timed (each unit)")
    ap.add_argument("--iterations", type=int, default=3, help="training iterations timed")
    a = ap.parse_args()
    pin(load_params(ROOT / "params.yaml")["cpu"])
    main(a)
