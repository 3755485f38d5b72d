"""The `cpu` pins and the portable convolutions: the same training and scoring bits on another CPU.

The other CPU is valgrind's: it runs the same binaries on an emulated Intel Haswell (AVX2 and FMA, no
AVX-512, 32 kB L1d / 256 kB L2 / 8 MB L3), which numpy, OpenCV, MKL, oneDNN and ATen all detect and
dispatch on, so the pinned probe (tests/cpu_probe.py: numpy, OpenCV, PyBullet, ResNet18 and SpyNet
trained and scored) must give the same digests there as here. Natively, with the pins lifted, this CPU's
AVX-512 kernels give other bits: what the pins are for. And oneDNN, pinned, must run only its direct
kernels (pipeline/conv.py) on the default profile's shapes.
"""

from __future__ import annotations

import copy
import json
import os
import shutil
import subprocess
import sys
import tempfile
from typing import IO, NamedTuple

import pytest
import torch

from pipeline.conv import Conv2d, portable
from pipeline.cpu import AVX2, cpu_flags, environment
from pipeline.errors import ConfigError
from tests.conftest import ROOT, stage_env


class Running(NamedTuple):
    """A probe running, its output going to temporary files (a pipe nobody reads yet would stall it)."""
    proc: subprocess.Popen
    out: IO
    err: IO


def start_probe(isa: str, *options: str, emulated: bool = False, env: dict | None = None) -> Running:
    """The emulated probe runs niced: it takes the core the tests beside it leave idle, not one they wait for."""
    cmd = [sys.executable, "-m", "tests.cpu_probe", isa, *options]
    if emulated:
        cmd = ["valgrind", "--tool=none", "-q", *cmd]
    out, err = tempfile.TemporaryFile("w+"), tempfile.TemporaryFile("w+")
    return Running(subprocess.Popen(cmd, cwd=ROOT, env={**stage_env(), **(env or {})}, stdout=out, stderr=err,
                                    preexec_fn=(lambda: os.nice(10)) if emulated else None), out, err)


def probe_result(running: Running) -> tuple[dict, str]:
    """The probe's digests, and what else it printed on stdout."""
    running.proc.wait(timeout=3600)
    running.out.seek(0)
    running.err.seek(0)
    stdout, stderr = running.out.read(), running.err.read()
    assert running.proc.returncode == 0, stderr[-2000:]
    *before, last = stdout.strip().splitlines()
    return json.loads(last), "\n".join(before)


def probe(isa: str, *options: str, emulated: bool = False, env: dict | None = None) -> tuple[dict, str]:
    return probe_result(start_probe(isa, *options, emulated=emulated, env=env))


EMULATED = pytest.StashKey[Running]()  # the emulated probe, started at collection (tests/conftest.py)


def start_emulated() -> Running:
    """The probe on valgrind's CPU: minutes on one core, so tests/conftest.py starts it beside the others."""
    return start_probe("avx2", "--small", emulated=True)


@pytest.fixture(scope="session")  # the emulated check runs last, after this module's others (tests/conftest.py)
def pinned() -> dict:
    return probe("avx2", "--small")[0]


@pytest.mark.skipif(not shutil.which("valgrind"), reason="valgrind emulates the AVX2-only CPU")
def test_pinned_arithmetic_is_the_same_on_an_avx2_only_cpu(pinned, request):
    started = request.config.stash.get(EMULATED, None)
    assert probe_result(started or start_emulated())[0] == pinned


def test_onednn_runs_only_its_direct_convolution_kernels():
    """On the default profile's shapes, pinned: no GEMM and no brgemm convolution, whose blocking follows the
    CPU's cache sizes (pipeline/conv.py); the kernels are oneDNN's, named by the instruction set they run."""
    _, verbose = probe("avx2", env={"ONEDNN_VERBOSE": "1"})
    kernels = {line.split(",")[6] for line in verbose.splitlines()
               if line.startswith("onednn_verbose") and ",exec,cpu,convolution," in line}
    assert kernels == {"jit:avx2", "jit_1x1:avx2"}, kernels


@pytest.mark.skipif("avx512f" not in cpu_flags(), reason="only a CPU beyond AVX2 has other kernels to pin")
def test_without_the_pins_this_cpu_computes_other_bits(pinned):
    native = probe("native", "--small")[0]
    assert native["cnn_training"] != pinned["cnn_training"] and native["numpy"] != pinned["numpy"]
    assert native["pybullet"] == pinned["pybullet"]  # no SIMD dispatch of its own


def test_cpu_params_are_checked_and_native_sets_no_caps():
    assert set(AVX2) <= set(environment({"isa": "avx2", "threads": 2}))
    assert environment({"isa": "native", "threads": 3}) == {"OMP_NUM_THREADS": "3", "MKL_NUM_THREADS": "3"}
    with pytest.raises(ConfigError, match="cpu.isa: 'avx512'"):
        environment({"isa": "avx512", "threads": 2})
    with pytest.raises(ConfigError, match="cpu.threads"):
        environment({"isa": "avx2", "threads": 0})


@pytest.mark.parametrize("cin, cout, size, kernel, stride, padding", [
    (64, 128, 12, 3, 2, 1), (256, 512, 3, 3, 2, 1), (64, 128, 12, 1, 2, 0), (512, 512, 2, 3, 1, 1), (32, 64, 2, 7, 1, 3)])
def test_the_portable_convolution_is_the_same_convolution(cin, cout, size, kernel, stride, padding):
    """Strided ones give the same outputs bit for bit; gradients (and zero-padded small inputs) agree to rounding."""
    torch.manual_seed(0)
    plain = torch.nn.Conv2d(cin, cout, kernel, stride, padding)
    ours = copy.deepcopy(plain)
    portable(ours)
    assert isinstance(ours, Conv2d) and ours.state_dict().keys() == plain.state_dict().keys()
    x = torch.randn(4, cin, size, size)
    outs, grads = [], []
    for conv in (plain, ours):
        xi = x.clone().requires_grad_()
        out = conv(xi)
        out.backward(torch.ones_like(out))
        outs.append(out.detach())
        grads.append((xi.grad, conv.weight.grad))
    if size >= kernel:
        assert torch.equal(outs[0], outs[1])
    torch.testing.assert_close(outs[0], outs[1], rtol=1e-5, atol=1e-4)
    for a, b in zip(*grads):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-3)
