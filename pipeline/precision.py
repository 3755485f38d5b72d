"""The arithmetic the networks run in at test time (evaluate, report, benchmarks; training stays float32).

float32 is what the pipeline scores: the same bits on any CPU under the `cpu` pins. bfloat16 is a speed
option where the CPU computes it natively (AVX512-BF16 / AMX, oneDNN, channels-last): our ResNet18
~1.7x and SpyNet ~3.4x faster than float32 there, the CNN's label changed on 3 of 1920 test
proposals and SpyNet's flows moved by 0.025-0.030 px (benchmarks/precision.py); elsewhere it would
be emulated (slower) or refused by oneDNN, so it is refused before any work. A network of convolutions,
pooling and linear layers alone (the ResNet) can also hold its bf16 weights in oneDNN's own layout
(`prepacked`), reordered once rather than on every call: another ~1.5x on our ResNet18.
"""

from __future__ import annotations

import copy
import os

import torch
from torch import nn

from pipeline.errors import ConfigError

PRECISIONS = ("float32", "bfloat16")
NO_BF16_ISAS = ("SSE41", "AVX", "AVX2", "AVX2_VNNI", "AVX512_CORE", "AVX512_CORE_VNNI")  # oneDNN caps below bf16


def bf16_missing() -> str | None:
    """Why bfloat16 cannot run natively here, or None where it can."""
    if not (torch.cpu._is_avx512_bf16_supported() or torch.cpu._is_amx_tile_supported()):
        return "this CPU has neither AVX512-BF16 nor AMX"
    cap = os.environ.get("ONEDNN_MAX_CPU_ISA", "ALL").upper()
    if cap in NO_BF16_ISAS:
        return f"oneDNN is capped at {cap} (cpu.isa: avx2 pins the arithmetic; cpu.isa: native lifts it)"
    return None


def inference_dtype(precision: str) -> torch.dtype:
    """The dtype of `evaluate.precision`; ConfigError for an unknown one or bfloat16 where it is not native."""
    if precision not in PRECISIONS:
        raise ConfigError(f"evaluate.precision: {precision!r}; expected one of {', '.join(PRECISIONS)}")
    if precision == "float32":
        return torch.float32
    missing = bf16_missing()
    if missing:
        raise ConfigError(f"evaluate.precision: bfloat16 needs native bf16 arithmetic, and {missing}")
    return torch.bfloat16


class Cast(nn.Module):
    """A float32 model run in `dtype`: tensors in are cast to it (channels-last), tensors out back to float32."""

    def __init__(self, model: nn.Module, dtype: torch.dtype):
        super().__init__()
        self.dtype = dtype
        self.model = model.to(dtype, memory_format=torch.channels_last) if dtype != torch.float32 else model

    def forward(self, *inputs: torch.Tensor, **options) -> torch.Tensor:
        if self.dtype == torch.float32:
            return self.model(*inputs, **options)
        inputs = (x.to(self.dtype).contiguous(memory_format=torch.channels_last) for x in inputs)
        return self.model(*inputs, **options).float()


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


class RowLinear(nn.Linear):
    """nn.Linear one row at a time: MKL's product of a batch of rows sums in an order that depends on the thread
    count (the CNN's probabilities differed by ~3e-8 between 1 and 2 threads, so between evaluate workers of
    `cpu.threads / parallel.n_jobs` threads), one row's does not."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if len(x) < 2:
            return super().forward(x)
        return torch.cat([super(RowLinear, self).forward(row[None]) for row in x])


def rowwise_fc(model: nn.Module) -> nn.Module:
    """`model`'s last layer (`fc`) computed as RowLinear, in place: its outputs the same on any thread count."""
    model.fc.__class__ = RowLinear
    return model


def for_inference(model: nn.Module, precision: str, prepacked: bool = False) -> nn.Module:
    """`model` (converted in place) in eval mode, run in the precision's dtype; `prepacked`: in bfloat16,
    on oneDNN tensors with prepacked weights (only for a network whose every op takes them, as the ResNet)."""
    dtype = inference_dtype(precision)
    if prepacked and dtype == torch.bfloat16:
        return Prepacked(model.eval()).eval()
    return Cast(model.eval(), dtype).eval()


def classifier(cnn: nn.Module, precision: str) -> nn.Module:
    """The CNN as the estimators run it: a copy with every BatchNorm folded (pipeline.cnn.fuse_batch_norm), in
    `precision`: in float32 its last layer row by row (RowLinear), in bfloat16 prepacked."""
    from pipeline.cnn import fuse_batch_norm

    fused = fuse_batch_norm(copy.deepcopy(cnn))
    return for_inference(rowwise_fc(fused) if precision == "float32" else fused, precision, prepacked=True)
