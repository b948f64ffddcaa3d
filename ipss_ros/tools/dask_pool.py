# Copyright 2026 The ipss_ros Authors
#
# Licensed under the Apache License, Version 2.0 (the "License");
# you may not use this file except in compliance with the License.
# You may obtain a copy of the License at
#
#     http://www.apache.org/licenses/LICENSE-2.0
#
# Unless required by applicable law or agreed to in writing, software
# distributed under the License is distributed on an "AS IS" BASIS,
# WITHOUT WARRANTIES OR CONDITIONS OF ANY KIND, either express or implied.
# See the License for the specific language governing permissions and
# limitations under the License.

"""
Independent tasks on Dask distributed (or in-process), results as they finish, with a progress bar.

Shared by ``error_budget`` and ``campaign``:

* ``workers=0`` and no scheduler: every task in this process, in order (the serial reference);
* no scheduler: a :class:`distributed.LocalCluster` of ``workers`` worker *processes* (one thread
  each, so numpy/numba in a task do not compete with each other), scheduler and workers bound
  to 127.0.0.1, the dashboard off, the worker environment :data:`WORKER_ENVIRON`;
* ``scheduler='tcp://HOST:PORT'``: the workers of an existing cluster (``dask scheduler`` and
  ``dask worker tcp://HOST:PORT`` started by hand, see the README); they must be able to import
  this package (same venv or installation).

A task is a module-level function and its arguments (pickled to the workers); the result of a
task must not depend on where it ran — every random draw in this package's tasks comes from a
seed carried in the arguments.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
import logging
import os
import sys
from typing import Any, TypeVar

from ipss_ros.core.errors import ConfigError
from tqdm import tqdm

K = TypeVar('K')

#: Environment of the LocalCluster's worker processes: Dask's nanny default (one BLAS/OpenMP
#: thread per single-threaded worker) without its ``MALLOC_TRIM_THRESHOLD_=65536``. That
#: setting also freezes glibc's adaptive mmap threshold, so every numpy temporary above
#: 128 KiB is mapped and unmapped again; measured on a campaign run it costs 1.5x the CPU of
#: the same run in a plain process (`bench/bench_campaign.py`). Workers started by hand
#: get the same with ``DASK_DISTRIBUTED__NANNY__PRE_SPAWN_ENVIRON`` (README, "Dask").
WORKER_ENVIRON: dict[str, int] = {
    'OMP_NUM_THREADS': 1,
    'MKL_NUM_THREADS': 1,
    'OPENBLAS_NUM_THREADS': 1,
}

#: A worker environment variable that makes the runs slower (see :data:`WORKER_ENVIRON`).
SLOW_WORKER_VARIABLE = 'MALLOC_TRIM_THRESHOLD_'


def _worker_variable(name: str) -> str | None:
    """Return the value of the environment variable ``name`` in the process this runs in."""
    return os.environ.get(name)


class TaskPool:
    """Where tasks run (module docstring); made by :func:`task_pool`."""

    def __init__(self, client: Any | None, description: str) -> None:
        self._client = client
        self.description = description

    @property
    def distributed(self) -> bool:
        """Return True if tasks run on Dask workers."""
        return self._client is not None

    def n_workers(self) -> int:
        """Workers connected now (1 for the in-process pool)."""
        if self._client is None:
            return 1
        return len(self._client.scheduler_info(n_workers=-1)['workers'])

    def wait_for_workers(self, n: int, *, timeout_s: float = 300.0) -> None:
        """Block until ``n`` workers are connected (no-op in-process)."""
        if self._client is not None:
            self._client.wait_for_workers(n, timeout=timeout_s)

    def on_every_worker(self, fn: Callable[..., Any], *args: Any) -> None:
        """
        ``fn(*args)`` once in every connected worker.

        (in this process when in-process), e.g. to warm imports and compiled kernels before timing.
        """
        if self._client is None:
            fn(*args)
        else:
            self._client.run(fn, *args)

    def run(
        self,
        fn: Callable[..., Any],
        tasks: Sequence[tuple[K, tuple[Any, ...]]],
        *,
        progress: bool = True,
        label: str = 'tasks',
        done_before: int = 0,
    ) -> Iterator[tuple[K, Any]]:
        """
        ``fn(*args)`` for every ``(key, args)`` of ``tasks``.

        Yields ``(key, result)`` as each finishes.

        :param progress: show a tqdm bar on stderr.
        :param done_before: tasks finished in an earlier session (the bar starts there).
        """
        bar = tqdm(
            total=len(tasks) + done_before,
            initial=done_before,
            desc=label,
            unit='run',
            disable=not progress,
            file=sys.stderr,
            dynamic_ncols=True,
        )
        try:
            if self._client is None:
                for key, args in tasks:
                    result = fn(*args)
                    bar.update(1)
                    yield key, result
                return
            from distributed import as_completed

            futures = {
                self._client.submit(fn, *args, pure=False, key=f'{label}-{i}-{key}'): key
                for i, (key, args) in enumerate(tasks)
            }
            try:
                for future in as_completed(futures):
                    result = future.result()  # a task's exception is raised here, in the caller
                    bar.update(1)
                    yield futures[future], result
                    future.release()
            finally:
                self._client.cancel(list(futures))
        finally:
            bar.close()


@contextmanager
def task_pool(*, scheduler: str | None = None, workers: int = 2) -> Iterator[TaskPool]:
    """
    Return a :class:`TaskPool` (module docstring); a local cluster is shut down on exit.

    :param scheduler: ``tcp://HOST:PORT`` of a running Dask scheduler, or None.
    :param workers: worker processes of the local cluster; 0 = in this process.
    :raises ConfigError: ``workers`` < 0, or no scheduler answers at ``scheduler``.
    """
    if workers < 0:
        raise ConfigError('workers', f'must be >= 0, got {workers}')
    if scheduler is None and workers == 0:
        yield TaskPool(None, 'in-process (serial)')
        return
    from distributed import Client, LocalCluster

    if scheduler is not None:
        if not scheduler.startswith(('tcp://', 'tls://', 'inproc://')):
            raise ConfigError('scheduler', f'expected tcp://HOST:PORT, got {scheduler!r}')
        try:
            client = Client(scheduler, timeout=30)
        except OSError as err:
            raise ConfigError('scheduler', f'no Dask scheduler at {scheduler}: {err}') from None
        try:
            slow = sorted(
                addr
                for addr, value in client.run(_worker_variable, SLOW_WORKER_VARIABLE).items()
                if value is not None
            )
            if slow:
                logging.getLogger(__name__).warning(
                    "%d of the workers run with %s set (Dask's nanny default), which costs about "
                    '1.5x CPU per run here: '
                    'start them with DASK_DISTRIBUTED__NANNY__PRE_SPAWN_ENVIRON="%s" '
                    '(README, Dask)',
                    len(slow),
                    SLOW_WORKER_VARIABLE,
                    WORKER_ENVIRON,
                )
            yield TaskPool(
                client,
                f'Dask scheduler {scheduler} '
                f"({len(client.scheduler_info(n_workers=-1)['workers'])} workers)",
            )
        finally:
            client.close()
        return
    # dashboard off; the scheduler's HTTP routes (health, metrics) on a free loopback port
    import dask

    with dask.config.set({'distributed.nanny.pre-spawn-environ': WORKER_ENVIRON}):
        cluster = LocalCluster(
            n_workers=workers,
            threads_per_worker=1,
            processes=True,
            host='127.0.0.1',
            scheduler_port=0,
            dashboard_address=None,
            scheduler_kwargs={'dashboard_address': '127.0.0.1:0'},
            silence_logs=logging.ERROR,
        )
    try:
        client = Client(cluster)
        try:
            yield TaskPool(client, f'Dask LocalCluster, {workers} worker processes on 127.0.0.1')
        finally:
            client.close()
    finally:
        cluster.close()
