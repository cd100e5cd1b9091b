"""Named pieces of a gait NLP: parameter names, design maps, controls, constraint and
objective terms, outputs.

:func:`p_slot` is the one place where the names of the model's layout
(:data:`hexopt.params.LAYOUT` by default) meet positions of its parameter vector ``p``.  The terms are frozen values: an NLP
built from them (:class:`~hexopt.transcription.periodic.GaitNLP`,
:class:`~hexopt.transcription.stack.GaitStack`) never changes them, and per-solve bounds
are arguments of a solve.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import casadi as ca
import numpy as np

from hexopt.model.dynamics import Model
from hexopt.params import LAYOUT, ParamLayout
from hexopt.transcription.shooting import rk4_steps

INF = float("inf")


# --- parameter names ---------------------------------------------------------------------

def p_slot(name: str, value, layout: ParamLayout = LAYOUT):
    """Position of entry ``name`` in a parameter vector ``p`` laid out by ``layout``, and
    ``value`` (every entry of ``p`` is in the layout's own unit, so it passes unchanged)."""
    if layout.slice(name).stop - layout.slice(name).start != 1:
        raise KeyError(f"{name!r} is a parameter of {layout.parameter(name).size} entries; "
                       f"name one of {', '.join(layout.parameter(name).entries)}")
    return layout.slice(name).start, value


def p_read(p, name: str, layout: ParamLayout = LAYOUT):
    """Entry ``name`` of a parameter vector ``p`` laid out by ``layout`` (inverse of
    :func:`p_slot`)."""
    return p[p_slot(name, 0.0, layout)[0]]


def entry_names(names, layout: ParamLayout = LAYOUT) -> tuple:
    """Entry names of ``layout`` for ``names`` (whole parameters expand to all their
    entries); a model with an extended layout (e.g. spline coefficients of the actuation)
    passes its own."""
    names = (names,) if isinstance(names, str) else tuple(names)
    out = []
    for name in names:
        if not isinstance(name, str):
            raise TypeError(f"free: parameter names, not {name!r} (see hexopt.params.LAYOUT)")
        out += [layout.names[i] for i in layout.indices([name])]
    return tuple(out)


# --- terms ----------------------------------------------------------------------------------

def build_term(expr, nlp):
    """A term's expression: ``expr(nlp)`` if callable, else ``expr`` itself."""
    return expr(nlp) if callable(expr) else expr


@dataclass(frozen=True)
class Constraint:
    """A named constraint ``lower <= expr <= upper``.

    Attributes
    ----------
    name : str
        Unique within the NLP; the key of per-solve bounds and of ``result.constraints``.
    expr : callable or casadi.MX
        ``expr(nlp) -> MX`` (column) built from the NLP's symbolic accessors, or an MX
        (inside a :class:`GaitStack`).
    lower, upper : float or array
        Default bounds (broadcast to the expression's length).
    """

    name: str
    expr: object
    lower: object = 0.0
    upper: object = 0.0


@dataclass(frozen=True)
class Objective:
    """A named objective term; the NLP minimises the sum of ``weight * expr``.

    ``expr`` is ``expr(nlp) -> MX`` (scalar) or an MX.
    """

    name: str
    expr: object
    weight: float = 1.0


@dataclass(frozen=True)
class DesignMap:
    """New named design variables and the entries of ``p`` they set.

    Attributes
    ----------
    names : tuple of str
        The design variables (scalars), in order in ``q`` after the ``free`` entries.
    entries : callable
        ``entries(v) -> {layout entry name: expression}`` with ``v`` a dict of the
        variables by name (CasADi scalars); the expressions are in the layout's units
        (f_hz in Hz).  Entries not returned stay the NLP parameter's.
    """

    names: tuple
    entries: object


@dataclass(frozen=True)
class Control:
    """A time-varying control on the shooting grid.

    One value (``size`` values) per shooting node per stance, touchdown node included,
    interpolated in stance time on each interval (linearly by default); it enters the
    dynamics only through the :class:`ControlHook` of the NLP.

    Attributes
    ----------
    name : str
    size : int
    lower, upper : float
        Default bounds of every value.
    interpolate : callable or None
        ``interpolate(ua, ub, r, h) -> u``: the control inside an interval from its node
        values ``ua`` (start) and ``ub`` (end), ``r = (tau - tau0) / h`` in [0, 1] and the
        interval length ``h`` [s] (SX).  None: ``ua + r (ub - ua)``.  Node data with more
        than values (e.g. value and slope, ``size`` 2, for cubic Hermite pieces) give
        smoother schedules; the returned ``u`` may have any size.
    """

    name: str
    size: int = 1
    lower: float = -INF
    upper: float = INF
    interpolate: object = None


def _linear(ua, ub, r, h):
    return ua + r * (ub - ua)


@dataclass(frozen=True)
class ControlHook:
    """How the controls enter the stance dynamics.

    Attributes
    ----------
    rhs : callable
        ``rhs(mdl, s, tau, td, sigma, p, u) -> sdot`` (6,): the state derivative with the
        controls ``u`` (dict name -> SX column at stance time ``tau``).
    forces : callable or None
        ``forces(mdl, s, tau, td, sigma, p, u) -> F`` (3,): the axial leg forces [N] for
        the liftoff guard and F_i >= 0; None keeps ``mdl.forces``.
    """

    rhs: object
    forces: object = None


@functools.lru_cache(maxsize=None)
def controlled_interval_function(mdl: Model, substeps: int, controls: tuple,
                                 hook: ControlHook) -> ca.Function:
    """``(s, tau0, h, td, sigma, p, ua, ub) -> (s_next, F)``: :func:`interval_function`
    with the controls, node values ``ua`` at the interval start and ``ub`` at its end
    (stacked in the order of ``controls``), interpolated in time by each
    :attr:`Control.interpolate`."""
    s, td, p = ca.SX.sym("s", 6), ca.SX.sym("td", 3), mdl.layout.sym("p")
    tau0, h, sigma = ca.SX.sym("tau0"), ca.SX.sym("h"), ca.SX.sym("sigma")
    n_u = sum(c.size for c in controls)
    ua, ub = ca.SX.sym("ua", n_u), ca.SX.sym("ub", n_u)
    offs = np.cumsum([0] + [c.size for c in controls])

    def u_at(t):
        r = (t - tau0) / h
        return {c.name: (c.interpolate or _linear)(ua[offs[i]:offs[i + 1]],
                                                   ub[offs[i]:offs[i + 1]], r, h)
                for i, c in enumerate(controls)}

    forces_fn = hook.forces or (lambda m, x, t, td_, sg, pp, u: m.forces(x, t, td_, sg, pp))
    x, forces = rk4_steps(lambda x, t: hook.rhs(mdl, x, t, td, sigma, p, u_at(t)),
                          lambda x, t: forces_fn(mdl, x, t, td, sigma, p, u_at(t)),
                          s, tau0, h, substeps)
    return ca.Function("interval_u", [s, tau0, h, td, sigma, p, ua, ub],
                       [x, ca.horzcat(*forces)],
                       ["s", "tau0", "h", "td", "sigma", "p", "ua", "ub"], ["s_next", "F"],
                       {"cse": True})


def shoot_controlled(mdl, grid, s0, nodes, T, sigma, p, controls, hook, u):
    """:func:`~hexopt.transcription.shooting.shoot_stance` with controls ``u`` (dict name
    -> MX (size, n + 1)) entering through ``hook``."""
    step = controlled_interval_function(mdl, grid.substeps, controls, hook).map(grid.n_intervals)
    taus, hs = grid.taus_and_steps(T, mdl.omega(p))
    starts = ca.horzcat(s0, nodes[:, :-1])
    U = ca.vertcat(*[u[c.name] for c in controls])
    nxt, forces = step(starts, ca.horzcat(*taus), ca.horzcat(*hs), s0[:3], sigma, p,
                       U[:, :-1], U[:, 1:])
    return ca.vec(nodes - nxt), forces


@dataclass(frozen=True)
class Variable:
    """Named decision variables of a :class:`GaitStack` (beyond its blocks' own).

    Attributes
    ----------
    name : str
    symbol : MX
        A column symbol (or matrix symbol; its vec is used).
    lower, upper : float or array
        Default bounds (broadcast to the symbol's size).
    """

    name: str
    symbol: object
    lower: object = -INF
    upper: object = INF


class Outputs:
    """Named output expressions of ``inputs``, compiled into one function at the first
    evaluation (``outputs(*values) -> {name: float or array}``)."""

    def __init__(self, name, inputs, exprs):
        self.name, self.inputs, self.exprs = name, inputs, dict(exprs)
        self._fn = None

    def __call__(self, *values) -> dict:
        if not self.exprs:
            return {}
        if self._fn is None:
            self._fn = ca.Function(self.name, list(self.inputs), list(self.exprs.values()))
        out = self._fn(*values)
        out = out if isinstance(out, (list, tuple)) else [out]
        return {k: _plain(v) for k, v in zip(self.exprs, out)}


def _plain(v):
    a = np.asarray(v, float)
    return float(a.item()) if a.size == 1 else a
