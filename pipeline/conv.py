"""Convolutions that oneDNN computes with kernels whose sums do not depend on the CPU's cache sizes.

Capped at AVX2 (pipeline/cpu.py), oneDNN still picks a kernel for each convolution by its shape, and two
of the kernels it picks for our networks block their sums by the cache sizes it reads from the CPU: the
GEMM it falls back to where an input is smaller than the kernel (SpyNet's coarsest levels, ResNet18's last
stage) and the brgemm kernel it takes for a strided convolution's gradient with respect to its input. On
an emulated AVX2-only CPU with smaller caches (tests/test_cpu.py) both gave other bits than here. This
`Conv2d` computes the same convolution so that only oneDNN's direct kernels run: an input smaller than the
kernel is zero-padded explicitly, and a strided convolution whose input needs a gradient runs at stride 1
and is subsampled (a 1 x 1 one runs on the subsampled input): the same convolution (the strided ones
bit for bit), at four times the cost of those layers while training.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn


class Conv2d(nn.Conv2d):
    """nn.Conv2d (zero padding) through oneDNN's direct kernels only; the same parameters and state dict."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        (kh, kw), (ph, pw), (sh, sw) = self.kernel_size, self.padding, self.stride
        if x.shape[-2] < kh or x.shape[-1] < kw:
            x, ph, pw = F.pad(x, (pw, pw, ph, ph)), 0, 0
        if (sh, sw) != (1, 1) and x.requires_grad and torch.is_grad_enabled():
            if (kh, kw) == (1, 1) and (ph, pw) == (0, 0):
                return F.conv2d(x[..., ::sh, ::sw], self.weight, self.bias, 1, 0, self.dilation, self.groups)
            out = F.conv2d(x, self.weight, self.bias, 1, (ph, pw), self.dilation, self.groups)
            return out[..., ::sh, ::sw]
        return F.conv2d(x, self.weight, self.bias, self.stride, (ph, pw), self.dilation, self.groups)


def portable(model: nn.Module) -> nn.Module:
    """Every nn.Conv2d of `model` computed as Conv2d, in place (its parameters and initial values untouched)."""
    for module in model.modules():
        if type(module) is nn.Conv2d:
            if module.padding_mode != "zeros":
                raise ValueError(f"{module}: only zero padding")
            module.__class__ = Conv2d
    return model
