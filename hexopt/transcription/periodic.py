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

Without design variables, objective or extra constraints the NLP is square (as many
equations as unknowns) and its objective is zero, so a solution with every force
inequality inactive is just a root of the equations.  :meth:`GaitNLP.solve` then first
tries Newton's method on the condensed equations (single shooting over the stances: the
nodes follow from the touchdown state and the durations, leaving the periodicity and the
guards, 5 equations in 5 unknowns) with a compiled residual and exact Jacobian; the root is
accepted only if every other force is >= 0 and the durations are within their bounds, so
it is the solution Ipopt would find (to its tolerance), with zero multipliers.  Otherwise,
or with ``newton=False``, Ipopt solves the full NLP.

Ipopt evaluates the NLP's functions (constraints, their Jacobian, the Hessian of the
Lagrangian) uncompiled until :meth:`GaitNLP.compile` replaces them by C code compiled with
gcc (bitwise the same results; ~30 s of gcc once per NLP structure, then cached).  Ipopt's
own linear algebra dominates its iterations, so this gains only 1.2-1.5x: it is not done
automatically, except that an NLP whose library is in the disk cache already loads it at
its first Ipopt solve.
"""

from __future__ import annotations

import functools
import math
import time
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from hexopt import compiled
from hexopt.compiled import LazyFunction
from hexopt.model.dynamics import Model
from hexopt.transcription.shooting import shoot_forward, shoot_stance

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
    g : ndarray
        Constraint values.
    method : {"ipopt", "newton"}
        Which solver produced ``w`` (see the module docstring).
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
    method: str = "ipopt"


def periodicity(formulation, s0, end):
    """Periodicity residual of the touchdown state ``s0`` and the stride's last state ``end``.

    ``symmetric``: the reflected liftoff state equals ``s0`` in (theta, xdot, ydot,
    thetadot); ``full``: body-frame velocity and yaw rate repeat after the stride.
    """
    if formulation == "symmetric":
        return ca.vertcat(-end[2] - s0[2], -end[3] - s0[3], end[4] - s0[4], -end[5] - s0[5])
    c, s = ca.cos(end[2]), ca.sin(end[2])
    return ca.vertcat(c * end[3] + s * end[4] - s0[3], -s * end[3] + c * end[4] - s0[4],
                      end[5] - s0[5])


def _touchdown(formulation, z0):
    return ca.vertcat(0, 0, z0) if formulation == "symmetric" else ca.vertcat(0, 0, 0, z0)


@functools.lru_cache(maxsize=None)
def condensed_function(mdl: Model, formulation: str, grids: tuple) -> ca.Function:
    """The gait equations with the nodes eliminated by single shooting.

    ``(z, p, e) -> (r, J, nodes, F)`` with ``z = [z0, T_0, ..., T_{n-1}]`` (the touchdown
    unknowns of the formulation, then the stance durations [s]), ``e`` the one-hot
    selectors (3 per stance) of the lifting legs, ``r = [periodicity; guards]`` (a square
    system), ``J = dr/dz`` exact, ``nodes`` (6, total intervals) and ``F`` (3, total RK4
    steps) of all stances side by side, laid out as in :func:`shoot_stance`.
    """
    nz = 4 if formulation == "symmetric" else 3
    ns = len(grids)
    z, p, e = ca.MX.sym("z", nz + ns), mdl.layout.sym("p", "MX"), ca.MX.sym("e", 3 * ns)
    s0 = _touchdown(formulation, z[:nz])
    s, sigma, nodes, forces, guards = s0, 1.0, [], [], []
    for k, grid in enumerate(grids):
        nk, Fk = shoot_forward(mdl, grid, s, z[nz + k], sigma, p)
        nodes.append(nk)
        forces.append(Fk)
        guards.append(ca.dot(e[3 * k:3 * k + 3], Fk[:, -1]))
        s, sigma = nk[:, -1], -sigma
    r = ca.vertcat(periodicity(formulation, s0, s), *guards)
    return ca.Function(f"gait_newton_{formulation}", [z, p, e],
                       [r, ca.jacobian(r, z), ca.horzcat(*nodes), ca.horzcat(*forces)],
                       ["z", "p", "e"], ["r", "J", "nodes", "F"])


@functools.lru_cache(maxsize=None)
def newton_function(mdl: Model, formulation: str, grids: tuple) -> LazyFunction:
    """:func:`condensed_function` for numeric use, compiled to C when worthwhile (one per
    structure and process, so its call count decides when to compile)."""
    return LazyFunction(condensed_function(mdl, formulation, grids))


class GaitNLP:
    """Build once, solve many times (the parameter vector ``p`` is an NLP parameter).

    ``p`` has the entries that ``mdl.layout`` names, ``mdl.layout.pack(params, design)``.

    Parameters
    ----------
    mdl : Model
    formulation : {"symmetric", "full"}
    grids : tuple of StanceGrid
        One grid (symmetric) or two (full: left, right).
    free : sequence of str
        Names of the entries (or whole parameters) of ``p`` that become decision variables
        ``q`` (design optimisation), e.g. ``("V_des",)`` or ``("feet",)``; ``mdl.layout``
        resolves them (:meth:`~hexopt.params.ParamLayout.indices`).  ``self.free`` holds
        their positions in ``p``, in the order of ``q``.
    objective : callable or None
        ``objective(nlp) -> MX`` built from ``nlp.sym`` (a dict of the symbolic pieces:
        ``s0``, ``nodes``, ``T``, ``p``, ``forces``); zero if None.
    extra : callable or None
        ``extra(nlp) -> (g_extra MX, lbg list, ubg list)`` appended to the constraints.
    ipopt : dict
        Ipopt options.
    hessian : {"exact", "limited-memory"}
    newton : bool
        Try Newton's method on the condensed equations first when the NLP is square (no
        ``free``, ``objective`` or ``extra``); see the module docstring.
    """

    def __init__(self, mdl: Model, formulation, grids, free=(), objective=None, extra=None,
                 ipopt=None, hessian="exact", newton=True):
        if formulation not in ("symmetric", "full"):
            raise ValueError(f"formulation must be 'symmetric' or 'full', not {formulation!r}")
        self.mdl, self.formulation, self.grids = mdl, formulation, tuple(grids)
        self.free = tuple(mdl.layout.indices(free))
        p_par = mdl.layout.sym("p", "MX")
        q = ca.MX.sym("q", len(self.free))
        p = ca.vertcat(*[q[self.free.index(i)] if i in self.free else p_par[i]
                         for i in range(mdl.layout.size)])
        nz = 4 if formulation == "symmetric" else 3
        z0 = ca.MX.sym("z0", nz)
        s0 = _touchdown(formulation, z0)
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
        period = periodicity(formulation, s0, stances[-1]["nodes"][:, -1])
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
        self.square = not self.free and objective is None and extra is None
        self.newton = bool(newton) and self.square
        self._opts, self._uncompiled = opts, self.solver
        self.compiled, self._compile_tried, self._nlp_key = False, False, None
        self.ipopt_iterations = 0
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
        i_f = self.mdl.layout.indices("f_hz")[0]
        f = float(p[i_f]) if i_f not in self.free else float(w0[self.index["q"]][self.free.index(i_f)])
        omega = 2 * math.pi * f  # as the model's Omega
        lbx, ubx, lbg, ubg = self.bounds(omega, lift, q_bounds)
        w0 = np.clip(np.asarray(w0, float), lbx, ubx)
        if self.newton:
            res = self._solve_newton(p, lift, w0, lbx, ubx)
            if res is not None:
                return res
        self._maybe_compile()
        args = dict(x0=w0, p=p, lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg)
        if lam_g0 is not None:
            args.update(lam_g0=lam_g0, lam_x0=lam_x0)
        t = time.perf_counter()
        sol = self.solver(**args)
        elapsed = time.perf_counter() - t
        st = self.solver.stats()
        self.ipopt_iterations += int(st.get("iter_count", 0))
        return NLPResult(np.asarray(sol["x"]).ravel(), np.asarray(sol["lam_g"]).ravel(),
                         np.asarray(sol["lam_x"]).ravel(), bool(st["success"]),
                         st["return_status"], int(st.get("iter_count", -1)), elapsed,
                         float(sol["f"]), np.asarray(sol["g"]).ravel())

    # -- compiled NLP functions ------------------------------------------------------------
    def _functions(self):
        """The oracle ``nlp`` and its derivative functions, as nlpsol loads them from C."""
        sol = self._uncompiled
        return [sol.oracle()] + [sol.get_function(n) for n in sol.get_function()]

    def compile(self) -> bool:
        """Let Ipopt use C code of the NLP's functions (compiled once, then cached).

        Returns whether compiled code is in use; without a compiler nothing changes.
        """
        self._compile_tried = True
        if not self.compiled and compiled.enabled():
            fns = self._functions()
            self._nlp_key = self._nlp_key or compiled.function_key(fns)
            lib = compiled.compile_source(
                None, "gait_nlp", key=self._nlp_key,
                make_source=lambda: compiled.generate_c(fns, "gait_nlp_gen"))
            if lib is not None:
                self.solver = ca.nlpsol("gait", "ipopt", str(lib), self._opts)
                self.compiled = True
        return self.compiled

    def _maybe_compile(self):
        if self.compiled or self._compile_tried or not compiled.enabled():
            return
        if self._nlp_key is None:
            self._nlp_key = compiled.function_key(self._functions())
            if compiled.is_cached("gait_nlp", self._nlp_key):
                self.compile()

    # -- Newton on the condensed equations --------------------------------------------------
    def _z_index(self):
        idx = list(range(self.index["z0"].stop))
        return np.array(idx + [self.index[f"T{k}"] for k in range(len(self.grids))])

    def _solve_newton(self, p, lift, w0, lbx, ubx, max_iter=30, xtol=1e-12):
        """Root of the condensed equations from ``w0``, or None if it is not the NLP's.

        Damped Newton: backtracking on the scaled residual norm, iterates projected into
        the (slightly shrunk) bounds of the durations, so a guess on a bound (a neighbour's
        duration clipped to this frequency's pi/Omega) is no obstacle.  Converged when the
        Newton correction is below ``xtol`` relative to each unknown, i.e. the error of the
        returned point is below it.
        """
        t0 = time.perf_counter()
        fn = newton_function(self.mdl, self.formulation, self.grids)
        iz = self._z_index()
        lo, hi = lbx[iz], ubx[iz]
        margin = np.where(np.isfinite(hi - lo), 1e-6 * (hi - lo), 0.0)
        lo_in, hi_in = lo + margin, hi - margin
        z = np.clip(w0[iz], lo_in, hi_in)
        ns = len(self.grids)
        e = np.zeros(3 * ns)
        for k, j in enumerate(lift):
            e[3 * k + int(j)] = 1.0
        f_scale = max(float(np.max(np.abs(np.asarray(p)[self.mdl.layout.slice("amplitudes")]))), 1e-30)
        row_scale = np.ones(len(z))
        row_scale[len(z) - ns:] = 1.0 / f_scale  # guards in N, periodicity in m/s, rad/s
        pz = ca.DM(np.asarray(p, float))
        ez = ca.DM(e)

        def evaluate(zz):
            out = fn.call([ca.DM(zz), pz, ez])
            r = np.asarray(out[0]).ravel()
            return r, np.asarray(out[1]), out, float(np.linalg.norm(r * row_scale))

        r, J, out, merit = evaluate(z)
        for it in range(max_iter + 1):
            if not np.isfinite(merit):
                return None
            try:
                dz = np.linalg.solve(J, -r)
            except np.linalg.LinAlgError:
                return None
            if np.all(np.abs(dz) <= xtol * (1.0 + np.abs(z))):
                break
            if it == max_iter:
                return None
            alpha = 1.0
            while True:
                z_try = np.clip(z + alpha * dz, lo_in, hi_in)
                r_t, J_t, out_t, merit_t = evaluate(z_try)
                if np.isfinite(merit_t) and merit_t <= (1.0 - 1e-4 * alpha) * merit:
                    break
                alpha *= 0.5
                if alpha < 1e-6:
                    return None
            z, r, J, out, merit = z_try, r_t, J_t, out_t, merit_t
        nodes, F = np.asarray(out[2]), np.asarray(out[3])
        # Accept only the NLP's own solution: every non-guard force >= 0, durations in bounds.
        guard = np.zeros(F.shape, bool)
        col, ncol, stances = 0, 0, []
        for k, grid in enumerate(self.grids):
            steps = grid.n_intervals * grid.substeps
            guard[int(lift[k]), ncol + steps - 1] = True
            stances.append((nodes[:, col:col + grid.n_intervals], float(z[len(z) - ns + k])))
            col, ncol = col + grid.n_intervals, ncol + steps
        if np.any(F[~guard] < 0.0) or np.any(z < lo) or np.any(z > hi):
            return None
        nz = len(z) - ns
        s0 = np.r_[np.zeros(6 - nz), z[:nz]]
        w = self.pack(s0, stances)
        widths = [grid.n_intervals * grid.substeps for grid in self.grids]
        offs = np.cumsum([0] + widths)
        g = np.concatenate([np.zeros(self._n_eq - len(r) + ns), r[:len(r) - ns]]
                           + [F[:, offs[k]:offs[k + 1]].T.ravel() for k in range(ns)])
        return NLPResult(w, np.zeros(self.g.shape[0]), np.zeros(self.w.shape[0]), True,
                         "Solve_Succeeded", it, time.perf_counter() - t0, 0.0, g, "newton")
