"""Continuation of gait branches along the desired speed V_des.

Natural-parameter continuation: each point is warm-started from its neighbour.  When a
step fails (a fold, or the guess falls outside the basin of Newton-like convergence) the
step is halved down to ``min_step``; a branch that still cannot be continued ends there
and the reason is recorded, so the caller sees where the branch stops.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from hexopt.analysis.gait import Gait, SolverOptions, solve_gait
from hexopt.model.params import Design, Params


@dataclass
class Branch:
    """Gaits along one branch, in order of V_des.

    Attributes
    ----------
    gaits : list of Gait
        Every requested speed, failed points included (``success`` False).
    symmetric : bool
    ended : str
        Why continuation stopped early ("" if it reached every speed).
    """

    gaits: list = field(default_factory=list)
    symmetric: bool = True
    ended: str = ""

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
    prev = start
    for V in speeds:
        g = next_point(params, design_at, V, options, prev, form, min_step)
        branch.gaits.append(g)
        if on_point is not None:
            on_point(g)
        if g.success:
            prev = g
        elif prev is not None and not branch.ended:
            branch.ended = f"no convergence at V_des = {V:.4g} m/s: {g.message}"
    return branch


def next_point(params, design_at, V, options, prev, form=None, min_step=1e-3, initial_state=None):
    """Solve at V from ``prev`` (or ``initial_state``), halving the step on failure."""
    g = solve_gait(params, design_at(V), options, guess=prev, formulation=form,
                   initial_state=initial_state)
    if g.success or prev is None or not prev.success:
        return g
    V0, step = prev.design.V_des, (V - prev.design.V_des) / 2
    cur = prev
    while abs(step) >= min_step:
        trial = solve_gait(params, design_at(V0 + step), options, guess=cur, formulation=form)
        if trial.success:
            cur, V0 = trial, V0 + step
            g = solve_gait(params, design_at(V), options, guess=cur, formulation=form)
            if g.success:
                return g
            step = (V - V0) / 2
        else:
            step /= 2
    return g
