"""The arithmetic the networks run in at test time (evaluate, report; training stays float32).

bfloat16 on a CPU with native bf16 (AVX512-BF16 / AMX, oneDNN, channels-last) runs our
ResNet18 ~1.7x and SpyNet ~3.4x faster than float32; on one without it bf16 is emulated
and slower, so `auto` picks it only where it is native. A network of convolutions, pooling
and linear layers alone (the ResNet) can also hold its bf16 weights in oneDNN's own layout
(`prepacked`), reordered once rather than on every call: another ~1.5x on our ResNet18.
"""

from __future__ import annotations

import torch
from torch import nn

PRECISIONS = ("auto", "float32", "bfloat16")


def inference_dtype(precision: str) -> torch.dtype:
    from pipeline.errors import ConfigError
    if precision not in PRECISIONS:
        raise ConfigError(f"evaluate.precision: {precision!r}; expected one of {', '.join(PRECISIONS)}")
    native = torch.cpu._is_avx512_bf16_supported() or torch.cpu._is_amx_tile_supported()  # not emulated
    return torch.bfloat16 if precision == "bfloat16" or (precision == "auto" and native) else torch.float32


class Cast(nn.Module):
    """A float32 model run in `dtype`: tensors in are cast to it (channels-last), tensors out back to float32."""

    def __init__(self, model: nn.Module, dtype: torch.dtype):
        super().__init__()
        self.dtype = dtype
        self.model = model.to(dtype, memory_format=torch.channels_last) if dtype != torch.float32 else model

    def forward(self, *inputs: torch.Tensor) -> torch.Tensor:
        if self.dtype == torch.float32:
            return self.model(*inputs)
        return self.model(*(x.to(self.dtype).contiguous(memory_format=torch.channels_last) for x in inputs)).float()


class Prepacked(nn.Module):
    """A float32 network of oneDNN-convertible layers run in bfloat16 on oneDNN tensors, weights prepacked."""

    def __init__(self, model: nn.Module):
        super().__init__()
        import warnings
        with warnings.catch_warnings():  # its modules are built on torch.jit.script_method, deprecated since 2.9
            warnings.simplefilter("ignore", FutureWarning)
            from torch.utils.mkldnn import to_mkldnn
        self.model = to_mkldnn(model, torch.bfloat16)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.model(x.to(torch.bfloat16).to_mkldnn()).to_dense().float()


def for_inference(model: nn.Module, precision: str, prepacked: bool = False) -> nn.Module:
    """`model` (converted in place) in eval mode, run in the precision's dtype; `prepacked`: in bfloat16,
    on oneDNN tensors with prepacked weights (only for a network whose every op takes them, as the ResNet)."""
    dtype = inference_dtype(precision)
    if prepacked and dtype == torch.bfloat16:
        return Prepacked(model.eval()).eval()
    return Cast(model.eval(), dtype).eval()
