"""Pseudo-arclength continuation of a curve F(y) = 0, F: R^n -> R^(n-1).

The curve is followed by its arclength s (in scaled variables y / scale) instead of one
coordinate, so it passes folds, where a coordinate such as V_des turns back, without
trouble.  Each step predicts along the unit tangent t (the null vector of dF/dy) and
corrects by Newton's method (the tool's one corrector, :mod:`hexopt.numerics.newton`) on
the square system::

    F(y) = 0,    t . (y - y_prev) / scale = ds

with the exact Jacobian supplied by the caller.  The step length adapts: halved when the
corrector fails or lands further from the predictor than the step itself (a jump to
another part of the curve), grown after easy steps.  Used for gait branches in V_des
(:mod:`hexopt.analysis.continuation`) and for bifurcation curves in (V_des, f)
(:mod:`hexopt.paper.region`).

>>> circle = lambda y: (np.array([y @ y - 1.0]), 2.0 * y[None, :])
>>> pts, why = trace(circle, np.array([1.0, 0.0]), np.array([0.0, 1.0]), ds=0.1,
...                  max_points=80, stop=lambda y, t, k: "closed" if k > 5 and y[1] < 0 < y[0]
...                  and abs(y[1]) < 0.2 else "")
>>> why
'closed'
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Callable

import casadi as ca
import numpy as np

from hexopt.compiled import LazyFunction, lazy_function
from hexopt.model.dynamics import Model, recipe_of
from hexopt.numerics.newton import arclength_correct
from hexopt.transcription.periodic import condensed_expressions, condensed_symbols


@dataclass(frozen=True)
class CurvePoint:
    """One converged point of a traced curve.

    Attributes
    ----------
    y : ndarray, shape (n,)
    tangent : ndarray, shape (n,)
        Unit tangent (in scaled variables) in the direction of travel.
    ds : float
        Step (scaled arclength) that reached this point.
    iterations : int
        Newton iterations of the corrector.
    residual : float
        max |F(y)| at the point.
    """

    y: np.ndarray
    tangent: np.ndarray
    ds: float
    iterations: int
    residual: float


def tangent(J: np.ndarray, scale: np.ndarray, previous: np.ndarray | None = None) -> np.ndarray:
    """Unit null vector of ``J @ diag(scale)`` (shape (n-1, n)), oriented along ``previous``."""
    Js = J * scale[None, :]
    _, _, vt = np.linalg.svd(Js)
    t = vt[-1]
    if previous is not None and t @ previous < 0:
        t = -t
    return t


def correct(fun, y_pred, y_prev, t_prev, ds, scale, tol=1e-10, max_iter=12):
    """Newton on F(y) = 0 plus the arclength condition, from the predictor ``y_pred``.

    Full Newton steps (:func:`hexopt.numerics.newton.arclength_correct`), converged when
    max |dy / scale| <= ``tol`` (the step applied).  Returns ``(y, iterations, residual)``
    with residual = max |F(y)|, or ``None`` if Newton fails to converge (or ``fun`` raises
    ``ArithmeticError``/``ValueError``, e.g. outside the model's domain).
    """
    sol = arclength_correct(fun, y_pred, y_prev, t_prev, ds, scale, tol=tol, max_iter=max_iter,
                            catch=(ArithmeticError, ValueError))
    if not sol.converged:
        return None
    return sol.z, sol.iterations, float(np.max(np.abs(sol.aux)))


def trace(fun: Callable, y0, t0, ds: float, *, scale=None, max_points: int = 200,
          ds_min: float | None = None, ds_max: float | None = None, tol: float = 1e-10,
          stop: Callable | None = None) -> tuple[list[CurvePoint], str]:
    """Follow the curve F(y) = 0 from ``y0`` in the direction of ``t0``.

    Parameters
    ----------
    fun : callable
        ``fun(y) -> (F, J)``: residual, shape (n-1,), and its exact Jacobian, (n-1, n).
    y0 : array_like, shape (n,)
        A point on the curve (it is corrected first, along the normal to ``t0``).
    t0 : array_like, shape (n,)
        Direction of travel, in unscaled variables (only its sign relative to the true
        tangent matters).
    ds : float
        Initial step in scaled arclength.
    scale : array_like, shape (n,), optional
        Typical size of each coordinate (default ones): arclength is measured in y / scale.
    max_points : int
        Points to trace at most (the start included).
    ds_min, ds_max : float, optional
        Step bounds (default ds / 64 and 8 ds).  The curve ends where a step below
        ``ds_min`` fails.
    stop : callable, optional
        ``stop(y, t, k) -> str`` after each accepted point k: a non-empty reason ends the
        trace (the point is kept).

    Returns
    -------
    points : list of CurvePoint
    reason : str
        Why tracing ended.
    """
    scale = np.ones(len(y0)) if scale is None else np.asarray(scale, float)
    ds_min = ds / 64 if ds_min is None else ds_min
    ds_max = 8 * ds if ds_max is None else ds_max
    y0 = np.asarray(y0, float)
    t = np.asarray(t0, float) / scale
    t /= np.linalg.norm(t)
    first = correct(fun, y0, y0, t, 0.0, scale, tol)
    if first is None:
        return [], "the starting point did not converge onto the curve"
    y, it, res = first
    _, J = fun(y)
    t = tangent(np.asarray(J, float), scale, t)
    points = [CurvePoint(y, t, 0.0, it, res)]
    h = ds
    while len(points) < max_points:
        y_pred = y + h * t * scale
        step = correct(fun, y_pred, y, t, h, scale, tol)
        if step is not None and np.linalg.norm((step[0] - y_pred) / scale) > h:
            step = None  # Newton jumped further than the step: maybe another sheet
        if step is None:
            if h / 2 < ds_min:
                return points, f"corrector failed at the smallest step ({h:.3g})"
            h /= 2
            continue
        y, it, res = step
        _, J = fun(y)
        t = tangent(np.asarray(J, float), scale, t)
        points.append(CurvePoint(y, t, h, it, res))
        if stop is not None:
            why = stop(y, t, len(points) - 1)
            if why:
                return points, why
        if it <= 3:
            h = min(1.5 * h, ds_max)
    return points, "max_points reached"


@functools.lru_cache(maxsize=None)
def gait_equations(mdl: Model, formulation: str, grids: tuple) -> LazyFunction:
    """The condensed gait equations with their parameter Jacobian, for continuation.

    ``(z, p, e) -> (r, r_z, r_p, F)``: ``r``, ``F`` and ``z``, ``e`` as in
    :func:`~hexopt.transcription.periodic.condensed_function`; ``r_z = dr/dz`` and
    ``r_p = dr/dp`` (shape (len(r), mdl.layout.size)) exact.  A continuation parameter c enters
    through p(c), so dr/dc = r_p @ dp/dc.
    """
    def build():
        z, p, e = condensed_symbols(mdl, formulation, grids)
        r, _, F = condensed_expressions(mdl, formulation, grids, z, p, e)
        return ca.Function(f"gait_equations_{formulation}", [z, p, e],
                           [r, ca.jacobian(r, z), ca.jacobian(r, p), F],
                           ["z", "p", "e"], ["r", "r_z", "r_p", "F"])

    return lazy_function(build, f"gait_equations_{formulation}",
                         recipe_of(mdl, formulation, repr(tuple(grids))))
