"""Run a sweep point by point: serially, on a local process pool, or on dask.distributed.

>>> from hexopt.app.parallel import map_points
>>> map_points(abs_point, [-1, 2], workers=1, progress=False)           # doctest: +SKIP
[{'status': 'ok', 'value': 1}, {'status': 'ok', 'value': 2}]

One machine uses a :class:`concurrent.futures.ProcessPoolExecutor` (``spawn`` context, which
CasADi tolerates where ``fork`` of a process holding compiled functions may not); beyond one
machine the same sweep goes to any dask.distributed scheduler (for example one started by
dask-jobqueue) -- never a scheduler of our own (docs/design.md, Numerical methods).

A point is ``fn(item) -> dict``.  ``fn`` should catch its own errors and return
``{"status": "failed", "message": ...}``; an exception that escapes it anyway (or a worker
that dies) is recorded the same way, and the rest of the sweep goes on.  With a ``store``
every finished point is saved as soon as it arrives, and points whose keys are already in
the store are loaded instead of recomputed, so an interrupted sweep resumes where it
stopped.

With ``workers > 1`` the workers are spawned, i.e. they import the calling script afresh:
a script must keep its work under ``if __name__ == "__main__":`` (otherwise every worker
fails at start and all points are reported failed, without being stored).
"""

from __future__ import annotations

import multiprocessing
import os
import signal
import traceback
import uuid
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool

from hexopt.app.progress import PointProgress
from hexopt.errors import SchedulerError

FAILED = "failed"


def failed_point(message: str, **extra) -> dict:
    """The record of a point that produced no result."""
    return {"status": FAILED, "message": str(message), **extra}


def _exception_point(exc: BaseException, tb: str | None = None) -> dict:
    text = tb or "".join(traceback.format_exception(type(exc), exc, exc.__traceback__))
    return failed_point(f"{type(exc).__name__}: {exc}", traceback=text)


def _call(fn, item):
    """Run one point, turning an escaped exception into a failed record."""
    try:
        out = fn(item)
    except Exception as exc:  # the contract says fn must not raise: record, don't stop
        return _exception_point(exc)
    if not isinstance(out, dict):
        return failed_point(f"point function returned {type(out).__name__}, expected dict")
    return out


def _init_worker(warm):
    if warm is not None:
        warm()


class LocalPool:
    """Spawned worker processes kept for several :func:`map_points` calls.

    The workers start at construction, so their start-up (spawning, imports, ``warm``)
    overlaps whatever the caller does before its first :func:`map_points`, and a second
    call finds them warm.  Use it as a context manager: a normal exit waits for the
    workers to end; an exception (a Ctrl-C) kills them at once, as :func:`map_points` does.

    Parameters
    ----------
    workers : int
        Processes (>= 1).
    warm : callable, optional
        Run once in each worker at its start (picklable).
    """

    def __init__(self, workers: int, warm: Callable[[], None] | None = None):
        if int(workers) != workers or workers < 1:
            raise ValueError(f"workers = {workers!r}: a pool needs 1 or more")
        self.workers = int(workers)
        self.executor = ProcessPoolExecutor(max_workers=self.workers,
                                            mp_context=multiprocessing.get_context("spawn"),
                                            initializer=_init_worker, initargs=(warm,))
        # A Ctrl-C is the parent's to handle (it kills the workers): a worker spawned with
        # SIGINT blocked keeps it blocked, so a terminal's Ctrl-C, which reaches the whole
        # process group, prints no traceback of an idle worker.
        mask = getattr(signal, "pthread_sigmask", None)
        blocked = mask(signal.SIG_BLOCK, {signal.SIGINT}) if mask else None
        try:
            for _ in range(self.workers):  # a task per worker spawns them all now
                self.executor.submit(_init_worker, None)
        finally:
            if mask:
                mask(signal.SIG_SETMASK, blocked)

    def kill(self):
        """Stop the workers now (their points are lost; they write files atomically)."""
        for proc in list(getattr(self.executor, "_processes", {}).values()):  # no public API < 3.14
            proc.kill()
        self.executor.shutdown(wait=False, cancel_futures=True)

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb):
        if exc_type is None:
            self.executor.shutdown(wait=True)
        else:
            self.kill()
        return False


def map_points(fn: Callable[[object], dict], items: Iterable, *, keys: Sequence | None = None,
               workers: int = 1, scheduler=None, store=None, progress: bool = True,
               desc: str = "", warm: Callable[[], None] | None = None,
               pool: LocalPool | None = None,
               meanwhile: Callable[[], None] | None = None) -> list[dict]:
    """Evaluate ``fn`` on every item and return the results in input order.

    Parameters
    ----------
    fn : callable
        Picklable top-level function of one item returning a JSON-able dict.
    items : iterable
        The points (picklable).
    keys : sequence of str, optional
        One unique key per item naming it in ``store`` (default ``repr(item)``).
    workers : int
        1: run in this process; > 1: that many spawned worker processes.
    scheduler : str or distributed.Client, optional
        Address of a dask.distributed scheduler (``"tcp://host:8786"``) or a client;
        overrides ``workers``.
    store : object, optional
        Has ``done_keys() -> set``, ``load(key) -> dict`` and ``save(key, dict)``
        (:class:`hexopt.results.io.PointStore`).  Finished points are saved as they arrive and
        keys already there are loaded, not recomputed.
    progress : bool
        Show a progress bar on stderr.
    desc : str
        Label of the progress bar.
    warm : callable, optional
        Run once in each worker process before its first point (e.g. to load the
        compiled CasADi functions the points share).  Worker processes live for the
        whole sweep, so per-process caches (``model``, the gait NLPs) are built once per
        worker anyway.
    pool : LocalPool, optional
        Workers to use instead of ``workers`` new ones (and to leave running).
    meanwhile : callable, optional
        Work of the caller's that does not depend on the points, done in this process
        while the workers compute them (after the points here, without workers).

    Returns
    -------
    list of dict
        ``results[i]`` belongs to ``items[i]``.  A point whose ``fn`` raised, or whose
        worker died, is ``{"status": "failed", "message": ...}``.
    """
    items = list(items)
    keys = [repr(x) for x in items] if keys is None else [str(k) for k in keys]
    if len(keys) != len(items):
        raise ValueError(f"keys has {len(keys)} entries for {len(items)} items: need one per item")
    if len(set(keys)) != len(keys):
        raise ValueError("keys must be unique (they name the points in the store)")
    if int(workers) != workers or workers < 1:
        raise ValueError(f"workers = {workers!r}: need a whole number >= 1")
    results: list = [None] * len(items)
    done = set(store.done_keys()) if store is not None else set()
    todo = []
    for i, k in enumerate(keys):
        if k in done:
            results[i] = store.load(k)
        else:
            todo.append(i)
    bar = PointProgress(total=len(items), desc=desc or "points", enabled=progress)
    resumed = [r for r in results if r is not None]
    n_failed = sum(r.get("status") == FAILED for r in resumed)
    if len(resumed) > n_failed:
        bar.advance(ok=True, n=len(resumed) - n_failed)
    if n_failed:
        bar.advance(ok=False, n=n_failed)

    def record(i, result, save=True):
        results[i] = result
        if store is not None and save:
            store.save(keys[i], result)
        bar.advance(ok=result.get("status") != FAILED)

    try:
        if not todo:
            pass
        elif scheduler is not None:
            _run_dask(fn, items, keys, todo, scheduler, record, warm)
        elif pool is not None or (workers > 1 and len(todo) > 1):
            _run_pool(fn, items, todo, min(int(workers), len(todo)), record, warm, pool,
                      meanwhile)
            meanwhile = None
        else:
            _init_worker(warm)
            for i in todo:
                record(i, _call(fn, items[i]))
    finally:
        bar.close()
    if meanwhile is not None:
        meanwhile()
    return results


def map_all(fn: Callable[[object], dict], items: Iterable, *, keys: Sequence, what: str,
            **options) -> list[dict]:
    """:func:`map_points` for work that needs every point: the results, in input order, or
    a ``RuntimeError`` naming each failed point by its key (after all points have run).

    ``what`` names the work in the message; ``options`` go to :func:`map_points`.
    """
    keys = [str(k) for k in keys]
    results = map_points(fn, items, keys=keys, **options)
    failed = [f"{k}: {r.get('message', '')}" for k, r in zip(keys, results)
              if r.get("status") == FAILED]
    if failed:
        raise RuntimeError(f"{what}: {len(failed)} of {len(keys)} failed: " + "; ".join(failed))
    return results


def _run_pool(fn, items, todo, workers, record, warm, pool=None, meanwhile=None):
    own = pool is None
    pool = LocalPool(workers, warm) if own else pool
    try:
        try:
            pending = {pool.executor.submit(_call, fn, items[i]): i for i in todo}
        except BrokenProcessPool:  # a worker of the shared pool died in an earlier call
            own, pool = True, LocalPool(pool.workers, warm)
            pending = {pool.executor.submit(_call, fn, items[i]): i for i in todo}
        if meanwhile is not None:
            meanwhile()
        while pending:
            finished, _ = wait(pending, return_when=FIRST_COMPLETED)
            for fut in finished:
                i = pending.pop(fut)
                try:
                    record(i, fut.result())
                except BrokenProcessPool as exc:
                    # a dead worker says nothing about the point: don't store it, so that
                    # a resumed sweep tries it again
                    record(i, failed_point(f"worker process died: {exc}"), save=False)
                except Exception as exc:  # e.g. the result could not be unpickled
                    record(i, _exception_point(exc))
    except BaseException:
        # an interrupt (Ctrl-C, or SIGTERM: interrupt.remembered): stop the workers now.
        # Shutting down normally would wait for each to finish its point (minutes), and a
        # SIGTERM that only kills this process leaves them computing on their own.  They
        # are killed, not terminated: a worker inside a solve turns SIGTERM into an
        # interrupt of that point and would take the next one.  Their results are lost
        # anyway, and they write files atomically.
        pool.kill()
        raise
    if own:
        pool.executor.shutdown(wait=True)


#: Seconds to wait for a dask scheduler before giving up (``HEXOPT_SCHEDULER_TIMEOUT``).
SCHEDULER_TIMEOUT_S = 10.0


def connect(address: str, timeout_s: float | None = None):
    """A ``distributed.Client`` on the scheduler at ``address``.

    Raises
    ------
    SchedulerError
        If no scheduler answers within ``timeout_s`` (default :data:`SCHEDULER_TIMEOUT_S`,
        or ``HEXOPT_SCHEDULER_TIMEOUT`` [s]); the message names the address.
    """
    from distributed import Client
    if timeout_s is None:
        timeout_s = float(os.environ.get("HEXOPT_SCHEDULER_TIMEOUT", SCHEDULER_TIMEOUT_S))
    try:
        return Client(address, timeout=timeout_s)
    except (OSError, TimeoutError, ValueError, TypeError) as exc:
        raise SchedulerError(f"--scheduler {address}: no dask scheduler answered within "
                             f"{timeout_s:g} s ({type(exc).__name__}: {exc}); start one with "
                             f"'dask scheduler' or check the address") from None


def _run_dask(fn, items, keys, todo, scheduler, record, warm):
    try:
        from distributed import Client, as_completed
    except ImportError as exc:  # pragma: no cover - dask is a dependency
        raise ImportError('scheduler given but dask.distributed is missing: '
                          'pip install "dask[distributed]"') from exc
    own = not isinstance(scheduler, Client)
    client = connect(scheduler) if own else scheduler
    try:
        if warm is not None:
            client.run(_init_worker, warm)
        run = uuid.uuid4().hex[:12]  # dask keys must not collide with an earlier sweep's
        futures = {client.submit(_call, fn, items[i], pure=False,
                                 key=f"hexopt-point-{run}-{n}"): i for n, i in enumerate(todo)}
        for fut in as_completed(list(futures)):
            i = futures[fut]
            try:
                # result() also waits for a task whose worker died and that the scheduler
                # runs again elsewhere (seen with status "lost"/"pending", exception None)
                out = fut.result()
            except Exception as exc:  # the point raised, was cancelled, or killed workers
                tb = fut.traceback() if fut.status == "error" else None
                text = "".join(traceback.format_tb(tb)) if tb is not None else None
                record(i, _exception_point(exc, text), save=False)
            else:
                record(i, out)
            fut.release()
    finally:
        if own:
            client.close()
