"""Where a campaign's worlds run: a local process pool, or an existing distributed engine.

Every engine runs the same task, :func:`coaa_offboard.bench.campaign.run_world`, on jobs
``(seed, index, options)``; a world's row depends on the job alone, so the engines give the
same rows and differ only in speed. Rows come back in completion order.

- ``pool``: :class:`concurrent.futures.ProcessPoolExecutor`, one worker process per core by
  default. Needs nothing beyond the package.
- ``dask``: Dask distributed (``pip install -e ".[cluster]"``). Without an address a
  ``LocalCluster`` of worker processes on 127.0.0.1, dashboard off, is started and stopped;
  with ``address`` (``tcp://scheduler:8786``) the jobs go to that running cluster, whose
  workers must have this package installed.
- ``ray``: Ray (not in the extra; kept for the measurement in docs/campaign.md). Without an
  address a local Ray on 127.0.0.1, dashboard off; with one, ``ray.init(address=...)``.
"""

from __future__ import annotations

import importlib
import logging
import os
from collections.abc import Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from typing import Any

from coaa_offboard.bench.campaign import CampaignOptions, run_world
from coaa_offboard.errors import ConfigError

Job = tuple[int, int, CampaignOptions]

ENGINES = ("pool", "dask")
"""Engines ``coaa-bench campaign --engine`` offers (``ray`` is measured, not offered)."""


def default_workers() -> int:
    """One worker per core this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


def run_jobs(
    jobs: Sequence[Job], engine: str, workers: int, address: str | None = None
) -> Iterator[dict[str, Any]]:
    """Run ``jobs`` on ``engine``; yield each world's row as it completes.

    Raises
    ------
    ConfigError
        An unknown engine, an address given to the pool, or a cluster engine that is not
        installed (the message says which extra to install).
    """
    if engine == "pool":
        if address is not None:
            raise ConfigError("--address is for a cluster engine (--engine dask), not the pool")
        return _run_pool(jobs, workers)
    if engine == "dask":
        return _run_dask(jobs, workers, address)
    if engine == "ray":
        return _run_ray(jobs, workers, address)
    raise ConfigError(f"engine must be one of {(*ENGINES, 'ray')}, got {engine!r}")


def _run_pool(jobs: Sequence[Job], workers: int) -> Iterator[dict[str, Any]]:
    if workers == 1 or len(jobs) <= 1:
        for job in jobs:
            yield run_world(job)
        return
    with ProcessPoolExecutor(max_workers=min(workers, len(jobs))) as pool:
        futures = [pool.submit(run_world, job) for job in jobs]
        for fut in as_completed(futures):
            yield fut.result()


def _missing(engine: str, package: str) -> ConfigError:
    return ConfigError(
        f'--engine {engine} needs {package}: pip install -e ".[cluster]" (or {package})'
    )


def _run_dask(jobs: Sequence[Job], workers: int, address: str | None) -> Iterator[dict[str, Any]]:
    try:  # an optional extra: imported by name, typed Any (it may not be installed)
        distributed: Any = importlib.import_module("distributed")
    except ImportError as exc:
        raise _missing("dask", "distributed") from exc
    dask: Any = importlib.import_module("dask")
    # Worker processes import numpy, numba and the planner; on a loaded machine that can
    # exceed Dask's 30 s connect/tcp timeouts.
    with dask.config.set(DASK_TIMEOUTS):
        yield from _dask_session(distributed, jobs, workers, address)


DASK_TIMEOUTS = {
    "distributed.comm.timeouts.connect": "120s",
    "distributed.comm.timeouts.tcp": "120s",
}
"""Dask settings for a campaign (the defaults are 30 s)."""


def _dask_session(
    distributed: Any, jobs: Sequence[Job], workers: int, address: str | None
) -> Iterator[dict[str, Any]]:
    cluster = None
    if address is None:
        cluster = distributed.LocalCluster(
            n_workers=workers,
            threads_per_worker=1,
            processes=True,
            host="127.0.0.1",
            dashboard_address=None,
            worker_dashboard_address=None,
            silence_logs=logging.ERROR,
        )
        client = distributed.Client(cluster)
    else:
        try:
            client = distributed.Client(address, timeout=30)
        except (OSError, TimeoutError) as exc:
            raise ConfigError(f"--address {address}: cannot reach a Dask scheduler: {exc}") from exc
    try:
        futures = client.map(run_world, list(jobs), pure=False)
        for fut in distributed.as_completed(futures):
            row: dict[str, Any] = fut.result()
            yield row
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def _run_ray(jobs: Sequence[Job], workers: int, address: str | None) -> Iterator[dict[str, Any]]:
    try:
        ray: Any = importlib.import_module("ray")
    except ImportError as exc:
        raise _missing("ray", "ray") from exc
    if address is None:
        ray.init(
            num_cpus=workers,
            include_dashboard=False,
            _node_ip_address="127.0.0.1",
            log_to_driver=False,
        )
    else:
        ray.init(address=address, log_to_driver=False)
    try:
        task = ray.remote(num_cpus=1)(run_world)
        pending = [task.remote(job) for job in jobs]
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            row: dict[str, Any] = ray.get(done[0])
            yield row
    finally:
        ray.shutdown()
