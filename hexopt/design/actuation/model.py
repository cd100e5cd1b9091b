"""The model with free actuation: the paper's inputs plus cubic B-spline corrections.

The hip position and rest length of leg i (legs 1-3; legs 4-6 by eq. (3)) are

    d_i(tau) = d_i^paper(tau) + sum_{j=1}^{n-1} cd_ij B_j(u),
    l_i(tau) = l_i^paper(tau) + sum_{j=1}^{n-1} cl_ij B_j(u),     u = tau Omega / pi,

with d^paper, l^paper eqs. (10)-(11) (:func:`hexopt.model.inputs.inputs`) and B_j the
clamped cubic B-splines of :mod:`~hexopt.design.actuation.splines`.  Choices
(docs/design.md, Optimal control of the actuation):

- The knots are fractions of the half period pi/Omega, the longest stance a grid without
  the kink node allows, so a free frequency stretches the schedule with the stride.
- B_0 is left out: the corrections vanish at touchdown, so d_i(0), l_i(0) are the paper's
  and every force starts from zero at touchdown (F_i(0) = k (l_i(0) - |q_i(0)|) = 0).
- With every coefficient zero the model is the paper's exactly (not a fit of it).

The coefficients are entries of the parameter vector (parameters ``act_d``, ``act_l`` of
shape (3, n - 1), entries ``cd1_1`` ... [m]); a design variable sets them by name like any
other entry.  ``independent=True`` adds ``act_d_right``, ``act_l_right`` (entries
``cd1_1_r`` ...) used by the right tripod instead, for full-stride (turning) gaits.
"""

from __future__ import annotations

import functools

import casadi as ca

from hexopt.design.actuation.splines import CubicBSpline
from hexopt.model.dynamics import Model
from hexopt.model.inputs import inputs, omega
from hexopt.params import LAYOUT, Parameter, ParamLayout

#: Names of the coefficient parameters (left tripod, or both when mirrored).
COEFFICIENTS = ("act_d", "act_l")
RIGHT = ("act_d_right", "act_l_right")


def actuation_layout(n_basis: int, independent: bool = False) -> ParamLayout:
    """:data:`~hexopt.params.LAYOUT` with the spline coefficients appended (defaults 0)."""
    n = n_basis - 1
    zeros = tuple((0.0,) * n for _ in range(3))
    layout = LAYOUT
    specs = [("act_d", "cd{0}_{1}", "hip position d_i"),
             ("act_l", "cl{0}_{1}", "rest length l_i")]
    if independent:
        specs += [("act_d_right", "cd{0}_{1}_r", "hip position d_i of legs 4-6"),
                  ("act_l_right", "cl{0}_{1}_r", "rest length l_i of legs 4-6")]
    for name, entry, what in specs:
        layout = layout.with_parameter(Parameter(
            name, "m", f"B-spline coefficients of the correction of the {what} (legs 1-3, "
            f"basis functions 1..{n})", shape=(3, n), entry=entry, default=zeros))
    return layout


def spline_input_law(basis: CubicBSpline, independent: bool = False):
    """``input_law(tau, pv, harmonics, sigma) -> (d, l)`` for :class:`Model`: the paper's
    inputs plus the spline corrections (module docstring)."""

    def law(tau, pv, harmonics, sigma):
        d, l = inputs(tau, pv, harmonics)
        B = basis.expr(tau * omega(pv) / ca.pi)[1:]
        cd, cl = pv.act_d, pv.act_l
        if independent:
            wl, wr = (1 + sigma) / 2, (1 - sigma) / 2
            cd = [[wl * a + wr * b for a, b in zip(ra, rb)] for ra, rb in zip(cd, pv.act_d_right)]
            cl = [[wl * a + wr * b for a, b in zip(ra, rb)] for ra, rb in zip(cl, pv.act_l_right)]
        d = [d[i] + sum(c * b for c, b in zip(cd[i], B)) for i in range(3)]
        l = [l[i] + sum(c * b for c, b in zip(cl[i], B)) for i in range(3)]
        return d, l

    return law


@functools.lru_cache(maxsize=None)
def actuation_model(harmonics, convention, n_basis: int, independent: bool = False) -> Model:
    """The (cached) model with spline actuation for one structure."""
    basis = CubicBSpline(int(n_basis))
    return Model(harmonics, convention, layout=actuation_layout(n_basis, independent),
                 input_law=spline_input_law(basis, independent))


def coefficient_names(n_basis: int, independent: bool = False) -> tuple:
    """Entry names of every coefficient, in layout order."""
    layout = actuation_layout(n_basis, independent)
    return tuple(e for name in COEFFICIENTS + (RIGHT if independent else ())
                 for e in layout.parameter(name).entries)
