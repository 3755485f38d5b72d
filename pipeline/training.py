"""Training the label classifier: the thesis's SGD regime, the square's symmetries, DVCLive logs."""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from pipeline.cnn import build_model


def evaluate_accuracy(model: nn.Module, x: np.ndarray, y: np.ndarray, batch: int = 64) -> tuple[float, float]:
    """(mean cross-entropy, accuracy)."""
    model.eval()
    loss, correct = 0.0, 0
    with torch.no_grad():
        for i in range(0, len(x), batch):
            logits = model(torch.from_numpy(x[i:i + batch]))
            target = torch.from_numpy(y[i:i + batch])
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


def train_classifier(x: np.ndarray, y: np.ndarray, xv: np.ndarray, yv: np.ndarray, num_labels: int,
                     tr: dict, seed: int, *, flows: list[tuple[int, int]], live=None, progress: bool = True) -> nn.Module:
    """The thesis's regime: cross-entropy, SGD with momentum and weight decay, polynomial decay; with
    `tr["augment"]`, each batch in a random one of the square's symmetries (`flows`: the flow channels)."""
    from tqdm import tqdm

    torch.manual_seed(seed)
    torch.use_deterministic_algorithms(True)
    gen = torch.Generator().manual_seed(seed)
    model = build_model(x.shape[1], num_labels)
    opt = torch.optim.SGD(model.parameters(), lr=float(tr["lr"]), momentum=float(tr["momentum"]),
                          weight_decay=float(tr["weight_decay"]), foreach=True)  # one kernel per step: the same bits
    epochs, iters, batch = int(tr["epochs"]), int(tr["iterations"]), int(tr["batch_size"])
    total = epochs * iters
    sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda it: (1 - it / total) ** float(tr["poly_power"]))
    xt, yt = torch.from_numpy(x), torch.from_numpy(y)
    bar = tqdm(total=total, desc="train", disable=not progress)
    for epoch in range(epochs):
        for it in range(iters):
            model.train()
            idx = torch.randint(len(x), (batch,), generator=gen)
            inputs = xt[idx]
            if tr["augment"]:
                inputs = dihedral(inputs, int(torch.randint(8, (1,), generator=gen)), list(flows))
            logits = model(inputs)
            loss = nn.functional.cross_entropy(logits, yt[idx])
            opt.zero_grad()
            loss.backward()
            opt.step()
            sched.step()
            bar.update()
            if live is not None:
                live.log_metric("train/loss", loss.item())
                live.log_metric("train/accuracy", float((logits.argmax(1) == yt[idx]).float().mean()))
                live.log_metric("lr", sched.get_last_lr()[0])
            if it == iters - 1:  # validation closes each epoch, on the same step axis
                val_loss, val_acc = evaluate_accuracy(model, xv, yv)
                bar.set_postfix(epoch=epoch, val_acc=f"{val_acc:.3f}")
                if live is not None:
                    live.log_metric("val/loss", val_loss)
                    live.log_metric("val/accuracy", val_acc)
            if live is not None:
                live.next_step()
    bar.close()
    return model.eval()

