"""What every stage shares: its command line, the parallel map over simulations, the one-line error exit."""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Callable, Iterator

from pipeline.config import Params, load_params
from pipeline.cpu import WORKERS
from pipeline.errors import ConfigError, PipelineError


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


BACKENDS = ("loky", "threading", "multiprocessing", "dask")
DASK_CONNECT_S = 10  # how long a Dask scheduler has to answer before parallel.address is refused


def parallel_map(fn: Callable, jobs: list[tuple], parallel: dict, desc: str, progress: bool = True) -> Iterator:
    """fn(*job) for every job on joblib's workers or a Dask cluster (`parallel`: n_jobs, backend, address), the
    results in job order, with a progress bar: each job is one simulation, computed and written where it runs."""
    from tqdm import tqdm

    backend = parallel.get("backend", "loky")
    if backend not in BACKENDS:
        raise ConfigError(f"parallel.backend: expected one of {', '.join(BACKENDS)}, got {backend!r}")
    os.environ.update(WORKERS)  # read by the workers' OpenMP as they start; this process's has already loaded
    if backend == "dask":
        results = dask_map(fn, jobs, int(parallel["n_jobs"]), parallel.get("address"))
    else:
        from joblib import Parallel, delayed

        runner = Parallel(n_jobs=int(parallel["n_jobs"]), backend=backend, return_as="generator")
        results = runner(delayed(fn)(*job) for job in jobs)
    yield from tqdm(results, total=len(jobs), desc=desc, unit="sim", disable=not progress)


def dask_map(fn: Callable, jobs: list[tuple], n_jobs: int, address: str | None) -> Iterator:
    """fn(*job) on the Dask scheduler at `address`, or on a LocalCluster of n_jobs worker processes (one
    thread each), in job order. A task whose worker dies is run again on another (the scheduler's
    `allowed-failures`); the workers must see this folder's data/ at the same path (run them here)."""
    from dask.distributed import Client, LocalCluster

    if address:
        try:
            client = Client(address, timeout=DASK_CONNECT_S)
        except (OSError, TimeoutError) as exc:
            raise ConfigError(f"parallel.address: no Dask scheduler answers at {address} within "
                              f"{DASK_CONNECT_S} s ({type(exc).__name__})") from None
        cluster = None
    else:
        cluster = LocalCluster(n_workers=n_jobs, threads_per_worker=1, processes=True, dashboard_address=None)
        client = Client(cluster)
    try:
        futures = client.map(fn, *map(list, zip(*jobs)), pure=False) if jobs else []
        for future in futures:
            yield future.result()
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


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
