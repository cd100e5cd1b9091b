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
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from hexopt import __version__
from hexopt.analysis.bifurcation import circling_at, circling_family_law, locate_crossings
from hexopt.analysis.continuation import arclength_branch, next_point
from hexopt.analysis.gait import SolverOptions, solve_gait
from hexopt.design.optimize import optimize_design, spec_from_problem
from hexopt.errors import ProblemError
from hexopt.results.io import PointStore, point_key, write_json_atomic
from hexopt.params import V_PREF, Design
from hexopt.app.progress import PointProgress
from hexopt.app.progress import progress as show_progress
from hexopt.sim.simulator import section_to_state
from hexopt.analysis.circling_search import circling_from_simulation, unstable_without_circling
from hexopt.model.laws import touchdown_feet


def solver_options(problem) -> SolverOptions:
    s = problem.solver
    return SolverOptions(intervals=s.intervals, formulation=s.formulation, tol=s.tol,
                         max_iter=s.max_iter, verify=problem.analysis.verify, method=s.method)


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


def sweep(problem, *, out_dir=None, resume=False, progress=True):
    """Solve the straight gaits of every speed of ``problem`` by continuation.

    Returns
    -------
    gaits : list of Gait or dict
        In order of speed; a dict where the point was loaded from an earlier run.
    """
    params, opts = problem.params(), solver_options(problem)
    speeds = list(problem.speeds())
    design_at = _design_at(problem)
    store = PointStore(out_dir) if out_dir is not None else None
    done = store.done_keys() if (store is not None and resume) else set()
    key = lambda V: point_key(V=V, f=design_at(V).f_hz)
    results = {}
    with PointProgress(len(speeds), desc=problem.name, enabled=progress) as bar:
        def record(g):
            results[round(g.design.V_des, 12)] = g
            if store is not None:
                store.save(key(g.design.V_des), g.to_dict())
            bar.advance(ok=g.success)

        for part in _outwards(speeds):
            prev, init = None, None
            for V in part:
                if key(V) in done:  # finished by an earlier run: reuse, warm-start from it
                    old = store.load(key(V))
                    results[round(V, 12)] = old
                    bar.advance(ok=bool(old.get("success")))
                    prev, init = None, _state_of(old)
                    continue
                g = next_point(params, design_at, V, opts, prev, initial_state=init)
                record(g)
                if g.success:
                    prev, init = g, None
    return [results[round(V, 12)] for V in speeds]


def arclength_sweep(problem, *, out_dir=None, progress=True):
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
    store = PointStore(out_dir) if out_dir is not None else None
    step = float(np.min(np.diff(speeds))) if len(speeds) > 1 else 0.01
    seen = {}
    with PointProgress(len(speeds), desc=problem.name, enabled=progress) as bar:
        def record(g):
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
                                 "ended": b.ended, "events": b.events})
    return legs[0][::-1] + [start] + legs[1], folds, info


def _monotone_runs(gaits):
    """Split a branch in arclength order where V_des stops being strictly monotone (at a
    fold), each run returned in increasing V_des (what :func:`locate_crossings` expects)."""
    runs, cur = [], []
    for g in gaits:
        V = _as_dict(g)["V_des"]
        if cur:
            d = np.sign(V - _as_dict(cur[-1])["V_des"])
            last = np.sign(_as_dict(cur[-1])["V_des"] - _as_dict(cur[-2])["V_des"]) if len(cur) > 1 else d
            if d == 0 or d != last:
                runs.append(cur)
                cur = []
        cur.append(g)
    runs.append(cur)
    return [r if _as_dict(r[0])["V_des"] <= _as_dict(r[-1])["V_des"] else r[::-1] for r in runs]


def _solve_chunk(task) -> dict:
    """Worker: continue the straight branch over one chunk of speeds (picklable)."""
    from hexopt.app.problem import Problem
    problem_dict, speeds = task
    problem = Problem.model_validate(problem_dict)
    params, opts, design_at = problem.params(), solver_options(problem), _design_at(problem)
    out = {}
    for part in _outwards(speeds):
        prev = None
        for V in part:
            g = next_point(params, design_at, V, opts, prev)
            out[V] = g.to_dict()
            prev = g if g.success else prev
    return {"status": "ok", "gaits": [out[V] for V in speeds]}


def parallel_sweep(problem, *, workers=2, scheduler=None, out_dir=None, resume=False, progress=True):
    """The sweep split into contiguous chunks, each continued on its own worker.

    Chunks run on a process pool (``workers``) or a dask.distributed cluster
    (``scheduler``); finished chunks are saved under ``points/`` so a rerun resumes.
    Returns gait dicts in order of speed.
    """
    from hexopt.app.parallel import map_points
    speeds = [float(v) for v in problem.speeds()]
    n = max(1, min(len(speeds), 4 * (workers if scheduler is None else 8)))
    chunks = [list(c) for c in np.array_split(speeds, n) if len(c)]
    store = PointStore(out_dir) if out_dir is not None else None
    if store is not None and not resume:
        store = _FreshStore(store)
    keys = [point_key(V0=c[0], V1=c[-1], n=len(c)) for c in chunks]
    res = map_points(_solve_chunk, [(problem.to_dict(), c) for c in chunks], keys=keys,
                     workers=workers, scheduler=scheduler, store=store, progress=progress,
                     desc=problem.name)
    gaits = []
    for c, r in zip(chunks, res):
        gaits += r.get("gaits") or [{"V_des": V, "success": False, "symmetric": True,
                                     "message": r.get("message", "chunk failed")} for V in c]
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


def _state_of(point: dict):
    """Touchdown state of a stored gait dict (None if it failed)."""
    if not point.get("success"):
        return None
    fp = point["fixed_point"]
    return section_to_state([fp["v"], fp["delta"], fp["theta"], fp["omega"]])


def _as_dict(g):
    return g if isinstance(g, dict) else g.to_dict()


def run_solve(problem, out_dir, *, workers=1, scheduler=None, resume=False, progress=True,
              verbose=False) -> dict:
    """Solve a problem and write ``solution.json`` (docs/design.md, Contracts) into ``out_dir``.

    Parameters
    ----------
    problem : hexopt.app.problem.Problem
    out_dir : path
    workers, scheduler :
        With ``workers > 1`` or a dask ``scheduler`` address the speed range is split into
        chunks continued in parallel (:func:`parallel_sweep`); else one continuation.
    resume : bool
        Reuse points saved by an interrupted earlier run.

    Returns
    -------
    dict
        The solution document; ``summary`` has ``n_points``, ``n_failed``.
    """
    t0 = time.perf_counter()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    params, opts = problem.params(), solver_options(problem)
    design_at = _design_at(problem)
    arclength = problem.analysis.continuation == "arclength"
    folds, info = [], {"method": "natural"}
    if arclength:
        if resume:
            raise ProblemError("--resume is not supported with analysis.continuation: "
                               "arclength (the trace restarts from the first point); "
                               "rerun without --resume")
        gaits, folds, info = arclength_sweep(problem, out_dir=out, progress=progress)
    elif (workers > 1 or scheduler is not None) and len(problem.speeds()) > 2:
        gaits = parallel_sweep(problem, workers=workers, scheduler=scheduler, out_dir=out,
                               resume=resume, progress=progress)
    else:
        gaits = sweep(problem, out_dir=out, resume=resume, progress=progress)
    doc = {"problem": problem.name, "description": problem.description,
           "source": str(problem.source) if problem.source else None,
           "hexopt_version": __version__, "problem_settings": problem.to_dict(),
           "gaits": [_as_dict(g) for g in gaits], "bifurcations": [], "circling": [],
           "continuation": info}
    bifs = []
    if problem.analysis.bifurcations and len(gaits) > 1:
        for run in _monotone_runs(gaits) if arclength else [gaits]:
            if len(run) > 1:
                bifs += locate_crossings(params, design_at, _live(problem, run), opts)
        bifs += folds
    if problem.analysis.circling:
        doc["circling"], circ = _circling(params, design_at, bifs, problem.speeds(), opts)
        doc["gaits"] += circ
        doc["circling_search"], doc["periodic_orbits"], more = _circling_search(
            params, design_at, doc["gaits"], opts, progress)
        doc["gaits"] += more
    for b in bifs:
        b.pop("gait", None)
        b.pop("sheet_gaits", None)
        doc["bifurcations"].append(b)
    if problem.design.objective != "none":
        doc["optimum"] = _optimum(problem, out)
    ok = [g for g in doc["gaits"] if g.get("success")]
    doc["summary"] = {"n_points": len(gaits), "n_failed": sum(not _as_dict(g).get("success") for g in gaits),
                      "n_stable": sum(bool(g.get("stable")) for g in ok),
                      "n_circling": sum(not g.get("symmetric", True) for g in ok),
                      "n_bifurcations": len(doc["bifurcations"])}
    failed = [g for g in map(_as_dict, gaits) if not g.get("success")]
    doc["summary"]["failed_points"] = [{"V_des": g["V_des"], "message": g["message"]} for g in failed]
    _export_reference(problem, gaits, out)
    if problem.output.figures:
        from hexopt.plots.bifurcation import protocol_figure
        protocol_figure(doc, problem.frequency_law(), out / "branch.png")
    doc["summary"]["time_s"] = time.perf_counter() - t0
    write_json_atomic(out / "solution.json", doc)
    return doc


def _live(problem, gaits):
    """Gait objects for bracketing; points loaded from disk are re-solved (cheap, no verify)."""
    params, design_at = problem.params(), _design_at(problem)
    fast = SolverOptions(**{**solver_options(problem).__dict__, "verify": False})
    live = []
    for g in gaits:
        if isinstance(g, dict):
            g = solve_gait(params, design_at(g["V_des"]), fast, initial_state=_state_of(g))
        live.append(g)
    return live


def _circling(params, design_at, bifurcations, speeds, opts):
    """Circling gaits from every pitchfork: the family in amplitude (with the protocol's own
    design law along it), then verified gaits.

    Returns the ``circling`` section (one entry per pitchfork) and the verified circling
    gaits (dicts with ``symmetric: false``) at the requested speeds inside each family and
    at the family's far end.
    """
    section, gaits = [], []
    lo, hi = float(min(speeds)), float(max(speeds))
    for b in bifurcations:
        if b["type"] != "pitchfork" or b.get("gait") is None:
            continue
        for da in (0.05, -0.05):  # the two mirror-image branches
            family, stop = circling_family_law(b["gait"], design_at, (lo, hi), da=da)
            vs = [m[1] for m in family]
            entry = {"pitchfork_V_des": b["V_des"], "n_family": len(family), "stopped": stop,
                     "amplitude_range_rad_s": [family[0][0], family[-1][0]] if family else None,
                     "V_des_range": [min(vs), max(vs)] if vs else None,
                     # the side of the pitchfork the family grows into (sub-/supercritical)
                     "side": None if not vs else ("above" if vs[-1] > b["V_des"] else "below"),
                     "gaits_found": 0}
            if family:
                inside = [V for V in speeds if min(vs) <= V <= max(vs)] + [family[-1][1]]
                found = circling_at(family, params, design_at, inside, opts)
                entry["gaits_found"] = len(found)
                gaits += [g.to_dict() for g in found]
            section.append(entry)
    return section, gaits


def _circling_search(params, design_at, gaits, opts, progress=True):
    """Circling gaits where the families from the pitchforks did not reach.

    At every straight gait with a real eigenvalue above 1 and no circling gait yet, the
    kicked gait is simulated and, where it settles, the orbit it settles to is solved
    (:func:`hexopt.analysis.circling_search.circling_from_simulation`): circling gaits with
    other liftoff legs, or period-k orbits.  Returns the ``circling_search`` records, the
    ``periodic_orbits`` and the new verified circling gaits (dicts).
    """
    todo = unstable_without_circling(gaits)[1]
    records, orbits, found = [], [], []
    for g in show_progress(todo, desc="circling search", enabled=progress and bool(todo)):
        fp = g["fixed_point"]
        res = circling_from_simulation(params, design_at(g["V_des"]),
                                       [fp["v"], fp["delta"], fp["theta"], fp["omega"]], opts)
        records.append(res["record"])
        found += [h.to_dict() for h in res["gaits"]]
        if res["orbit"] is not None:
            orbits.append(res["orbit"])
    return records, orbits, found


def _optimum(problem, out):
    """The ``optimum`` section; the optimal schedules go to ``out/optimum/``."""
    from hexopt.app.export import export_gait  # export imports this module
    res = optimize_design(problem.params(), problem.designs(), spec_from_problem(problem),
                          solver_options(problem))
    if res.gaits:
        export_gait(res.gaits[0], out / "optimum")
    return res.to_dict()


def _export_reference(problem, gaits, out):
    """Schedules of the found gait nearest V_pref (one-speed problems: that gait).

    A point that exists only as a dict (parallel sweep, or loaded on resume) is re-solved
    from its fixed point to get the nodes the schedules are sampled from.
    """
    from hexopt.app.export import export_gait  # export imports this module
    ok = [g for g in gaits if _as_dict(g).get("success")]
    if not ok:
        return
    ref = min(ok, key=lambda g: abs(_as_dict(g)["V_des"] - V_PREF))
    ref = _live(problem, [ref])[0]
    if ref.success:
        export_gait(ref, out)


def run_export(problem, out_dir) -> dict:
    from hexopt.app.export import run_export as _run
    return _run(problem, out_dir)


def run_simulate(problem, out_dir, *, strides=None, progress=True) -> dict:
    from hexopt.app.simulate import run_simulate as _run
    return _run(problem, out_dir, strides=strides, progress=progress)
