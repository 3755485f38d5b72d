"""DVC stage `train@<setting>-<flow>-<input>`: models/<setting>/<flow>/<input>/model.pt + DVCLive logs."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from contextlib import nullcontext
from pathlib import Path

import numpy as np
import pandas as pd
import torch
from dvclive import Live
from tqdm import tqdm

from pipeline.cnn import save_checkpoint
from pipeline.cnn_inputs import flow_channels, parse_input, proposal_input
from pipeline.config import positive
from pipeline.dataset import load_simulation
from pipeline.errors import ConfigError, DataError
from pipeline.flow import FlowFile
from pipeline.scene import check_setting, label_table
from pipeline.training import ddp_rank, evaluate_accuracy, train_classifier
from stages import paths
from stages.common import stage_args


READ_COLUMNS = ("sim", "window", "frame", "proposal", "x", "y", "r", "gt_ball", "detector")  # of stages/proposals.py's


def read_proposals(path: Path, detector: str) -> pd.DataFrame:
    if not path.is_file():
        raise DataError(f"{path}: missing")
    try:
        table = pd.read_parquet(path)
    except Exception as exc:  # pyarrow raises several types for a damaged file
        raise DataError(f"{path}: corrupt parquet ({type(exc).__name__})") from None
    missing = [c for c in READ_COLUMNS if c not in table.columns]
    if missing:
        raise DataError(f"{path}: missing columns {', '.join(missing)}")
    return table[table["detector"] == detector]


def sim_inputs(sim_dir: Path, flow_path: Path, rows: pd.DataFrame, q: int, kind: str, crop: int, size: int):
    """Network inputs and labels of one simulation's matched proposals, in (window, proposal) order."""
    rows = rows.sort_values(["window", "proposal", "frame"])
    ids = sorted(set(rows["frame"].tolist()))
    sim = load_simulation(sim_dir, frame_ids=ids, with_masks=False)
    frames = dict(zip(ids, sim.frames))
    flows = FlowFile(flow_path) if kind != "buffer" else None
    xs, ys = [], []
    for (t, _), group in rows.groupby(["window", "proposal"], sort=True):
        circles = group[["x", "y", "r"]].to_numpy()
        buf = [frames[int(t) + 1 + i] for i in range(q)]
        fl = [flows.forward(int(t) + 1 + i) for i in range(q - 1)] if flows else []
        xs.append(proposal_input(buf, fl, circles, kind, crop, size))
        ys.append(sim.balls[int(group["gt_ball"].iloc[0])].label)
    return xs, ys


def build_dataset(setting: str, flow: str, split: str, params: dict, kind: str, tr: dict, progress: bool = True,
                  detector: str = "ours"):
    """(inputs (N, C, S, S) float32, labels (N,) int64) of the matched proposals of a split (ours: what the CNN
    trains on; the thesis's detector's exist in flow.backward_splits)."""
    q = int(params["buffer"]["q"])
    source = paths.proposals(setting, flow, split)
    table = read_proposals(source, detector)
    table = table[table["gt_ball"] >= 0]
    if table.empty:
        raise DataError(f"{source}: no matched proposals to train on")
    sims, flows = paths.sims(setting, split), paths.flows(setting, flow, split)
    jobs = [(sims / f"sim-{s:05d}", flows / f"sim-{s:05d}.npz", g, q, kind, int(tr["crop"]), int(tr["size"]))
            for s, g in table.groupby("sim", sort=True)]
    xs, ys = [], []
    # In this process: the inputs of a simulation take ~30 ms, less than a worker takes to start.
    for job in tqdm(jobs, desc=f"inputs {split}", unit="sim", disable=not progress):
        x, y = sim_inputs(*job)
        xs += x
        ys += y
    return np.stack(xs).astype(np.float32), np.asarray(ys, dtype=np.int64)


def torchrun(argv: list[str], processes: int) -> int:
    """This stage again under torchrun, `processes` ranks on this machine (gloo; NCCL on GPUs); its exit status."""
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", f"--nproc-per-node={processes}",
           "-m", "stages", "train", *argv]
    return subprocess.call(cmd)


def main(argv: list[str]) -> None:
    args, params = stage_args(__doc__, argv, "setting", "flow", "input")
    check_setting(args.setting)
    kind, full_frame = parse_input(args.input)
    tr = dict(params["train"], crop=0) if full_frame else params["train"]
    for key in ("epochs", "iterations", "batch_size", "size"):
        positive(params, f"train.{key}", int)
    distributed = tr.get("distributed", "none")
    if distributed not in ("none", "ddp"):
        raise ConfigError(f"train.distributed: expected none or ddp, got {distributed!r}")
    if distributed == "ddp" and "LOCAL_RANK" not in os.environ:  # DVC runs the stage: launch its ranks
        sys.exit(torchrun(argv, positive(params, "train.processes", int)))
    if distributed == "ddp":
        torch.distributed.init_process_group("nccl" if torch.cuda.is_available() else "gloo")
        torch.set_num_threads(max(1, int(params["cpu"]["threads"]) // torch.distributed.get_world_size()))
    rank = ddp_rank()[0]
    q = int(params["buffer"]["q"])
    x, y = build_dataset(args.setting, args.flow, "train", params, kind, tr, progress=rank == 0)
    xv, yv = build_dataset(args.setting, args.flow, "val", params, kind, tr, progress=rank == 0)
    labels = label_table(args.setting, params["world"])
    with (Live(dir=str(paths.dvclive(args.setting, args.flow, args.input)), dvcyaml=None, save_dvc_exp=False,
               report=None) if rank == 0 else nullcontext()) as live:
        model = train_classifier(x, y, xv, yv, len(labels), tr, int(params["seed"]), live=live,
                                 flows=flow_channels(kind, q))
        if rank > 0:  # one checkpoint and one log: rank 0's
            torch.distributed.destroy_process_group()
            return
        _, val_acc = evaluate_accuracy(model, xv, yv)
        live.summary["val_accuracy"] = val_acc
        live.summary["train_samples"] = len(x)
    if distributed == "ddp":
        torch.distributed.destroy_process_group()
    out = paths.model(args.setting, args.flow, args.input)
    save_checkpoint(out, model, {
        "setting": args.setting, "flow": args.flow, "input": args.input, "kind": kind, "q": q,
        "channels": int(x.shape[1]), "crop": int(tr["crop"]), "size": int(tr["size"]), "labels": labels,
    })
    print(json.dumps({"model": str(out), "train_samples": len(x), "val_accuracy": val_acc}))
