"""The baseline: periodic gaits the way the paper found them, written with scipy.

What it does, per gait (Sect. 3 of Seipel, Holmes & Full 2004):

1. The full-stride Poincare map P (left touchdown to left touchdown) by simulation:
   ``scipy.integrate.solve_ivp`` (DOP853, rtol 1e-12, atol 1e-14) with terminal events on
   the three axial leg forces (liftoff = first downward zero crossing after touchdown), the
   integration restarted at the kink of l_i at tau = pi/Omega.
2. The fixed point by ``scipy.optimize.fsolve`` (MINPACK hybrd: Powell's dogleg, as the
   paper's Matlab fsolve; its own forward-difference Jacobian), warm-started from a given
   guess, on one of two maps:

   ``map="half"`` (default): the straight gait as the fixed point of R = S o H, the left
       half stride H followed by the reflection S (v, delta, theta, omega) ->
       (v, -delta, -theta, -omega); 4 unknowns, one stance per evaluation.  These are the
       gaits hexopt's symmetric formulation finds, so the two compute the same thing.
   ``map="full"``: the paper's literal method, the reduced full-stride map
       (v, delta, omega) -> (v', delta', omega') (theta is the trivial direction).  Where
       the straight gait is unstable it also has the circling gaits of Fig. 12 as fixed
       points, and fsolve converges to one of those at some speeds (0.12-0.2 m/s at 10 Hz).

   Without a guess (the first point of a sweep) it starts after ``PRESIM`` = 5 simulated
   strides from the design touchdown state (eq. 9), as the paper started from direct
   simulations: from the design state itself fsolve stalls at 0.25 and 0.6 m/s.
3. The four eigenvalues from a central finite-difference Jacobian of the 4-D map
   (8 more strides), ``numpy.linalg.eigvals``.

Nothing of hexopt's transcription (shooting, NLP, exact Jacobians) is used.  The model is
a numpy/``math`` port of :mod:`hexopt.model` (eqs. 1-13, Table 1 parameters read by
name from ``p`` with :data:`hexopt.params.LAYOUT`), because a Python call of a CasADi
Function costs ~40 us against ~10 us for the port: the port makes the baseline faster and
the speed-up ratios smaller.  ``run.py`` checks the port against the CasADi model (it
agrees to rounding) and ``model="casadi"`` runs the baseline on the CasADi functions.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
from scipy.integrate import solve_ivp
from scipy.optimize import fsolve

from hexopt.params import LAYOUT, Design, Params

RTOL, ATOL = 1e-12, 1e-14
FD_STEP = 1e-5
MIN_TAU = 1e-9
PRESIM = 5
#: Residual [m/s, rad, rad/s] accepted when fsolve stops on "no progress" (its xtol is 1e-12).
FTOL = 1e-9


# --- the model, ported ------------------------------------------------------------------

def _cheb_u(n, c):
    """U_{n-1}(c) = sin(n phi) / sin(phi) for c = cos(phi)."""
    u_prev, u = 0.0, 1.0
    for _ in range(n - 1):
        u_prev, u = u, 2 * c * u - u_prev
    return u


class PortedModel:
    """Eqs. (1)-(13) in plain Python floats for one parameter vector ``p`` (LAYOUT.size,)."""

    def __init__(self, params: Params, p):
        pv = LAYOUT.view([float(v) for v in p])
        self.harm = params.harmonics
        self.printed = params.feet_convention == "printed"
        self.V, self.Om = pv.V_des, 2 * math.pi * pv.f_hz
        self.m, self.I, self.k = pv.m_kg, pv.I_kg_m2, pv.k_N_per_m
        self.b, self.A = list(pv.feet), list(pv.amplitudes)
        self.dshift, self.dshift_l = pv.d_shift, pv.d_shift_l
        # a force this small touches 0
        self.touch_tol = 1e-8 * max(abs(v) for pair in self.A for v in pair)

    def design_path(self, tau):
        Om, m = self.Om, self.m
        x = y = xd = yd = lin = 0.0
        for (ax, ay), (cx, cy) in zip(self.A, self.harm):
            wx, wy = cx * Om, cy * Om
            x -= ax / (m * wx * wx) * math.sin(wx * tau)
            xd -= ax / (m * wx) * math.cos(wx * tau)
            y -= ay / (m * wy * wy) * math.sin(wy * tau)
            yd -= ay / (m * wy) * math.cos(wy * tau)
            if cx % 2 == 0:
                lin += ax / (m * wx)
        return x + lin * tau, y + self.V * tau, xd + lin, yd + self.V

    def inputs(self, tau):
        x, y, _, _ = self.design_path(tau)
        d, l = [], []
        for i, ((ax, ay), (cx, cy), (be1, be2)) in enumerate(zip(self.A, self.harm, self.b)):
            ratio = _cheb_u(cy // cx, math.cos(cx * self.Om * tau))
            d0 = be2 - y + (x - be1) * (ay / ax) * ratio
            qx, qy = x - be1, y + d0 + self.dshift_l[i] - be2
            fmag = abs(math.sin(cx * self.Om * tau)) * math.sqrt(ax * ax + (ay * ratio) ** 2)
            d.append(d0 + self.dshift[i])
            l.append(math.hypot(qx, qy) + fmag / self.k)
        return d, l

    def legs(self, s, tau, td, sigma):
        """Axial forces F (3,) and their x, y components and COM moments."""
        th = s[2]
        d, l = self.inputs(tau)
        e2x, e2y = -math.sin(th), math.cos(th)
        thf = th if self.printed else td[2]
        c, sn = math.cos(thf), math.sin(thf)
        F, Fx, Fy, M = [], 0.0, 0.0, 0.0
        for i in range(3):
            be1, be2 = sigma * self.b[i][0], self.b[i][1]
            qx = s[0] + d[i] * e2x - (td[0] + be1 * c - be2 * sn)
            qy = s[1] + d[i] * e2y - (td[1] + be1 * sn + be2 * c)
            L = math.hypot(qx, qy)
            f = self.k * (l[i] - L)
            fx, fy = f * qx / L, f * qy / L
            F.append(f)
            Fx, Fy, M = Fx + fx, Fy + fy, M + d[i] * (e2x * fy - e2y * fx)
        return F, Fx, Fy, M

    def rhs(self, s, tau, td, sigma):
        _, Fx, Fy, M = self.legs(s, tau, td, sigma)
        return np.array([s[3], s[4], s[5], Fx / self.m, Fy / self.m, M / self.I])

    def forces(self, s, tau, td, sigma):
        return self.legs(s, tau, td, sigma)[0]


class CasadiModel:
    """The same interface on hexopt's CasADi functions (slower per call from Python)."""

    def __init__(self, params: Params, p):
        from hexopt.model.dynamics import model
        mdl = model(params)
        self._rhs, self._forces, self.p = mdl.rhs, mdl.forces, np.asarray(p, float)
        self.Om = float(mdl.omega(self.p))
        self.touch_tol = 1e-8 * float(np.max(np.abs(self.p[LAYOUT.slice("amplitudes")])))
        self._design = mdl.design

    def design_path(self, tau):
        out = self._design(tau, self.p)
        return tuple(float(v) for v in out[:4])

    def rhs(self, s, tau, td, sigma):
        return np.asarray(self._rhs(s, tau, td, sigma, self.p)).ravel()

    def forces(self, s, tau, td, sigma):
        return np.asarray(self._forces(s, tau, td, sigma, self.p)).ravel()


# --- simulation and the Poincare map ----------------------------------------------------

def stance(mdl, s0, sigma, rtol=RTOL, atol=ATOL):
    """(liftoff state, duration [s], leg index 0-2) of one stance from touchdown ``s0``."""
    td = (float(s0[0]), float(s0[1]), float(s0[2]))
    half = math.pi / mdl.Om
    fun = lambda t, s: mdl.rhs(s, t, td, sigma)

    def event(i):
        ev = lambda t, s: 1.0 if t < MIN_TAU else float(mdl.forces(s, t, td, sigma)[i])
        ev.terminal, ev.direction = True, -1
        return ev

    events = [event(i) for i in range(3)]
    t0, s = 0.0, np.asarray(s0, float)
    for t1 in (half, 2 * half):
        sol = solve_ivp(fun, (t0, t1), s, method="DOP853", rtol=rtol, atol=atol, events=events)
        hits = [(te[0], i) for i, te in enumerate(sol.t_events) if len(te)]
        if hits:
            t, i = min(hits)
            return sol.y_events[i][0], t, i
        t0, s = t1, sol.y[:, -1]
        F = mdl.forces(s, t0, td, sigma)
        if t1 == half and min(F) <= mdl.touch_tol:
            return s, t0, int(np.argmin(F))
    raise RuntimeError("no liftoff within two half periods")


def to_state(x):
    v, delta, theta, omega = x
    a = theta + delta
    return np.array([0.0, 0.0, theta, -v * math.sin(a), v * math.cos(a), omega])


def to_section(s):
    heading = math.atan2(-s[3], s[4])
    delta = (heading - s[2] + math.pi) % (2 * math.pi) - math.pi
    return np.array([math.hypot(s[3], s[4]), delta, s[2], s[5]])


def stride(mdl, x):
    """P(x) for x = (v, delta, theta, omega); also durations, legs (1-6) and end state."""
    s, T, legs = to_state(x), [], []
    for sigma in (1, -1):
        s, t, i = stance(mdl, s, sigma)
        T.append(t)
        legs.append(i + 1 + (0 if sigma > 0 else 3))
    return to_section(s), T, legs, s


@dataclass
class BaselineGait:
    success: bool
    message: str
    fixed_point: np.ndarray = field(default_factory=lambda: np.full(4, np.nan))
    eigenvalues: np.ndarray = field(default_factory=lambda: np.full(4, np.nan, complex))
    stance_durations: list = field(default_factory=list)
    liftoff_legs: list = field(default_factory=list)
    mean_speed: float = float("nan")
    strides: float = 0
    time_s: float = 0.0

    @property
    def spectral_radius(self):
        lam = self.eigenvalues
        trivial = int(np.argmin(np.abs(lam - 1.0)))
        return float(np.max(np.abs(np.delete(lam, trivial))))


def half_stride(mdl, x):
    """R(x) = S(H(x)): the left stance from x, then the reflection."""
    s, _, _ = stance(mdl, to_state(x), 1)
    v, delta, theta, omega = to_section(s)
    return np.array([v, -delta, -theta, -omega])


def solve(params: Params, design: Design, guess=None, model="port", xtol=1e-12,
          map="half") -> BaselineGait:
    """Fixed point and eigenvalues at ``design`` from ``guess`` (v, delta, theta, omega).

    ``guess`` None starts from the design touchdown state (eq. 9); ``map`` as in the
    module docstring.  ``strides`` of the result counts full strides simulated (a half
    stride counts 1/2).
    """
    t0 = time.perf_counter()
    p = LAYOUT.pack(params, design)
    mdl = PortedModel(params, p) if model == "port" else CasadiModel(params, p)
    count = [0]
    out = BaselineGait(False, "")
    if guess is None:
        _, _, xd, yd = mdl.design_path(0.0)
        guess = to_section(np.array([0.0, 0.0, 0.0, xd, yd, 0.0]))
        try:
            for _ in range(PRESIM):
                guess = stride(mdl, guess)[0]
                count[0] += 1
        except RuntimeError as exc:
            out.message = f"direct simulation: {exc}"
            return _done(out, count, t0)

    def residual(y):
        count[0] += 1
        x1, _, _, _ = stride(mdl, np.array([y[0], y[1], 0.0, y[2]]))
        return np.array([x1[0] - y[0], x1[1] - y[1], x1[3] - y[2]])

    def residual_half(y):
        count[0] += 0.5
        return half_stride(mdl, y) - y

    try:
        guess = np.asarray(guess, float)
        if map == "half":
            y, info, ier, msg = fsolve(residual_half, guess, xtol=xtol, full_output=True)
            x = np.asarray(y, float)
        else:
            y, info, ier, msg = fsolve(residual, guess[[0, 1, 3]], xtol=xtol, full_output=True)
            x = np.array([y[0], y[1], 0.0, y[2]])
        # "not making good progress" at the simulation's noise floor is convergence too
        if ier != 1 and not np.max(np.abs(info["fvec"])) < FTOL:
            out.message = f"fsolve: {' '.join(msg.split())}"
            return _done(out, count, t0)
        x1, T, legs, s_end = stride(mdl, x)
        count[0] += 1
        J = np.empty((4, 4))
        for j in range(4):
            h = FD_STEP * (x[0] if j == 0 else max(1.0, abs(x[j])))
            e = np.zeros(4)
            e[j] = h
            d = stride(mdl, x + e)[0] - stride(mdl, x - e)[0]
            d[1] = (d[1] + math.pi) % (2 * math.pi) - math.pi
            J[:, j] = d / (2 * h)
        count[0] += 8
    except RuntimeError as exc:  # a stance with no liftoff: no gait from here
        out.message = str(exc)
        return _done(out, count, t0)
    if min(T) < 0.2 * math.pi / mdl.Om:
        # legs in tension at touchdown lift at once: a "fixed point" with no stance at all
        out.message = f"degenerate fixed point: stance of {min(T):.2e} s"
        return _done(out, count, t0)
    lam = np.linalg.eigvals(J)
    out.success, out.message = True, "fixed point found"
    out.fixed_point, out.eigenvalues = x, lam[np.argsort(-np.abs(lam))]
    out.stance_durations, out.liftoff_legs = T, legs
    out.mean_speed = math.hypot(s_end[0], s_end[1]) / sum(T)
    return _done(out, count, t0)


def _done(out, count, t0):
    out.strides, out.time_s = count[0], time.perf_counter() - t0
    return out


def sweep(params: Params, designs, model="port", map="half"):
    """Warm-started sweep: each point from the previous fixed point (design state first)."""
    gaits, guess = [], None
    for d in designs:
        g = solve(params, d, guess, model, map=map)
        gaits.append(g)
        guess = g.fixed_point if g.success else None
    return gaits


def main(argv=None) -> int:
    """``python benchmarks/baseline.py --sweep-protocol1 N``: the baseline as a whole process.

    Sweeps protocol I (10 Hz) over N speeds 0.10-0.60 m/s, warm-started point to point, and
    prints one line per gait (V_des, success, spectral radius), so that benchmarks/commands.py
    can time it beside ``hexopt solve``.
    """
    import argparse
    import numpy as np
    ap = argparse.ArgumentParser(description=main.__doc__.split("\n")[0])
    ap.add_argument("--sweep-protocol1", type=int, default=26, metavar="N")
    ap.add_argument("--map", choices=("half", "full"), default="half")
    args = ap.parse_args(argv)
    speeds = np.round(np.linspace(0.10, 0.60, args.sweep_protocol1), 10)
    gaits = sweep(Params(), [Design(float(V), 10.0) for V in speeds], map=args.map)
    for V, g in zip(speeds, gaits):
        print(f"{V:.4f} {g.success} {g.spectral_radius if g.success else float('nan'):.6f}")
    return 0  # failed points are printed; the time is what is measured


if __name__ == "__main__":  # run with PYTHONPATH at the repository root
    import sys
    sys.exit(main())
