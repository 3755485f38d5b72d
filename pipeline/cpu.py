"""The arithmetic every stage runs in (params `cpu`): which instruction set the math libraries may use, and threads.

numpy, OpenCV, OpenBLAS, MKL and torch (ATen's kernels, oneDNN's convolutions) each pick their kernels by
what the CPU offers, and an AVX-512 kernel sums in another order than an AVX2 one: the same commit trained
other weights on an AVX2-only CPU than here. `isa: avx2` caps every library at AVX2 with FMA (x86-64-v3:
Intel since Haswell, AMD since Excavator and every Zen), so any such CPU runs the same kernels; MKL, which
also picks kernels by vendor, runs its COMPATIBLE branch, the one its documentation gives the same results
on Intel and AMD processors (and pipeline/conv.py keeps oneDNN to kernels that do not block their sums
by the CPU's cache sizes). `native` lifts the caps: faster on a newer CPU, numbers of that CPU alone.
`threads` fixes torch's (OpenMP's, MKL's) thread count, since a reduction split over more threads sums in
another order too. The caps are environment variables each library reads when it loads, so `pin` must run
before any of them is imported (stages/__main__.py does it first); child processes (joblib's workers)
inherit them. Elsewhere (a CPU without AVX2, another architecture) the libraries fall back to what the CPU
has and the numbers are that CPU's.
"""

from __future__ import annotations

import os
from pathlib import Path

from pipeline.errors import ConfigError

ISAS = ("avx2", "native")

AVX2 = {
    "ATEN_CPU_CAPABILITY": "avx2",  # torch's own kernels
    "ONEDNN_MAX_CPU_ISA": "AVX2",  # torch's convolutions and pooling
    "MKL_CBWR": "COMPATIBLE",  # torch's matrix products (linear layers)
    "MKL_DYNAMIC": "FALSE",  # MKL's reproducibility conditions: a fixed thread count
    "OMP_DYNAMIC": "FALSE",
    "OPENBLAS_CORETYPE": "Haswell",  # numpy's matrix products
    "NPY_DISABLE_CPU_FEATURES": "X86_V4 AVX512_ICL AVX512_SPR",  # numpy's own SIMD loops
}
# OpenCV's SIMD loops beyond AVX2, by the /proc/cpuinfo flag that tells a CPU has them: OpenCV prints a
# warning for each feature it is told to disable that the CPU lacks, so it is told only of those it has.
OPENCV_BEYOND_AVX2 = {"AVX512F": "avx512f", "AVX512-SKX": "avx512bw", "AVX512-CLX": "avx512_vnni",
                      "AVX512-CNL": "avx512ifma", "AVX512-ICL": "avx512_vbmi2", "AVX_VNNI": "avx_vnni"}


def cpu_flags() -> set[str]:
    """The CPU's feature flags as Linux lists them (empty elsewhere)."""
    try:
        lines = Path("/proc/cpuinfo").read_text().splitlines()
    except OSError:
        return set()
    return next((set(line.split(":", 1)[1].split()) for line in lines if line.startswith("flags")), set())


def environment(cpu: dict) -> dict[str, str]:
    """The environment variables that pin `cpu` ({"isa": ..., "threads": ...}); ConfigError if it is not one."""
    isa, threads = cpu.get("isa"), cpu.get("threads")
    if isa not in ISAS:
        raise ConfigError(f"cpu.isa: {isa!r}; expected one of {', '.join(ISAS)}")
    if isinstance(threads, bool) or not isinstance(threads, int) or threads <= 0:
        raise ConfigError(f"cpu.threads: must be a positive int, got {threads!r}")
    env = {}
    if isa == "avx2":
        flags = cpu_flags()
        opencv = [name for name, flag in OPENCV_BEYOND_AVX2.items() if flag in flags]
        env = {**AVX2, **({"OPENCV_CPU_DISABLE": ",".join(opencv)} if opencv else {})}
    return {**env, "OMP_NUM_THREADS": str(threads), "MKL_NUM_THREADS": str(threads)}


# Workers that share the cores (joblib's, stages/common.py) wait for OpenMP work asleep: spinning, two
# evaluate workers of two torch threads each took 84 s for what one process did in 13 s (28 s asleep).
# Only the workers: the timed predictions in the stage's own process spin (asleep they took 78 against 55 ms).
WORKERS = {"OMP_WAIT_POLICY": "PASSIVE"}


def pin(cpu: dict) -> None:
    """Set the environment for `cpu` in this process (and its children), before the libraries load."""
    os.environ.update(environment(cpu))
