"""The label classifier: torchvision's ResNet18 and its checkpoints."""

from __future__ import annotations

import torch
from torch import nn
from torchvision.models import resnet18

from pipeline.errors import DataError


def build_model(in_channels: int, num_labels: int) -> nn.Module:
    """torchvision's ResNet18 (no pretrained weights), first conv for our channels, last layer for our labels."""
    model = resnet18(weights=None, num_classes=num_labels)
    model.conv1 = nn.Conv2d(in_channels, 64, kernel_size=7, stride=2, padding=3, bias=False)
    return model


def save_checkpoint(path, model: nn.Module, meta: dict) -> None:
    import os
    tmp = str(path) + ".tmp"
    torch.save({"state_dict": model.state_dict(), **meta}, tmp)
    os.replace(tmp, path)


def load_checkpoint(path, setting: str, kind: str) -> tuple[nn.Module, dict]:
    """Load weights (weights_only) and refuse a checkpoint made for another setting or input."""
    from pathlib import Path
    path = Path(path)
    if not path.is_file():
        raise DataError(f"{path}: model checkpoint is missing")
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # unpickling and zip errors alike
        raise DataError(f"{path}: not a readable checkpoint ({type(exc).__name__})") from None
    for key, want in (("setting", setting), ("input", kind)):
        if ckpt.get(key) != want:
            raise DataError(f"{path}: checkpoint is for {key} {ckpt.get(key)!r}, not {want!r}")
    model = build_model(int(ckpt["channels"]), len(ckpt["labels"]))
    model.load_state_dict(ckpt["state_dict"])
    return model.eval(), {k: v for k, v in ckpt.items() if k != "state_dict"}
