"""The `cpu` pins: the same training and scoring bits on another CPU, and what they do here.

The other CPU is valgrind's: it runs the same binaries on an emulated Intel Haswell (AVX2 and FMA, no
AVX-512, other cache sizes), which numpy, OpenCV, MKL, oneDNN and ATen all detect and dispatch on, so the
pinned probe (tests/cpu_probe.py: numpy, OpenCV, PyBullet, ResNet18 and SpyNet trained and scored) must
give the same digests there as here. Natively, with the pins lifted, this CPU's AVX-512 kernels give
other bits: what the pins are for.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys

import pytest

from pipeline.cpu import AVX2, cpu_flags, environment
from pipeline.errors import ConfigError
from tests.conftest import ROOT, stage_env


def probe(isa: str, emulated: bool = False) -> dict:
    cmd = [sys.executable, "-m", "tests.cpu_probe", isa]
    if emulated:
        cmd = ["valgrind", "--tool=none", "-q", *cmd]
    result = subprocess.run(cmd, cwd=ROOT, env=stage_env(), capture_output=True, text=True, timeout=1800)
    assert result.returncode == 0, result.stderr[-2000:]
    return json.loads(result.stdout.strip().splitlines()[-1])


@pytest.fixture(scope="module")
def pinned() -> dict:
    return probe("avx2")


@pytest.mark.skipif(not shutil.which("valgrind"), reason="valgrind emulates the AVX2-only CPU")
def test_pinned_arithmetic_is_the_same_on_an_avx2_only_cpu(pinned):
    assert probe("avx2", emulated=True) == pinned


@pytest.mark.skipif("avx512f" not in cpu_flags(), reason="only a CPU beyond AVX2 has other kernels to pin")
def test_without_the_pins_this_cpu_computes_other_bits(pinned):
    native = probe("native")
    assert native["cnn_training"] != pinned["cnn_training"] and native["numpy"] != pinned["numpy"]
    assert native["pybullet"] == pinned["pybullet"]  # no SIMD dispatch of its own


def test_cpu_params_are_checked_and_native_sets_no_caps():
    assert set(AVX2) <= set(environment({"isa": "avx2", "threads": 2}))
    assert environment({"isa": "native", "threads": 3}) == {"OMP_NUM_THREADS": "3", "MKL_NUM_THREADS": "3"}
    with pytest.raises(ConfigError, match="cpu.isa: 'avx512'"):
        environment({"isa": "avx512", "threads": 2})
    with pytest.raises(ConfigError, match="cpu.threads"):
        environment({"isa": "avx2", "threads": 0})
