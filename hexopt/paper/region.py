"""The stability region of straight gaits in the (V_des, f) plane: Fig. 14 of the paper.

Two steps, the first seeding and cross-checking the second:

1. Columns.  For every desired speed the symmetric straight gait is solved on a grid of
   stride frequencies, warm-starting each solve from its neighbour in f; every sign change
   of rho - 1 (rho the spectral radius of the three nontrivial Poincare eigenvalues)
   between two neighbours is located by Brent's method on warm-started solves, to
   ``xtol`` Hz, and the gait at the root is solved again with the full verification.
   Columns are independent and run in parallel through
   :func:`hexopt.app.parallel.map_points`.
2. Curves.  From each located root whose crossing is an eigenvalue crossing (not a jump of
   rho where the liftoff leg switches), the bifurcation condition is continued in both
   parameters (V_des, f) by pseudo-arclength continuation
   (:mod:`hexopt.analysis.bifurcation_curves`): the gait equations plus a test function
   of the half-map Jacobian (pitchfork, fold or a complex pair on the unit circle).  A
   root already on a traced curve is not traced again.  Each curve point records whether
   its crossing multipliers are the dominant ones (then it is on the stability boundary
   rho = 1; else it is a bifurcation inside the unstable region); points are re-solved
   with the full verification every few points and at every column speed, where the
   curve is compared with the column's Brent root.  These curves are the boundary drawn
   in Fig. 14; they also find boundaries the grid misses (narrow stable slivers, curves
   turning back between two grid points).

>>> res = stability_region(Params(), [0.25, 0.35], np.arange(6, 14.5, 0.5))   # doctest: +SKIP
>>> res.stable_intervals(0.25)                                             # doctest: +SKIP
[(6.0, 10.644...)]
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import math
import os
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from hexopt.analysis.bifurcation import classify, critical_eigenvalue, half_multipliers
from hexopt.analysis.bifurcation_curves import seed_kind, trace_curve, verify_curve, verify_point
from hexopt.analysis.gait import Gait, SolverOptions, solve_gait
from hexopt.maps.stability import precompile
from hexopt.errors import ParameterError
from hexopt.model.dynamics import model
from hexopt.params import Design, Params
from hexopt.app.parallel import LocalPool, failed_point, map_points
from hexopt.model.laws import PROTOCOL_FREQUENCY, PROTOCOL_TOUCHDOWN, TOUCHDOWN_LAWS, \
    touchdown_feet

#: Default tolerance [Hz] of a located boundary frequency.
XTOL = 1e-8
#: |rho - 1| above which a located sign change is reported as a jump of rho (e.g. where the
#: liftoff leg switches and DP is discontinuous), not as an eigenvalue crossing.
JUMP_TOL = 1e-6
#: Imaginary part below which the critical eigenvalue counts as real.
IMAG_TOL = 1e-6


def region_design(params: Params, V_des: float, f_hz: float, touchdown: str = "nominal") -> Design:
    """The design at (V_des [m/s], f_hz [Hz]) with the foot placements of ``touchdown``."""
    feet = None if touchdown == "nominal" else touchdown_feet(V_des, params.feet, touchdown)
    return Design(V_des, f_hz, feet=feet)


@dataclass(frozen=True)
class ColumnTask:
    """One column of the region: a speed and the frequency grid to scan (picklable).

    Attributes
    ----------
    params : Params
    V_des : float
        Desired speed [m/s].
    freqs : tuple of float
        Increasing grid of stride frequencies [Hz].
    touchdown : str
        Touchdown law of :func:`~hexopt.model.laws.touchdown_feet`.
    grid_options, boundary_options : SolverOptions
        Settings of the grid and root-finding solves, and of the final solve at each
        boundary point (which must verify).
    xtol : float
        Tolerance [Hz] of the boundary frequencies.
    """

    params: Params
    V_des: float
    freqs: tuple
    touchdown: str = "nominal"
    grid_options: SolverOptions = SolverOptions(verify=False)
    boundary_options: SolverOptions = SolverOptions()
    xtol: float = XTOL


def crossing_kind(lam: complex) -> str:
    """``"real +1"``, ``"real -1"`` or ``"complex pair"`` for a critical eigenvalue."""
    if abs(lam.imag) > IMAG_TOL:
        return "complex pair"
    return "real +1" if lam.real > 0 else "real -1"


class _Column:
    """Solves along one column, each warm-started from the nearest solved frequency."""

    def __init__(self, task: ColumnTask):
        self.task, self.solved, self.n_solves = task, [], 0

    def solve(self, f, options=None) -> Gait:
        t = self.task
        opts = options or t.grid_options
        design = region_design(t.params, t.V_des, f, t.touchdown)
        guess = min(self.solved, key=lambda g: abs(g.design.f_hz - f), default=None)
        g = solve_gait(t.params, design, opts, guess=guess)
        self.n_solves += 1
        if not g.success and guess is not None:  # the neighbour may mislead: start afresh
            g = solve_gait(t.params, design, opts)
            self.n_solves += 1
        if g.success:
            self.solved.append(g)
        return g

    def rho_minus_1(self, f, options=None):
        g = self.solve(f, options)
        if not g.success:
            raise RuntimeError(f"no gait at f = {f:.9g} Hz: {g.message}")
        return g.spectral_radius - 1.0

    def _root(self, a, b, fa, fb, grid_opts, final_opts):
        """Brent on rho - 1 in [a, b], then the verified solve at the root."""
        memo = {a: fa, b: fb}
        from scipy.optimize import brentq  # lazily: 0.5 s of imports
        f = brentq(lambda x: memo[x] if x in memo else self.rho_minus_1(x, grid_opts), a, b,
                   xtol=self.task.xtol, rtol=4 * np.finfo(float).eps, maxiter=100)
        return f, self.solve(f, final_opts)

    def locate(self, lo: dict, hi: dict) -> dict:
        """The boundary between grid points ``lo`` and ``hi`` (rho - 1 of opposite signs).

        Where the verification of the root fails (long stances at low f: the transcription
        error exceeds the return tolerance), the root is located again on a shooting grid
        twice as fine, and then four times as fine.
        """
        t, n0 = self.task, self.n_solves
        a, b = lo["f_hz"], hi["f_hz"]
        fa, fb = lo["spectral_radius"] - 1.0, hi["spectral_radius"] - 1.0
        out = {"V_des": t.V_des, "touchdown": t.touchdown, "bracket": [a, b],
               "direction": "unstable above" if fb > 0 else "unstable below"}
        grid_opts, final_opts, messages, g = t.grid_options, t.boundary_options, [], None
        for refine in (1, 2, 4):
            if refine > 1:
                grid_opts, final_opts = (replace(o, intervals=refine * o.intervals)
                                         for o in (t.grid_options, t.boundary_options))
                try:
                    fa, fb = self.rho_minus_1(a, grid_opts), self.rho_minus_1(b, grid_opts)
                except RuntimeError as exc:
                    messages.append(f"{refine}x grid: {exc}")
                    break
                if fa * fb >= 0:
                    messages.append(f"{refine}x grid: no sign change left in the bracket")
                    break
            try:
                f, g = self._root(a, b, fa, fb, grid_opts, final_opts)
            except (RuntimeError, ValueError) as exc:
                messages.append(f"bracketed only: {exc}")
                break
            if g.success:
                break
            messages.append(f"{grid_opts.intervals} intervals: root at {f:.9g} Hz not verified: "
                            f"{g.message}")
        if g is None or not g.success:
            return {**out, "status": "failed", "f_hz": 0.5 * (a + b), "crossing": "unresolved",
                    "type": "unknown", "verified": False, "message": "; ".join(messages),
                    "solves": self.n_solves - n0}
        near = [h for h in self.solved if h.grids == g.grids]
        sides = [min((h for h in near if (h.design.f_hz - f) * s > 0),
                     key=lambda h: abs(h.design.f_hz - f), default=None) for s in (-1, 1)]
        lam = critical_eigenvalue(g)
        rho = g.spectral_radius
        jump = abs(rho - 1.0) > JUMP_TOL
        return {**out, "status": "ok", "f_hz": float(f), "spectral_radius": rho,
                "crossing": "jump" if jump else crossing_kind(lam),
                "type": "jump" if jump else classify(g),
                "eigenvalue": [lam.real, lam.imag], "angle_rad": math.atan2(lam.imag, lam.real),
                "eigenvalues": [[z.real, z.imag] for z in g.spectrum.eigenvalues],
                "liftoff_legs": list(g.liftoff_legs),
                "liftoff_legs_sides": [None if h is None else list(h.liftoff_legs) for h in sides],
                "rho_sides": [None if h is None else h.spectral_radius for h in sides],
                "mean_speed": g.mean_speed, "residual": g.residual,
                "intervals": grid_opts.intervals,
                "touchdown_state": [float(v) for v in g.touchdown_state()],
                "stance_duration": float(g.stance_durations[0]),
                "verified": bool(g.verification and g.verification.get("passed")),
                "message": "; ".join(messages + [f"located to {t.xtol:.0e} Hz"]),
                "solves": self.n_solves - n0}


def _point(g: Gait) -> dict:
    lam = g.spectrum.nontrivial if g.spectrum is not None else np.full(3, np.nan)
    return {"f_hz": g.design.f_hz, "success": bool(g.success), "message": g.message,
            "spectral_radius": g.spectral_radius if g.success else float("nan"),
            "eigenvalues": [[float(z.real), float(z.imag)] for z in lam],
            "liftoff_legs": list(g.liftoff_legs), "mean_speed": g.mean_speed}


def region_column(task: ColumnTask) -> dict:
    """Grid scan and boundary location of one column; JSON-able, never raises.

    Returns
    -------
    dict
        ``status``, ``V_des`` [m/s], ``touchdown``, ``points`` (grid: ``f_hz``,
        ``success``, ``spectral_radius``, nontrivial ``eigenvalues``, ...), ``boundary``
        (one dict per located crossing: ``f_hz``, ``spectral_radius``, ``crossing`` in
        {"real +1", "real -1", "complex pair", "jump", "unresolved"}, ``type`` of
        bifurcation, ``direction``, ``eigenvalue``, ``verified``, ``solves``),
        ``unresolved`` (sign changes across failed grid points), ``n_solves``, ``time_s``.
    """
    t0 = time.perf_counter()
    try:
        col = _Column(task)
        points = [_point(col.solve(f)) for f in task.freqs]
        n_grid = col.n_solves
        boundary, unresolved = [], []
        ok = [p for p in points if p["success"]]
        for lo, hi in zip(ok, ok[1:]):
            if (lo["spectral_radius"] - 1.0) * (hi["spectral_radius"] - 1.0) >= 0:
                continue
            between = [p for p in points if lo["f_hz"] < p["f_hz"] < hi["f_hz"]]
            if between:  # failed grid points in between: the branch may not be continuous
                unresolved.append({"bracket": [lo["f_hz"], hi["f_hz"]],
                                   "message": "failed grid points inside the bracket"})
                continue
            boundary.append(col.locate(lo, hi))
        return {"status": "ok", "message": "", "V_des": task.V_des, "touchdown": task.touchdown,
                "feet": [list(b) for b in region_design(task.params, task.V_des, 1.0,
                                                        task.touchdown).feet_of(task.params)],
                "points": points, "boundary": boundary, "unresolved": unresolved,
                "n_solves": col.n_solves, "n_grid_solves": n_grid,
                "time_s": time.perf_counter() - t0, "pid": os.getpid()}
    except Exception as exc:  # a column must come back as a record, never raise
        return failed_point(f"{type(exc).__name__}: {exc}", V_des=task.V_des,
                            touchdown=task.touchdown, time_s=time.perf_counter() - t0)


def stable_intervals(column: dict) -> list[tuple[float, float]]:
    """Frequency intervals [Hz] of stable gaits in one column.

    Runs of stable grid points, each end extended to the located boundary next to it (or
    kept at the last stable grid point where the neighbour failed or the grid ends).
    """
    if column.get("status") != "ok":
        return []
    pts = column["points"]
    roots = {tuple(b["bracket"]): b["f_hz"] for b in column["boundary"] if b["status"] == "ok"}
    out, start = [], None
    for i, p in enumerate(pts):
        stable = p["success"] and p["spectral_radius"] < 1.0
        if stable and start is None:
            prev = pts[i - 1]["f_hz"] if i > 0 else None
            start = roots.get((prev, p["f_hz"]), p["f_hz"])
        if start is not None and (not stable or i == len(pts) - 1):
            if stable:
                end = p["f_hz"]
            else:
                end = roots.get((pts[i - 1]["f_hz"], p["f_hz"]), pts[i - 1]["f_hz"])
            out.append((float(start), float(end)))
            start = None
    return out


#: A seed within this distance [Hz] (at its speed) of an already traced curve of the same
#: kind lies on that curve and is not traced again.
SEED_TOL_HZ = 0.05
#: Every this many points along a continued curve (and at both ends) the gait is re-solved
#: with the full verification.
VERIFY_EVERY = 5
CONTINUATION_NOTE = (
    "continued_curves: bifurcation curves in (V_des, f) by pseudo-arclength continuation of the "
    "gait equations plus a test function of the reflected half-map Jacobian (det(B+I) pitchfork, "
    "det(B-I) fold, 1 - a0^2 + a0 a2 - a1 complex pair on the unit circle), seeded at the "
    "columns' Brent roots; points with on_boundary true (crossing multipliers dominant, rho = 1) "
    "are the stability boundary, the others bifurcations inside the unstable region")
JUMP_NOTE = ("a 'jump' boundary point is where rho crosses 1 discontinuously (the liftoff leg "
             "switches and DP jumps): part of the stability boundary, but not a bifurcation, so "
             "no smooth test function vanishes there and it is not continued")


def _seed_gait(params, b: dict, touchdown: str, options: SolverOptions) -> Gait:
    """The verified gait at a located boundary point, re-solved from its stored state."""
    opts = replace(options, intervals=b.get("intervals", options.intervals))
    design = region_design(params, b["V_des"], b["f_hz"], touchdown)
    if "touchdown_state" in b:
        return solve_gait(params, design, opts, initial_state=b["touchdown_state"],
                          initial_durations=[b["stance_duration"]])
    return solve_gait(params, design, opts)


def _on_curve(curves, b: dict, kind: str) -> int | None:
    """Index of a traced curve of ``kind`` passing within SEED_TOL_HZ of boundary point ``b``."""
    for i, c in enumerate(curves):
        if c.kind == kind and any(abs(f - b["f_hz"]) < SEED_TOL_HZ for f in c.interpolate_f(b["V_des"])):
            return i
    return None


def _column_check(curve, boundary: list, speeds, options) -> list[dict]:
    """The curve at every column speed against the column's Brent boundary points.

    Each exact curve point at a column speed is matched to the nearest located boundary
    point of that column and re-solved with the full verification.
    """
    rows = []
    for V in speeds:
        cands = [b for b in boundary if b["status"] == "ok" and abs(b["V_des"] - V) < 1e-12]
        for q in curve.at_speed(float(V)):
            b = min(cands, key=lambda b: abs(b["f_hz"] - q["f_hz"]), default=None)
            if b is not None and abs(b["f_hz"] - q["f_hz"]) > SEED_TOL_HZ:
                b = None
            ver = verify_point(curve, q, options)
            rows.append({"V_des": float(V), "f_curve": q["f_hz"], "on_boundary": q["on_boundary"],
                         "f_brent": None if b is None else b["f_hz"],
                         "abs_diff_hz": None if b is None else abs(b["f_hz"] - q["f_hz"]),
                         "brent_crossing": None if b is None else b["crossing"],
                         "note": "" if b is not None else
                         f"no column root within {SEED_TOL_HZ} Hz: the column's grid missed it",
                         "verified": ver["verified"], "intervals": ver["intervals"],
                         "rho_error": ver.get("rho_error"),
                         "spectral_radius": ver.get("spectral_radius")})
    return rows


def continue_boundaries(params: Params, touchdown: str, speeds, freqs, columns: list,
                        options: SolverOptions | None = None, progress: bool = False) -> list[dict]:
    """Two-parameter continuation of the bifurcation curves through the located boundary.

    One curve per distinct seed (a located column boundary point whose crossing is an
    eigenvalue crossing, not a jump), traced in both directions inside the (V_des, f) box
    of the grid by :func:`~hexopt.analysis.bifurcation_curves.trace_curve`, verified every
    :data:`VERIFY_EVERY` points and at every column speed, where it is compared with the
    column's Brent root.

    Returns
    -------
    list of dict
        :meth:`~hexopt.analysis.bifurcation_curves.BifurcationCurve.to_dict` plus
        ``seeds`` (the boundary points on the curve, [V_des, f_hz]), ``seed_type`` (the
        column's classification of the seed), ``verification`` and ``column_check``.
        A seed whose gait cannot be re-solved gives ``{"status": "failed", ...}``.
    """
    opts = options or SolverOptions()
    boundary = [b for col in columns for b in col.get("boundary", [])]
    box = ((float(np.min(speeds)), float(np.max(speeds))), (float(np.min(freqs)), float(np.max(freqs))))
    design_at = functools.partial(region_design, params, touchdown=touchdown)
    traced, records = [], []  # traced: (BifurcationCurve, its record)
    for b in boundary:
        if b["status"] != "ok" or b["crossing"] in ("jump", "unresolved"):
            continue
        seed = _seed_gait(params, b, touchdown, opts)
        if not seed.success:
            records.append({"status": "failed", "seed": {"V_des": b["V_des"], "f_hz": b["f_hz"]},
                            "message": f"seed gait not re-solved: {seed.message}"})
            continue
        kind = seed_kind(half_multipliers(seed))
        i = _on_curve([c for c, _ in traced], b, kind)
        if i is not None:
            traced[i][1]["seeds"].append([b["V_des"], b["f_hz"]])
            continue
        curve = trace_curve(seed, design_at, box, kind)
        check_opts = replace(opts, intervals=curve.grid.n)
        rec = {"status": "ok", **curve.to_dict(), "seed_type": b["type"],
               "seeds": [[b["V_des"], b["f_hz"]]],
               "verification": verify_curve(curve, VERIFY_EVERY, check_opts),
               "column_check": _column_check(curve, boundary, speeds, check_opts)}
        traced.append((curve, rec))
        records.append(rec)
        if progress:
            print(f"  {touchdown}: {kind} curve from ({b['V_des']:.4g} m/s, {b['f_hz']:.6g} Hz): "
                  f"{len(curve.points)} points, {curve.time_s:.1f} s; {curve.stop_reasons}",
                  flush=True)
    return records


@dataclass
class RegionResult:
    """Stability region of one touchdown law.

    Attributes
    ----------
    touchdown : str
    speeds : ndarray, shape (n_V,)
        Column speeds V_des [m/s].
    freqs : ndarray, shape (n_f,)
        Grid frequencies [Hz].
    columns : list of dict
        :func:`region_column` records, one per speed.
    wall_time_s : float
        Wall time of the whole region [s]; from :func:`run_region`, which solves every
        law's columns in one map, the wall time of all of them.
    workers : int or str
        Worker processes, or the dask scheduler used.
    meta : dict
        Extra entries of the JSON record.
    continued : list of dict
        :func:`continue_boundaries` records: the boundary curves by two-parameter
        continuation (empty if not computed).
    """

    touchdown: str
    speeds: np.ndarray
    freqs: np.ndarray
    columns: list
    wall_time_s: float = float("nan")
    workers: object = 1
    meta: dict = field(default_factory=dict)
    continued: list = field(default_factory=list)

    @property
    def rho(self) -> np.ndarray:
        """Grid spectral radii, shape (n_f, n_V); NaN where no gait was found."""
        out = np.full((len(self.freqs), len(self.speeds)), np.nan)
        for j, col in enumerate(self.columns):
            for i, p in enumerate(col.get("points", [])):
                out[i, j] = p["spectral_radius"] if p["success"] else np.nan
        return out

    @property
    def boundary(self) -> list[dict]:
        """Every located boundary point, in order of V_des then f."""
        return [b for col in self.columns for b in col.get("boundary", [])]

    @property
    def n_solves(self) -> int:
        return int(sum(col.get("n_solves", 0) for col in self.columns))

    @property
    def n_failed_points(self) -> int:
        return int(sum(not p["success"] for col in self.columns for p in col.get("points", [])))

    def column(self, V_des: float) -> dict:
        j = int(np.argmin(np.abs(self.speeds - V_des)))
        if abs(self.speeds[j] - V_des) > 1e-9:
            raise ParameterError("V_des", V_des, f"one of the column speeds {self.speeds.tolist()}")
        return self.columns[j]

    def stable_intervals(self, V_des: float) -> list[tuple[float, float]]:
        """Stable frequency intervals [Hz] at a column speed."""
        return stable_intervals(self.column(V_des))

    def curves(self, max_gap_hz: float | None = None) -> list[dict]:
        """Boundary points chained across neighbouring columns into curves.

        A point joins the curve whose last point lies in the previous column, has the same
        ``direction`` and the nearest frequency within ``max_gap_hz`` (default 4 grid
        steps); otherwise it starts a curve.  Returns dicts with ``V_des``, ``f_hz``
        arrays, ``direction`` and the ``crossing`` kinds along it.
        """
        gap = max_gap_hz or 4 * float(np.median(np.diff(self.freqs)) if len(self.freqs) > 1 else 1)
        curves, active = [], []
        for col in self.columns:
            pts = [b for b in col.get("boundary", []) if b["status"] == "ok"]
            nxt = []
            for b in sorted(pts, key=lambda b: b["f_hz"]):
                cands = [c for c in active if c["direction"] == b["direction"]
                         and abs(c["f_hz"][-1] - b["f_hz"]) <= gap
                         and all(c is not n for n in nxt)]
                c = min(cands, key=lambda c: abs(c["f_hz"][-1] - b["f_hz"]), default=None)
                if c is None:
                    c = {"direction": b["direction"], "V_des": [], "f_hz": [], "crossing": []}
                    curves.append(c)
                c["V_des"].append(b["V_des"])
                c["f_hz"].append(b["f_hz"])
                c["crossing"].append(b["crossing"])
                nxt.append(c)
            active = nxt
        return curves

    def to_dict(self) -> dict:
        """JSON-able record (NaN as None when written by hexopt.results.io)."""
        return {"touchdown": self.touchdown, "speeds": self.speeds.tolist(),
                "freqs": self.freqs.tolist(), "units": {"V_des": "m/s", "f_hz": "Hz"},
                "spectral_radius_grid": self.rho.tolist(),
                "boundary": self.boundary,
                "stable_intervals": {f"{V:.6g}": self.stable_intervals(V) for V in self.speeds},
                "curves": self.curves(), "continued_curves": self.continued,
                "continuation_method": CONTINUATION_NOTE,
                "boundary_jumps": {"note": JUMP_NOTE,
                                   "points": [b for b in self.boundary if b.get("crossing") == "jump"]},
                "columns": self.columns,
                "n_solves": self.n_solves, "n_failed_grid_points": self.n_failed_points,
                "wall_time_s": self.wall_time_s, "workers": self.workers, **self.meta}

    def plot(self, ax=None, **kwargs):
        """Draw this region (see :func:`hexopt.plots.region.plot_region`)."""
        from hexopt.plots.region import plot_region
        return plot_region([self], ax=ax, **kwargs)


def _task_keys(tasks) -> list[str]:
    """Store keys naming a column by its law and speed, plus a digest of everything else."""
    keys = []
    for t in tasks:
        digest = hashlib.sha1(repr((t.params, t.freqs, t.grid_options, t.boundary_options,
                                    t.xtol)).encode()).hexdigest()[:10]
        keys.append(f"region_{t.touchdown}_V={t.V_des:.12g}_{digest}")
    return keys


def _column_tasks(params, speeds, freqs, touchdown, options, xtol):
    """The checked ``speeds`` and ``freqs`` (arrays), the options and the
    :class:`ColumnTask` per speed of :func:`stability_region`."""
    if touchdown not in TOUCHDOWN_LAWS:
        raise ParameterError("touchdown", touchdown, f"one of {TOUCHDOWN_LAWS}")
    speeds = np.atleast_1d(np.asarray(speeds, float))
    freqs = np.atleast_1d(np.asarray(freqs, float))
    if freqs.ndim != 1 or len(freqs) < 2 or np.any(np.diff(freqs) <= 0) or freqs[0] <= 0:
        raise ParameterError("freqs", freqs.tolist(), "at least 2 increasing frequencies > 0 Hz")
    if speeds.ndim != 1 or speeds.size == 0 or not np.all(np.isfinite(speeds)):
        raise ParameterError("speeds", speeds.tolist(), "a non-empty list of finite speeds [m/s]")
    if not xtol > 0:
        raise ParameterError("xtol", xtol, "a tolerance > 0 Hz")
    opts = options or SolverOptions()
    # Grid solves are warm-started and converge in 3-5 iterations where a gait exists; a
    # lower cap keeps the points with no gait (most of the cost) from running 200.
    grid_opts = SolverOptions(**{**opts.__dict__, "verify": False, "max_iter": min(opts.max_iter, 60)})
    tasks = [ColumnTask(params, float(V), tuple(map(float, freqs)), touchdown, grid_opts, opts, xtol)
             for V in speeds]
    return speeds, freqs, opts, tasks


def _compile_for_workers(params, opts, workers, scheduler):
    """Compile (or load) the functions the columns share before workers start, so that
    each worker only loads the cached libraries instead of all compiling them.  In one
    process the compile policy of :mod:`hexopt.compiled` applies as everywhere else (on
    a cold cache a synchronous compile of all of them costs about a minute; a few
    columns are cheaper uncompiled while the libraries build in the background)."""
    if workers > 1 or scheduler is not None:
        precompile(model(params), opts.intervals, opts.substeps)


def stability_region(params: Params, speeds, freqs, touchdown: str = "nominal", workers: int = 1,
                     scheduler=None, store=None, progress: bool = True, *,
                     options: SolverOptions | None = None, xtol: float = XTOL,
                     continuation: bool = True) -> RegionResult:
    """Spectral radii on a (V_des, f) grid, the located boundaries rho = 1 and their curves.

    Parameters
    ----------
    params : Params
    speeds : array_like
        Desired speeds V_des [m/s] (the columns).
    freqs : array_like
        Increasing stride frequencies [Hz] of the scan in each column.
    touchdown : {"nominal", "appendix", "outward"}
        Foot placement law (:func:`~hexopt.model.laws.touchdown_feet`).
    workers, scheduler, store, progress
        As in :func:`~hexopt.app.parallel.map_points` (one point = one column).
    options : SolverOptions, optional
        Settings of the verified boundary solves (default ``SolverOptions()``); the grid
        and root-finding solves use the same without verification.
    xtol : float
        Tolerance [Hz] of the boundary frequencies.
    continuation : bool
        Continue the bifurcation curves through the located points in (V_des, f)
        (:func:`continue_boundaries`, in this process after the columns).

    Returns
    -------
    RegionResult
    """
    speeds, freqs, opts, tasks = _column_tasks(params, speeds, freqs, touchdown, options, xtol)
    _compile_for_workers(params, opts, workers, scheduler)
    t0 = time.perf_counter()
    cols = map_points(region_column, tasks, keys=_task_keys(tasks), workers=workers,
                      scheduler=scheduler, store=store, progress=progress,
                      desc=f"region ({touchdown})")
    t1 = time.perf_counter()
    continued = continue_boundaries(params, touchdown, speeds, freqs, cols, opts, progress) \
        if continuation else []
    meta = {"columns_time_s": t1 - t0, "continuation_time_s": time.perf_counter() - t1}
    return RegionResult(touchdown, speeds, freqs, cols, time.perf_counter() - t0,
                        workers if scheduler is None else str(scheduler), meta, continued)


def _continued_law(task) -> dict:
    """Worker: :func:`continue_boundaries` of one touchdown law (picklable, JSON-able)."""
    params, law, speeds, freqs, columns, options = task
    t0 = time.perf_counter()
    curves = continue_boundaries(params, law, speeds, freqs, columns, options or SolverOptions())
    return {"status": "ok", "curves": curves, "time_s": time.perf_counter() - t0}


# --- the paper's figure --------------------------------------------------------------------

DEFAULT_SPEEDS = np.round(np.arange(0.10, 0.6001, 0.025), 6)
DEFAULT_FREQS = np.round(np.arange(5.0, 20.001, 0.5), 6)


def protocol_stability(regions: dict, speeds) -> dict:
    """Whether each protocol's f(V_des) lies in the stable region, column by column.

    Protocol IV takes the region of its touchdown law (the Appendix as printed) where that
    was computed, else the nominal one; with an ``"outward"`` region there is also
    ``"4-outward"``, protocol IV with the text's "forward and out" reading.
    """
    cases = [(str(n), law, PROTOCOL_TOUCHDOWN[n]) for n, law in PROTOCOL_FREQUENCY.items()]
    if "outward" in regions:
        cases.append(("4-outward", PROTOCOL_FREQUENCY[4], "outward"))
    out = {}
    for name, law, td in cases:
        rows = []
        for V in speeds:
            reg = regions[td] if td in regions and np.any(np.isclose(regions[td].speeds, V)) \
                else regions["nominal"]
            f = float(law(V))
            rows.append({"V_des": float(V), "f_hz": f, "touchdown": reg.touchdown,
                         "stable": any(a <= f <= b for a, b in reg.stable_intervals(V))})
        out[name] = rows
    return out


def _pool(workers: int, scheduler):
    """One :class:`~hexopt.app.parallel.LocalPool` for every map of :func:`run_region`
    (each new pool costs its workers' start-up again), or None without local workers."""
    if scheduler is not None or workers <= 1:
        return contextlib.nullcontext(None)
    return LocalPool(workers)


def run_region(out_dir, params: Params | None = None, speeds=None, freqs=None, *,
               touchdown_laws=("nominal", "appendix", "outward"), workers: int = 2, scheduler=None,
               store=None, progress: bool = True, options: SolverOptions | None = None,
               xtol: float = XTOL) -> dict:
    """Compute Fig. 14 and write ``region.json`` and ``fig14_region.png`` to ``out_dir``.

    The shifted touchdown laws equal the nominal one for V_des <= 0.25 m/s, so their regions
    are only computed from 0.25 m/s up (the dash-dotted boundary of Fig. 14 is the
    Appendix law; ``"outward"`` is the text's "forward and out" reading, docs/design.md).

    Returns
    -------
    dict
        ``{law: RegionResult}``.
    """
    from hexopt.results.io import write_json_atomic
    from hexopt.plots.region import region_figure

    params = params or Params()
    speeds = DEFAULT_SPEEDS if speeds is None else np.asarray(speeds, float)
    freqs = DEFAULT_FREQS if freqs is None else np.asarray(freqs, float)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    laws = {}
    for law in touchdown_laws:
        sp = speeds if law == "nominal" else speeds[speeds >= 0.25 - 1e-12]
        if sp.size:
            laws[law] = _column_tasks(params, sp, freqs, law, options, xtol)
    tasks = [t for *_, ts in laws.values() for t in ts]
    keys = _task_keys(tasks)
    _compile_for_workers(params, options or SolverOptions(), workers, scheduler)
    # Every law's columns in one map, the costliest first (the faster speeds, where more
    # grid points have no gait: 0.1 s a column at 0.2 m/s, 2-3 s at 0.55 m/s), so that the
    # cheap ones fill the workers' last gaps; then the curve continuations on the same
    # workers.  Only the order of the work changes: each column is solved on its own.
    order = sorted(range(len(tasks)), key=lambda i: -tasks[i].V_des)
    with _pool(workers, scheduler) as pool:
        done = map_points(region_column, [tasks[i] for i in order],
                          keys=[keys[i] for i in order], workers=workers, scheduler=scheduler,
                          store=store, progress=progress, desc="region columns", pool=pool)
        cols = [None] * len(tasks)
        for j, i in enumerate(order):
            cols[i] = done[j]
        columns_wall = time.perf_counter() - t0
        regions, start = {}, 0
        for law, (sp, fr, _, ts) in laws.items():
            own = cols[start:start + len(ts)]
            start += len(ts)
            regions[law] = RegionResult(
                law, sp, fr, own, columns_wall, workers if scheduler is None else str(scheduler),
                {"columns_time_s": sum(c.get("time_s", 0.0) for c in own)})
        # The laws' curve continuations are independent: one task each (serially in this
        # process they were a quarter of the figure's time).
        tasks = [(params, law, r.speeds, freqs, r.columns, options) for law, r in regions.items()]
        done = map_points(_continued_law, tasks, keys=list(regions), workers=workers,
                          scheduler=scheduler, progress=progress, desc="boundary curves",
                          pool=pool)
    for (law, r), res in zip(regions.items(), done):
        r.continued = res["curves"] if res.get("status") == "ok" else \
            [{"status": "failed", "message": f"continuation failed: {res.get('message')}"}]
        r.meta["continuation_time_s"] = res.get("time_s", float("nan"))
    doc = {"figure": "Fig. 14", "description": "stability region of symmetric straight gaits "
           "in the (V_des, f) plane; boundaries located where the spectral radius is 1 (Brent "
           "per column) and continued in (V_des, f) as bifurcation curves (continued_curves)",
           "params": params, "regions": {k: r.to_dict() for k, r in regions.items()},
           "protocols": protocol_stability(regions, speeds) if "nominal" in regions else {},
           "n_solves": sum(r.n_solves for r in regions.values()),
           "wall_time_s": time.perf_counter() - t0,
           "workers": workers if scheduler is None else str(scheduler)}
    write_json_atomic(out / "region.json", doc)
    region_figure(list(regions.values()), out / "fig14_region.png")
    return regions
