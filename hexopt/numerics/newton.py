"""One Newton corrector for every square system of the tool.

:func:`newton` solves r(z) = 0 (r: R^n -> R^n) with the exact Jacobian supplied by the
caller.  Each caller of the tool keeps its own settings as parameters of this one
corrector:

=========================  ================================================================
setting                    meaning
=========================  ================================================================
``stop``                   :attr:`Converged.STEP`: converged when every Newton correction
                           |dz_i| <= ``tol`` w_i (``step_weights`` w, or 1 + |z_i| with
                           ``relative``); :attr:`Converged.RESIDUAL`: when max |r_i| < ``tol``
``take_last_step``         whether the converged point is z + dz (the correction that
                           passed the test is applied) or z (it is only measured)
``damping``                None: full steps; :class:`Damping`: backtracking on the scaled
                           residual norm ||r * merit_scale||_2 (Armijo factor
                           1 - ``armijo`` alpha, step halved down to ``alpha_min``)
``bounds``                 (lo, hi): every iterate projected into them
``catch``                  exception types of the residual function that end the solve as
                           :attr:`Outcome.OUT_OF_DOMAIN` (e.g. outside the model's domain)
=========================  ================================================================

``max_iter`` bounds the number of Newton steps taken (corrections applied); with
Converged.RESIDUAL the point reached by the last of them is tested too.  Pseudo-arclength
correction is this corrector on the system augmented by the arclength equation
(:func:`augmented`, :func:`arclength_correct`).

The callers and their settings (kept from their own loops, so that their results did not
move):

=======================================  ==========================================
caller                                   settings
=======================================  ==========================================
``GaitNLP._solve_newton`` (condensed     STEP relative, tol 1e-12, 30 steps, damped
gait equations)                          (guards scaled by the force amplitude),
                                         projected into the duration bounds
``arclength.correct`` (pseudo-           STEP on dy / scale, tol 1e-10, 12 steps,
arclength; also continuation's ``_pin``) last step taken
``bifurcation_curves._fix_speed``        STEP on dy / SCALE, tol 1e-12, 12 steps,
                                         last step taken
``bifurcation.circling_family_law``      RESIDUAL, tol 1e-11, 20 steps
``multistride.solve_orbit``              RESIDUAL, tol 1e-11, 30 steps
=======================================  ==========================================

The module is pure numpy and sits below every other layer (docs/design.md,
"Architecture"), so the transcription layer can use it.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np


class Outcome(enum.Enum):
    """Why :func:`newton` stopped."""

    CONVERGED = "converged"
    SINGULAR = "singular Jacobian"
    NOT_FINITE = "residual not finite"
    MAX_ITER = "maximum number of iterations"
    LINE_SEARCH_FAILED = "line search failed"
    OUT_OF_DOMAIN = "residual function raised"


class Converged(enum.Enum):
    """Convergence test of :func:`newton`."""

    STEP = "step"          # the Newton correction is small relative to each unknown
    RESIDUAL = "residual"  # max |r| is small


@dataclass(frozen=True)
class Damping:
    """Backtracking line search on the scaled residual norm ||r * merit_scale||_2.

    Attributes
    ----------
    merit_scale : ndarray, shape (n,), or None
        Row weights of the residual in the merit (None: ones).
    armijo : float
        Sufficient decrease: accept alpha when merit <= (1 - armijo alpha) merit_0.
    alpha_min : float
        Smallest step fraction; below it the search fails.
    """

    merit_scale: np.ndarray | None = None
    armijo: float = 1e-4
    alpha_min: float = 1e-6


@dataclass(frozen=True)
class NewtonResult:
    """Outcome of :func:`newton`.

    Attributes
    ----------
    outcome : Outcome
    z : ndarray, shape (n,)
        The last accepted iterate (the solution if converged).
    iterations : int
        Newton steps taken (the converged correction counted when it is applied).
    residual : ndarray, shape (n,)
        r(z).
    aux : object
        Whatever the residual function returned besides (r, J) at ``z`` (None if nothing).
    """

    outcome: Outcome
    z: np.ndarray
    iterations: int
    residual: np.ndarray
    aux: Any = None

    @property
    def converged(self) -> bool:
        return self.outcome is Outcome.CONVERGED

    @property
    def residual_norm(self) -> float:
        """max |r(z)|."""
        return float(np.max(np.abs(self.residual))) if self.residual.size else 0.0


def _split(out):
    r, J, *rest = out
    aux = None if not rest else (rest[0] if len(rest) == 1 else tuple(rest))
    return np.asarray(r, float).ravel(), np.asarray(J, float), aux


def newton(fun: Callable, z0, *, tol: float, max_iter: int, stop: Converged = Converged.STEP,
           step_weights=None, relative: bool = False, take_last_step: bool = False,
           damping: Damping | None = None, bounds=None, catch: tuple = ()) -> NewtonResult:
    """Solve ``fun(z) = 0`` by Newton's method from ``z0``.

    Parameters
    ----------
    fun : callable
        ``fun(z) -> (r, J)`` or ``(r, J, aux)``: residual (n,), its Jacobian (n, n), and
        anything the caller wants back at the solution.
    z0 : array_like, shape (n,)
    tol : float
        Tolerance of the convergence test ``stop``.
    max_iter : int
        Newton steps at most.
    stop : Converged
    step_weights : array_like, shape (n,), optional
        Converged.STEP: converged when |dz_i| <= tol * step_weights_i (default ones).
    relative : bool
        Converged.STEP: weights 1 + |z_i| instead (the correction relative to each unknown).
    take_last_step : bool
        Return z + dz rather than z when the correction dz passes the step test (with
        Converged.RESIDUAL there is no such step).
    damping : Damping, optional
        Backtracking line search (None: full Newton steps).
    bounds : (lo, hi), optional
        Arrays (n,): iterates are projected into [lo, hi] (``z0`` is used as given).
    catch : tuple of exception types
        Raised by ``fun``, they end the solve as Outcome.OUT_OF_DOMAIN.

    Returns
    -------
    NewtonResult
    """
    z = np.array(z0, float).ravel()
    weights = None if step_weights is None else np.asarray(step_weights, float)
    scale = None if damping is None or damping.merit_scale is None else \
        np.asarray(damping.merit_scale, float)

    def evaluate(zz):
        try:
            return _split(fun(zz))
        except catch:
            return None

    def merit(r):
        return float(np.linalg.norm(r if scale is None else r * scale))

    def project(zz):
        return zz if bounds is None else np.clip(zz, bounds[0], bounds[1])

    def done(outcome, zz, steps, r, aux):
        return NewtonResult(outcome, zz, steps, r, aux)

    ev = evaluate(z)
    if ev is None:
        return done(Outcome.OUT_OF_DOMAIN, z, 0, np.full(z.shape, np.nan), None)
    r, J, aux = ev
    m = merit(r) if damping is not None else 0.0
    for steps in range(max_iter + 1):
        if not np.all(np.isfinite(r)) or (damping is not None and not np.isfinite(m)):
            return done(Outcome.NOT_FINITE, z, steps, r, aux)
        if stop is Converged.RESIDUAL and np.max(np.abs(r)) < tol:
            return done(Outcome.CONVERGED, z, steps, r, aux)
        if steps == max_iter and (stop is Converged.RESIDUAL or take_last_step):
            return done(Outcome.MAX_ITER, z, steps, r, aux)  # no step left to take
        try:
            dz = np.linalg.solve(J, -r)
        except np.linalg.LinAlgError:
            return done(Outcome.SINGULAR, z, steps, r, aux)
        if stop is Converged.STEP:
            w = (1.0 + np.abs(z)) if relative else (1.0 if weights is None else weights)
            if np.all(np.abs(dz) <= tol * w):
                if not take_last_step:
                    return done(Outcome.CONVERGED, z, steps, r, aux)
                z_new = project(z + dz)
                ev = evaluate(z_new)
                if ev is None:
                    return done(Outcome.OUT_OF_DOMAIN, z_new, steps + 1, np.full(z.shape, np.nan), None)
                return done(Outcome.CONVERGED, z_new, steps + 1, ev[0], ev[2])
            if steps == max_iter:
                return done(Outcome.MAX_ITER, z, steps, r, aux)
        if damping is None:
            z = project(z + dz)
            ev = evaluate(z)
            if ev is None:
                return done(Outcome.OUT_OF_DOMAIN, z, steps + 1, np.full(z.shape, np.nan), None)
            r, J, aux = ev
            continue
        alpha = 1.0
        while True:
            z_try = project(z + alpha * dz)
            ev = evaluate(z_try)
            if ev is not None:
                m_try = merit(ev[0])
                if np.isfinite(m_try) and m_try <= (1.0 - damping.armijo * alpha) * m:
                    break
            alpha *= 0.5
            if alpha < damping.alpha_min:
                return done(Outcome.LINE_SEARCH_FAILED, z, steps, r, aux)
        z, (r, J, aux), m = z_try, ev, m_try
    return done(Outcome.MAX_ITER, z, max_iter, r, aux)  # not reached


def augmented(fun: Callable, row, value: Callable) -> Callable:
    """The square system [F(y); c(y)] of an underdetermined F (n-1 equations in n unknowns)
    and one linear condition with gradient ``row``.

    Parameters
    ----------
    fun : callable
        ``fun(y) -> (F, J)`` with F (n-1,), J (n-1, n).
    row : array_like, shape (n,)
        Gradient of the condition c.
    value : callable
        ``value(y) -> float``: the condition's residual c(y).

    Returns
    -------
    callable
        ``y -> (r, A, F)``: r = [F; c(y)], A = [J; row] and F for the caller.
    """
    row = np.asarray(row, float)

    def system(y):
        F, J = fun(y)
        F, J = np.asarray(F, float).ravel(), np.asarray(J, float)
        return np.r_[F, value(y)], np.vstack([J, row]), F
    return system


def arclength_correct(fun: Callable, y_pred, y_prev, t_prev, ds: float, scale, *,
                      tol: float, max_iter: int, catch: tuple = ()) -> NewtonResult:
    """Pseudo-arclength correction: Newton on F(y) = 0 and t . (y - y_prev) / scale = ds.

    Full Newton steps from ``y_pred``, converged when max |dy / scale| <= ``tol`` with the
    step applied.  ``aux`` of the result is F at the returned point.
    """
    scale = np.asarray(scale, float)
    t_prev = np.asarray(t_prev, float)
    system = augmented(fun, t_prev / scale, lambda y: t_prev @ ((y - y_prev) / scale) - ds)
    return newton(system, y_pred, tol=tol, max_iter=max_iter, step_weights=scale,
                  take_last_step=True, catch=catch)
