"""Re-check of an optimum from its exported schedules alone (issue 12, item 5).

Nothing of hexopt's model, NLP or B-splines is used: the schedules are read from
``schedules.csv`` / ``schedules.json`` (:func:`hexopt.results.io.read_schedules`), each
stance's l_i(tau), d_i(tau) are interpolated with :class:`scipy.interpolate.CubicSpline`
(not-a-knot), and the stance dynamics written in the metadata's ``model`` text are
integrated by ``solve_ivp`` (DOP853) with an event on every axial force (the first
downward zero ends the stance).  The gait is the fixed point of the half-stride map
followed by the reflection S (straight gaits; both stances and no reflection when the
tripods differ) in (v, delta, omega), found by Newton's method with a finite-difference
Jacobian; its spectral radius is that of the central-difference Jacobian of the
full-stride map (the squares of the half-stride map's eigenvalues).

At a margin optimum the three eigenvalues sit on one circle (often a triple or
defective eigenvalue): their finite-difference estimates then move like h^(1/3) of the
Jacobian's error h, so a 1e-9 error of the Jacobian entries shows as ~1e-3 in the moduli.
"""

from __future__ import annotations

import bisect
import math

import numpy as np
from scipy.integrate import solve_ivp
from scipy.interpolate import CubicSpline

from hexopt.results.io import read_schedules

#: solve_ivp tolerances: the liftoff event makes the map's noise ~ 1e-8 at rtol 1e-12
#: and ~ 4e-9 at 1e-13 (measured), which the finite differences divide by their step.
RTOL, ATOL = 1e-13, 1e-16


class ScheduleModel:
    """The stance dynamics of the exported files (module docstring)."""

    def __init__(self, table, meta):
        self.meta = meta
        self.k, self.m, self.I = meta["k_N_per_m"], meta["m_kg"], meta["I_kg_m2"]
        self.feet = np.asarray(meta["feet_body_m"], float)
        self.splines, self._pieces = {}, {}
        for sigma in (1, -1):
            sel = table["stance"] == sigma
            legs = range(1, 4) if sigma > 0 else range(4, 7)
            # one interpolant of the six columns l_1..l_3, d_1..d_3 (each column is fitted
            # on its own, as six CubicSplines would; one call evaluates all six)
            cols = [table[f"{c}{i}_m"][sel] for c in "ld" for i in legs]
            spl = CubicSpline(table["tau_s"][sel], np.column_stack(cols))
            self.splines[sigma] = spl
            # its pieces for the integrator's hot path: breakpoints and (4, 6) coefficients
            pieces = [spl.c[:, i, :] for i in range(spl.c.shape[1])]
            self._pieces[sigma] = (spl.x.tolist(), pieces)
        self.symmetric = bool(np.allclose(self.feet[3:], self.feet[:3] * [-1, 1]) and all(
            np.allclose(table[f"{c}{i}_m"][table["stance"] == 1],
                        table[f"{c}{i + 3}_m"][table["stance"] == -1], rtol=0, atol=1e-15)
            for c in "ld" for i in range(1, 4)))

    def legs(self, tau, y, sigma, anchor, rates=False):
        """The three stance legs at N stance times ``tau`` [s] (array) and states ``y``
        (shape (6, N)), for the stride measures (the integrator uses :meth:`_legs_now`).

        Returns a dict of arrays, legs along the first axis (shape (3, N)): axial force
        ``F`` [N], force on the body ``Fx``, ``Fy`` [N], hip position ``d`` and rest length
        ``l`` [m], with ``rates`` also their rates ``d_dot``, ``l_dot`` [m/s]; and ``e2``
        (the body axis, shape (2, N)).  ``anchor``: the feet, shape (3, 2) [m].
        """
        spl = self.splines[sigma]
        vals = spl(tau).T
        l, d = vals[:3], vals[3:]
        th = y[2]
        e2 = np.array([-np.sin(th), np.cos(th)])
        px, py = anchor[:, :1], anchor[:, 1:]
        qx, qy = y[0] + d * e2[0] - px, y[1] + d * e2[1] - py
        L = np.hypot(qx, qy)
        F = self.k * (l - L)
        out = {"F": F, "Fx": F * qx / L, "Fy": F * qy / L, "d": d, "l": l, "e2": e2}
        if rates:
            dv = spl(tau, 1).T
            out.update(l_dot=dv[:3], d_dot=dv[3:])
        return out

    def anchor(self, s, sigma):
        b = self.feet[:3] if sigma > 0 else self.feet[3:]
        c, sn = math.cos(s[2]), math.sin(s[2])
        return s[:2] + b @ np.array([[c, sn], [-sn, c]])

    def _legs_now(self, tau, y, sigma, anchor):
        """(axial force F [N], world-frame force on the body Fx, Fy [N], hip position d [m])
        of each leg at one time, and sin, cos of the heading, in plain floats: :meth:`legs`
        at one time, for the integrator, which calls it ~3000 times per stance.  ``anchor``: the feet
        as a list of (x, y) [m]."""
        x, c = self._pieces[sigma]
        # the piece of tau; beyond the ends the first and last pieces extrapolate
        i = min(max(bisect.bisect_right(x, tau) - 1, 0), len(x) - 2)
        dt = tau - x[i]
        ci = c[i]
        v = (((ci[0] * dt + ci[1]) * dt + ci[2]) * dt + ci[3]).tolist()
        px, py, th = float(y[0]), float(y[1]), float(y[2])
        sn, cs = math.sin(th), math.cos(th)
        out = []
        for j in range(3):
            l, d = v[j], v[3 + j]
            qx, qy = px - d * sn - anchor[j][0], py + d * cs - anchor[j][1]
            L = math.hypot(qx, qy)
            F = self.k * (l - L)
            out.append((F, F * qx / L, F * qy / L, d))
        return out, sn, cs

    def rhs(self, tau, y, sigma, anchor):
        legs, sn, cs = self._legs_now(tau, y, sigma, anchor)
        fx = fy = M = 0.0
        for _, Fx, Fy, d in legs:  # moment of each leg force about the COM: (d e2) x F
            fx, fy, M = fx + Fx, fy + Fy, M - d * (sn * Fy + cs * Fx)
        return [y[3], y[4], y[5], fx / self.m, fy / self.m, M / self.I]

    def stance(self, s0, sigma, dense=False):
        """One stance from touchdown state ``s0``: (liftoff state, duration, lifting leg 0-2, sol)."""
        anchor = self.anchor(s0, sigma).tolist()
        T_max = 2.0 * max(self.meta["stance_durations_s"])
        t_start = 1e-6 * T_max  # forces start from zero at touchdown: step off it first
        events = []
        for j in range(3):
            ev = (lambda t, y, *args, j=j: self._legs_now(t, y, sigma, anchor)[0][j][0])
            ev.terminal, ev.direction = True, -1
            events.append(ev)
        first = solve_ivp(self.rhs, (0.0, t_start), s0, method="DOP853", rtol=RTOL, atol=ATOL,
                          args=(sigma, anchor))
        sol = solve_ivp(self.rhs, (t_start, T_max), first.y[:, -1], method="DOP853", rtol=RTOL,
                        atol=ATOL, events=events, args=(sigma, anchor), dense_output=dense)
        hits = [(ts[0], j) for j, ts in enumerate(sol.t_events) if len(ts)]
        if not hits:
            raise RuntimeError("no liftoff: no force returned to zero")
        T, j = min(hits)
        return sol.y_events[j][0], T, j, sol

    def section_state(self, x):
        v, delta, omega = x
        return np.array([0.0, 0.0, 0.0, -v * math.sin(delta), v * math.cos(delta), omega])

    @staticmethod
    def section(s):
        v = math.hypot(s[3], s[4])
        delta = (math.atan2(-s[3], s[4]) - s[2] + math.pi) % (2 * math.pi) - math.pi
        return np.array([v, delta, s[5]])

    def half_map(self, x):
        """Half-stride map with the reflection S (symmetric) in (v, delta, omega)."""
        s, _, _, _ = self.stance(self.section_state(x), 1)
        v, delta, omega = self.section(s)
        return np.array([v, -delta, -omega])

    def full_map(self, x):
        s, _, _, _ = self.stance(self.section_state(x), 1)
        s, _, _, _ = self.stance(s, -1)
        return self.section(s)


def _fd_jacobian(f, x, rel=1e-6, order=2):
    """Central-difference Jacobian, second order (2 evaluations per column) or fourth (4)."""
    n = len(x)
    J = np.zeros((n, n))
    for i in range(n):
        h = rel * max(abs(x[i]), 1e-2)
        e = np.zeros(n)
        e[i] = h
        if order == 4:
            J[:, i] = (-f(x + 2 * e) + 8 * f(x + e) - 8 * f(x - e) + f(x - 2 * e)) / (12 * h)
        else:
            J[:, i] = (f(x + e) - f(x - e)) / (2 * h)
    return J


def cluster_radius(moduli, width=1e-2):
    """Geometric mean of the eigenvalue moduli within ``width`` of the largest, and how
    many there are: a multiple eigenvalue's finite-difference estimates split like the
    k-th root of the Jacobian's error, their product (a coefficient of the characteristic
    polynomial) only like the error itself."""
    m = np.sort(np.asarray(moduli, float))[::-1]
    k = int(np.sum(m >= m[0] - width))
    return float(np.prod(m[:k]) ** (1.0 / k)), k


def recheck_schedules(directory, tol=1e-7, max_iter=12, fd_step=1e-4, spectral_step=1e-4) -> dict:
    """Find the gait of the exported schedules in ``directory`` and its spectral radius.

    Parameters
    ----------
    tol : float
        Newton stops when |G(x) - x| <= tol relative to each unknown (at least 1e-2): about
        twice the map's noise (~4e-9) over a small unknown (omega ~ 0.08 rad/s).  At 1e-8
        a Newton run stalled at 1.4e-8 after 12 iterations and the replay failed.
    fd_step : float
        Relative step of the Newton iteration's central differences.
    spectral_step : float
        Relative step of the central differences of the spectral Jacobian: the map's noise
        (~4e-9) over the step against the truncation, and small enough not to cross a
        corner of the map (an optimum may keep a second force only 1e-4 N above zero at
        liftoff: a step of 3e-3 there switches the lifting leg).

    Returns
    -------
    dict
        ``converged``, ``residual``, ``fixed_point`` {v [m/s], delta [rad], omega [rad/s]},
        ``fixed_point_error`` (max |difference| from the exported fixed point),
        ``stance_durations_s``, ``liftoff_legs`` (1-6), ``mean_speed_mps``,
        ``eigenvalues`` ([re, im] of the full-stride FD Jacobian), ``spectral_radius``,
        ``margin``, ``nlp_spectral_radius`` (from the metadata) and ``radius_difference``,
        ``newton_iterations``; and the stride measures of the replay, ``work_J``,
        ``force_deviation`` and ``moment_cost_N2m2s`` (:func:`replay_measures`).
    """
    table, meta = read_schedules(directory)
    sm = ScheduleModel(table, meta)
    fp = meta["fixed_point"]
    x = np.array([fp["v"], fp["delta"], fp["omega"]])
    x_export = x.copy()
    G = sm.half_map if sm.symmetric else sm.full_map
    it, converged, best = 0, False, (np.inf, x)
    for it in range(1, max_iter + 1):
        r = G(x) - x
        err = float(np.max(np.abs(r) / np.maximum(np.abs(x), 1e-2)))
        best = min(best, (err, x), key=lambda b: b[0])
        if err < tol:
            converged = True
            break
        J = _fd_jacobian(G, x, fd_step) - np.eye(3)
        x = x - np.linalg.solve(J, r)
    residual, x = best
    J_full = _fd_jacobian(sm.full_map, x, spectral_step)
    lam = np.linalg.eigvals(J_full)
    radius = float(np.abs(lam).max())
    s_td = sm.section_state(x)
    s_mid, T1, j1, _ = sm.stance(s_td, 1)
    s_end, T2, j2, _ = sm.stance(s_mid, -1)
    nlp_radius = meta.get("spectral_radius_nlp")
    nlp_moduli = meta.get("eigenvalue_moduli_nlp")
    out = {"converged": converged, "newton_iterations": it, "residual": residual,
           "fixed_point": {"v": float(x[0]), "delta": float(x[1]), "omega": float(x[2])},
           "fixed_point_error": float(np.max(np.abs(x - x_export))),
           "stance_durations_s": [float(T1), float(T2)], "liftoff_legs": [j1 + 1, j2 + 4],
           "mean_speed_mps": float(math.hypot(*(s_end[:2] - s_td[:2])) / (T1 + T2)),
           "eigenvalues": [[float(z.real), float(z.imag)] for z in lam],
           "spectral_radius": radius, "margin": 1.0 - radius,
           "nlp_spectral_radius": nlp_radius,
           "radius_difference": (abs(radius - nlp_radius) if nlp_radius is not None
                                 else None)}
    if nlp_moduli:
        # compare the top cluster (the NLP's multiplicity) by its geometric mean
        nlp_c, k = cluster_radius(nlp_moduli)
        rep = np.sort(np.abs(lam))[::-1][:k]
        out.update(cluster_size=k, cluster_radius=float(np.prod(rep) ** (1.0 / k)),
                   nlp_cluster_radius=nlp_c,
                   cluster_difference=abs(float(np.prod(rep) ** (1.0 / k)) - nlp_c))
    out.update(replay_measures(sm, s_td))
    return out


def replay_measures(sm: ScheduleModel, s_td, samples=2001) -> dict:
    """Positive actuator work [J], RMS force deviation [-] and moment cost [N^2 m^2 s] of one
    stride of the replay.

    Work: P_l = F dl/dt and P_d = -(F_body . e2) dd/dt from the cubic interpolants'
    derivatives, max(0, P) exactly, trapezoidal rule on ``samples`` points per stance.
    The force deviation needs the measured pattern, which the files do not carry: it is
    computed only when the metadata has ``design_pattern`` (amplitudes [N], harmonics,
    f_hz), as the optimum's export writes it.
    """
    pattern = sm.meta.get("design_pattern")
    joints = sm.meta.get("joints_body_m")
    s, work, dev_int, T_total, cost = np.asarray(s_td, float), 0.0, 0.0, 0.0, 0.0
    for sigma in (1, -1):
        anchor = sm.anchor(s, sigma)
        s_next, T, _, sol = sm.stance(s, sigma, dense=True)
        tau = np.linspace(sol.t[0], T, samples)
        Y = sol.sol(tau)
        g = sm.legs(tau, Y, sigma, anchor, rates=True)      # every leg, every sample
        e1 = np.array([np.cos(Y[2]), np.sin(Y[2])])
        e2 = g["e2"]
        F_e1 = g["Fx"] * e1[0] + g["Fy"] * e1[1]            # (3, N) body-frame components
        F_e2 = g["Fx"] * e2[0] + g["Fy"] * e2[1]
        P = np.sum(np.maximum(0.0, g["F"] * g["l_dot"]) + np.maximum(0.0, -F_e2 * g["d_dot"]),
                   axis=0)
        M2 = np.zeros(tau.size)
        if joints is not None:  # moment about the coxa-femur joint: (hip - J) x F
            for i in range(3):
                c1, c2 = sigma * joints[i][0], joints[i][1]
                rx = (g["d"][i] - c2) * e2[0] - c1 * e1[0]
                ry = (g["d"][i] - c2) * e2[1] - c1 * e1[1]
                M2 += (rx * g["Fy"][i] - ry * g["Fx"][i]) ** 2
        dev = np.zeros(tau.size)
        if pattern is not None:
            Om = 2 * math.pi * pattern["f_hz"]
            for i, ((ax, ay), (cx, cy)) in enumerate(zip(pattern["amplitudes_N"],
                                                         pattern["harmonics"])):
                dx = (F_e1[i] - sigma * ax * np.sin(cx * Om * tau)) / abs(ax)
                dy = (F_e2[i] - ay * np.sin(cy * Om * tau)) / abs(ay)
                dev += (dx * dx + dy * dy) / 6.0
        work += float(np.trapezoid(P, tau))
        cost += float(np.trapezoid(M2, tau))
        dev_int += float(np.trapezoid(dev, tau))
        T_total += T
        s = s_next
    out = {"work_J": work}
    if joints is not None:
        out["moment_cost_N2m2s"] = cost
    if pattern is not None:
        out["force_deviation"] = math.sqrt(dev_int / T_total)
    return out
