"""``hexopt solve``: a problem file in, ``solution.json``, schedules and figures out.

The sweep over V_des is a continuation started at the speed nearest V_pref (where the
design-path guess is best) and run outwards in both directions.  ``natural`` (default):
point by point, every finished point saved at once (``points/``), so an interrupted run
resumes; a failed point is reported with its reason and the sweep goes on.
``arclength``: the straight branch is traced by pseudo-arclength over the speed range
(steps no larger than the speed spacing) and a verified gait is reported each time the
branch passes a requested speed, so past a fold a speed appears once per sheet, in order
of arclength; folds are located and reported with the bifurcations.  The trace runs in
one process; points are saved as they are verified, but ``--resume`` is refused (the
trace is recomputed from the start, a matter of seconds).

The document is a :class:`hexopt.results.schema.Solution`.  Points are handled as the
:class:`~hexopt.analysis.gait.Gait` just solved in this process or, where they come from
disk (``--resume``) or from a worker, as :class:`~hexopt.results.records.GaitRecord`
read back with ``from_dict``; every step downstream (bifurcation location, circling
families and search, schedules, figures) works from either, and no finished point is
solved again to get an object.
"""

from __future__ import annotations

import logging
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from hexopt import __version__
from hexopt.analysis.bifurcation import circling_at, circling_family_law, locate_crossings
from hexopt.analysis.continuation import MAX_STEP, arclength_branch, next_point, sheet_labels
from hexopt.analysis.gait import Gait, SolverOptions, solve_gait
from hexopt.design.optimize import optimize_design, spec_from_problem
from hexopt.errors import ProblemError
from hexopt.results.io import PointStore, PointStoreMismatch, point_key, write_json_atomic
from hexopt.results.records import (BifurcationKind, CirclingFamily, GaitRecord, GaitStatus,
                                    PeriodicOrbitRecord, SearchRecord, SearchStatus)
from hexopt.results.schema import SCHEMA_VERSION, Solution, Summary, upgrade_gait
from hexopt.params import V_PREF, Design
from hexopt.app.gait_analysis import add_gait_analyses
from hexopt.app.progress import PointProgress, RunProgress
from hexopt.app.progress import progress as show_progress
from hexopt.sim.simulator import section_to_state
from hexopt.analysis.circling_search import (KICK, circling_from_simulation,
                                             unstable_without_circling)
from hexopt.model.laws import touchdown_feet

log = logging.getLogger(__name__)


def solver_options(problem) -> SolverOptions:
    s = problem.solver
    return SolverOptions(intervals=s.intervals, formulation=s.formulation, tol=s.tol,
                         max_iter=s.max_iter, max_wall_time=s.max_wall_time, verify=problem.analysis.verify, method=s.method)


def _design_at(problem):
    designs = {round(d.V_des, 12): d for d in problem.designs()}
    law, params = problem.frequency_law(), problem.params()
    touchdown, breakpoint = problem.protocol.touchdown_law()

    def design_at(V):
        key = round(float(V), 12)
        if key in designs:
            return designs[key]
        return Design(float(V), float(law(V)), touchdown_feet(float(V), params.feet, touchdown, breakpoint),
                      tuple(problem.protocol.d_shift_m), problem.protocol.l_follows_shift)
    return design_at


def _outwards(speeds):
    """The two continuation legs: from the speed nearest V_pref up, and below it down."""
    start = int(np.argmin(np.abs(np.asarray(speeds) - V_PREF)))
    return speeds[start:], speeds[:start][::-1]


#: Sections of a problem that do not change a sweep point's answer (left out of the key).
_NOT_IN_FINGERPRINT = ("name", "description", "output", "simulate")


#: Analysis keys computed after the sweep from its gaits (they never change a sweep point).
_PER_GAIT_ANALYSES = ("sensitivity", "basin")


def _sweep_analysis(analysis: dict) -> dict:
    return {k: v for k, v in analysis.items() if k not in _PER_GAIT_ANALYSES}


def run_fingerprint(problem) -> dict:
    """What decides the answer at a sweep point: the validated problem (its physics,
    protocol, solver and analysis settings) and the hexopt version.  Points are reused on
    ``--resume`` only under the same fingerprint (:class:`~hexopt.results.io.PointStore`)."""
    settings = {k: v for k, v in problem.to_dict().items() if k not in _NOT_IN_FINGERPRINT}
    settings["analysis"] = _sweep_analysis(settings["analysis"])
    return {"hexopt_version": __version__, "problem": settings}


def _store(problem, out_dir) -> PointStore | None:
    return PointStore(out_dir, run_fingerprint(problem)) if out_dir is not None else None


def _report_rejected(store):
    if store.stamp_unreadable:
        log.warning("%s: %s; every point is checked against this run by its own key",
                    store.root / store.STAMP, store.stamp_unreadable)
    for name, why in sorted(store.rejected.items()):
        log.warning("%s: %s; solving it again", store.root / name, why)


def sweep(problem, *, out_dir=None, resume=False, progress=True, desc=None):
    """Solve the straight gaits of every speed of ``problem`` by continuation.

    Returns
    -------
    gaits : list of Gait or GaitRecord
        In order of speed; a record where the point was read back from an earlier run.
    """
    params, opts = problem.params(), solver_options(problem)
    speeds = list(problem.speeds())
    design_at = _design_at(problem)
    store = _store(problem, out_dir)
    done = store.done_keys() if (store is not None and resume) else set()
    if store is not None:
        _report_rejected(store)
    key = lambda V: point_key(V=V, f=design_at(V).f_hz)
    results = {}
    with PointProgress(len(speeds), desc=desc or problem.name, enabled=progress) as bar:
        def record(g):
            results[round(g.design.V_des, 12)] = g
            if store is not None:
                store.save(key(g.design.V_des), g.to_dict())
            _log_point(g)
            bar.advance(ok=g.success)

        for part in _outwards(speeds):
            prev, before, init = None, None, None
            for V in part:
                if key(V) in done:  # finished by an earlier run: reuse, warm-start from it
                    old = GaitRecord.from_dict(upgrade_gait(store.load(key(V))))
                    results[round(V, 12)] = old
                    log.debug("V_des = %.6g m/s: reused from %s", V, store.root)
                    bar.advance(ok=old.success)
                    prev, before, init = None, None, _state_of(old)
                    continue
                g = next_point(params, design_at, V, opts, prev, initial_state=init,
                               before=before)
                record(g)
                if g.success:
                    prev, before, init = g, prev, None
    return [results[round(V, 12)] for V in speeds]


def arclength_sweep(problem, *, out_dir=None, progress=True, desc=None):
    """The straight branch over the speed range of ``problem`` by pseudo-arclength.

    Traced up and down from the first speed nearest V_pref with a verified gait; the
    largest step in V_des is the smallest spacing of the requested speeds.

    Returns
    -------
    gaits : list of Gait
        In order of arclength from the low end of the branch to its high end (V_des is
        not monotone past a fold).
    folds : list of dict
        Located folds (:func:`~hexopt.analysis.continuation.arclength_branch`).
    info : dict
        ``start`` V_des, and per direction why the trace ended and the structure changes.
    """
    params, opts = problem.params(), solver_options(problem)
    speeds = sorted(float(v) for v in problem.speeds())
    design_at = _design_at(problem)
    store = _store(problem, out_dir)
    # as a natural sweep does: no step longer than MAX_STEP, whatever the speeds' spacing
    step = min(float(np.min(np.diff(speeds))) if len(speeds) > 1 else 0.01, MAX_STEP)
    seen = {}
    with PointProgress(len(speeds), desc=desc or problem.name, enabled=progress) as bar:
        def record(g):
            _log_point(g)
            V = round(g.design.V_des, 12)
            seen[V] = seen.get(V, 0) + 1
            if store is not None:
                store.save(point_key(V=V, f=g.design.f_hz, sheet=seen[V]), g.to_dict())
            bar.advance(ok=g.success)

        start = None
        for V in sorted(speeds, key=lambda v: abs(v - V_PREF)):
            start = solve_gait(params, design_at(V), opts)
            if start.success:
                break
        record(start)
        info = {"method": "arclength", "start_V_des": start.design.V_des, "legs": []}
        info["start_index"] = 0
        if not start.success:
            return [start], [], info
        legs, folds = [], []
        for direction in (-1, 1):
            b = arclength_branch(params, design_at, (speeds[0], speeds[-1]), opts, start,
                                 direction=direction, step=step, report=speeds,
                                 on_point=record)
            legs.append(b.gaits)
            folds += b.folds
            info["legs"].append({"direction": "down" if direction < 0 else "up",
                                 "ended": b.ended, "status": b.ended.end.value,
                                 "events": b.events})
    info["start_index"] = len(legs[0])
    return legs[0][::-1] + [start] + legs[1], folds, info


def _log_point(g):
    """One line per solved sweep point at DEBUG level (``-v``)."""
    if g.success:
        log.debug("V_des = %.6g m/s, f = %.6g Hz: %s, <v> = %.6g m/s, spectral radius %.6g, "
                  "%s in %.3g s", g.V_des, g.f_hz, g.status.value, g.mean_speed,
                  g.spectral_radius, g.solver.get("method"), g.solver.get("total_time_s", 0.0))
    else:
        log.debug("V_des = %.6g m/s, f = %.6g Hz: %s: %s", g.V_des, g.f_hz, g.status.value,
                  g.message)


def run_phases(problem) -> list[str]:
    """The phases of ``hexopt solve`` for ``problem``, in order (for :class:`RunProgress`)."""
    a = problem.analysis
    return (["sweep"] + (["bifurcations"] if a.bifurcations else [])
            + (["circling families", "circling search"] if a.circling else [])
            + (["gait analyses"] if a.sensitivity or a.basin is not None else [])
            + (["optimum"] if problem.design.objective != "none"
               or problem.actuation.objective != "none" else []) + ["outputs"])


def _monotone_runs(gaits):
    """Split a branch in arclength order where V_des stops being strictly monotone (at a
    fold), each run returned in increasing V_des (what :func:`locate_crossings` expects)."""
    runs, cur = [], []
    for g in gaits:
        V = g.V_des
        if cur:
            d = np.sign(V - cur[-1].V_des)
            last = np.sign(cur[-1].V_des - cur[-2].V_des) if len(cur) > 1 else d
            if d == 0 or d != last:
                runs.append(cur)
                cur = []
        cur.append(g)
    runs.append(cur)
    return [r if r[0].V_des <= r[-1].V_des else r[::-1] for r in runs]


def _solve_chunk(task) -> dict:
    """Worker: continue the straight branch over one chunk of speeds (picklable)."""
    problem_dict, speeds = task
    problem = _worker_problem(problem_dict)
    params, opts, design_at = problem.params(), solver_options(problem), _design_at(problem)
    out = {}
    for part in _outwards(speeds):
        prev = before = None
        for V in part:
            g = next_point(params, design_at, V, opts, prev, before=before)
            out[V] = g.to_dict()
            if g.success:
                prev, before = g, prev
    return {"status": "ok", "gaits": [out[V] for V in speeds]}


def parallel_sweep(problem, *, workers=2, scheduler=None, out_dir=None, resume=False, progress=True,
                   desc=None, pool=None):
    """The sweep split into contiguous chunks, each continued on its own worker.

    Chunks run on a process pool (``workers``) or a dask.distributed cluster
    (``scheduler``); finished chunks are saved under ``points/`` so a rerun resumes.
    Returns gait records in order of speed (a failed chunk: a failed record per speed,
    status ``worker_failed``).  ``pool``: a :class:`~hexopt.app.parallel.LocalPool` to run
    the chunks on instead of new workers.
    """
    from hexopt.app.parallel import map_points
    speeds = [float(v) for v in problem.speeds()]
    n = max(1, min(len(speeds), 4 * (workers if scheduler is None else 8)))
    chunks = [list(c) for c in np.array_split(speeds, n) if len(c)]
    store = _store(problem, out_dir)
    if store is not None and not resume:
        store = _FreshStore(store)
    keys = [point_key(V0=c[0], V1=c[-1], n=len(c)) for c in chunks]
    res = map_points(_solve_chunk, [(problem.to_dict(), c) for c in chunks], keys=keys,
                     workers=workers, scheduler=scheduler, store=store, progress=progress,
                     desc=desc or problem.name, pool=pool)
    if isinstance(store, PointStore):
        _report_rejected(store)
    gaits, params, design_at = [], problem.params(), _design_at(problem)
    for c, r in zip(chunks, res):
        if r.get("gaits"):
            gaits += [GaitRecord.from_dict(upgrade_gait(g)) for g in r["gaits"]]
        else:
            gaits += [Gait(params, design_at(V), True, False, r.get("message", "chunk failed"),
                           status=GaitStatus.WORKER_FAILED).record() for V in c]
    return gaits


class _FreshStore:
    """A store that saves but reports nothing done (a run without --resume)."""

    def __init__(self, store):
        self.store = store

    def done_keys(self):
        return set()

    def save(self, key, obj):
        return self.store.save(key, obj)

    def load(self, key):
        return self.store.load(key)


def _state_of(point: GaitRecord):
    """Touchdown state of a stored gait record (None if it failed)."""
    if not point.success:
        return None
    return section_to_state(list(point.fixed_point))


def _record(g) -> GaitRecord:
    """The record of a Gait solved here, or the record itself."""
    return g.record() if isinstance(g, Gait) else g


def run_solve(problem, out_dir, *, workers=1, scheduler=None, resume=False, progress=True,
              verbose=False, split_sweep=True) -> dict:
    """Solve a problem and write ``solution.json`` (:mod:`hexopt.results.schema`) into
    ``out_dir``.

    Parameters
    ----------
    problem : hexopt.app.problem.Problem
    out_dir : path
    workers, scheduler :
        With ``workers > 1`` or a dask ``scheduler`` address the speed range is split into
        chunks continued in parallel (:func:`parallel_sweep`); else one continuation.
        ``workers`` processes also share the circling search and the basins (each point
        as in one process).
    split_sweep : bool
        False keeps the sweep one continuation even with ``workers > 1`` (its chunks
        start afresh, so their gaits agree with one continuation only to solver
        tolerance); ``hexopt reproduce`` uses this so its numbers do not depend on
        ``--workers``.
    resume : bool
        Reuse points saved by an interrupted earlier run.

    Returns
    -------
    dict
        The solution document (``Solution.to_dict()``); ``summary`` has ``n_points``,
        ``n_failed``.
    """
    from hexopt.app.figures import FigureProcess
    with _worker_pool(problem, workers, scheduler) as pool, \
            FigureProcess(_figures_apart(problem, pool)) as figures:
        return _solve(problem, Path(out_dir), workers=workers, scheduler=scheduler,
                      resume=resume, progress=progress, split_sweep=split_sweep, pool=pool,
                      figures=figures)


def _figures_apart(problem, pool) -> bool:
    """Whether the figures are drawn in a process of their own
    (:class:`~hexopt.app.figures.FigureProcess`): only beside an optimum's long Ipopt solve
    with no worker pool.  Measured on 2 cores (medians of 7 alternating runs):
    ``max_margin.yaml`` 2.09 -> 1.65 s; a one-gait solve has too little to overlap
    (1.38 -> 1.41 s, figure drawn at the end), and beside a pool the process only
    competes with the workers."""
    return problem.output.figures and "optimum" in run_phases(problem) and pool is None


def _worker_pool(problem, workers, scheduler):
    """The workers a solve shares among its parallel phases (a
    :class:`~hexopt.app.parallel.LocalPool`, started now so that their start-up overlaps
    the sweep), or a null context where it would have nothing to do: one process, a dask
    scheduler, no circling analysis, or too few speeds for a bifurcation."""
    import contextlib
    if workers < 2 or scheduler is not None or not problem.analysis.circling \
            or len(problem.speeds()) < 3:
        return contextlib.nullcontext()
    from functools import partial
    from hexopt.app.parallel import LocalPool
    return LocalPool(workers, warm=partial(_warm_worker, problem.to_dict()))


def _solve(problem, out, *, workers, scheduler, resume, progress, split_sweep, pool,
           figures) -> dict:
    """:func:`run_solve` on the workers of ``pool`` (or None), drawing its figures with
    ``figures`` (a :class:`~hexopt.app.figures.FigureProcess`)."""
    t0 = time.perf_counter()
    out.mkdir(parents=True, exist_ok=True)
    params, opts = problem.params(), solver_options(problem)
    design_at = _design_at(problem)
    arclength = problem.analysis.continuation == "arclength"
    try:  # before any solve: a resume under another problem is refused at once
        opened = _store(problem, out).open(resume)
    except PointStoreMismatch as exc:
        raise ProblemError(str(exc)) from None
    if opened.stamp_unreadable:
        _report_rejected(opened)
    folds, info = [], {"method": "natural"}
    run = RunProgress(run_phases(problem), desc=problem.name, enabled=progress, logger=log)
    speeds = problem.speeds()
    with run.phase("sweep", bar=False, what=f"{len(speeds)} speeds by "
                   f"{problem.analysis.continuation} continuation from the one nearest "
                   f"{V_PREF} m/s"):
        if arclength:
            if resume:
                raise ProblemError("--resume is not supported with analysis.continuation: "
                                   "arclength (the trace restarts from the first point); "
                                   "rerun without --resume")
            gaits, folds, info = arclength_sweep(problem, out_dir=out, progress=progress,
                                                 desc=run.label("sweep"))
        elif (workers > 1 or scheduler is not None) and len(speeds) > 2 and split_sweep:
            gaits = parallel_sweep(problem, workers=workers, scheduler=scheduler, out_dir=out,
                                   resume=resume, progress=progress, desc=run.label("sweep"),
                                   pool=pool)
        else:
            gaits = sweep(problem, out_dir=out, resume=resume, progress=progress,
                          desc=run.label("sweep"))
    records = [_record(g) for g in gaits]
    if arclength:  # a speed between folds has a gait per sheet: name the sheet of each
        labels = sheet_labels([g.V_des for g in gaits], info["start_index"], folds)
        records = [replace(r, branch=b) for r, b in zip(records, labels)]
    located = []
    if problem.analysis.bifurcations:
        runs = [r for r in (_monotone_runs(gaits) if arclength else [gaits]) if len(r) > 1]
        with run.phase("bifurcations", total=len(runs), what="eigenvalue crossings of the "
                       "unit circle between neighbouring gaits, located by bisection") as bar:
            for r in runs:
                located += locate_crossings(params, design_at, r, opts)
                bar.advance()
        for lc in located:
            log.debug("%s at V_des = %.6g m/s", lc.crossing.type.value, lc.crossing.V_des)
    bifurcations = [lc.crossing for lc in located] + list(folds)
    all_gaits = list(records)
    exported = []

    def early_outputs():
        """What the outputs need from the sweep alone (done while the search runs)."""
        _export_reference(problem, gaits, out)
        exported.append(True)
        if problem.output.figures and not figures.separate:
            import hexopt.plots.bifurcation  # noqa: F401  (matplotlib's import, ~0.7 s)

    circling, search, orbits = (), None, None
    if problem.analysis.circling:
        with run.phase("circling families", what="circling families continued in amplitude "
                       "from each pitchfork, both directions"):
            circling, circ = _circling(params, design_at, located, speeds, opts,
                                       problem=problem, pool=pool)
        log.debug("%d circling families, %d circling gaits", len(circling), len(circ))
        all_gaits += circ
        with run.phase("circling search", bar=False, what="kicked long runs from unstable "
                       "straight gaits without a circling gait"):
            search, orbits, more = _circling_search(params, design_at, all_gaits, opts,
                                                    progress, desc=run.label("circling search"),
                                                    problem=problem, workers=workers,
                                                    scheduler=scheduler, pool=pool,
                                                    meanwhile=early_outputs)
        log.debug("circling search: %d runs, %d gaits, %d periodic orbits",
                  len(search), len(more), len(orbits))
        all_gaits += more
    figure_jobs = []
    if "gait analyses" in run.phases:
        with run.phase("gait analyses", bar=False, what="sensitivities and basins of attraction"):
            all_gaits, figure_jobs = add_gait_analyses(problem, params, design_at, all_gaits,
                                                       gaits, opts, out, progress,
                                                       workers=workers)
    ok = [g for g in all_gaits if g.success]
    failed = [g for g in records if not g.success]
    summary = Summary(n_points=len(gaits), n_failed=len(failed),
                      n_stable=sum(bool(g.stable) for g in ok),
                      n_circling=sum(not g.symmetric for g in ok),
                      n_bifurcations=len(bifurcations),
                      failed_points=[{"V_des": g.V_des, "message": g.message} for g in failed],
                      time_s=float("nan"))
    solution = Solution(schema_version=SCHEMA_VERSION, problem=problem.name,
                        description=problem.description,
                        source=str(problem.source) if problem.source else None,
                        hexopt_version=__version__, problem_settings=problem.to_dict(),
                        gaits=tuple(all_gaits), bifurcations=tuple(bifurcations),
                        circling=tuple(circling), continuation=info,
                        circling_search=search, periodic_orbits=orbits, summary=summary)

    def branch_figure(doc):
        figures.draw("hexopt.plots.bifurcation:protocol_figure", doc, problem.frequency_law(),
                     out / "branch.png")

    # The branch figure needs the gaits and bifurcations only, final by now: drawn apart, it
    # is drawn while the optimum is solved (its errors still come after solution.json).
    early_branch = problem.output.figures and figures.separate
    if early_branch:
        branch_figure(solution.to_dict())
    optimum = None
    if problem.design.objective != "none":
        with run.phase("optimum", what=f"design optimisation: {problem.design.objective}"):
            optimum = _optimum(problem, out)
    elif problem.actuation.objective != "none":
        with run.phase("optimum", what=f"optimal control of the actuation: "
                       f"{problem.actuation.objective}"):
            optimum = _actuation_optimum(problem, out)
    _warn_meaningless(all_gaits)
    solution = replace(solution, optimum=optimum)
    with run.phase("outputs", what=f"schedules, solution.json and figures in {out}/"):
        if not exported:
            _export_reference(problem, gaits, out)
        solution = replace(solution, summary=replace(summary, time_s=time.perf_counter() - t0))
        doc = solution.to_dict()
        write_json_atomic(out / "solution.json", doc)  # first: a figure never costs the results
        if problem.output.figures and not early_branch:
            branch_figure(doc)
        for job in figure_jobs:
            job()
    return doc


def _warn_meaningless(records):
    """Each numerically meaningless result (a gait record's ``warnings``) on the console."""
    for g in records:
        for w in g.warnings:
            kind = "straight" if g.symmetric else "circling"
            log.warning("%s gait at V_des = %.6g m/s, f = %.6g Hz: %s (%s)", kind, g.V_des,
                        g.f_hz, w["message"], w["kind"])


def _circling(params, design_at, located, speeds, opts, *, problem=None, pool=None):
    """Circling gaits from every pitchfork: the family in amplitude (with the protocol's own
    design law along it), then verified gaits.

    ``located`` are the :class:`~hexopt.analysis.bifurcation.LocatedCrossing` of this run;
    a family is continued from the Gait solved at its pitchfork in this process (it needs
    the gait's shooting grid).  With ``problem`` and a ``pool``
    (:class:`~hexopt.app.parallel.LocalPool`) the families run on its workers, one each
    (each computes what it computes here; one whose worker died is computed here).
    Returns the ``circling`` section (a :class:`~hexopt.results.records.CirclingFamily`
    per pitchfork and direction) and the verified circling gaits (records with
    ``symmetric`` false) at the requested speeds inside each family and at the family's
    far end.
    """
    tasks = [(lc.gait, lc.crossing.V_des, da) for lc in located
             if lc.crossing.type is BifurcationKind.PITCHFORK and lc.gait is not None
             for da in (0.05, -0.05)]  # the two mirror-image branches
    speeds = [float(V) for V in speeds]
    results = [None] * len(tasks)
    if pool is not None and problem is not None and len(tasks) > 1:
        from hexopt.app.parallel import map_points
        doc = problem.to_dict()
        results = [r if r.get("status") == "ok" else None for r in map_points(
            _family_point, [(doc, *t, speeds) for t in tasks], pool=pool, progress=False,
            keys=[point_key(V=V, da=da) for _, V, da in tasks])]
    section, gaits = [], []
    for task, res in zip(tasks, results):
        if res is None:
            res = _family_at(params, design_at, *task, speeds, opts)
        section.append(CirclingFamily.from_dict(res["family"]))
        gaits += [GaitRecord.from_dict(g) for g in res["gaits"]]
    return section, gaits


def _family_at(params, design_at, pitchfork, V_pitchfork, da, speeds, opts) -> dict:
    """One circling family and its verified gaits, as plain data (a worker's answer)."""
    lo, hi = min(speeds), max(speeds)
    family, stop = circling_family_law(pitchfork, design_at, (lo, hi), da=da)
    vs = [m[1] for m in family]
    found = []
    if family:
        inside = [V for V in speeds if min(vs) <= V <= max(vs)] + [family[-1][1]]
        found = circling_at(family, params, design_at, inside, opts)
    record = CirclingFamily(
        pitchfork_V_des=V_pitchfork, n_family=len(family), stopped=str(stop),
        status=stop.end,
        amplitude_range_rad_s=(family[0][0], family[-1][0]) if family else None,
        V_des_range=(min(vs), max(vs)) if vs else None,
        # the side of the pitchfork the family grows into (sub-/supercritical)
        side=None if not vs else ("above" if vs[-1] > V_pitchfork else "below"),
        gaits_found=len(found))
    return {"status": "ok", "family": record.to_dict(),
            "gaits": [g.record().to_dict() for g in found]}


def _family_point(task) -> dict:
    """Worker: one circling family from a pitchfork gait (picklable)."""
    problem, rest = _worker_problem(task[0]), task[1:]
    return _family_at(problem.params(), _design_at(problem), *rest, solver_options(problem))


def _worker_problem(problem_dict):
    """The validated problem of a worker's task (sent as the plain dict)."""
    from hexopt.app.problem import Problem
    return Problem.model_validate(problem_dict)


def _warm_worker(problem_dict):
    """A pool worker's start: the problem and its model, before the first point."""
    from hexopt.model.dynamics import model
    model(_worker_problem(problem_dict).params())


def _circling_search(params, design_at, gaits, opts, progress=True, desc="circling search",
                     *, problem=None, workers=1, scheduler=None, pool=None, meanwhile=None):
    """Circling gaits where the families from the pitchforks did not reach.

    At every straight gait with a real eigenvalue above 1 and no circling gait yet, the
    kicked gait is simulated and, where it settles, the orbit it settles to is solved
    (:func:`hexopt.analysis.circling_search.circling_from_simulation`): circling gaits with
    other liftoff legs, or period-k orbits.  With ``problem`` and ``workers > 1`` (or a
    dask ``scheduler``, or a :class:`~hexopt.app.parallel.LocalPool`) the searches run in
    parallel, one point each (:func:`hexopt.app.parallel.map_points`); the results are the
    same, in the same order.  ``meanwhile()`` (work that does not depend on the search) is
    done in this process while the workers search, else after the search.
    Returns the ``circling_search`` records, the ``periodic_orbits`` and the new verified
    circling gaits (records).
    """
    todo = unstable_without_circling([g.to_dict() for g in gaits])[1]
    tasks = [(g["V_des"], [g["fixed_point"][k] for k in ("v", "delta", "theta", "omega")])
             for g in todo]
    parallel = workers > 1 or scheduler is not None or pool is not None
    if problem is not None and parallel and len(tasks) > 1:
        from hexopt.app.parallel import map_points
        doc = problem.to_dict()
        results = map_points(_search_point, [(doc, V, fp) for V, fp in tasks],
                             keys=[point_key(V=V) for V, _ in tasks], workers=workers,
                             scheduler=scheduler, progress=progress, desc=desc, pool=pool,
                             meanwhile=meanwhile)
    else:
        results = [_search_at(params, design_at, V, fp, opts)
                   for V, fp in show_progress(tasks, desc=desc,
                                              enabled=progress and bool(tasks))]
        if meanwhile is not None:
            meanwhile()
    records, orbits, found = [], [], []
    for (V, _), res in zip(tasks, results):
        if res.get("status") != "ok":  # a worker that died: say so, go on
            records.append(SearchRecord(V_des=V, f_hz=design_at(V).f_hz, strides=0,
                                        kick_rad_s=KICK, period=None,
                                        mean_turn_rad_per_stride=None, liftoff_patterns=(),
                                        n_stances_past_kink=None,
                                        status=SearchStatus.FAILED,
                                        message=f"search failed: {res.get('message')}"))
            continue
        records.append(SearchRecord.from_dict(res["record"]))
        found += [GaitRecord.from_dict(upgrade_gait(h)) for h in res["gaits"]]
        if res["orbit"] is not None:
            orbits.append(PeriodicOrbitRecord.from_dict(res["orbit"]))
    return tuple(records), tuple(orbits), found


def _search_at(params, design_at, V, fixed_point, opts) -> dict:
    """The circling search at one straight gait, as plain data (a worker's answer)."""
    res = circling_from_simulation(params, design_at(V), fixed_point, opts)
    return {"status": "ok", "record": res["record"].to_dict(),
            "gaits": [h.record().to_dict() for h in res["gaits"]], "orbit": res["orbit"]}


def _search_point(task) -> dict:
    """Worker: the circling search at one unstable straight gait (picklable)."""
    problem_dict, V, fixed_point = task
    problem = _worker_problem(problem_dict)
    return _search_at(problem.params(), _design_at(problem), V, fixed_point,
                      solver_options(problem))


def _optimum(problem, out):
    """The ``optimum`` section; the optimal schedules go to ``out/optimum/``."""
    from hexopt.app.export import export_gait  # export imports this module
    res = optimize_design(problem.params(), problem.designs(), spec_from_problem(problem),
                          solver_options(problem))
    if res.gaits:
        export_gait(res.gaits[0], out / "optimum")
    return res.record()


def solve_actuation_problem(problem, out_dir):
    """:func:`~hexopt.design.actuation.solve.solve_actuation` of an ``actuation:`` problem
    (its one speed, its section's settings and intervals); schedules go to ``out_dir``."""
    from hexopt.design.actuation.solve import solve_actuation
    sec = problem.actuation
    opts = replace(solver_options(problem), intervals=sec.intervals)
    return solve_actuation(problem.params(), problem.designs()[0], sec.spec(), out_dir, opts)


def _actuation_optimum(problem, out):
    """The ``optimum`` of an ``actuation:`` problem; its schedules go to ``out/optimum/``."""
    from hexopt.results.records import OptimumRecord
    return OptimumRecord.from_dict(solve_actuation_problem(problem, out / "optimum").to_dict())


def _export_reference(problem, gaits, out):
    """Schedules of the found gait nearest V_pref (one-speed problems: that gait).

    A point that exists only as a record (parallel sweep, or read back on resume) gives
    its schedules directly (:meth:`Gait.from_record`: the design, the stance durations
    and the touchdown state are all they need); nothing is solved again.
    """
    from hexopt.app.export import export_gait  # export imports this module
    ok = [g for g in gaits if g.success]
    if not ok:
        return
    ref = min(ok, key=lambda g: abs(g.V_des - V_PREF))
    if not isinstance(ref, Gait):
        ref = Gait.from_record(ref, problem.params(), _design_at(problem)(ref.V_des))
    export_gait(ref, out)


def run_export(problem, out_dir) -> dict:
    from hexopt.app.export import run_export as _run
    return _run(problem, out_dir)


def run_simulate(problem, out_dir, *, strides=None, progress=True, speed=None) -> dict:
    from hexopt.app.simulate import run_simulate as _run
    return _run(problem, out_dir, strides=strides, progress=progress, speed=speed)
