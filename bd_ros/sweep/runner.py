"""Running a sweep's batches: in this process, on a local process pool, or on a Dask cluster.

The points are cut into batches of a fixed size (the spec's ``batch_size``, or one that
depends on the model only), so a batch is computed the same way whichever executor runs it and
however many workers there are: the three executors give identical tables. Finished batches go
to the :class:`~bd_ros.sweep.store.ResultStore` as they arrive; points already stored are not
computed again.

- :class:`SerialExecutor`: one batch after another in this process.
- :class:`PoolExecutor`: ``concurrent.futures.ProcessPoolExecutor`` (forkserver); when a
  worker process dies (killed, out of memory) the pool breaks, and the batches not yet back
  are resubmitted to a new pool.
- :class:`DaskExecutor`: a ``dask.distributed`` client of a running scheduler; the scheduler
  reruns the batches of a worker that died on the others.
"""
from __future__ import annotations

import concurrent.futures as cf
import multiprocessing as mp
import os
from typing import Iterator, Sequence

import numpy as np

from bd_ros.extras import require

from .evaluate import Problem, compute_batch

__all__ = ['Batch', 'make_batches', 'default_batch_size', 'SerialExecutor', 'PoolExecutor',
           'DaskExecutor', 'run_batch', 'default_workers']

#: Averaged points per batch: large enough that numpy, not Python, sets the pace.
AVERAGED_BATCH = 4096
#: Pool breaks (a worker died) tolerated in a row without a batch finishing in between.
MAX_POOL_RESTARTS = 3

Batch = tuple   # (problem, index array, {name: values})


def default_workers() -> int:
    """Every core this process may use."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:          # not on Linux
        return os.cpu_count() or 1


def default_batch_size(model: str) -> int:
    """Points per batch: vectorized batches for the averaged models, one point per batch
    (one full-model run) otherwise."""
    return AVERAGED_BATCH if model in ('averaged', 'printed') else 1


def make_batches(problem: Problem, columns: dict[str, np.ndarray], todo: np.ndarray,
                 batch_size: int) -> list[Batch]:
    """The batches holding the points ``todo``: points ``[k*size, (k+1)*size)`` make batch
    ``k``, whichever of them are still to do."""
    todo = np.sort(np.asarray(todo, dtype=np.int64))
    keys = todo // batch_size
    groups = np.split(todo, np.flatnonzero(np.diff(keys)) + 1) if todo.size else []
    out = []
    for idx in groups:
        out.append((problem, idx, {name: col[idx] for name, col in columns.items()}))
    return out


def run_batch(batch: Batch) -> dict[str, np.ndarray]:
    """Compute one batch (the function every executor runs)."""
    problem, index, columns = batch
    return compute_batch(problem, index, columns)


def _result(future, batch: Batch) -> dict[str, np.ndarray]:
    """A finished batch's rows; a batch that raised (a bug, a worker without bd_ros, a task
    Dask gave up on) as a ``RuntimeError`` naming its points."""
    try:
        return future.result()
    except cf.process.BrokenProcessPool:
        raise
    except Exception as exc:        # noqa: BLE001 - reported in one line, not a traceback
        index = batch[1]
        raise RuntimeError(f'the batch of points {int(index[0])}..{int(index[-1])} failed on '
                           f'a worker: {type(exc).__name__}: {" ".join(str(exc).split())}'
                           ) from exc


class SerialExecutor:
    """Batches one after another in this process."""

    name = 'serial'
    workers = 1

    def run(self, batches: Sequence[Batch]) -> Iterator[dict[str, np.ndarray]]:
        for b in batches:
            yield run_batch(b)

    def close(self) -> None:
        pass


class PoolExecutor:
    """A local pool of ``workers`` processes that survives the death of a worker."""

    name = 'pool'

    def __init__(self, workers: int):
        self.workers = workers
        self._pool: cf.ProcessPoolExecutor | None = None
        self.restarts = 0

    def _new_pool(self) -> cf.ProcessPoolExecutor:
        # forkserver: workers forked from a clean server process that imported the model
        # once (not from this process, whose threads a fork would copy mid-state).
        ctx = mp.get_context('forkserver')
        ctx.set_forkserver_preload(['bd_ros.sweep.evaluate'])
        return cf.ProcessPoolExecutor(max_workers=self.workers, mp_context=ctx)

    def run(self, batches: Sequence[Batch]) -> Iterator[dict[str, np.ndarray]]:
        left = dict(enumerate(batches))
        breaks = 0
        try:
            while left:
                self._pool = self._new_pool()
                futures = {self._pool.submit(run_batch, b): k for k, b in left.items()}
                try:
                    for fut in cf.as_completed(futures):
                        result = _result(fut, left[futures[fut]])
                        del left[futures[fut]]
                        breaks = 0
                        yield result
                except cf.process.BrokenProcessPool:
                    # A worker died: this pool is unusable. Batches that finished meanwhile
                    # are kept; the others go to a new pool.
                    for fut, k in futures.items():
                        if (k in left and fut.done() and not fut.cancelled()
                                and fut.exception() is None):
                            del left[k]
                            yield fut.result()
                    breaks += 1
                    self.restarts += 1
                    self._pool.shutdown(wait=False, cancel_futures=True)
                    if breaks > MAX_POOL_RESTARTS:
                        raise RuntimeError(f'the local pool broke {breaks} times in a row (a '
                                           f'worker process died each time): giving up with '
                                           f'{len(left)} batch(es) left') from None
        finally:
            self.close()

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None


class DaskExecutor:
    """A running Dask cluster at ``address`` (``tcp://host:8786``).

    The workers need this package importable (``pip install`` it where they run).
    """

    name = 'dask'

    def __init__(self, address: str, connect_timeout_s: float = 10.0):
        require('distributed', 'sweep', 'bd-sweep --dask')
        from distributed import Client
        try:
            self.client = Client(address, timeout=f'{connect_timeout_s}s')
        except (OSError, TimeoutError) as exc:
            raise ConnectionError(f'cannot reach the Dask scheduler at {address}: '
                                  f'{" ".join(str(exc).split())}') from None
        self.address = address
        self.workers = len(self.client.scheduler_info().get('workers', {}))

    def run(self, batches: Sequence[Batch]) -> Iterator[dict[str, np.ndarray]]:
        from distributed import as_completed
        futures = {self.client.submit(run_batch, b, pure=False, retries=2): b for b in batches}
        try:
            for fut in as_completed(list(futures)):
                yield _result(fut, futures[fut])
                fut.release()
        finally:
            self.client.cancel([f for f in futures if not f.done()])

    def close(self) -> None:
        self.client.close()
