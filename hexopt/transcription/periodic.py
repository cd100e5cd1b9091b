"""The periodic-gait NLP: P(x) = x as equality constraints of a multiple-shooting NLP.

Two formulations (DESIGN.md section 2, reduced coordinates: the touchdown COM is at the
origin; translation never enters):

``symmetric`` (straight gaits): one left stance whose liftoff state, reflected by
    S = diag(-1, 1, -1, -1, 1, -1), equals the touchdown state in (theta, xdot, ydot,
    thetadot).  Decision vector, in order::

        w = [theta0, xdot0, ydot0, thetadot0,   # touchdown state (x0 = y0 = 0)
             vec(nodes_L) (6 * n_L),             # states at interval ends, column major
             T_L,                                # stance duration [s]
             q]                                  # free entries of p (design variables)

``full`` (any gait, circling included): left then right stance, theta0 = 0 fixed (gauge),
    periodic in body-frame velocity and yaw rate; the heading change per stride is free::

        w = [xdot0, ydot0, thetadot0, vec(nodes_L), T_L, vec(nodes_R), T_R, q]

Constraints ``g`` (same order for both): shooting residuals, periodicity, then all axial
forces at every RK4 step (>= 0), the liftoff-state forces last in each stance.  The
lifting leg j of each stance is chosen at solve time by the bounds: its liftoff force has
lbg = ubg = 0 (the guard F_j(T) = 0), the others 0 <= F.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from hexopt.model.dynamics import Model
from hexopt.model.params import N_PARAM
from hexopt.transcription.shooting import StanceGrid, shoot_stance

INF = float("inf")


@dataclass
class NLPResult:
    """Raw result of one NLP solve.

    Attributes
    ----------
    w : ndarray
        Optimal decision vector (layout in the module docstring).
    lam_g, lam_x : ndarray
        Multipliers, for warm starts.
    success : bool
    status : str
        Ipopt's return status.
    iterations : int
    time_s : float
        Wall time of the solver call [s].
    f : float
        Objective value.
    """

    w: np.ndarray
    lam_g: np.ndarray
    lam_x: np.ndarray
    success: bool
    status: str
    iterations: int
    time_s: float
    f: float = 0.0
    g: np.ndarray = field(default_factory=lambda: np.zeros(0))


class GaitNLP:
    """Build once, solve many times (the parameter vector ``p`` is an NLP parameter).

    Parameters
    ----------
    mdl : Model
    formulation : {"symmetric", "full"}
    grids : tuple of StanceGrid
        One grid (symmetric) or two (full: left, right).
    free : sequence of int
        Indices of ``p`` that become decision variables ``q`` (design optimisation).
    objective : callable or None
        ``objective(nlp) -> MX`` built from ``nlp.sym`` (a dict of the symbolic pieces:
        ``s0``, ``nodes``, ``T``, ``p``, ``forces``); zero if None.
    extra : callable or None
        ``extra(nlp) -> (g_extra MX, lbg list, ubg list)`` appended to the constraints.
    ipopt : dict
        Ipopt options.
    """

    def __init__(self, mdl: Model, formulation, grids, free=(), objective=None, extra=None,
                 ipopt=None, hessian="exact"):
        if formulation not in ("symmetric", "full"):
            raise ValueError(f"formulation must be 'symmetric' or 'full', not {formulation!r}")
        self.mdl, self.formulation, self.grids = mdl, formulation, tuple(grids)
        self.free = tuple(free)
        p_par = ca.MX.sym("p", N_PARAM)
        q = ca.MX.sym("q", len(self.free))
        p = ca.vertcat(*[q[self.free.index(i)] if i in self.free else p_par[i]
                         for i in range(N_PARAM)])
        nz = 4 if formulation == "symmetric" else 3
        z0 = ca.MX.sym("z0", nz)
        if formulation == "symmetric":
            s0 = ca.vertcat(0, 0, z0)
        else:
            s0 = ca.vertcat(0, 0, 0, z0)
        stances, parts, shoot, forces = [], [z0], [], []
        sigma, s_start = 1.0, s0
        for k, grid in enumerate(self.grids):
            nodes = ca.MX.sym(f"nodes{k}", 6, grid.n_intervals)
            T = ca.MX.sym(f"T{k}")
            res, F = shoot_stance(mdl, grid, s_start, nodes, T, sigma, p)
            stances.append(dict(s0=s_start, nodes=nodes, T=T, F=F, sigma=sigma))
            parts += [ca.vec(nodes), T]
            shoot.append(res)
            forces.append(ca.vec(F))
            s_start, sigma = nodes[:, -1], -sigma
        parts.append(q)
        end = stances[-1]["nodes"][:, -1]
        if formulation == "symmetric":
            period = ca.vertcat(-end[2] - s0[2], -end[3] - s0[3], end[4] - s0[4], -end[5] - s0[5])
        else:
            c, s = ca.cos(end[2]), ca.sin(end[2])
            period = ca.vertcat(c * end[3] + s * end[4] - s0[3],
                                -s * end[3] + c * end[4] - s0[4], end[5] - s0[5])
        self.w = ca.vertcat(*parts)
        self.sym = dict(s0=s0, stances=stances, p=p, q=q, period=period)
        g = [*shoot, period, *forces]
        self._n_eq = sum(x.shape[0] for x in shoot) + period.shape[0]
        self._force_sizes = [x.shape[0] for x in forces]
        lbg_x, ubg_x = [], []
        if extra is not None:
            g_x, lbg_x, ubg_x = extra(self)
            g.append(g_x)
        self.g = ca.vertcat(*g)
        self._lbg_extra, self._ubg_extra = list(lbg_x), list(ubg_x)
        f = objective(self) if objective is not None else ca.MX(0)
        opts = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes",
                "ipopt.tol": 1e-12, "ipopt.acceptable_tol": 1e-9, "ipopt.max_iter": 200,
                "ipopt.mu_strategy": "adaptive"}
        if hessian != "exact":
            opts["ipopt.hessian_approximation"] = "limited-memory"
        opts.update({f"ipopt.{k}": v for k, v in (ipopt or {}).items()})
        self.solver = ca.nlpsol("gait", "ipopt", {"x": self.w, "p": p_par, "f": f, "g": self.g}, opts)
        self._layout()

    # -- layout ---------------------------------------------------------------------------
    def _layout(self):
        nz = 4 if self.formulation == "symmetric" else 3
        idx, off = {"z0": slice(0, nz)}, nz
        for k, grid in enumerate(self.grids):
            n = 6 * grid.n_intervals
            idx[f"nodes{k}"] = slice(off, off + n)
            idx[f"T{k}"] = off + n
            off += n + 1
        idx["q"] = slice(off, off + len(self.free))
        self.index = idx

    def unpack(self, w):
        """Split a decision vector into ``s0`` (6,), per-stance ``(nodes (6, n), T)`` and q."""
        w = np.asarray(w, float).ravel()
        z0 = w[self.index["z0"]]
        s0 = np.r_[0.0, 0.0, z0] if self.formulation == "symmetric" else np.r_[0.0, 0.0, 0.0, z0]
        stances = []
        for k, grid in enumerate(self.grids):
            nodes = w[self.index[f"nodes{k}"]].reshape(grid.n_intervals, 6).T
            stances.append((nodes, float(w[self.index[f"T{k}"]])))
        return s0, stances, w[self.index["q"]]

    def pack(self, s0, stances, q=()):
        """Inverse of :meth:`unpack` (nodes resampled by the caller to the right size)."""
        z0 = s0[2:] if self.formulation == "symmetric" else s0[3:]
        parts = [np.asarray(z0, float)]
        for nodes, T in stances:
            parts += [np.asarray(nodes, float).T.ravel(), [T]]
        parts.append(np.asarray(q, float))
        return np.concatenate(parts)

    def bounds(self, omega, lift, q_bounds=None):
        """Variable and constraint bounds.

        Parameters
        ----------
        omega : float
            Stride angular frequency [rad/s]; fixes where the kink node must lie.
        lift : sequence of int
            Index 0-2 of the lifting leg within each stance's tripod.
        q_bounds : (lower, upper) arrays for the free parameters, or None.
        """
        n = self.w.shape[0]
        lbx, ubx = np.full(n, -INF), np.full(n, INF)
        half = math.pi / omega
        for k, grid in enumerate(self.grids):
            i = self.index[f"T{k}"]
            lbx[i], ubx[i] = (half, 2 * half) if grid.kink else (0.2 * half, half)
        if q_bounds is not None:
            lbx[self.index["q"]], ubx[self.index["q"]] = q_bounds
        lbg = [np.zeros(self._n_eq)]
        ubg = [np.zeros(self._n_eq)]
        for size, j in zip(self._force_sizes, lift):
            lo, hi = np.zeros(size), np.full(size, INF)
            hi[size - 3 + j] = 0.0  # guard F_j(T) = 0 at liftoff
            lbg.append(lo)
            ubg.append(hi)
        lbg.append(np.asarray(self._lbg_extra, float))
        ubg.append(np.asarray(self._ubg_extra, float))
        return lbx, ubx, np.concatenate(lbg), np.concatenate(ubg)

    def solve(self, p, lift, w0, lam_g0=None, lam_x0=None, q_bounds=None, extra_bounds=None):
        """Solve for a periodic gait at parameter vector ``p`` from guess ``w0``.

        ``extra_bounds`` = (lbg, ubg) of the ``extra`` constraints replaces the bounds given
        at build time (continuation in a constrained quantity without a rebuild).
        """
        if extra_bounds is not None:
            self._lbg_extra, self._ubg_extra = map(list, extra_bounds)
        omega = float(p[1]) if not self.free or 1 not in self.free else float(w0[self.index["q"]][self.free.index(1)])
        lbx, ubx, lbg, ubg = self.bounds(omega, lift, q_bounds)
        w0 = np.clip(np.asarray(w0, float), lbx, ubx)
        args = dict(x0=w0, p=p, lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg)
        if lam_g0 is not None:
            args.update(lam_g0=lam_g0, lam_x0=lam_x0)
        t = time.perf_counter()
        sol = self.solver(**args)
        elapsed = time.perf_counter() - t
        st = self.solver.stats()
        return NLPResult(np.asarray(sol["x"]).ravel(), np.asarray(sol["lam_g"]).ravel(),
                         np.asarray(sol["lam_x"]).ravel(), bool(st["success"]),
                         st["return_status"], int(st.get("iter_count", -1)), elapsed,
                         float(sol["f"]), np.asarray(sol["g"]).ravel())
