"""Continuation of gait branches along the desired speed V_des (or any scalar parameter).

Natural-parameter continuation (:func:`continue_branch`): each point is warm-started from
its neighbour.  When a step fails (a fold, or the guess falls outside the basin of
Newton-like convergence) the step is halved down to ``min_step``; a branch that still
cannot be continued ends there and the reason is recorded, so the caller sees where the
branch stops.

Pseudo-arclength continuation (:func:`arclength_branch`): the curve of solutions of the
condensed gait equations is followed by its arclength, so it passes folds; every reported
point is re-solved and verified by :func:`~hexopt.analysis.gait.solve_gait`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Callable

import casadi as ca
import numpy as np

from hexopt.analysis.arclength import CurvePoint, correct, gait_equations, tangent, trace
from hexopt.analysis.plausibility import check_point
from hexopt.analysis.gait import Gait, SolverOptions, solve_gait
from hexopt.maps.poincare import half_stride_multipliers
from hexopt.model.dynamics import model
from hexopt.params import Design, Params
from hexopt.results.records import (BifurcationKind, CurveEnd, Fold, FoldSheet, GaitStatus, Stop,
                                    stop_end)
from hexopt.sim.simulator import section_to_state, state_to_section


@dataclass
class Branch:
    """Gaits along one branch, in order of continuation.

    Attributes
    ----------
    gaits : list of Gait
        Natural: every requested speed, failed points included (``success`` False), in
        order of V_des.  Arclength: in order of arclength (the parameter turns at folds).
    symmetric : bool
    ended : str
        Why continuation stopped early ("" if it reached every speed); arclength: a
        :class:`~hexopt.results.records.Stop` whose ``end`` says why.
    method : {"natural", "arclength"}
    parameter : str
        Name of the continuation parameter (``"V_des"``, ``"f_hz"``, ...).
    folds : list of Fold
        Arclength only: located folds (:class:`~hexopt.results.records.Fold`).
    fold_gaits : list of tuple of Gait
        Arclength only, in-process: the Gait objects re-solved on both sheets of each fold
        (the records' ``sheets``), for callers that go on from them.
    events : list of dict
        Arclength only: changes of lifting legs or kink grid along the branch.
    """

    gaits: list = field(default_factory=list)
    symmetric: bool = True
    ended: str = ""
    method: str = "natural"
    parameter: str = "V_des"
    folds: list = field(default_factory=list)
    fold_gaits: list = field(default_factory=list)
    events: list = field(default_factory=list)

    @property
    def ok(self):
        return [g for g in self.gaits if g.success]

    def speeds(self):
        return np.array([g.design.V_des for g in self.gaits])


def continue_branch(params: Params, design_at: Callable[[float], Design], speeds,
                    options: SolverOptions, start: Gait | None = None,
                    formulation: str | None = None, on_point=None, min_step=1e-3) -> Branch:
    """Follow a branch of gaits through ``speeds`` (in the given order).

    Parameters
    ----------
    params : Params
    design_at : callable
        ``design_at(V_des) -> Design`` (the speed protocol).
    speeds : sequence of float
        V_des values [m/s] in continuation order.
    options : SolverOptions
    start : Gait, optional
        Warm start for the first point.
    formulation : str, optional
        "symmetric" or "full"; default ``options.formulation``.
    on_point : callable, optional
        ``on_point(gait)`` after every requested point (progress, saving).
    min_step : float
        Smallest intermediate step [m/s] tried between two requested points.
    """
    form = formulation or options.formulation
    branch = Branch(symmetric=form == "symmetric")
    prev, before = start, None
    for V in speeds:
        g = next_point(params, design_at, V, options, prev, form, min_step, before=before)
        branch.gaits.append(g)
        if on_point is not None:
            on_point(g)
        if g.success:
            prev, before = g, prev
        elif prev is not None and not branch.ended:
            branch.ended = f"no convergence at V_des = {V:.4g} m/s: {g.message}"
    return branch


#: Largest continuation step in V_des [m/s]: requested speeds farther apart are joined by
#: unreported intermediate points, so that a gait does not depend on which other speeds
#: were asked for (one step of 0.16 m/s jumped to another straight branch of the upright
#: posture).  The paper's protocols are spaced 0.01 m/s, within it.
MAX_STEP = 0.02

#: The on-branch check of a natural-continuation step (:func:`off_branch`).  The mean
#: speed may miss its prediction by ``BRANCH_SPEED_SLACK`` per m/s of step, plus
#: ``|slope - 1|`` per m/s (a steep branch, near a fold, is predicted less well), plus
#: ``BRANCH_SPEED_FLOOR`` [m/s]; the fixed point may miss its prediction by
#: ``BRANCH_STATE_SLACK`` scale units per ``MAX_STEP`` of step plus half the predicted move.
BRANCH_SPEED_SLACK = 0.5
BRANCH_SPEED_FLOOR = 2e-3
BRANCH_STATE_SLACK = 3.0
#: Scales of the section coordinates (v [m/s], delta [rad], theta [rad], omega [rad/s]) in
#: the distance of the on-branch check.
BRANCH_SCALE = np.array([0.05, 0.05, 0.05, 1.0])


def off_branch(prev, gait, before=None) -> str:
    """Why ``gait`` is not on the branch continued from ``prev`` ("" if it is).

    The prediction is the secant through ``before`` and ``prev`` where both are given,
    else ``prev`` itself with d<v>/dV_des = 1 (the design path's mean speed is V_des).
    Two tests, each with the tolerances of the module constants:

    - <v> continuity: |<v> - <v>_pred| <= (BRANCH_SPEED_SLACK + |slope - 1|) |dV| +
      BRANCH_SPEED_FLOOR;
    - distance: max_k |x_k - x_pred,k| / BRANCH_SCALE_k <= BRANCH_STATE_SLACK |dV| /
      MAX_STEP + 0.5 max_k |x_pred,k - x_prev,k| / BRANCH_SCALE_k, over the section state
      x = (v, delta, theta, omega) at left touchdown.

    Parameters
    ----------
    prev, gait : Gait or GaitRecord
        The last point of the branch and the new one (both successful).
    before : Gait or GaitRecord, optional
        The point before ``prev`` on the branch (a secant prediction).
    """
    Vp, dV = prev.V_des, gait.V_des - prev.V_des
    if not (gait.success and prev.success) or dV == 0:
        return ""
    x_prev = np.asarray(prev.fixed_point, float)
    slope, tangent = 1.0, np.zeros(4)
    if before is not None and before.success:
        Vb = before.V_des
        if Vb != Vp:
            slope = (prev.mean_speed - before.mean_speed) / (Vp - Vb)
            tangent = (x_prev - np.asarray(before.fixed_point, float)) / (Vp - Vb)
    v_pred = prev.mean_speed + slope * dV
    v_tol = (BRANCH_SPEED_SLACK + abs(slope - 1.0)) * abs(dV) + BRANCH_SPEED_FLOOR
    if not abs(gait.mean_speed - v_pred) <= v_tol:
        return (f"<v> = {gait.mean_speed:.4g} m/s where the branch predicts {v_pred:.4g} m/s "
                f"(+- {v_tol:.2g}) from V_des = {Vp:.4g} m/s")
    x_pred = x_prev + tangent * dV
    dist = float(np.max(np.abs(np.asarray(gait.fixed_point, float) - x_pred) / BRANCH_SCALE))
    allowed = BRANCH_STATE_SLACK * abs(dV) / MAX_STEP + \
        0.5 * float(np.max(np.abs(x_pred - x_prev) / BRANCH_SCALE))
    if not dist <= allowed:
        return (f"the fixed point is {dist:.3g} scale units from the branch's prediction "
                f"(allowed {allowed:.3g}) from V_des = {Vp:.4g} m/s")
    return ""


def _on_branch(g, prev, before):
    """``g``, or, where it is off the branch continued from ``prev``, a failed copy."""
    why = off_branch(prev, g, before) if prev is not None else ""
    if not why:
        return g
    return replace(g, success=False, status=GaitStatus.OFF_BRANCH,
                   message=f"off the continued branch: {why}")


def next_point(params, design_at, V, options, prev, form=None, min_step=1e-3, initial_state=None,
               max_step=MAX_STEP, before=None):
    """Solve at V from ``prev`` (or ``initial_state``), in steps of at most ``max_step``
    [m/s] through unreported intermediate speeds, halving the step on failure.

    Every step is checked to stay on the branch it continues (:func:`off_branch`, with
    ``before`` the point before ``prev`` if known); a step that lands elsewhere counts as
    failed and is halved.  A point that cannot be reached on the branch is returned with
    status ``off_branch``."""
    if not check_point(params, design_at(V)).ok:  # no walk towards a point without a gait
        return solve_gait(params, design_at(V), options, formulation=form)
    if prev is not None and prev.success and abs(V - prev.design.V_des) > max_step:
        n = int(math.ceil(abs(V - prev.design.V_des) / max_step - 1e-9))
        for Vi in np.linspace(prev.design.V_des, V, n + 1)[1:-1]:
            step = next_point(params, design_at, float(Vi), options, prev, form, min_step,
                              max_step=max_step, before=before)
            if not step.success:
                break  # solve at V from the last good point, as before
            prev, before = step, prev
    g = _on_branch(solve_gait(params, design_at(V), options, guess=prev, formulation=form,
                              initial_state=initial_state), prev, before)
    if g.success or prev is None or not prev.success:
        return g
    V0, step = prev.design.V_des, (V - prev.design.V_des) / 2
    cur, last = prev, before
    while abs(step) >= min_step:
        trial = _on_branch(solve_gait(params, design_at(V0 + step), options, guess=cur,
                                      formulation=form), cur, last)
        if trial.success:
            cur, last, V0 = trial, cur, V0 + step
            g = _on_branch(solve_gait(params, design_at(V), options, guess=cur, formulation=form),
                           cur, last)
            if g.success:
                return g
            step = (V - V0) / 2
        else:
            step /= 2
    return g


def sheet_labels(speeds, start: int, folds=()) -> list[str]:
    """Name the sheet of every point of a branch traced by arclength.

    The sheets are the pieces of the branch on which V_des is monotone; two meet at a
    fold, where the direction of travel in V_des turns.  The sheet holding the start
    point (continued from the design state) is ``design``; another is ``past fold V m/s``
    with the folds crossed from the design sheet to it (comma-separated), V from the
    located fold nearest the turn where one is given, else the turning point.

    Parameters
    ----------
    speeds : sequence of float
        V_des [m/s] of the points in order of arclength.
    start : int
        Index of the start point.
    folds : sequence of Fold, optional
        Located folds (their ``V_des``).

    Examples
    --------
    >>> sheet_labels([0.3, 0.2, 0.1, 0.2, 0.3], start=0)
    ['design', 'design', 'design', 'past fold 0.1 m/s', 'past fold 0.1 m/s']
    >>> sheet_labels([0.3, 0.1, 0.1, 0.3], start=3)
    ['past fold 0.1 m/s', 'past fold 0.1 m/s', 'design', 'design']
    """
    sheet, turns, direction = [0], [], 0
    for a, b in zip(speeds, speeds[1:]):
        d = int(np.sign(b - a))
        if d == 0:  # one speed twice in a row: the fold lies between (a sheet is monotone)
            turns.append(a)
        elif direction and d != direction:
            turns.append(a)
        direction = d
        sheet.append(len(turns))
    located = [f.V_des for f in folds if np.isfinite(f.V_des)]

    def fold_at(V):
        return min(located, key=lambda f: abs(f - V)) if located else V

    home = sheet[start]
    labels = []
    for k in sheet:
        crossed = turns[home:k] if k > home else turns[k:home][::-1]
        labels.append("design" if k == home else
                      "past fold " + ", ".join(f"{fold_at(V):.4g}" for V in crossed) + " m/s")
    return labels


# --- pseudo-arclength continuation ---------------------------------------------------------

#: Floors of the variable scales: angles [rad], velocities [m/s], yaw rates [rad/s].
_FLOOR = {"angle": 0.05, "velocity": 0.05, "rate": 0.5}
#: Relative distance (in scaled variables) under which a re-solved gait is "the same".
SAME_TOL = 1e-6


@dataclass(frozen=True)
class _Segment:
    """A piece of branch with one structure: formulation, grids and lifting legs."""

    form: str
    grids: tuple
    lift: tuple  # tripod index 0-2 of the lifting leg per stance

    @property
    def e(self):
        return np.concatenate([np.eye(3)[j] for j in self.lift])


def _segment_of(gait: Gait, form: str) -> tuple[_Segment, np.ndarray]:
    """The structure of ``gait`` and its condensed unknowns z (layout of
    :func:`~hexopt.transcription.periodic.condensed_function`)."""
    n_st = 1 if form == "symmetric" else 2
    x = np.array(gait.fixed_point, float)
    if form == "full":
        x[2] = 0.0  # gauge theta0 = 0 (the full stride is rotation invariant)
    s0 = section_to_state(x)
    z0 = s0[2:] if form == "symmetric" else s0[3:]
    lift = tuple((leg - 1) % 3 for leg in gait.liftoff_legs[:n_st])
    seg = _Segment(form, tuple(gait.grids[:n_st]), lift)
    return seg, np.r_[z0, gait.stance_durations[:n_st]]


def _state(z, form):
    """Touchdown state (6,) from condensed unknowns z."""
    nz = 4 if form == "symmetric" else 3
    return np.r_[np.zeros(6 - nz), z[:nz]]


def _scales(z, form, c_scale):
    """Variable scales of y = (z, c): magnitudes with floors, c by ``c_scale``."""
    kinds = (["angle"] if form == "symmetric" else []) + ["velocity", "velocity", "rate"]
    floors = [_FLOOR[k] for k in kinds] + list(0.1 * np.abs(z[len(kinds):]))
    return np.r_[np.maximum(np.abs(z), floors), c_scale]


class _Equations:
    """F(y) = r(z, p(c)) of one segment with its Jacobian [r_z, r_p dp/dc].

    Guards are divided by the largest force amplitude so that every row is O(1).
    """

    def __init__(self, params, design_at, seg: _Segment):
        self.params, self.design_at, self.seg = params, design_at, seg
        self.mdl = model(params)
        self.fn = gait_equations(self.mdl, seg.form, seg.grids)
        self.n_st = len(seg.grids)
        self.f_scale = max(float(np.max(np.abs(params.amplitudes))), 1e-30)

    def p(self, c):
        return self.mdl.layout.pack(self.params, self.design_at(float(c)))

    def dp_dc(self, c):
        h = 1e-6 * max(1.0, abs(c))
        return (self.p(c + h) - self.p(c - h)) / (2 * h)

    def evaluate(self, y):
        """``(r, J, F)`` at y = (z, c): scaled residual, its Jacobian (n-1, n), forces."""
        z, c = y[:-1], float(y[-1])
        out = self.fn.call([ca.DM(z), ca.DM(self.p(c)), ca.DM(self.seg.e)])
        r, rz, rp, F = (np.asarray(o, float) for o in out)
        rows = np.ones(len(z))
        rows[len(z) - self.n_st:] = 1.0 / self.f_scale
        J = np.hstack([rz, (rp @ self.dp_dc(c))[:, None]]) * rows[:, None]
        return r.ravel() * rows, J, F

    def __call__(self, y):
        r, J, _ = self.evaluate(y)
        return r, J

    def violation(self, y) -> str:
        """Why y is not a gait of this segment's structure (a :class:`Stop`; "" if it is
        one)."""
        z, c = y[:-1], float(y[-1])
        try:
            half = math.pi / self.design_at(c).omega
        except ValueError as exc:
            return Stop(CurveEnd.OUT_OF_DOMAIN, f"no design at c = {c:.6g}: {exc}")
        for k, grid in enumerate(self.seg.grids):
            T = z[len(z) - self.n_st + k]
            if not grid.kink and T > half:
                return Stop(CurveEnd.KINK, f"kink: stance {k + 1} passes pi/Omega (T = {T:.6g} s)")
            if grid.kink and T < half:
                return Stop(CurveEnd.KINK, f"kink: stance {k + 1} ends before pi/Omega (T = {T:.6g} s)")
            if T < 0.2 * half or T > 2 * half:
                return Stop(CurveEnd.DURATION,
                            f"stance {k + 1} duration {T:.6g} s out of [0.2, 2] pi/Omega")
        _, _, F = self.evaluate(y)
        guard = np.zeros(F.shape, bool)
        col = 0
        for grid, j in zip(self.seg.grids, self.seg.lift):
            col += grid.n_intervals * grid.substeps
            guard[j, col - 1] = True
        bad = np.argwhere((F < 0.0) & ~guard)
        if len(bad):
            legs = sorted({int(i) + 1 for i, _ in bad})
            return Stop(CurveEnd.FORCE_SIGN, f"force: F < 0 before liftoff for tripod leg(s) {legs}")
        return ""


def _pin(fun, y, c, scale):
    """Correct ``y`` onto the curve at c fixed (Newton along z only), or None."""
    e_c = np.zeros(len(y))
    e_c[-1] = 1.0
    guess = np.r_[y[:-1], c]
    out = correct(fun, guess, guess, e_c, 0.0, scale)
    return None if out is None else out[0]


@dataclass
class _Piece:
    """Accepted points of one segment, in order of arclength."""

    seg: _Segment
    eq: _Equations
    points: list
    scale: np.ndarray


def arclength_branch(params: Params, design_at: Callable[[float], Design], c_range,
                     options: SolverOptions, start: Gait, *, c0: float | None = None,
                     direction: int = 1, step: float = 0.01, report=None,
                     formulation: str | None = None, on_point=None, max_points: int = 2000,
                     max_switches: int = 8, name: str = "V_des") -> Branch:
    """Follow a branch of gaits in a scalar parameter c by pseudo-arclength continuation.

    The curve r(z, p(c)) = 0 in y = (z, c) is traced with
    :func:`hexopt.analysis.arclength.trace`: z the condensed unknowns of the formulation
    (symmetric: [theta0, xdot0, ydot0, thetadot0, T]; full: [xdot0, ydot0, thetadot0, T_L,
    T_R]), dr/dc = r_p dp/dc with dp/dc by central differences of
    ``mdl.layout.pack(params, design_at(c))``.  Arclength is measured in y / scale with
    z scaled by its magnitude (floors 0.05 rad, 0.05 m/s, 0.5 rad/s, 10 % of each duration)
    and c by ``step``, and no step moves c by more than about ``step``.

    The trace ends where c leaves ``c_range`` (a last point is pinned to the bound).  It
    changes structure where a traced point stops being a gait of the current one: another
    leg's force goes negative before liftoff, or a stance crosses pi/Omega (kink node
    added or removed).  Then :func:`solve_gait` re-solves there, picking the lifting legs
    and grids by simulation, and the trace goes on from its answer in the same direction of
    c (at most ``max_switches`` times).  A sign change of dc/ds between two points is a
    fold, located by Brent's method on the c-component of the tangent along the arc.

    Parameters
    ----------
    params : Params
    design_at : callable
        ``design_at(c) -> Design``, e.g. a speed protocol (c = V_des [m/s]) or
        ``lambda f: Design(0.25, f)`` (c = f [Hz]).
    c_range : (float, float)
        Interval of c to stay in.
    options : SolverOptions
    start : Gait
        A verified gait on the branch at c = ``c0``.
    c0 : float, optional
        Its c (default ``start.design.V_des``).
    direction : {1, -1}
        Initial direction of travel in c.
    step : float
        Largest change of c per step (units of c); also the first step.
    report : sequence of float, optional
        c values at which to report verified gaits (each time the branch passes one after
        the start, in order of arclength); default every traced point.
    formulation : {"symmetric", "full"}, optional
        Default ``options.formulation``.
    on_point : callable, optional
        ``on_point(gait)`` after every reported gait (progress, saving).
    max_points : int
        Traced points per segment at most.
    max_switches : int
        Changes of structure (lifting legs, kink) allowed.
    name : str
        Name of c in messages and in the fold entries.

    Returns
    -------
    Branch
        ``gaits`` in order of arclength (c is not monotone past a fold); ``folds`` the
        located folds; ``events`` the structure changes; ``ended`` why the trace stopped.
        Every reported gait was re-solved by :func:`solve_gait` from the traced state and
        is on the traced curve (``solver["continuation"]`` records the distance).
    """
    form = formulation or options.formulation
    if not start.success:
        raise ValueError("start: a successful gait is needed to start arclength continuation")
    lo, hi = sorted(map(float, c_range))
    c0 = start.design.V_des if c0 is None else float(c0)
    branch = Branch(symmetric=form == "symmetric", method="arclength", parameter=name)
    pieces, gait, sign = [], start, int(np.sign(direction)) or 1
    for _ in range(max_switches + 1):
        seg, z = _segment_of(gait, form)
        eq = _Equations(params, design_at, seg)
        scale = _scales(z, form, step)
        piece, why, bad = _trace_piece(eq, np.r_[z, c0], sign, scale, (lo, hi), max_points, name)
        pieces.append(piece)
        if why.end is CurveEnd.CORRECTOR_FAILED and piece.points:
            # the curve may go on with another structure: try one step ahead
            last = piece.points[-1]
            why, bad = _describe_end(eq, last.y, why), last.y + last.tangent * scale
        elif why.end not in (CurveEnd.KINK, CurveEnd.FORCE_SIGN) or not piece.points:
            branch.ended = why
            break
        # Structure change: let the simulation pick legs and grids at the offending point.
        c_bad = float(bad[-1])
        g = solve_gait(params, design_at(c_bad), options, formulation=form,
                       initial_state=_state(bad[:-1], form),
                       initial_durations=list(bad[len(bad) - len(seg.grids):-1]))
        new = _segment_of(g, form)[0] if g.success else None
        if new is None or new == seg:
            branch.ended = Stop(CurveEnd.NO_OTHER_STRUCTURE,
                                f"{why} at {name} = {c_bad:.6g}; no gait of another structure "
                                f"there ({g.message})")
            break
        branch.events.append({"type": "structure", name: c_bad, "reason": why,
                              "liftoff_legs": list(g.liftoff_legs),
                              "kinks": [gr.kink for gr in g.grids[:len(new.grids)]]})
        sign = int(np.sign(piece.points[-1].tangent[-1])) or sign
        gait, c0 = g, c_bad
    else:
        branch.ended = Stop(CurveEnd.TOO_MANY_SWITCHES, f"more than {max_switches} structure changes")
    for piece in pieces:
        for fold, sheets in _folds(piece, params, design_at, options, name):
            branch.folds.append(fold)
            branch.fold_gaits.append(sheets)
    for g in _report(pieces, params, design_at, options, report, name):
        branch.gaits.append(g)
        if on_point is not None:
            on_point(g)
    return branch


def _trace_piece(eq, y0, sign, scale, c_range, max_points, name):
    """Trace one segment; returns (piece, reason, first invalid y or None)."""
    lo, hi = c_range
    state = {"bad": None}

    def stop(y, t, k):
        why = eq.violation(y)
        if why:
            state["bad"] = y
            return why
        if not lo - 1e-12 <= y[-1] <= hi + 1e-12:
            state["bad"] = y
            return Stop(CurveEnd.LEFT_BOX, "range")
        return ""

    t0 = np.zeros(len(y0))
    t0[-1] = sign
    points, why = trace(eq, y0, t0, 1.0, scale=scale, max_points=max_points,
                        ds_min=1.0 / 256, ds_max=1.0, stop=stop)
    why = Stop(stop_end(why, len(points), max_points), why)
    if state["bad"] is not None:
        points = points[:-1]  # the offending point is not a gait of this segment
    if why.end is CurveEnd.LEFT_BOX and points:
        c_end = hi if state["bad"][-1] > hi else lo
        y_end = _pin(eq, _lerp(points[-1].y, state["bad"], c_end), c_end, scale)
        if y_end is not None and not eq.violation(y_end):
            _, J = eq(y_end)
            points.append(CurvePoint(y_end, tangent(J, scale, points[-1].tangent), 0.0, 0, 0.0))
        why = Stop(CurveEnd.LEFT_BOX, f"{name} left [{lo:.6g}, {hi:.6g}]")
    return _Piece(eq.seg, eq, points, scale), why, state["bad"]


def _describe_end(eq, y, why):
    """``why`` (a Stop) with the stance durations at the last point, naming a kink graze."""
    half = math.pi / eq.design_at(float(y[-1])).omega
    ratios = y[len(y) - 1 - eq.n_st:-1] / half
    msg = f"{why}; T / (pi/Omega) = " + ", ".join(f"{r:.5f}" for r in ratios)
    if np.any(np.abs(ratios - 1.0) < 1e-3):
        msg += " (liftoff grazes the kink at pi/Omega, where every design force touches zero)"
    return Stop(why.end, msg)


def _lerp(ya, yb, c):
    """Point on the chord from ``ya`` to ``yb`` where the last coordinate equals c."""
    w = 0.0 if yb[-1] == ya[-1] else (c - ya[-1]) / (yb[-1] - ya[-1])
    return ya + w * (yb - ya)


def _folds(piece, params, design_at, options, name):
    """Folds of one piece: sign changes of dc/ds, located along the arc by Brent; a list of
    (Fold record, the sheets' Gait objects)."""
    out = []
    for a, b in zip(piece.points, piece.points[1:]):
        if a.tangent[-1] * b.tangent[-1] > 0:
            continue
        out.append(_locate_fold(piece, a, b, params, design_at, options, name))
    return out


def locate_fold(fun, a: CurvePoint, b: CurvePoint, scale, xtol=1e-12) -> np.ndarray:
    """The fold of a traced curve between consecutive points ``a`` and ``b``.

    A fold of the last coordinate c is a zero of the c-component of the unit tangent;
    it is found by Brent's method in the arclength s from ``a`` (each evaluation corrects
    the predictor a.y + s a.tangent onto the curve, as :func:`trace` does).

    Parameters
    ----------
    fun : callable
        ``fun(y) -> (F, J)`` as for :func:`~hexopt.analysis.arclength.trace`.
    a, b : CurvePoint
        With tangents whose last components have opposite signs; ``b.ds`` is the step
        (scaled arclength) from ``a`` to ``b``.
    scale : ndarray, shape (n,)
    xtol : float
        Tolerance in scaled arclength.

    Returns
    -------
    ndarray, shape (n,)
        y at the fold.

    Raises
    ------
    RuntimeError
        If the corrector fails on the way; ValueError if the tangents do not bracket.
    """
    cache = {}

    def dc_ds(s):
        out = correct(fun, a.y + s * a.tangent * scale, a.y, a.tangent, s, scale)
        if out is None:
            raise RuntimeError(f"corrector failed at s = {s:.3g} near the fold")
        _, J = fun(out[0])
        cache[s] = out[0]
        return tangent(np.asarray(J, float), scale, a.tangent)[-1]

    from scipy.optimize import brentq  # lazily: 0.5 s of imports
    s_f = brentq(dc_ds, 0.0, b.ds, xtol=xtol, rtol=4 * np.finfo(float).eps)
    if s_f not in cache:
        dc_ds(s_f)
    return cache[s_f]


def _locate_fold(piece, a, b, params, design_at, options, name):
    """The fold between points ``a`` and ``b``: its y, the half-map multiplier mu there,
    and verified gaits on both sheets next to it."""
    eq, scale = piece.eq, piece.scale
    symmetric = piece.seg.form == "symmetric"
    try:
        y = locate_fold(eq, a, b, scale)
    except (RuntimeError, ValueError) as exc:
        c = 0.5 * (a.y[-1] + b.y[-1])
        d = design_at(c)
        return Fold(type=BifurcationKind.FOLD, V_des=d.V_des, f_hz=d.f_hz,
                    mean_speed=float("nan"), symmetric=symmetric, located=False,
                    verified=False, message=f"bracketed only: {exc}"), ()
    c_f = float(y[-1])
    design = design_at(c_f)
    mu = _half_multipliers(params, design, piece.seg, y) if symmetric else None
    sheets = [_verified_near(eq, params, design_at, options, p.y, scale, y)
              for p in (a, b)]
    near = [g for g in sheets if g.success]
    lam = None
    if near:
        lam = complex(near[0].spectrum.nontrivial[np.argmin(np.abs(near[0].spectrum.nontrivial - 1))])
    fold = Fold(type=BifurcationKind.FOLD, V_des=design.V_des, f_hz=design.f_hz,
                mean_speed=float(np.mean([g.mean_speed for g in near])) if near else float("nan"),
                symmetric=symmetric, located=True, verified=len(near) == 2,
                eigenvalue=None if lam is None else (lam.real, lam.imag),
                half_map_multiplier=None if mu is None else (mu.real, mu.imag),
                state=tuple(float(v) for v in y[:-1]),
                sheets=tuple(FoldSheet(f_hz=g.design.f_hz, V_des=g.design.V_des,
                                       verified=g.success, spectral_radius=g.spectral_radius,
                                       message=g.message) for g in sheets),
                message="located by Brent on dc/ds to 1e-12 in arclength")
    return fold, tuple(sheets)


def _half_multipliers(params, design, seg, y):
    """The multiplier of the reflected half map nearest +1 at the fold point y."""
    z = y[:-1]
    x = state_to_section(_state(z, "symmetric"))
    mu = half_stride_multipliers(model(params), seg.grids[0], x, z[-1],
                                 model(params).layout.pack(params, design), seg.lift[0])
    return complex(mu[np.argmin(np.abs(mu - 1.0))])


def _verified_near(eq, params, design_at, options, y_sheet, scale, y_fold, back=1e-3):
    """Gait re-solved on the sheet of ``y_sheet``, a fraction ``back`` of the way from the
    fold to it (at the fold itself r_z is singular)."""
    y = y_fold + back * (y_sheet - y_fold)
    return _verify_point(eq, params, design_at, options, y, scale)


def _verify_point(eq, params, design_at, options, y, scale):
    """Re-solve the traced point y with :func:`solve_gait` and check it is the same gait."""
    c = float(y[-1])
    pinned = _pin(eq, y, c, scale)
    seg, z = eq.seg, (y if pinned is None else pinned)[:-1]
    g = solve_gait(params, design_at(c), options, formulation=seg.form,
                   initial_state=_state(z, seg.form),
                   initial_durations=list(z[len(z) - len(seg.grids):]))
    dist = float("inf")
    if g.success and pinned is not None:
        seg_g, z_g = _segment_of(g, seg.form)
        dist = float(np.max(np.abs((z_g - z) / scale[:-1]))) if seg_g == seg else float("inf")
    solver = {**g.solver, "continuation": {"method": "arclength", "distance_to_trace": dist}}
    if g.success and not dist < SAME_TOL:
        return replace(g, success=False, status=GaitStatus.OFF_TRACE, solver=solver,
                       message=("the traced point could not be pinned to c" if pinned is None else
                                f"re-solved gait is not the traced one (scaled distance {dist:.3g})"))
    return replace(g, solver=solver)


def _solve_between(params, design_at, options, form, ya, yb, c):
    """Gait at c between two pieces of different structure (from the chord's state)."""
    y = _lerp(ya, yb, c)
    n_st = 1 if form == "symmetric" else 2
    g = solve_gait(params, design_at(c), options, formulation=form,
                   initial_state=_state(y[:-1], form), initial_durations=list(y[-1 - n_st:-1]))
    return replace(g, solver={**g.solver, "continuation": {
        "method": "arclength", "distance_to_trace": None,
        "note": "between two structures: solved from the chord"}})


def _report(pieces, params, design_at, options, report, name):
    """Verified gaits along the pieces: at every traced point, or where c passes ``report``
    (also in the gap between the last point of a piece and the first of the next)."""
    out, prev = [], None
    for piece in pieces:
        pts = piece.points
        if not pts:
            continue
        if report is not None and prev is not None:
            for c in _passed(report, prev.y[-1], pts[0].y[-1], first=False, last=False):
                out.append(_solve_between(params, design_at, options, piece.seg.form,
                                          prev.y, pts[0].y, c))
        if report is None:
            ys = [p.y for p in pts]
        elif len(pts) == 1:
            ys = [pts[0].y for c in report if abs(c - pts[0].y[-1]) <= 1e-12]
        else:
            ys = [y for k, (a, b) in enumerate(zip(pts, pts[1:]))
                  for y in _crossings(piece, a, b, report, first=k == 0 and piece is not pieces[0])]
        out += [_verify_point(piece.eq, params, design_at, options, y, piece.scale) for y in ys]
        prev = pts[-1]
    return out


def _crossings(piece, a, b, report, first):
    """Points near the arc from ``a`` to ``b`` where c equals a value of ``report``.

    Where c is monotone on the step, the chord's point (pinned to the curve later).  A
    step over a fold passes a value twice, on the two sheets, where the chord lies between
    them: there the point is found on the arc itself, by Brent's method in arclength on
    each side of the fold.
    """
    if a.tangent[-1] * b.tangent[-1] > 0:
        return [_lerp(a.y, b.y, c) for c in _passed(report, a.y[-1], b.y[-1], first)]
    eq, scale = piece.eq, piece.scale

    def on_arc(s):
        out = correct(eq, a.y + s * a.tangent * scale, a.y, a.tangent, s, scale)
        if out is None:
            raise RuntimeError(f"corrector failed at s = {s:.3g} next to a fold")
        return out[0]

    try:
        y_f = locate_fold(eq, a, b, scale)
        s_f = float(a.tangent @ ((y_f - a.y) / scale))
        ys = []
        for (s0, c0), (s1, c1), incl in (((0.0, a.y[-1]), (s_f, y_f[-1]), first),
                                         ((s_f, y_f[-1]), (b.ds, b.y[-1]), False)):
            for c in _passed(report, c0, c1, incl):
                from scipy.optimize import brentq  # lazily: 0.5 s of imports
                s = brentq(lambda s: on_arc(s)[-1] - c, s0, s1, xtol=1e-13)
                ys.append(on_arc(s))
        return ys
    except (RuntimeError, ValueError):  # no better than the chord
        return [_lerp(a.y, b.y, c) for c in _passed(report, a.y[-1], b.y[-1], first)]


def _passed(report, c_a, c_b, first, last=True):
    """The values of ``report`` passed in the step from c_a to c_b, in that order (the
    step's start included only if ``first``, its end only if ``last``)."""
    lo, hi, tol = min(c_a, c_b), max(c_a, c_b), 1e-12
    vals = [c for c in report if lo - tol <= c <= hi + tol
            and (first or abs(c - c_a) > tol) and (last or abs(c - c_b) > tol)]
    return sorted(vals, reverse=bool(c_b < c_a))
