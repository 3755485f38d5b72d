"""Training the label classifier: the thesis's SGD regime, the square's symmetries, DVCLive logs."""

from __future__ import annotations

import os

import numpy as np
import torch
from torch import nn

from pipeline.cnn import build_model
from pipeline.errors import ConfigError


def evaluate_accuracy(model: nn.Module, x: np.ndarray, y: np.ndarray, batch: int = 64) -> tuple[float, float]:
    """(mean cross-entropy, accuracy), on the model's device."""
    model.eval()
    device = next(model.parameters()).device
    loss, correct = 0.0, 0
    with torch.no_grad():
        for i in range(0, len(x), batch):
            logits = model(torch.from_numpy(x[i:i + batch]).to(device))
            target = torch.from_numpy(y[i:i + batch]).to(device)
            loss += nn.functional.cross_entropy(logits, target, reduction="sum").item()
            correct += int((logits.argmax(1) == target).sum())
    return loss / len(x), correct / len(x)


def dihedral(x: torch.Tensor, element: int, flows: list[tuple[int, int]]) -> torch.Tensor:
    """One of the 8 symmetries of the square (bits: transpose, mirror x, mirror y) applied to a batch
    (B, C, H, W), the flow planes' components transformed with the image: the physics has no preferred
    direction, so each symmetric copy is as real a sample as the original."""
    u, v = [a for a, _ in flows], [b for _, b in flows]
    if element & 1:
        x = x.transpose(2, 3).clone()
        x[:, u + v] = x[:, v + u]
    if element & 2:
        x = x.flip(3)
        x[:, u] = -x[:, u]
    if element & 4:
        x = x.flip(2)
        x[:, v] = -x[:, v]
    return x


def ddp_rank() -> tuple[int, int]:
    """(rank, world size) of this process in torch.distributed's process group; (0, 1) outside one."""
    dist = torch.distributed
    return (dist.get_rank(), dist.get_world_size()) if dist.is_available() and dist.is_initialized() else (0, 1)


def train_classifier(x: np.ndarray, y: np.ndarray, xv: np.ndarray, yv: np.ndarray, num_labels: int,
                     tr: dict, seed: int, *, flows: list[tuple[int, int]], live=None, progress: bool = True) -> nn.Module:
    """The thesis's regime: cross-entropy, SGD with momentum and weight decay, polynomial decay; with
    `tr["augment"]`, each batch in a random one of the square's symmetries (`flows`: the flow channels).

    In a process group (torchrun, `train.distributed: ddp`) every rank draws the same batch of
    `batch_size` and trains on its own share of it under DistributedDataParallel, whose gradients are the
    mean over the whole batch: one process's regime, the batch norms' statistics per share. On a GPU
    each rank trains on its own (LOCAL_RANK); the returned model is on the CPU."""
    from tqdm import tqdm

    rank, world = ddp_rank()
    device = torch.device(f"cuda:{int(os.environ.get('LOCAL_RANK', 0))}" if world > 1 and torch.cuda.is_available()
                          else "cpu")
    torch.manual_seed(seed)
    torch.use_deterministic_algorithms(True)
    gen = torch.Generator().manual_seed(seed)
    model = build_model(x.shape[1], num_labels).to(device)
    net = nn.parallel.DistributedDataParallel(model) if world > 1 else model
    opt = torch.optim.SGD(model.parameters(), lr=float(tr["lr"]), momentum=float(tr["momentum"]),
                          weight_decay=float(tr["weight_decay"]), foreach=True)  # one kernel per step: the same bits
    epochs, iters, batch = int(tr["epochs"]), int(tr["iterations"]), int(tr["batch_size"])
    if batch % world:
        raise ConfigError(f"train.batch_size: {batch} does not split over train.processes={world}")
    total = epochs * iters
    sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda it: (1 - it / total) ** float(tr["poly_power"]))
    xt, yt = torch.from_numpy(x), torch.from_numpy(y)
    bar = tqdm(total=total, desc="train", disable=not progress or rank > 0)
    share = slice(rank * batch // world, (rank + 1) * batch // world)
    for epoch in range(epochs):
        for it in range(iters):
            net.train()
            idx = torch.randint(len(x), (batch,), generator=gen)
            inputs = xt[idx]
            if tr["augment"]:
                inputs = dihedral(inputs, int(torch.randint(8, (1,), generator=gen)), list(flows))
            if world > 1:
                idx, inputs = idx[share], inputs[share].to(device)
            logits = net(inputs)
            loss = nn.functional.cross_entropy(logits, yt[idx].to(device))
            opt.zero_grad()
            loss.backward()
            opt.step()
            sched.step()
            bar.update()
            if live is not None:
                live.log_metric("train/loss", loss.item())
                live.log_metric("train/accuracy", float((logits.argmax(1).cpu() == yt[idx]).float().mean()))
                live.log_metric("lr", sched.get_last_lr()[0])
            if it == iters - 1 and rank == 0:  # validation closes each epoch, on the same step axis
                val_loss, val_acc = evaluate_accuracy(model, xv, yv)
                bar.set_postfix(epoch=epoch, val_acc=f"{val_acc:.3f}")
                if live is not None:
                    live.log_metric("val/loss", val_loss)
                    live.log_metric("val/accuracy", val_acc)
            if live is not None:
                live.next_step()
    bar.close()
    return model.cpu().eval()

