"""What bfloat16 (the speed option) changes against float32 (what the pipeline scores), on this CPU.

Needs a pipeline run (`make run`): for each setting it rebuilds the val split's CNN inputs from the
committed proposals and flows and compares the CNN's labels in float32 and in bfloat16 (prepacked, as
evaluate runs it), and SpyNet's flows on the val windows' pairs inside the sphere masks. Runs
unpinned (bf16 needs the native instruction set); the baseline is float32 on the same CPU, same run.
The speed of each is benchmarks/inference.py's.

    .venv/bin/python benchmarks/precision.py [--sims 10]
"""

from __future__ import annotations

import argparse
import copy
import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pipeline.cnn import load_checkpoint  # noqa: E402
from pipeline.cnn_inputs import MAIN_INPUT  # noqa: E402
from pipeline.config import load_params  # noqa: E402
from pipeline.dataset import load_simulation, sim_dirs  # noqa: E402
from pipeline.flow import gray, ground_truth_flow, load_flow, spynet_flows  # noqa: E402
from pipeline.precision import bf16_missing, classifier, for_inference  # noqa: E402
from pipeline.spynet import load_checkpoint as load_spynet  # noqa: E402
from stages import paths  # noqa: E402
from stages.train import build_dataset  # noqa: E402


def labels(params: dict, setting: str, flow: str) -> tuple[int, int, float, float]:
    """(proposals, labels that differ, float32 accuracy, bf16 accuracy)."""
    cnn, _ = load_checkpoint(paths.model(setting, flow, MAIN_INPUT), setting, MAIN_INPUT)
    x, y = build_dataset(setting, flow, "val", params, MAIN_INPUT, params["train"], progress=False)
    nets = {p: classifier(cnn, p) for p in ("float32", "bfloat16")}
    with torch.inference_mode():  # three proposals a call, as in a window
        l32, l16 = (np.concatenate([net(torch.from_numpy(x[i:i + 3])).argmax(1).numpy() for i in range(0, len(x), 3)])
                    for net in nets.values())
    return len(y), int((l32 != l16).sum()), float((l32 == y).mean()), float((l16 == y).mean())


def flows(params: dict, setting: str, sims: int) -> tuple[float, float, float]:
    """SpyNet on the val pairs, inside the masks: (mean |bf16 - float32| px, EPE float32, EPE bf16)."""
    model = load_spynet(paths.SPYNET)
    nets = {p: for_inference(copy.deepcopy(model), p) for p in ("float32", "bfloat16")}
    scale = float(params["flow"]["spynet"]["scale"])
    diff, epe = [], {"float32": [], "bfloat16": []}
    for sim_dir in sim_dirs(paths.sims(setting, "val"))[:sims]:
        firsts = load_flow(paths.flows(setting, "spynet", "val") / f"{sim_dir.name}.npz")["pairs"]
        ids = sorted(set(firsts.tolist()) | set((firsts + 1).tolist()))
        sim = load_simulation(sim_dir, frame_ids=ids)
        at = {j: k for k, j in enumerate(ids)}
        g = gray(sim.frames)
        a, b = g[[at[i] for i in firsts]], g[[at[i + 1] for i in firsts]]
        result = {p: spynet_flows(net, a, b, scale) for p, net in nets.items()}
        centres = sim.positions_px()
        for k, i in enumerate(firsts):
            mask = sim.masks[at[i]] > 0
            truth = ground_truth_flow(sim.masks[at[i]], centres[:, i], centres[:, i + 1])[mask]
            diff.append(np.linalg.norm(result["bfloat16"][k][mask] - result["float32"][k][mask], axis=-1))
            for p in nets:
                epe[p].append(np.linalg.norm(result[p][k][mask] - truth, axis=-1))
    mean = lambda xs: float(np.concatenate(xs).mean())  # noqa: E731
    return mean(diff), mean(epe["float32"]), mean(epe["bfloat16"])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--sims", type=int, default=10, help="val simulations per setting for the flows")
    args = parser.parse_args()
    missing = bf16_missing()
    if missing:
        sys.exit(f"bfloat16 does not run natively here: {missing}")
    params = load_params("params.yaml")
    torch.set_num_threads(int(params["cpu"]["threads"]))
    print("CNN labels on the val split's matched proposals (our detector), float32 against bfloat16:")
    print("| setting | flow | proposals | labels that differ | accuracy float32 | accuracy bf16 |")
    print("| --- | --- | --- | --- | --- | --- |")
    for setting in params["grid"]["settings"]:
        for flow in params["grid"]["flows"]:
            n, differ, a32, a16 = labels(params, setting, flow)
            print(f"| {setting} | {flow} | {n} | {differ} | {a32:.4f} | {a16:.4f} |")
    print(f"\nSpyNet on the val windows' pairs ({args.sims} simulations a setting), inside the sphere masks (px):")
    print("| setting | mean \\|bf16 - float32\\| | EPE float32 | EPE bf16 |")
    print("| --- | --- | --- | --- |")
    for setting in params["grid"]["settings"]:
        d, e32, e16 = flows(params, setting, args.sims)
        print(f"| {setting} | {d:.3f} | {e32:.3f} | {e16:.3f} |")


if __name__ == "__main__":
    main()
