"""Where a sweep's independent tasks run: this machine's processes, or a Ray cluster.

    run_tasks(fn, items, jobs=2)                               # local: a spawn Pool of `jobs` processes
    run_tasks(fn, items, jobs=2, executor="ray")               # a Ray cluster of `jobs` CPUs, started and stopped here
    run_tasks(fn, items, executor="ray", address="HOST:6379")  # an existing cluster (`ray start --head`)

`fn(item)` must be a module-level function whose result pickles; results come back in completion order
(callers sort them), one progress bar for both executors. With Ray each item is one task of one CPU;
the workers see the driver's SYNTELEOP_* settings (the Drake models folder, the shared data) through
the job's runtime environment, so on a cluster of several machines those paths must exist on every
node, as the project must be installed there (README, "Sweeps on a Ray cluster"). Ray is the optional
`cluster` extra and is imported only here, only for `executor="ray"`.

The local pool's workers and Ray's (through the job's env_vars) preload mimalloc as their C allocator
(tools/allocator.py); `jobs=1` runs in this process, with the allocator it was started with. The results are
the same bits.
"""

from __future__ import annotations

import logging
import os
import socket
import sys
from collections.abc import Callable, Iterable, Iterator
from typing import Any

from .allocator import allocator_problem, environment, preload_env, worker_preload

EXECUTORS = ("local", "ray")
# Settings a worker needs to find what the driver finds (synteleop.drake_models, synteleop.shared, channels).
FORWARDED_ENV_PREFIX = "SYNTELEOP_"
WORKER_RETRIES = 2


def run_tasks(
    fn: Callable[[Any], Any],
    items: Iterable[Any],
    *,
    jobs: int = 1,
    executor: str = "local",
    address: str | None = None,
    desc: str = "tasks",
    unit: str = "task",
) -> list[Any]:
    """fn over items on the executor, with a progress bar on stderr; the results in completion order."""
    from tqdm import tqdm

    items = list(items)
    problem = options_problem(executor, address, probe=False)
    if problem:
        raise ValueError(problem)
    run = _ray if executor == "ray" else _local
    results = []
    with tqdm(total=len(items), unit=unit, desc=desc, file=sys.stderr) as bar:
        for result in run(fn, items, jobs, address):
            results.append(result)
            bar.update()
    return results


def options_problem(executor: str, address: str | None, *, probe: bool = True) -> str:
    """Why these options cannot run ("" when they can): an unknown executor, an address without Ray, an unknown
    SYNTELEOP_ALLOCATOR; with `probe`, also Ray not installed and an address where no cluster answers."""
    import importlib.util

    if executor not in EXECUTORS:
        return f"unknown executor {executor!r}; use one of {list(EXECUTORS)}"
    if address and executor != "ray":
        return "--address is for --executor ray"
    if problem := allocator_problem():
        return problem
    if not probe:
        return ""
    if executor == "ray" and importlib.util.find_spec("ray") is None:
        return "--executor ray needs Ray: pip install 'synergy-teleop[cluster]' (make install has it)"
    return unreachable(address) if address else ""


def unreachable(address: str, timeout_s: float = 5.0) -> str:
    """Why a Ray cluster at HOST:PORT cannot be reached ("" when its port answers, or for "auto"), so a
    wrong --address is one line before any trial rather than Ray's retries for minutes."""
    if address == "auto":
        return ""
    host, sep, port = address.rpartition(":")
    if not sep or not host or not port.isdigit():
        return f"--address {address!r}: expected HOST:PORT (the address `ray start --head` printed) or auto"
    try:
        with socket.create_connection((host, int(port)), timeout=timeout_s):
            return ""
    except OSError as exc:
        return f"--address {address}: no Ray cluster answers there ({exc.strerror or exc}); start one with `ray start --head`"


def quiet_worker() -> None:
    """Warnings and worse only, in a worker process (Drake's and ours)."""
    logging.getLogger().setLevel(logging.WARNING)
    logging.getLogger("drake").setLevel(logging.WARNING)


def _local(fn, items: list, jobs: int, _address) -> Iterator[Any]:
    if jobs <= 1:
        yield from map(fn, items)
        return
    import multiprocessing as mp

    with environment(preload_env(worker_preload())):
        pool = mp.get_context("spawn").Pool(jobs, initializer=quiet_worker)
    with pool:
        yield from pool.imap_unordered(fn, items, chunksize=1)


def forwarded_env() -> dict[str, str]:
    """The driver's SYNTELEOP_* environment, for the workers."""
    return {k: v for k, v in os.environ.items() if k.startswith(FORWARDED_ENV_PREFIX)}


def _ray(fn, items: list, jobs: int, address: str | None) -> Iterator[Any]:
    try:
        import ray
    except ImportError:
        raise RuntimeError(
            "--executor ray needs Ray: pip install 'synergy-teleop[cluster]' (make install has it)"
        ) from None
    if ray.is_initialized():
        raise RuntimeError("Ray is already initialised in this process; run_tasks starts and stops its own")
    start_local = not address
    ray.init(
        address=address or "local",  # "local": always a new Ray of our own, never one found running
        num_cpus=max(1, jobs) if start_local else None,
        include_dashboard=False,
        log_to_driver=False,
        logging_level=logging.WARNING,
        # Ray sets a job's env_vars before it starts the job's workers, so they preload the library at the
        # driver's path; on a node without it there, ld.so warns and the worker keeps its allocator.
        runtime_env={"env_vars": forwarded_env() | preload_env(worker_preload())},
    )
    try:
        # A task whose worker dies (out of memory, a lost node) runs again, up to WORKER_RETRIES times: the
        # tasks are deterministic. An exception the task raises is not retried; it reaches the driver.
        task = ray.remote(num_cpus=1, max_retries=WORKER_RETRIES)(_in_worker)
        pending = [task.remote(fn, item) for item in items]
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            yield ray.get(done[0])
    finally:
        ray.shutdown()


def _in_worker(fn, item):
    quiet_worker()
    return fn(item)
