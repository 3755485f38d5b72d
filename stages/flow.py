"""DVC stage `flow@<setting>-<method>`: data/flow/<setting>/<method>/<split>/sim-NNNNN.npz for the splits a later
stage reads (FLOW_SPLITS: train, val) + their EPE metrics.

Every simulation's windows get their flows on a joblib worker, which saves its own npz: the workers
compress in parallel and send back numbers, not flows. SpyNet runs on one torch thread a worker: on
these small frames a second thread gains it nothing (5.5 against 5.3 s for 12 simulations), a second
worker ~1.6x, and the flows are the same bits for any n_jobs.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from pipeline.atomic import atomic_dir, write_text
from pipeline.config import positive
from pipeline.dataset import load_info, load_simulation, sim_dirs
from pipeline.errors import ConfigError, DataError
from pipeline.flow import FLOW_METHODS, endpoint_errors, farneback, gray, ground_truth_flow, save_flow, spynet_flows
from pipeline.scene import FLOW_SPLITS, SCORED_SPLITS, check_setting
from pipeline.windows import buffer_pairs, window_starts
from stages import paths
from stages.common import parallel_map, stage_args


def pair_flows(method: str, a: np.ndarray, b: np.ndarray, flow_params: dict, model) -> np.ndarray:
    """Flows from each grayscale frame a[i] to b[i] (N, H, W, 2)."""
    if method == "farneback":
        return np.stack([farneback(x, y, flow_params["farneback"]) for x, y in zip(a, b)])
    return spynet_flows(model, a, b, float(flow_params["spynet"]["scale"]))


def epe_sums(sim, at: dict, pairs: np.ndarray, forward: np.ndarray, backward: np.ndarray) -> np.ndarray:
    """Summed end-point errors and pixel counts of every stored flow: [in masks, count, over frames, count]."""
    centres = sim.positions_px()  # (n, T, 2)
    sums = np.zeros(4)
    for k, x in enumerate(map(int, pairs)):
        for flow, src, dst in [(forward[k], x, x + 1)] + ([(backward[k], x + 1, x)] if len(backward) else []):
            mask = sim.masks[at[src]]
            err = endpoint_errors(flow, ground_truth_flow(mask, centres[:, src], centres[:, dst]))
            inside = mask > 0
            sums += [err[inside].sum(), inside.sum(), err.sum(), err.size]
    return sums


def window_pairs(sim_dir: Path, setting: str, split: str, params: dict, with_masks: bool):
    """One simulation's window starts, the buffer's frame pairs (their first frames), the simulation read at
    those frames and {frame: index in it}."""
    buf = params["buffer"]
    info = load_info(sim_dir)
    starts = window_starts(params["seed"], setting, split, int(info["index"]), int(params["flow"]["windows"][split]),
                           int(info["num_frames"]), int(buf["q"]), int(buf["future"]))
    pairs = buffer_pairs(starts, int(buf["q"]))
    ids = sorted(set(pairs.tolist()) | set((pairs + 1).tolist()))
    sim = load_simulation(sim_dir, frame_ids=ids, with_masks=with_masks)
    return starts, pairs, sim, {j: k for k, j in enumerate(ids)}


def sim_flows(sim_dir: Path, setting: str, split: str, params: dict, method: str, model=None):
    """The flows one simulation's windows need: (starts, pairs, forward, backward, EPE sums; zeros in the train
    split, where no masks are read). backward is empty in a split outside flow.backward_splits."""
    fp = params["flow"]
    scored = split in SCORED_SPLITS
    starts, pairs, sim, at = window_pairs(sim_dir, setting, split, params, with_masks=scored)
    g = gray(sim.frames)
    a, b = g[[at[int(x)] for x in pairs]], g[[at[int(x) + 1] for x in pairs]]
    forward = pair_flows(method, a, b, fp, model)
    if split in fp["backward_splits"]:
        backward = pair_flows(method, b, a, fp, model)
    else:
        backward = np.zeros((0, *forward.shape[1:]), forward.dtype)
    epe = epe_sums(sim, at, pairs, forward, backward) if scored else np.zeros(4)
    return starts, pairs, forward, backward, epe


def sim_flow_file(sim_dir: Path, path: Path, setting: str, split: str, params: dict, method: str, model):
    """sim_flows of one simulation saved to `path`: (file size, pairs computed, EPE sums, seconds)."""
    if method == "spynet":
        import torch

        torch.set_num_threads(1)
    start = time.perf_counter()
    starts, pairs, forward, backward, epe = sim_flows(sim_dir, setting, split, params, method, model)
    seconds = time.perf_counter() - start
    save_flow(path, starts, pairs, forward, backward)
    return path.stat().st_size, len(pairs) + len(backward), epe, seconds


def flow_setting(params: dict, setting: str, method: str, sims_root: Path, out: Path, model=None,
                 progress: bool = True) -> dict:
    """The stored splits (FLOW_SPLITS) of one setting with one method into `out`, published whole; returns the
    metrics: the EPE of each scored split stored (val), the cost over all."""
    totals, sizes, pairs_done, seconds = {split: np.zeros(4) for split in FLOW_SPLITS}, [], 0, 0.0
    with atomic_dir(out) as tmp:
        for split in FLOW_SPLITS:
            dirs = sim_dirs(Path(sims_root) / split)
            if not dirs:
                raise DataError(f"{Path(sims_root) / split}: no simulations in split {split}")
            jobs = [(d, tmp / split / f"{d.name}.npz", setting, split, params, method, model) for d in dirs]
            for size, pairs, epe, dt in parallel_map(sim_flow_file, jobs, params["parallel"],
                                                     f"flow {setting}/{method}/{split}", progress):
                sizes.append(size)
                pairs_done += pairs
                seconds += dt
                totals[split] += epe
    return {
        "flow_epe": {split: {"mask": float(t[0] / max(t[1], 1)), "frame": float(t[2] / max(t[3], 1))}
                     for split, t in totals.items() if split in SCORED_SPLITS},
        "npz_kb_per_sim": float(np.mean(sizes) / 1e3),
        "ms_per_pair": float(1e3 * seconds / max(pairs_done, 1)),
    }


def check(params: dict, method: str) -> None:
    if method not in FLOW_METHODS:
        raise ConfigError(f"grid.flows: unknown flow method {method!r}; expected one of {', '.join(FLOW_METHODS)}")
    splits = params["flow"]["backward_splits"]
    if not isinstance(splits, list) or "val" not in splits or not set(splits) <= set(FLOW_SPLITS):
        raise ConfigError(f"flow.backward_splits: a list of the stored splits ({', '.join(FLOW_SPLITS)}) that "
                          f"includes val (the thesis's proposals are scored there), got {splits!r}")
    scale = positive(params, f"flow.{method}.scale")
    if scale > 1:
        raise ConfigError(f"flow.{method}.scale: frames are resized down, so it must lie in (0, 1], got {scale}")


def main(argv: list[str]) -> None:
    args, params = stage_args(__doc__, argv, "setting", "flow")
    check_setting(args.setting)
    check(params, args.flow)
    model = None
    if args.flow == "spynet":  # torch loads for SpyNet alone: Farnebäck's items and their workers start ~3 s sooner
        from pipeline.spynet import load_checkpoint

        model = load_checkpoint(paths.SPYNET)
    metrics = flow_setting(params, args.setting, args.flow, paths.sims(args.setting),
                           paths.flows(args.setting, args.flow), model)
    write_text(paths.flow_metrics(args.setting, args.flow), json.dumps(metrics, indent=2) + "\n")
    print(json.dumps(metrics))
