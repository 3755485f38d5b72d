"""Training under DistributedDataParallel (`train.distributed: ddp`): 2 CPU processes, gloo."""

from __future__ import annotations

import json
import os
import shutil
import socket

import numpy as np
import torch

from pipeline.training import evaluate_accuracy, train_classifier
from tests.conftest import run_stage, write_params

TRAIN = {"epochs": 1, "iterations": 80, "batch_size": 8, "lr": 0.01, "momentum": 0.9, "weight_decay": 1e-4,
         "poly_power": 1.0, "augment": False}


def separable(n: int, seed: int):
    """Images whose label (0..2) is which channel is brightest: learnable in a few dozen steps."""
    rng = np.random.default_rng(seed)
    y = rng.integers(3, size=n)
    x = rng.normal(0.0, 0.3, size=(n, 3, 16, 16)).astype(np.float32)
    x[np.arange(n), y] += 1.0
    return x, y.astype(np.int64)


def ddp_rank(rank: int, world: int, port: int, out: str) -> None:
    os.environ.update(MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port))
    torch.distributed.init_process_group("gloo", rank=rank, world_size=world)
    torch.set_num_threads(1)
    (x, y), (xv, yv) = separable(256, 0), separable(128, 1)
    model = train_classifier(x, y, xv, yv, 3, TRAIN, 0, flows=[], progress=False)
    if rank == 0:
        np.save(out, evaluate_accuracy(model, xv, yv)[1])
    torch.distributed.destroy_process_group()


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_two_processes_train_as_one_with_the_same_total_batch(tmp_path):
    (x, y), (xv, yv) = separable(256, 0), separable(128, 1)
    torch.set_num_threads(1)
    one = evaluate_accuracy(train_classifier(x, y, xv, yv, 3, TRAIN, 0, flows=[], progress=False), xv, yv)[1]
    torch.multiprocessing.spawn(ddp_rank, args=(2, free_port(), str(tmp_path / "acc.npy")), nprocs=2)
    two = float(np.load(tmp_path / "acc.npy"))
    assert one > 0.9 and two > 0.9 and abs(one - two) <= 0.05, (one, two)


def test_the_train_stage_runs_its_ranks_under_torchrun(smoke_repo, smoke_params, tmp_path):
    """DVC runs `python -m stages train` as ever; with train.distributed: ddp it launches torchrun itself,
    and only rank 0 writes: one checkpoint, one DVCLive log."""
    for rel in ("data/sims/friction", "data/flow/friction/farneback", "data/proposals/friction/farneback"):
        shutil.copytree(smoke_repo / rel, tmp_path / rel)
    params = {**smoke_params, "train": {**smoke_params["train"], "distributed": "ddp", "processes": 2}}
    r = run_stage("train", "--setting", "friction", "--flow", "farneback", "--input", "buffer_flow",
                  "--params", str(write_params(tmp_path / "params.yaml", params)), cwd=tmp_path)
    assert r.returncode == 0, r.stderr[-3000:]
    report = json.loads(r.stdout.strip().splitlines()[-1])
    assert 0.0 <= report["val_accuracy"] <= 1.0
    assert [p.name for p in (tmp_path / "models").rglob("*") if p.is_file()] == ["model.pt"]
    logs = json.loads((tmp_path / "dvclive/friction/farneback/buffer_flow/metrics.json").read_text())
    assert logs["train_samples"] == report["train_samples"] and logs["step"] == smoke_params["train"]["iterations"] - 1
