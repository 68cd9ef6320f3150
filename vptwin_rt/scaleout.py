"""Batch jobs over many recorded episodes, on this machine or on a Ray cluster (`--ray [ADDRESS]`).

`rollouts`, `replay` and `eval` hand their per-episode work (one rollout seed, one episode through a
predictor, one prediction stream's pixel metrics) to `run_jobs`. Without `--ray` it runs in this process or
a local spawn pool, as before; with `--ray` each job is a Ray task: a local Ray started on demand (as many
CPUs as the machine has, or `--workers`) when no address is given, the cluster at ADDRESS otherwise. Results
come back in submission order, so what the caller writes is the same, byte for byte, either way. Ray is an
optional extra (`pip install -e .[ray]`); nothing imports it unless `--ray` is given.

On a cluster every node must see the logs at the same paths (a shared file system) and run the same code
(install the project on every node, or pass it with Ray's runtime environments); see docs/scaleout.md.
"""

from __future__ import annotations

import multiprocessing as mp
import os
from collections.abc import Callable, Iterator, Sequence
from typing import Any

from vptwin_rt.errors import VPTwinError

LOCAL_RAY = "local"  # `--ray` without an address


def run_jobs(fn: Callable[..., Any], jobs: Sequence[tuple], *, workers: int = 1, ray: str | None = None,
             threads: int | None = None) -> Iterator[Any]:
    """fn(*job) for every job, yielded in the order of `jobs`. `fn` must be a module-level function (it is
    pickled into worker processes or Ray tasks). `threads` pins torch's CPU threads inside each worker, so a
    job computes exactly what it would have computed here."""
    if ray is not None:
        yield from _ray_jobs(fn, jobs, ray, workers, threads)
    elif workers <= 1 or len(jobs) <= 1:
        for job in jobs:
            yield fn(*job)
    else:
        with mp.get_context("spawn").Pool(workers) as pool:
            handles = [pool.apply_async(_call, (fn, job, threads)) for job in jobs]
            for handle in handles:
                yield handle.get()


def _call(fn: Callable[..., Any], job: tuple, threads: int | None) -> Any:
    if threads is not None:
        import torch

        torch.set_num_threads(threads)
    return fn(*job)


def _ray_jobs(fn: Callable[..., Any], jobs: Sequence[tuple], address: str, workers: int,
              threads: int | None) -> Iterator[Any]:
    try:
        import ray
    except ImportError:
        raise VPTwinError("--ray needs Ray, an optional extra: pip install -e '.[ray]'") from None
    started_here = not ray.is_initialized()
    if started_here:
        local = address == LOCAL_RAY
        if local:  # Ray renices its workers to 15: beside any other job they would get almost no CPU
            os.environ.setdefault("RAY_worker_niceness", "0")
        try:
            ray.init(address=None if local else address, num_cpus=(workers if workers > 1 else os.cpu_count())
                     if local else None, include_dashboard=False, log_to_driver=False,
                     configure_logging=False)
        except (ConnectionError, ValueError, RuntimeError) as exc:
            raise VPTwinError(f"--ray {address}: cannot start or reach Ray: {str(exc).splitlines()[0]}") from None
    try:
        task = ray.remote(num_cpus=1)(_call)
        refs = [task.remote(fn, job, threads) for job in jobs]
        for ref in refs:
            try:
                yield ray.get(ref)
            except ray.exceptions.RayTaskError as exc:
                if isinstance(exc.cause, VPTwinError):  # bad input found by a task: one line, as locally
                    raise exc.cause from None
                raise
    finally:
        if started_here:
            ray.shutdown()
