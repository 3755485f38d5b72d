"""What every stage shares: its command line, the parallel map over simulations, the one-line error exit."""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Callable, Iterator

from pipeline.config import Params, load_params
from pipeline.cpu import WORKERS
from pipeline.errors import PipelineError


def stage_args(doc: str, argv: list[str], *required: str, **optional) -> tuple[argparse.Namespace, Params]:
    """Parse `--<name> VALUE` for each required name, `--<name>` (default as given) for each optional one, and
    `--params` (default params.yaml); returns the arguments and the params read from that file."""
    parser = argparse.ArgumentParser(description=doc)
    for name in required:
        parser.add_argument(f"--{name}", required=True)
    for name, default in optional.items():
        parser.add_argument(f"--{name}", default=default)
    parser.add_argument("--params", default="params.yaml")
    args = parser.parse_args(argv)
    return args, load_params(args.params)


def parallel_map(fn: Callable, jobs: list[tuple], parallel: dict, desc: str, progress: bool = True) -> Iterator:
    """fn(*job) for every job on joblib's workers (`parallel`: n_jobs, backend), the results in job order,
    with a progress bar: each job is one simulation, computed and written where it runs."""
    from joblib import Parallel, delayed
    from tqdm import tqdm

    os.environ.update(WORKERS)  # read by the workers' OpenMP as they start; this process's has already loaded
    runner = Parallel(n_jobs=int(parallel["n_jobs"]), backend=parallel["backend"], return_as="generator")
    yield from tqdm(runner(delayed(fn)(*job) for job in jobs), total=len(jobs), desc=desc, unit="sim",
                    disable=not progress)


def worker_threads(params: Params) -> int:
    """torch's threads in each of `parallel.n_jobs` workers: `cpu.threads` shared between them. Inference
    sums no reduction across threads, so its bits do not depend on this (tests/test_dvc_pipeline.py); two
    evaluate workers of two threads each on two cores took 61 s where workers of one took 54."""
    return max(1, int(params["cpu"]["threads"]) // int(params["parallel"]["n_jobs"]))


def fail_in_one_line(main: Callable[[], None]) -> None:
    """Run main; a PipelineError becomes `error: <message>` on stderr and exit status 1."""
    try:
        main()
    except PipelineError as exc:
        print(f"error: {exc}", file=sys.stderr)
        sys.exit(1)
