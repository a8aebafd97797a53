"""Where tasks run: a concurrent.futures executor, local or on a Dask cluster.

``processes``: a local ``ProcessPoolExecutor`` (forkserver, one task per worker at a time).
``dask``: a ``distributed.LocalCluster`` started here; ``tcp://HOST:PORT``: an existing Dask
scheduler. Both through Dask's own concurrent.futures interface (``Client.get_executor``), so
the code that submits tasks is the same for all three.

``TaskRunner`` adds what a plain executor lacks for long batches: a worker that dies
mid-task (killed, out of memory, a crash in native code) loses only its in-flight tasks,
which are resubmitted. A process pool breaks as a whole then (``BrokenProcessPool``), so it
is rebuilt; Dask replaces a lost worker and retries its task itself (up to the scheduler's
``allowed-failures``), then reports ``KilledWorker``, which is recorded as the task's error.
"""
from __future__ import annotations

import concurrent.futures as cf
import logging
import multiprocessing
import os
from concurrent.futures.process import BrokenProcessPool
from typing import Callable, Iterator

from rosam.core.errors import RosamError

SCHEDULERS = "processes, dask, tcp://HOST:PORT or tls://HOST:PORT"


def warn_plain_tcp(address: str, err=None) -> bool:
    """A ``tcp://`` scheduler that is not on this machine: whoever reaches it can run code on
    its workers and read the tasks. Said on stderr; TLS (``tls://`` with distributed's security
    settings, see the README) is the answer. True when warned."""
    import sys
    from urllib.parse import urlsplit

    from rosam.live.viewer_server import is_loopback

    if not address.startswith("tcp://"):
        return False
    host = urlsplit(address).hostname or ""
    if is_loopback(host):
        return False
    print(f"rosam: warning: the Dask scheduler {address} is reached over plain tcp:// (no TLS): anyone who "
          "can reach it can run code on its workers; use tls:// with distributed's security settings "
          "(README: On a cluster)", file=err or sys.stderr, flush=True)
    return True


def _single_threaded_worker() -> None:
    """Each worker runs one task on one core: numerical libraries must not start their own
    thread pools on top (2 workers x 2 BLAS threads on 2 cores is slower than 2 x 1). Runs
    before the first task is unpickled, so before numpy is imported in the worker."""
    from rosam.cli import single_threaded_numerics

    single_threaded_numerics()


class Pool:
    """A concurrent.futures executor and how to get a fresh one when it broke."""

    def __init__(self, scheduler: str = "processes", workers: int | None = None):
        if workers is not None and workers < 1:
            raise RosamError(f"--workers must be >= 1, got {workers}")
        self.scheduler = scheduler
        self.workers = max(1, workers or os.cpu_count() or 1)
        self.client = self.cluster = None
        self.resubmits_lost = scheduler == "processes"  # Dask retries lost tasks itself
        self.executor = self._open()

    def _open(self) -> cf.Executor:
        if self.scheduler == "processes":
            return cf.ProcessPoolExecutor(max_workers=self.workers, initializer=_single_threaded_worker,
                                          mp_context=multiprocessing.get_context("forkserver"))
        if self.scheduler == "dask" or self.scheduler.startswith(("tcp://", "tls://")):
            try:
                from distributed import Client, LocalCluster
            except ImportError:
                raise RosamError("--scheduler dask needs dask.distributed: pip install 'rosam[bench]'") from None
            if self.scheduler == "dask":
                # Loopback only, and no dashboard: dashboard_address=None alone still started the
                # scheduler's HTTP server on 8787; any local client of a reachable scheduler can
                # run code on its workers.
                self.cluster = LocalCluster(n_workers=self.workers, threads_per_worker=1, processes=True,
                                            host="127.0.0.1", dashboard_address=None,
                                            scheduler_kwargs={"dashboard": False,
                                                              "dashboard_address": "127.0.0.1:0"},
                                            silence_logs=logging.ERROR)
                self.client = Client(self.cluster)
            else:
                warn_plain_tcp(self.scheduler)
                try:
                    self.client = Client(self.scheduler, timeout="10s")
                except OSError as e:
                    raise RosamError(f"cannot reach the Dask scheduler at {self.scheduler}: {e}") from None
                self.workers = max(1, len(self.client.scheduler_info().get("workers", {})))
            # pure=False: two equal tasks (a rerun after a loss) must both run, not share a key.
            return self.client.get_executor(pure=False)
        raise RosamError(f"unknown scheduler '{self.scheduler}'; use {SCHEDULERS}")

    def lost(self, error: BaseException) -> bool:
        """Did this task fail because its worker went away (rather than by its own error)?"""
        if isinstance(error, BrokenProcessPool):
            return True
        try:
            from distributed import KilledWorker
        except ImportError:
            return False
        return isinstance(error, KilledWorker)

    def rebuild(self) -> None:
        if self.scheduler == "processes":
            self.executor.shutdown(wait=False, cancel_futures=True)
            self.executor = self._open()

    def close(self) -> None:
        if self.client is None:
            self.executor.shutdown(wait=True, cancel_futures=True)
        else:
            self.executor.shutdown(wait=False)  # cancels what is left on the cluster
            self.client.close()
        if self.cluster is not None:
            self.cluster.close()

    def __enter__(self) -> "Pool":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class TaskRunner:
    """Submit calls on a ``Pool`` and collect them as they finish, resubmitting those whose
    worker was lost (up to ``max_attempts`` runs each). ``on_lost(payload, error)`` turns a
    call that could not be completed into a result so the batch still ends."""

    def __init__(self, pool: Pool, on_lost: Callable, max_attempts: int = 3):
        self.pool, self.on_lost, self.max_attempts = pool, on_lost, max_attempts
        self.pending: dict[cf.Future, tuple] = {}  # future -> (fn, payload, tag, attempts)
        self.retried = 0

    def submit(self, fn: Callable, payload, tag=None, attempts: int = 0) -> None:
        future = self.pool.executor.submit(fn, payload)
        self.pending[future] = (fn, payload, tag, attempts)

    def __len__(self) -> int:
        return len(self.pending)

    def cancel_waiting(self) -> int:
        """Cancel the calls that have not started; returns how many."""
        n = 0
        for f in list(self.pending):
            if f.cancel():
                del self.pending[f]
                n += 1
        return n

    def completed(self) -> Iterator[tuple]:
        """(tag, result) for every call as it finishes, until none is in flight (calls
        submitted while iterating are included)."""
        while self.pending:
            done, _ = cf.wait(list(self.pending), return_when=cf.FIRST_COMPLETED)
            lost = []
            for f in done:
                fn, payload, tag, attempts = self.pending.pop(f)
                if f.cancelled():
                    continue
                error = f.exception()
                if error is None:
                    yield tag, f.result()
                elif self.pool.lost(error) and self.pool.resubmits_lost and attempts + 1 < self.max_attempts:
                    lost.append((fn, payload, tag, attempts + 1))
                elif self.pool.lost(error):
                    yield tag, self.on_lost(payload, f"worker lost {attempts + 1} time(s): {error!r}")
                else:
                    yield tag, self.on_lost(payload, f"{type(error).__name__}: {error}")
            if lost:
                yield from self._resubmit(lost)

    def _resubmit(self, lost: list[tuple]) -> Iterator[tuple]:
        # A broken process pool fails every call it held, finished or not: all of them go to
        # the new pool (the still-pending ones come back as lost too and join them).
        still = [(f, *v) for f, v in self.pending.items()]
        for f, fn, payload, tag, attempts in still:
            if f.done() and not f.cancelled() and f.exception() is None:
                yield tag, f.result()
                del self.pending[f]
        requeue = [(fn, p, tag, a) for f, fn, p, tag, a in still if f in self.pending]
        self.pending.clear()
        self.pool.rebuild()
        self.retried += len(lost)
        for fn, payload, tag, attempts in lost + requeue:
            self.submit(fn, payload, tag, attempts)
