"""The event-corrected Poincare map of a sequence of stances and its exact Jacobian.

One builder serves every caller: the half stride (one left stance, then the reflection S),
the full stride (left and right stance) and k strides (2k stances).  The map acts on the
section coordinates x = (v, delta, theta, omega) at touchdown (docs/design.md,
"Conventions"): speed [m/s], heading of the velocity relative to the body [rad], body
angle theta [rad] and yaw rate omega [rad/s].

From x the touchdown state s_0 follows (:func:`section_to_state_sym`); each stance i of
the sequence is propagated by the discrete RK4 scheme of
:func:`~hexopt.transcription.shooting.propagate_stance` over its duration T_i with tripod
sign sigma_i = +1, -1, +1, ... and ends at its guard, the liftoff force of its lifting leg
j_i,

    g_i(x, T) = F_{j_i}(s_i(T_i), T_i) = 0     (e_i . F with a one-hot selector e_i).

The durations are implicit functions T(x) of the guards, so by the implicit function
theorem dT/dx = -(dg/dT)^-1 dg/dx, and the Jacobian of the map y = P(x) with the event
times included (the saltation correction) is

    DP = dy/dx + dy/dT . dT/dx

(:func:`event_corrected`).  All partial derivatives are exact derivatives of the discrete
scheme, by CasADi's algorithmic differentiation.  For the half stride y is reflected by
S = diag(1, -1, -1, -1) in section coordinates (:data:`REFLECT`), so its fixed points are
the straight gaits and DP = DR^2 there.

Variants of the same code:

- :func:`map_expressions`: symbolic (MX) expressions on symbols of x and the durations;
- :func:`map_function`: a ``casadi.Function`` ``(x, T, p, e) -> (x_next, DP, guards,
  dT_dx, ends)``, callable on numbers or on MX/SX expressions (inside an NLP);
- :func:`map_numeric`: the same compiled to C through
  :class:`~hexopt.compiled.LazyFunction`;
- :func:`full_stride_function` (the full stride with scalar duration and selector
  inputs) and :func:`half_stride_jacobian` (the Jacobian of the reflected half stride);
- :func:`lifted_half_stride_jacobian`: the half-stride Jacobian for use inside an NLP from
  *lifted* node sensitivities (NLP variables tied by a recursion, so that the Lagrangian
  Hessian stays sparse), with the same event correction and section transforms.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import casadi as ca
import numpy as np

from hexopt.compiled import LazyFunction, lazy_function
from hexopt.model.dynamics import Model, recipe_of
from hexopt.transcription.shooting import (MappedCall, StanceGrid, compile_flags,
                                            interval_function, propagate_stance)

#: The reflection S of a straight gait in section coordinates (v, delta, theta, omega).
REFLECT = np.diag([1.0, -1.0, -1.0, -1.0])
#: The same reflection (about the inertial y axis) in state coordinates
#: (x, y, theta, xdot, ydot, thetadot).
REFLECT_STATE = np.diag([-1.0, 1.0, -1.0, -1.0, 1.0, -1.0])
#: Section coordinates (v, delta, omega) of the block that carries the nontrivial
#: multipliers (the theta column only adds the heading eigenvalue).
REDUCED = (0, 1, 3)


def section_to_state_sym(x):
    """Touchdown state (6,) at the origin from section coordinates x = (v, delta, theta, omega)."""
    a = x[2] + x[1]
    return ca.vertcat(0, 0, x[2], -x[0] * ca.sin(a), x[0] * ca.cos(a), x[3])


def state_to_section_sym(s):
    """Section coordinates (v, delta, theta, omega) of a state (6,) (position dropped)."""
    heading = ca.atan2(-s[3], s[4])
    return ca.vertcat(ca.sqrt(s[3] ** 2 + s[4] ** 2), heading - s[2], s[2], s[5])


def event_corrected(y_x, y_T, g_x, g_T):
    """Jacobian dy/dx with the event times T(x) implicit in the guards g(x, T) = 0.

    Parameters
    ----------
    y_x, y_T : casadi expression, shapes (m, n_x) and (m, n_T)
        Partial derivatives of the map's output at fixed durations and along them.
    g_x, g_T : casadi expression, shapes (n_T, n_x) and (n_T, n_T)
        Partial derivatives of the guards.

    Returns
    -------
    Dy : shape (m, n_x)
        ``y_x + y_T dT/dx``.
    dT_dx : shape (n_T, n_x)
        ``-(g_T)^-1 g_x`` (a division for a single guard).
    """
    if g_T.shape == (1, 1):
        dT = -g_x / g_T
    else:
        dT = -ca.solve(g_T, g_x)
    return y_x + y_T @ dT, dT


@dataclass(frozen=True)
class MapExpressions:
    """Symbolic Poincare map of a stance sequence (all CasADi MX).

    Attributes
    ----------
    x_next : shape (4,)
        Section coordinates after the sequence (reflected for the half stride).
    DP : shape (4, 4)
        Exact event-corrected Jacobian d x_next / d x.
    guards : shape (n,)
        Liftoff force of the lifting leg of each stance [N]; zero on a consistent sequence.
    dT_dx : shape (n, 4)
        Derivatives of the stance durations [s] implied by the guards.
    ends : list of n expressions, shape (6,)
        Full state at the end of each stance (unreflected).
    """

    x_next: ca.MX
    DP: ca.MX
    guards: ca.MX
    dT_dx: ca.MX
    ends: list


def map_expressions(mdl: Model, grids, x, durations, p, selectors, reflect: bool = False,
                    event_times: bool = True) -> MapExpressions:
    """Build the map of the stances ``grids`` from section coordinates ``x``.

    Parameters
    ----------
    mdl : Model
    grids : sequence of StanceGrid
        One per stance, left first; the tripods alternate.
    x : MX symbol, shape (4,)
        Section coordinates at the first touchdown.
    durations : sequence of MX symbols
        Stance durations T_i [s], one per stance.
    p : MX, shape (mdl.layout.size,)
        Model parameters.
    selectors : sequence of MX or DM, shape (3,) each
        One-hot selector of the lifting leg (within the tripod) of each stance.
    reflect : bool
        Apply S to the result (the half stride of a straight gait).
    event_times : bool
        Include the event-time correction (liftoff at the guards).  False gives the
        Jacobian with the durations held fixed (clock-driven switching).
    """
    if not (len(grids) == len(durations) == len(selectors)) or not grids:
        raise ValueError("one grid, duration and selector per stance")
    s0 = section_to_state_sym(x)
    starts, ends, sigma, s = [], [], 1.0, s0
    for grid, T in zip(grids, durations):
        starts.append(s)
        s = propagate_stance(mdl, grid, s, T, sigma, p)[:, -1]
        ends.append(s)
        sigma = -sigma
    guards = [ca.dot(e, mdl.forces(end, T, start[:3], (-1.0) ** i, p))
              for i, (e, end, T, start) in enumerate(zip(selectors, ends, durations, starts))]
    y = state_to_section_sym(ends[-1])
    g, T = ca.vertcat(*guards), ca.vertcat(*durations)
    if not event_times:
        DP, dT = ca.jacobian(y, x), ca.MX.zeros(len(grids), 4)
    elif len(grids) == 1:
        DP, dT = event_corrected(ca.jacobian(y, x), ca.jacobian(y, T), ca.jacobian(g, x),
                                 ca.jacobian(g, T))
    else:
        # the guard Jacobians first: the order in which the graph of every stride map
        # has always been built (same generated code, same compiled-library cache key)
        g_T, g_x = ca.jacobian(g, T), ca.jacobian(g, x)
        DP, dT = event_corrected(ca.jacobian(y, x), ca.jacobian(y, T), g_x, g_T)
    if reflect:
        y, DP = ca.mtimes(ca.DM(REFLECT), y), ca.mtimes(ca.DM(REFLECT), DP)
    return MapExpressions(y, DP, g, dT, ends)


def _symbols(mdl: Model):
    return ca.MX.sym("x", 4), mdl.layout.sym("p", "MX")


@functools.lru_cache(maxsize=None)
def map_function(mdl: Model, grids: tuple, reflect: bool = False) -> ca.Function:
    """``(x[4], T[n], p, e[3n]) -> (x_next[4], DP[4,4], guards[n], dT_dx[n,4], ends[6,n])``.

    The map of the n stances ``grids`` (a tuple of StanceGrid, left first): n = 1 with
    ``reflect`` is the half stride, n = 2 the full stride, n = 2k k strides.  ``e`` stacks
    the one-hot selectors of the lifting legs (3 per stance), ``ends`` the states at every
    liftoff.  Call it on numbers, or on MX/SX expressions inside an NLP.
    """
    grids = tuple(grids)
    n = len(grids)
    x, p = _symbols(mdl)
    T, e = ca.MX.sym("T", n), ca.MX.sym("e", 3 * n)
    Ts = ca.vertsplit(T)
    m = map_expressions(mdl, grids, x, Ts, p, [e[3 * i:3 * i + 3] for i in range(n)], reflect)
    return ca.Function(_map_name(n, reflect), [x, T, p, e],
                       [m.x_next, m.DP, m.guards, m.dT_dx, ca.horzcat(*m.ends)],
                       ["x", "T", "p", "e"], ["x_next", "DP", "guards", "dT_dx", "ends"])


@functools.lru_cache(maxsize=None)
def map_numeric(mdl: Model, grids: tuple, reflect: bool = False) -> LazyFunction:
    """:func:`map_function` for numeric use, compiled to C when worthwhile (-O0 for many
    stances, :func:`~hexopt.transcription.shooting.compile_flags`)."""
    grids = tuple(grids)
    return lazy_function(lambda: map_function(mdl, grids, reflect),
                         _map_name(len(grids), reflect),
                         recipe_of(mdl, repr(grids), repr(bool(reflect))),
                         flags=compile_flags(grids))


def _map_name(n: int, reflect: bool) -> str:
    return f"map_{n}_stances" + ("_reflected" if reflect else "")


@functools.lru_cache(maxsize=None)
def full_stride_function(mdl: Model, grid_l: StanceGrid, grid_r: StanceGrid) -> ca.Function:
    """``(x[4], T_L, T_R, p, e_L[3], e_R[3]) -> (x_next, DP, guards, dT_dx, s_mid, s_end)``.

    The full stride (left then right stance) of :func:`map_expressions`: ``x_next`` the
    section state after the stride with the given durations, ``DP`` its exact Jacobian with
    the durations implied by the guards (the liftoff forces F_jL, F_jR [N], zero on a
    consistent stride), ``s_mid`` and ``s_end`` the full states (6,) at right touchdown and
    after the stride.
    """
    x, p = _symbols(mdl)
    TL, TR = ca.MX.sym("TL"), ca.MX.sym("TR")
    eL, eR = ca.MX.sym("eL", 3), ca.MX.sym("eR", 3)
    m = map_expressions(mdl, (grid_l, grid_r), x, [TL, TR], p, [eL, eR])
    return ca.Function("stride_map", [x, TL, TR, p, eL, eR],
                       [m.x_next, m.DP, m.guards, m.dT_dx, m.ends[0], m.ends[1]],
                       ["x", "TL", "TR", "p", "eL", "eR"],
                       ["x_next", "DP", "guards", "dT_dx", "s_mid", "s_end"])


@functools.lru_cache(maxsize=None)
def full_stride_numeric(mdl: Model, grid_l: StanceGrid, grid_r: StanceGrid) -> LazyFunction:
    """:func:`full_stride_function` compiled to C when worthwhile (about 0.5 ms per call
    compiled, 7 ms uncompiled)."""
    return lazy_function(lambda: full_stride_function(mdl, grid_l, grid_r), "stride_map",
                         recipe_of(mdl, repr(grid_l), repr(grid_r)))


@functools.lru_cache(maxsize=None)
def half_stride_jacobian(mdl: Model, grid: StanceGrid) -> ca.Function:
    """``(x[4], T, p, e[3]) -> DR[4,4]``: exact Jacobian of R = S o H at x.

    The reflected half stride of :func:`map_expressions`: one left stance of duration T
    [s] lifting the leg selected by ``e``, then S.  A straight gait is a fixed point of R,
    and DP = DR^2 there.  Only the Jacobian is returned, so that the test functions of
    bifurcations embed a small graph; :func:`map_function` with ``reflect=True`` has every
    output of the same map.
    """
    x, p, T, e = ca.MX.sym("x", 4), mdl.layout.sym("p", "MX"), ca.MX.sym("T"), ca.MX.sym("e", 3)
    m = map_expressions(mdl, (grid,), x, [T], p, [e], reflect=True)
    return ca.Function("half_map", [x, T, p, e], [m.DP])


def half_stride_multipliers(mdl: Model, grid: StanceGrid, x, T, p, lift: int) -> np.ndarray:
    """The four multipliers mu of DR at section point ``x`` (unsorted, heading one included).

    ``T`` [s] is the stance duration, ``p`` the parameter vector, ``lift`` the index 0-2 of
    the lifting leg within the tripod.
    """
    DR = np.asarray(half_stride_jacobian(mdl, grid)(x, T, p, np.eye(3)[lift]))
    return np.linalg.eigvals(DR)


# -- the half-stride Jacobian inside an NLP, from lifted sensitivities ------------------------

@functools.lru_cache(maxsize=None)
def sensitivity_step(mdl: Model, substeps: int) -> ca.Function:
    """``(s, Y, tau0, h, td, sigma, p, dtau0_dT, dh_dT) -> Y_next`` (6 x 4).

    One shooting interval of the variational equations: ``Y`` holds the derivatives of the
    interval's start state with respect to the touchdown velocities (xdot0, ydot0,
    thetadot0) and the stance duration T; ``Y_next = A Y + c e_T^T`` with ``A`` the exact
    derivative of :func:`~hexopt.transcription.shooting.interval_function` with respect to
    its start state and ``c = dPhi/dtau0 dtau0/dT + dPhi/dh dh/dT``.  The touchdown anchor
    is not perturbed (only velocities are, see :func:`lifted_half_stride_jacobian`).
    """
    s, td, p = ca.SX.sym("s", 6), ca.SX.sym("td", 3), mdl.layout.sym("p")
    tau0, h, sigma = ca.SX.sym("tau0"), ca.SX.sym("h"), ca.SX.sym("sigma")
    Y, dtau, dh = ca.SX.sym("Y", 6, 4), ca.SX.sym("dtau"), ca.SX.sym("dh")
    nxt = interval_function(mdl, substeps)(s, tau0, h, td, sigma, p)[0]
    c = ca.jacobian(nxt, tau0) * dtau + ca.jacobian(nxt, h) * dh
    e_T = ca.DM([[0, 0, 0, 1]])
    Yn = ca.jacobian(nxt, s) @ Y + c @ e_T
    return ca.Function("sens_step", [s, Y, tau0, h, td, sigma, p, dtau, dh], [Yn],
                       ["s", "Y", "tau0", "h", "td", "sigma", "p", "dtau0_dT", "dh_dT"], ["Y_next"])


@functools.lru_cache(maxsize=None)
def guard_gradient(mdl: Model) -> ca.Function:
    """``(s, tau, td, sigma, p) -> (dF/ds 3x6, dF/dtau 3x1)`` of the stance leg forces."""
    s, td, p = ca.SX.sym("s", 6), ca.SX.sym("td", 3), mdl.layout.sym("p")
    tau, sigma = ca.SX.sym("tau"), ca.SX.sym("sigma")
    F = mdl.forces(s, tau, td, sigma, p)
    return ca.Function("guard_grad", [s, tau, td, sigma, p], [ca.jacobian(F, s), ca.jacobian(F, tau)])


@functools.lru_cache(maxsize=None)
def section_jacobians():
    """``(d state / d x, d x / d state)`` of the section transforms, as Functions of x, s."""
    x, s = ca.SX.sym("x", 4), ca.SX.sym("s", 6)
    to_state = ca.Function("dstate_dx", [x], [ca.jacobian(section_to_state_sym(x), x)])
    to_section = ca.Function("dx_dstate", [s], [ca.jacobian(state_to_section_sym(s), s)])
    return to_state, to_section


@dataclass(frozen=True)
class LiftedHalfStride:
    """The reduced half-stride Jacobian built on lifted node sensitivities.

    Attributes
    ----------
    Y : MX symbol, shape (6, 4 n)
        Sensitivities Y_k = d node_k / d(xdot0, ydot0, thetadot0, T), one 6x4 block per
        node: NLP variables.
    residual : MX, shape (24 n,)
        Zero when ``Y`` holds the sensitivities of the nodes (the recursion
        Y_{k+1} = A_k Y_k + c_k e_T^T).
    DG : MX, shape (3, 3)
        d(v', delta', omega') / d(v, delta, omega) of R = S o H: the block
        ``DR[REDUCED, REDUCED]`` of :func:`half_stride_jacobian`.
    Y_sequential : MX, shape (6, 4 n)
        The recursion run forward (for initial values of ``Y`` only; never differentiated).
    """

    Y: ca.MX
    residual: ca.MX
    DG: ca.MX
    Y_sequential: ca.MX


def lifted_half_stride_jacobian(mdl: Model, grid: StanceGrid, s0, nodes, T, sigma, p,
                                lift: int, taus, hs, calls=None) -> LiftedHalfStride:
    """The half-stride Jacobian of a stance whose nodes are NLP variables.

    The same map as :func:`half_stride_jacobian` (event correction by
    :func:`event_corrected`, section transforms, reflection), but the stance sensitivities
    are lifted: variables ``Y`` tied to the nodes by the recursion ``residual`` = 0, so that
    each constraint couples only neighbouring nodes and the Lagrangian Hessian stays sparse
    (a nested product of 40 interval Jacobians makes it dense and costs seconds per
    evaluation).  Only velocities need perturbing: the reduced coordinates
    (v, delta, omega) move the touchdown velocities, never the anchor (x0, y0, theta0).

    Parameters
    ----------
    s0 : MX, shape (6,)
        Touchdown state.
    nodes : MX, shape (6, n)
        States at the interval ends (NLP variables); the last column is the liftoff state.
    T : MX
        Stance duration [s].
    sigma : float
        Tripod sign (+1 for the left stance).
    lift : int
        Index 0-2 (within the tripod) of the leg whose force defines liftoff.
    taus, hs : lists of MX
        Interval start times and lengths [s]
        (:meth:`~hexopt.transcription.shooting.StanceGrid.taus_and_steps`).
    calls : list or None
        Receives the :class:`~hexopt.transcription.shooting.MappedCall` of the recursion.
    """
    n = grid.n_intervals
    dtau = ca.jacobian(ca.vertcat(*taus), T).T
    dh = ca.jacobian(ca.vertcat(*hs), T).T
    Y0 = ca.DM.zeros(6, 4)
    Y0[3, 0] = Y0[4, 1] = Y0[5, 2] = 1.0
    Y = ca.MX.sym("Y", 6, 4 * n)
    step = sensitivity_step(mdl, grid.substeps)
    starts = ca.horzcat(s0, nodes[:, :-1])
    Y_in = ca.horzcat(Y0, Y[:, :-4])
    inputs = (starts, Y_in, ca.horzcat(*taus), ca.horzcat(*hs), s0[:3], ca.MX(sigma), p,
              dtau, dh)
    nxt = step.map(n)(*inputs)
    if calls is not None:
        calls.append(MappedCall(step, n, inputs, (nxt,)))
    residual = ca.vec(Y - nxt)
    Yk, cols = Y0, []
    for k in range(n):
        Yk = step(starts[:, k], Yk, taus[k], hs[k], s0[:3], sigma, p, dtau[k], dh[k])
        cols.append(Yk)
    Yn = Y[:, -4:]
    s_end = nodes[:, -1]
    Fs, Ftau = guard_gradient(mdl)(s_end, T, s0[:3], sigma, p)
    g = Fs[lift, :] @ Yn + Ftau[lift] * ca.DM([[0, 0, 0, 1]])      # (1, 4): dg/d(vel0, T)
    M, _ = event_corrected(Yn[:, :3], Yn[:, 3], g[0, :3], g[0, 3])  # d s_end / d vel0
    to_state, to_section = section_jacobians()
    S = ca.DM(REFLECT_STATE)
    idx = list(REDUCED)
    J_out = to_section(S @ s_end)[idx, :] @ S                       # (3, 6)
    J_in = to_state(state_to_section_sym(s0))[3:6, idx]            # (3, 3)
    return LiftedHalfStride(Y, residual, J_out @ M @ J_in, ca.horzcat(*cols))
