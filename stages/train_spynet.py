"""DVC stage `train_spynet`: models/spynet/model.pt for the flow stage.

With flow.spynet.weights set (a path or URL of a public sniklaus-format checkpoint) the stage loads
those weights; otherwise it trains SpyNet coarse to fine on the train splits against ground-truth flow.
"""

from __future__ import annotations

import json
import sys
import zlib
from pathlib import Path

import cv2
import numpy as np
import torch

from pipeline.atomic import write_text
from pipeline.dataset import load_info, load_simulation, sim_dirs
from pipeline.errors import ConfigError, DataError
from pipeline.flow import downscale, downscale_flow, gray, ground_truth_flow
from pipeline.spynet import SCHEDULES, SpyNet, learned_levels, load_weights, save_checkpoint, train_spynet
from stages import paths
from stages.common import parallel_map, stage_args


def spynet_pairs(sim_dir: Path, firsts: np.ndarray, scale: float, moving_weight: float) -> list[tuple]:
    """(frame, next frame, true flow, loss weights) at the SpyNet scale for each first frame, both directions."""
    ids = sorted(set(firsts.tolist()) | set((firsts + 1).tolist()))
    at = {j: k for k, j in enumerate(ids)}
    sim = load_simulation(sim_dir, frame_ids=ids)
    centres = sim.positions_px()
    g = gray(sim.frames)
    out = []
    for a in firsts:
        for src, dst in ((a, a + 1), (a + 1, a)):
            gt = ground_truth_flow(sim.masks[at[src]], centres[:, src], centres[:, dst])
            x, y, f, m = g[at[src]], g[at[dst]], gt, (sim.masks[at[src]] > 0).astype(np.float32)
            if scale != 1.0:  # the frames as spynet_flows resizes them, the truth to match
                x, y = downscale(np.stack([x, y]), scale)
                f = downscale_flow(f, scale)
                m = cv2.resize(m, x.shape[::-1], interpolation=cv2.INTER_AREA)
            out.append((x, y, f, 1.0 + (moving_weight - 1.0) * m))
    return out


def spynet_training_set(params: dict, sims_root: Path, progress: bool = True):
    """Consecutive-frame pairs from the train splits of grid.settings, both directions, with ground truth.

    Returns grayscale-as-RGB images at the SpyNet scale (N, h, w, 3) twice, flows (N, h, w, 2)
    and per-pixel loss weights (N, h, w) that count sphere pixels `moving_weight` times.
    Whole frames: train_spynet crops the fine levels itself (flow.spynet.train.crop).
    The pairs are drawn here, in order, and read in parallel: the same set for any n_jobs.
    """
    sp = params["flow"]["spynet"]
    tr = sp["train"]
    rng = np.random.default_rng(np.random.SeedSequence([int(params["seed"]), zlib.crc32(b"spynet")]))
    dirs = [d for s in params["grid"]["settings"] for d in sim_dirs(Path(sims_root) / s / "train")]
    dirs = dirs[: int(tr["max_sims"])] if tr["max_sims"] else dirs
    if not dirs:
        raise DataError(f"{sims_root}: no train simulations of grid.settings to train SpyNet on")
    jobs = []
    for sim_dir in dirs:
        T = int(load_info(sim_dir)["num_frames"])
        firsts = rng.choice(T - 1, size=min(int(tr["pairs_per_sim"]), T - 1), replace=False)
        jobs.append((sim_dir, firsts, float(sp["scale"]), float(tr["moving_weight"])))
    samples = [pair for sim in parallel_map(spynet_pairs, jobs, params["parallel"], "spynet pairs", progress)
               for pair in sim]
    ones, twos, flows, weights = zip(*samples)
    rgb = lambda xs: np.repeat(np.stack(xs)[..., None], 3, axis=-1)  # noqa: E731
    return rgb(ones), rgb(twos), np.stack(flows).astype(np.float32), np.stack(weights).astype(np.float32)


def trained_spynet(params: dict, sims_root: Path, progress: bool = True) -> tuple[SpyNet, dict]:
    """SpyNet trained as flow.spynet.train says on the train splits (experiments/choices.py trains its variants
    here too), and what train.json records: the pairs, the loss per iteration, per level the mean loss over its
    last tenth of iterations beside that of the coarser levels' flow alone on the same batches, and the coarsest
    level run (`first`): with `skip_unlearned`, the coarsest that learned, where one did (the coarser ones made
    the val flow worse: experiments/choices.json's spynet_levels)."""
    sp = params["flow"]["spynet"]
    tr = sp["train"]
    torch.manual_seed(int(params["seed"]))  # the initial weights too: the same params give the same SpyNet
    model = SpyNet(levels=int(sp["levels"]))
    ones, twos, flows, weights = spynet_training_set(params, sims_root, progress)
    its, alone = [int(i) for i in tr["iterations"]], []
    history = train_spynet(model, ones, twos, flows, its, int(tr["batch_size"]), float(tr["lr"]),
                           int(params["seed"]), progress=progress, weights=weights, crop=int(tr["crop"]),
                           schedule=str(tr["schedule"]), passthrough=alone)
    levels, end = [], 0
    for n in its:
        end += n
        tail = slice(end - max(1, n // 10), end) if n else slice(0, 0)
        levels.append({"iterations": n, "loss": float(np.mean(history[tail])) if n else None,
                       "coarser_flow_alone": float(np.mean(alone[tail])) if n else None})
    learned = learned_levels(levels)
    model.first = learned[0] if tr["skip_unlearned"] and learned else 0
    return model, {"source": "trained", "pairs": len(ones), "final_loss": history[-1] if history else None,
                   "first": model.first, "levels": levels, "loss": history}


def main(argv: list[str]) -> None:
    args, params = stage_args(__doc__, argv, sims=str(paths.SIMS), out=str(paths.SPYNET.parent))
    sp = params["flow"]["spynet"]
    if sp["weights"]:
        torch.manual_seed(int(params["seed"]))
        model = load_weights(SpyNet(levels=int(sp["levels"])), sp["weights"])
        summary = {"source": str(sp["weights"]), "loss": []}
    else:
        if sp["train"]["schedule"] not in SCHEDULES:  # before the training set is read
            raise ConfigError(f"flow.spynet.train.schedule: expected one of {', '.join(SCHEDULES)}, "
                              f"got {sp['train']['schedule']!r}")
        if not isinstance(sp["train"]["skip_unlearned"], bool):
            raise ConfigError(f"flow.spynet.train.skip_unlearned: expected one of True, False, "
                              f"got {sp['train']['skip_unlearned']!r}")
        model, summary = trained_spynet(params, Path(args.sims))
        finest = summary["levels"][-1]
        if finest["iterations"] and learned_levels(summary["levels"])[-1:] != [len(summary["levels"]) - 1]:
            print(f"warning: SpyNet's finest level learned nothing (loss {finest['loss']}, the coarser levels' flow "
                  f"alone {finest['coarser_flow_alone']}): its flow is about the coarser levels'; see "
                  "flow.spynet.train.iterations in conf/config.yaml", file=sys.stderr)
    out = Path(args.out)
    save_checkpoint(out / paths.SPYNET.name, model, float(sp["scale"]))
    write_text(out / "train.json", json.dumps(summary, indent=1))
