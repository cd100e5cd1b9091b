"""Multiple shooting of one stance with classic RK4.

A stance of duration T (a decision variable) is split into shooting intervals; each
interval takes ``substeps`` RK4 steps.  If the stance passes tau = pi/Omega, where l_i has
its kink (eq. 11), the stance is split there into two segments so that every RK4 step
sees a smooth right-hand side:

=========  ===========================  ==============================
segment    stance time                   intervals
=========  ===========================  ==============================
1          [0, min(T, pi/Omega)]         ``n``
2          [pi/Omega, T] (kink only)     ``n_after`` = max(4, n // 2)
=========  ===========================  ==============================

The node states of a stance form a (6, n_nodes) matrix; node 0 is the touchdown state.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import casadi as ca

from hexopt import compiled
from hexopt.model.dynamics import Model

#: Shooting steps (all stances) above which a compiled function of many stances is built
#: at -O0: its C grows with them.  On the 15 MB of C of a 20-stance orbit's Newton function
#: (the circling search, 1600 intervals) gcc -O2 was still running after 45 minutes and
#: -O1 after 20, while -O0 took 63 s and 2.2 GB, and that code runs at 44 ms a call
#: against 83 ms uncompiled; the same orbit's 20-stance map (21 MB of C) had gcc -O2
#: running for 25+ minutes of CPU.  A one-stride gait has at most a few hundred steps.
LARGE_STEPS = 480


def compile_flags(grids) -> tuple[str, ...]:
    """The compiler flags of a function over the stances ``grids`` (StanceGrid): -O0 past
    :data:`LARGE_STEPS` shooting steps in all, else :data:`hexopt.compiled.DEFAULT_FLAGS`."""
    steps = sum(g.n_intervals * g.substeps for g in grids)
    return ("-O0",) if steps > LARGE_STEPS else compiled.DEFAULT_FLAGS


def rk4_steps(f, force, s, tau0, h, substeps: int):
    """``substeps`` classic RK4 steps of ds/dt = f(s, t) over [tau0, tau0 + h].

    Returns the end state and ``force(s, t)`` after every step (a list), so that callers
    can bound the axial forces at each step end.  Works on CasADi expressions or numbers.
    """
    dt, x, forces = h / substeps, s, []
    for j in range(substeps):
        t = tau0 + j * dt
        k1 = f(x, t)
        k2 = f(x + dt / 2 * k1, t + dt / 2)
        k3 = f(x + dt / 2 * k2, t + dt / 2)
        k4 = f(x + dt * k3, t + dt)
        x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        forces.append(force(x, t + dt))
    return x, forces


@functools.lru_cache(maxsize=None)
def interval_function(mdl: Model, substeps: int) -> ca.Function:
    """``(s[6], tau0, h, td[3], sigma, p[mdl.layout.size]) -> (s_next[6], F[3, substeps])``.

    ``substeps`` RK4 steps of size h / substeps from stance time ``tau0``; ``F`` holds the
    axial leg forces [N] at the end of every step, for the constraint F_i >= 0.
    """
    s, td, p = ca.SX.sym("s", 6), ca.SX.sym("td", 3), mdl.layout.sym("p")
    tau0, h, sigma = ca.SX.sym("tau0"), ca.SX.sym("h"), ca.SX.sym("sigma")
    x, forces = rk4_steps(lambda x, t: mdl.rhs(x, t, td, sigma, p),
                          lambda x, t: mdl.forces(x, t, td, sigma, p), s, tau0, h, substeps)
    # cse merges the inputs d_i, l_i shared by k2/k3 and by k4/forces: 41 % fewer
    # instructions, bitwise the same results.
    return ca.Function("interval", [s, tau0, h, td, sigma, p], [x, ca.horzcat(*forces)],
                       ["s", "tau0", "h", "td", "sigma", "p"], ["s_next", "F"], {"cse": True})


@dataclass(frozen=True)
class StanceGrid:
    """Interval layout of one stance.

    Attributes
    ----------
    n : int
        Intervals on [0, min(T, pi/Omega)].
    kink : bool
        Whether the stance lasts past pi/Omega (then a node sits exactly there).
    substeps : int
        RK4 steps per interval.
    """

    n: int
    kink: bool
    substeps: int = 1

    @property
    def n_after(self) -> int:
        return max(4, self.n // 2) if self.kink else 0

    @property
    def n_intervals(self) -> int:
        return self.n + self.n_after

    def taus_and_steps(self, T, Om):
        """Start times and lengths [s] of all intervals (CasADi or float expressions)."""
        half = ca.pi / Om if not isinstance(Om, float) else math.pi / Om
        end1 = half if self.kink else T
        h1 = end1 / self.n
        taus = [k * h1 for k in range(self.n)]
        hs = [h1] * self.n
        if self.kink:
            h2 = (T - half) / self.n_after
            taus += [half + k * h2 for k in range(self.n_after)]
            hs += [h2] * self.n_after
        return taus, hs


@dataclass(frozen=True)
class MappedCall:
    """One ``function.map(n)`` call of an NLP's graph, for derivatives assembled interval
    by interval (:mod:`hexopt.transcription.derivatives`).

    Attributes
    ----------
    function : casadi.Function
        The per-interval function (SX), not its map.
    n : int
        Number of intervals (columns).
    inputs, outputs : tuple of MX
        The map's inputs as passed (a (rows, n) matrix or one shared (rows, 1) column each)
        and its outputs, the very MX nodes the NLP's expressions use.
    """

    function: ca.Function
    n: int
    inputs: tuple
    outputs: tuple


def shoot_stance(mdl: Model, grid: StanceGrid, s0, nodes, T, sigma, p, calls=None):
    """Shooting residuals and forces of one stance.

    Parameters
    ----------
    s0 : casadi expression, shape (6,)
        Touchdown state (also anchors the feet).
    nodes : casadi expression, shape (6, grid.n_intervals)
        States at the end of each interval; the last column is the liftoff state.
    T : casadi expression
        Stance duration [s].
    calls : list or None
        Receives the :class:`MappedCall` of the intervals.

    Returns
    -------
    residual : shape (6 * n_intervals,)
        ``nodes[:, k] - Phi(node k-1)``, zero on a solution.
    forces : shape (3, n_intervals * substeps)
        Axial forces at every RK4 step end; the last column is at liftoff.
    """
    fn = interval_function(mdl, grid.substeps)
    taus, hs = grid.taus_and_steps(T, mdl.omega(p))
    inputs = (ca.horzcat(s0, nodes[:, :-1]), ca.horzcat(*taus), ca.horzcat(*hs), s0[:3],
              ca.MX(sigma), p)
    nxt, forces = fn.map(grid.n_intervals)(*inputs)
    if calls is not None:
        calls.append(MappedCall(fn, grid.n_intervals, inputs, (nxt, forces)))
    return ca.vec(nodes - nxt), forces


def shoot_forward(mdl: Model, grid: StanceGrid, s0, T, sigma, p):
    """Single shooting of the discrete scheme from ``s0`` over a stance of length T.

    Returns
    -------
    nodes : shape (6, grid.n_intervals)
        States at the end of each interval (the nodes a solution of :func:`shoot_stance`
        has: its residual is zero for them).
    forces : shape (3, grid.n_intervals * grid.substeps)
        Axial forces at every RK4 step end, laid out as in :func:`shoot_stance`.
    """
    step = interval_function(mdl, grid.substeps)
    taus, hs = grid.taus_and_steps(T, mdl.omega(p))
    s, cols, forces = s0, [], []
    for tau, h in zip(taus, hs):
        s, F = step(s, tau, h, s0[:3], sigma, p)
        cols.append(s)
        forces.append(F)
    return ca.horzcat(*cols), ca.horzcat(*forces)


def propagate_stance(mdl: Model, grid: StanceGrid, s0, T, sigma, p):
    """Nodes (6, n_intervals) of the discrete scheme from ``s0`` over a stance of length T."""
    return shoot_forward(mdl, grid, s0, T, sigma, p)[0]


@functools.lru_cache(maxsize=None)
def propagate_function(mdl: Model, grid: StanceGrid) -> ca.Function:
    """Numeric ``(s0[6], T, sigma, p) -> nodes[6, n_intervals]`` of the discrete scheme."""
    s0, p = ca.MX.sym("s0", 6), mdl.layout.sym("p", "MX")
    T, sigma = ca.MX.sym("T"), ca.MX.sym("sigma")
    return ca.Function("propagate", [s0, T, sigma, p],
                       [propagate_stance(mdl, grid, s0, T, sigma, p)])
