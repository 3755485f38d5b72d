"""The label classifier: torchvision's ResNet18 and its checkpoints."""

from __future__ import annotations

import torch
from torch import nn
from torchvision.models import resnet18

from pipeline.atomic import atomic_file
from pipeline.conv import portable
from pipeline.errors import DataError


def build_model(in_channels: int, num_labels: int) -> nn.Module:
    """torchvision's ResNet18 (no pretrained weights), first conv for our channels, last layer for our labels,
    its convolutions computed the same on every CPU (pipeline.conv)."""
    model = resnet18(weights=None, num_classes=num_labels)
    model.conv1 = nn.Conv2d(in_channels, 64, kernel_size=7, stride=2, padding=3, bias=False)
    return portable(model)


def fuse_batch_norm(model: nn.Module) -> nn.Module:
    """An eval-mode ResNet with every BatchNorm folded into the conv before it: the same outputs (to
    float rounding) at about half the CPU time, since small inputs make ResNet18 per-op-bound."""
    from torch.nn.utils.fusion import fuse_conv_bn_eval

    model = model.eval()
    model.conv1, model.bn1 = fuse_conv_bn_eval(model.conv1, model.bn1), nn.Identity()
    for layer in (model.layer1, model.layer2, model.layer3, model.layer4):
        for block in layer:
            block.conv1, block.bn1 = fuse_conv_bn_eval(block.conv1, block.bn1), nn.Identity()
            block.conv2, block.bn2 = fuse_conv_bn_eval(block.conv2, block.bn2), nn.Identity()
            if block.downsample is not None:
                block.downsample = nn.Sequential(fuse_conv_bn_eval(block.downsample[0], block.downsample[1]))
    return model


def save_checkpoint(path, model: nn.Module, meta: dict) -> None:
    """Weights and what using them needs, written whole or not at all. The meta is stored as its JSON
    round trip: pickle records which of its objects are shared (one colour list for every label, or a
    copy each), so equal metas built two ways gave two different files."""
    import json
    with atomic_file(path) as tmp:
        torch.save({"state_dict": model.state_dict(), **json.loads(json.dumps(meta))}, tmp)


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
