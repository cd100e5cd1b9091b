"""Run a scan (``hexopt scan FILE``): batches of samples in this process, on local worker
processes, or on a dask.distributed scheduler; rows streamed to Parquet; resumable.

>>> from hexopt.app.scan_problem import load_scan
>>> summary = run_scan(load_scan("problems/scan_map.yaml"), "results/scan_map")  # doctest: +SKIP

Work goes out in batches (:class:`~hexopt.analysis.scan.BatchTask`, ``run.batch_size``
samples) and at most ``workers x run.in_flight_per_worker`` batches are submitted at any
time, so a scan of 10^6 samples never puts more than a handful of tasks on a scheduler; the
next batch is submitted when one finishes.  Each finished batch is written at once
(:class:`~hexopt.app.scan_store.ScanStore`), by this process only, and only once.

A lost worker: dask recomputes the batches that were on it elsewhere (its results never
reached us, so nothing is written twice); a local process pool that breaks is rebuilt and
its unfinished batches are submitted again, up to :data:`MAX_POOL_RESTARTS` times.  A batch
is a pure function of its samples (:func:`~hexopt.analysis.scan.solve_batch`), so a
recomputed batch gives the same rows.
"""

from __future__ import annotations

import logging
import math
import multiprocessing
import time
import uuid
from collections import deque
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hexopt.analysis.global_indices import complete_blocks, sobol_indices
from hexopt.analysis.scan import BatchTask, nominal_gait, solve_batch
from hexopt.app.parallel import connect
from hexopt.app.progress import PointProgress
from hexopt.app.scan_store import SCAN_FILE, ScanStore, rows_table
from hexopt.errors import SolveError
from hexopt.params import LAYOUT
from hexopt.results.io import write_json_atomic
from hexopt.results.records import SampleReason

__all__ = ["run_scan", "ScanSummary", "summarise", "MAX_POOL_RESTARTS"]

log = logging.getLogger(__name__)

#: Times a broken local process pool is rebuilt before the scan gives up.
MAX_POOL_RESTARTS = 3
SUMMARY_FILE = "summary.json"


@dataclass(frozen=True)
class ScanSummary:
    """What a scan found (also written to ``summary.json``).

    Attributes
    ----------
    n_samples, n_success, n_stable : int
    reasons : dict
        Count of rows per :class:`~hexopt.results.records.SampleReason` value.
    stable_fraction : float
        Stable rows / all rows [-] (a row without a gait is not stable).
    stable_fraction_of_gaits : float
        Stable rows / rows with a gait [-].
    margin, mean_speed : dict
        ``min``, ``median``, ``max`` over the rows with a gait [-], [m/s].
    indices : dict
        Output name -> :meth:`~hexopt.analysis.global_indices.IndexTable.to_dict` (empty
        unless the scan asks for Sobol' indices).
    time_s : float
        Wall time of the run [s] (of this invocation, resumed batches not counted).
    solved_here : int
        Samples solved by this invocation (the others were resumed from disk).
    files : dict
        What was written, by role.
    """

    n_samples: int
    n_success: int
    n_stable: int
    reasons: dict
    stable_fraction: float
    stable_fraction_of_gaits: float
    margin: dict
    mean_speed: dict
    indices: dict
    time_s: float
    solved_here: int
    files: dict

    def to_dict(self) -> dict:
        return dict(self.__dict__)


def _batches(n: int, size: int):
    return [(b, b * size, min(n, (b + 1) * size)) for b in range(math.ceil(n / size))]


def _run_local(tasks, results_cb):
    for b, task in tasks:
        results_cb(b, solve_batch(task))


class _Queue:
    """Batches to submit: a lazy iterator of ``(batch, task)`` (so 10^6 samples are never
    all in memory as tasks), with batches to run again going first."""

    def __init__(self, tasks):
        self._it, self.again = iter(tasks), deque()
        self._next = next(self._it, None)

    def __bool__(self):
        return bool(self.again) or self._next is not None

    def pop(self):
        if self.again:
            return self.again.popleft()
        item, self._next = self._next, next(self._it, None)
        return item


def _run_pool(tasks, results_cb, workers, in_flight):
    ctx = multiprocessing.get_context("spawn")
    queue = _Queue(tasks)
    restarts = 0
    while queue:
        lost = []
        with ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as pool:
            pending = {}
            try:
                while queue or pending:
                    while queue and not lost and len(pending) < workers * in_flight:
                        b, task = queue.pop()
                        try:
                            pending[pool.submit(solve_batch, task)] = (b, task)
                        except BrokenProcessPool:  # broke before a future told us
                            lost.append((b, task))
                    if not pending:
                        break
                    finished, _ = wait(pending, return_when=FIRST_COMPLETED)
                    for fut in finished:
                        b, task = pending.pop(fut)
                        try:
                            rows = fut.result()
                        except BrokenProcessPool:
                            lost.append((b, task))
                            continue
                        results_cb(b, rows)
            except BaseException:
                for fut in pending:
                    fut.cancel()
                raise
        if lost:
            restarts += 1
            if restarts > MAX_POOL_RESTARTS:
                raise SolveError(f"the local worker pool broke {restarts} times; "
                                 f"batches {sorted(b for b, _ in lost)} and later not solved")
            log.warning("a worker process died: %d batches submitted again", len(lost))
            queue.again.extend(sorted(lost, key=lambda x: x[0]))


def _run_dask(tasks, results_cb, scheduler, in_flight):
    from distributed import Client, as_completed
    own = not isinstance(scheduler, Client)
    client = connect(scheduler) if own else scheduler
    live = {}
    try:
        def limit():  # workers may come and go (an adaptive cluster): ask each time
            return max(1, sum(client.nthreads().values())) * in_flight

        run = uuid.uuid4().hex[:12]  # keys must not collide with an earlier run's
        queue, ac = _Queue(tasks), as_completed()

        def submit():
            b, task = queue.pop()
            # a lost worker's tasks are recomputed by the scheduler; retries covers errors
            fut = client.submit(solve_batch, task, key=f"hexopt-scan-{run}-{b}", pure=False,
                                retries=2)
            live[fut.key] = (b, fut)
            ac.add(fut)

        while queue and len(live) < limit():
            submit()
        for fut in ac:
            b, _ = live.pop(fut.key)
            try:
                rows = fut.result()
            except Exception as err:  # failed even after retries (e.g. workers kept dying)
                raise SolveError(f"batch {b} failed on the dask cluster: {type(err).__name__}: "
                                 f"{err}; the finished batches are saved, rerun with --resume") \
                    from None
            fut.release()
            results_cb(b, rows)
            while queue and len(live) < limit():
                submit()
    except BaseException:
        if live:
            client.cancel([f for _, f in live.values()])
        raise
    finally:
        if own:
            client.close()


def _stats(x) -> dict:
    x = np.asarray(x, float)
    x = x[np.isfinite(x)]
    if not x.size:
        return {"min": None, "median": None, "max": None}
    return {"min": float(x.min()), "median": float(np.median(x)), "max": float(x.max())}


def summarise(scan, path, *, time_s=0.0, solved_here=0, files=None) -> ScanSummary:
    """The :class:`ScanSummary` of a scan's Parquet file ``path`` (reads a few columns)."""
    import pyarrow.parquet as pq
    t = pq.read_table(path, columns=["sample", "reason", "margin", "mean_speed", "stable",
                                     "spectral_radius", "stride_period"])
    n = t.num_rows
    reasons = {r.value: 0 for r in SampleReason}
    for r in t.column("reason").to_pylist():
        reasons[r] += 1
    stable = np.asarray(t.column("stable").to_numpy(zero_copy_only=False), bool)
    n_ok = reasons[SampleReason.FOUND.value]
    indices = {}
    if scan.indices.sobol:
        d = len(scan.names)
        order = np.argsort(t.column("sample").to_numpy())
        outputs = {k: np.asarray(t.column(k).to_numpy(zero_copy_only=False), float)[order]
                   for k in scan.indices.outputs}
        keep = complete_blocks(outputs.get("margin", np.asarray(
            t.column("margin").to_numpy(), float)[order]), d)
        for k, y in outputs.items():
            if k == "stable":  # 0/1 for every row: a failed row is not stable
                y, k_keep = np.nan_to_num(y, nan=0.0), np.ones(keep.size, bool)
            else:
                k_keep = keep
            indices[k] = sobol_indices(y, scan.names, k, keep=k_keep,
                                       num_resamples=scan.indices.num_resamples,
                                       conf_level=scan.indices.conf_level,
                                       seed=scan.sampler.seed).to_dict()
    return ScanSummary(n_samples=n, n_success=n_ok, n_stable=int(stable.sum()), reasons=reasons,
                       stable_fraction=float(stable.sum() / n) if n else float("nan"),
                       stable_fraction_of_gaits=float(stable.sum() / n_ok) if n_ok else float("nan"),
                       margin=_stats(t.column("margin").to_numpy()),
                       mean_speed=_stats(t.column("mean_speed").to_numpy()), indices=indices,
                       time_s=float(time_s), solved_here=int(solved_here), files=files or {})


def run_scan(scan, out_dir, *, workers: int = 1, scheduler=None, resume: bool = False,
             progress: bool = True, figures: bool | None = None) -> ScanSummary:
    """Solve every sample of ``scan`` and write ``scan.parquet``, ``summary.json`` and the
    figures into ``out_dir``.

    Parameters
    ----------
    scan : ScanProblem
    out_dir : str or Path
    workers : int
        1: this process; > 1: that many spawned local processes.
    scheduler : str or distributed.Client, optional
        A dask.distributed scheduler address (``tcp://host:8786``) or client; overrides
        ``workers``.
    resume : bool
        Keep the batches an interrupted run of the same scan file wrote (another scan
        file's batches: :class:`~hexopt.results.io.PointStoreMismatch`).
    progress : bool
        A progress bar of samples on stderr.
    figures : bool, optional
        Override ``scan.figures.enabled``.

    Raises
    ------
    SolveError
        If the nominal design has no gait (nothing to continue from).
    KeyboardInterrupt
        Ctrl-C; every finished batch is on disk (``--resume`` continues).
    """
    t0 = time.perf_counter()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    setup = scan.setup()
    nom = nominal_gait(setup.params, setup.design, setup.options)
    if not nom.success:
        raise SolveError(f"the nominal design (V_des = {setup.design.V_des:g} m/s, f = "
                         f"{setup.design.f_hz:g} Hz) has no gait to continue from: {nom.message}")
    store = ScanStore(out, scan.fingerprint()).open(resume)
    samples = scan.samples()
    n = samples.shape[0]
    batches = _batches(n, scan.run.batch_size)
    done = store.done({b: (a, z - a) for b, a, z in batches}) if resume else set()
    for name, why in sorted(store.rejected.items()):
        log.warning("%s: %s; solving it again", store.root / name, why)
    units = {name: LAYOUT.unit(name) for name in scan.names}
    bar = PointProgress(total=n, desc=f"scan {scan.name}", enabled=progress)
    n_resumed = sum(z - a for b, a, z in batches if b in done)
    if n_resumed:
        bar.advance(ok=True, n=n_resumed)
    solved = {"n": 0}

    def tasks():
        for b, a, z in batches:
            if b not in done:
                yield b, BatchTask(setup, a, tuple(map(tuple, samples[a:z].tolist())))

    def finished(b, rows):
        store.save(b, batches[b][1], rows_table(rows, scan.names, units))
        ok = sum(r.success for r in rows)
        solved["n"] += len(rows)
        if ok:
            bar.advance(ok=True, n=ok)
        if len(rows) - ok:
            bar.advance(ok=False, n=len(rows) - ok)

    try:
        if scheduler is not None:
            _run_dask(tasks(), finished, scheduler, scan.run.in_flight_per_worker)
        elif workers > 1 and len(batches) - len(done) > 1:
            _run_pool(tasks(), finished, int(workers), scan.run.in_flight_per_worker)
        else:
            _run_local(tasks(), finished)
    finally:
        bar.close()
    path = store.combine([b for b, _, _ in batches])
    files = {"rows": SCAN_FILE, "summary": SUMMARY_FILE}
    want_figures = scan.figures.enabled if figures is None else figures
    if want_figures:
        from hexopt.plots.scan import scan_figures
        grid = scan.points_per_axis() if scan.sampler.method == "grid" else None
        files.update(scan_figures(path, out, names=scan.names, units=units,
                                  map_axes=scan.map_axes(), grid_shape=grid, title=scan.name))
    summary = summarise(scan, path, time_s=time.perf_counter() - t0, solved_here=solved["n"],
                        files=files)
    if want_figures and summary.indices:
        from hexopt.plots.scan import indices_figure
        files["indices_figure"] = indices_figure(summary.indices, out)
    write_json_atomic(out / SUMMARY_FILE, {"scan": scan.to_dict(), **summary.to_dict()})
    return summary
