"""Clamped cubic B-splines on [0, 1], as CasADi expressions and in numpy.

The actuation schedules (:mod:`hexopt.design.actuation.model`) are corrections
``sum_j c_j B_j(u)`` with u the stance time as a fraction of the half period.  The basis has
``n_basis`` functions on the knot vector ``[0, 0, 0, 0, k_1, ..., k_m, 1, 1, 1, 1]`` with
``m = n_basis - 4`` interior knots (uniform unless given): the functions are piecewise
cubic, twice continuously differentiable at every interior knot (C2), non-negative and a
partition of unity on [0, 1], and only ``B_0`` is nonzero at u = 0 (so a spline without
``B_0`` starts from zero).

The symbolic form writes each knot span's cubic in power form about the span's start and
selects the span with ``if_else`` (outside [0, 1] the first or last cubic extrapolates);
the coefficients of those cubics come from :class:`scipy.interpolate.BSpline`, which is
also the numeric form (:meth:`CubicBSpline.basis`).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import casadi as ca
import numpy as np
from scipy.interpolate import BSpline


@dataclass(frozen=True)
class CubicBSpline:
    """A clamped cubic B-spline basis on [0, 1].

    Attributes
    ----------
    n_basis : int
        Number of basis functions, >= 4 (4 is one cubic piece).
    interior : tuple of float or None
        Interior knots, strictly increasing inside (0, 1), ``n_basis - 4`` of them; None
        spaces them uniformly.
    """

    n_basis: int
    interior: tuple | None = None

    def __post_init__(self):
        if int(self.n_basis) != self.n_basis or self.n_basis < 4:
            raise ValueError(f"n_basis = {self.n_basis!r}: a whole number >= 4")
        inner = self.interior_knots
        if len(inner) != self.n_basis - 4:
            raise ValueError(f"interior knots: need {self.n_basis - 4}, got {len(inner)}")
        if np.any(np.diff(np.r_[0.0, inner, 1.0]) <= 0):
            raise ValueError(f"interior knots {list(inner)}: strictly increasing inside (0, 1)")

    @property
    def interior_knots(self) -> np.ndarray:
        if self.interior is not None:
            return np.asarray(self.interior, float)
        m = self.n_basis - 4
        return np.linspace(0.0, 1.0, m + 2)[1:-1]

    @property
    def knots(self) -> np.ndarray:
        """The full knot vector (length n_basis + 4)."""
        return np.r_[np.zeros(4), self.interior_knots, np.ones(4)]

    @property
    def breaks(self) -> np.ndarray:
        """Span boundaries 0 = k_0 < ... < k_{m+1} = 1."""
        return np.r_[0.0, self.interior_knots, 1.0]

    def _element(self, j, nu=0):
        c = np.zeros(self.n_basis)
        c[j] = 1.0
        b = BSpline(self.knots, c, 3, extrapolate=True)
        return b.derivative(nu) if nu else b

    def basis(self, u, nu: int = 0) -> np.ndarray:
        """Values (or ``nu``-th derivatives) of every basis function, shape (len(u), n_basis)."""
        u = np.atleast_1d(np.asarray(u, float))
        return np.column_stack([self._element(j, nu)(u) for j in range(self.n_basis)])

    @functools.cached_property
    def power_form(self) -> np.ndarray:
        """Cubic coefficients per span, shape (n_spans, 4, n_basis): on span s,
        B_j(u) = sum_m P[s, m, j] (u - breaks[s])**m."""
        br = self.breaks
        out = np.zeros((len(br) - 1, 4, self.n_basis))
        fact = [1.0, 1.0, 2.0, 6.0]
        for s in range(len(br) - 1):
            # Taylor coefficients at the span start, from the right (inside the span).
            u0 = br[s] + 1e-300 if s == 0 else br[s]
            mid = 0.5 * (br[s] + br[s + 1])
            for m in range(4):
                vals = self.basis([u0 if m < 3 else mid], m)[0]
                out[s, m] = vals / fact[m]
        return out

    def expr(self, u):
        """The basis functions at ``u`` (CasADi SX/MX scalar): a list of n_basis expressions."""
        P, br = self.power_form, self.breaks
        pieces = []
        for s in range(len(br) - 1):
            x = u - br[s]
            pw = [1, x, x * x, x * x * x]
            pieces.append([sum(P[s, m, j] * pw[m] for m in range(4) if P[s, m, j] != 0.0)
                           for j in range(self.n_basis)])
        out = []
        for j in range(self.n_basis):
            val = pieces[-1][j]
            for s in range(len(br) - 3, -1, -1):
                val = ca.if_else(u < br[s + 1], pieces[s][j], val)
            out.append(val)
        return out
