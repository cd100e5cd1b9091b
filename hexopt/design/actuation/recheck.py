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
full-stride map (the squares of the half-stride map's eigenvalues), each column at the
step where it agrees best with a smaller one (:func:`spectral_jacobian`).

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
        return self.half_map_legs(x)[0]

    def half_map_legs(self, x):
        """The half-stride map at ``x`` and the lifting leg (0-2) of its stance."""
        s, _, j, _ = self.stance(self.section_state(x), 1)
        v, delta, omega = self.section(s)
        return np.array([v, -delta, -omega]), (j,)

    def full_map(self, x):
        return self.full_map_legs(x)[0]

    def full_map_legs(self, x):
        """The full-stride map at ``x`` and the lifting legs (0-2) of its two stances."""
        s, _, j1, _ = self.stance(self.section_state(x), 1)
        s, _, j2, _ = self.stance(s, -1)
        return self.section(s), (j1, j2)


def _step(x, i, rel):
    """Unknown ``i``'s difference step (relative ``rel``, floored at 1e-2 of its unit) as a
    vector along it, and its length."""
    h = rel * max(abs(x[i]), 1e-2)
    e = np.zeros(len(x))
    e[i] = h
    return e, h


def _fd_jacobian(f, x, rel=1e-6):
    """Central-difference Jacobian (2 evaluations per column)."""
    n = len(x)
    J = np.zeros((n, n))
    for i in range(n):
        e, h = _step(x, i, rel)
        J[:, i] = (f(x + e) - f(x - e)) / (2 * h)
    return J


#: Relative steps of the spectral Jacobian's central differences, smallest first.
SPECTRAL_STEPS = (1e-4, 3e-4, 1e-3, 3e-3)


def spectral_jacobian(sm: ScheduleModel, x, steps=SPECTRAL_STEPS) -> dict:
    """Central-difference Jacobian of the full-stride map at the fixed point ``x``, each
    column at the step whose estimate agrees best with its neighbours.

    No single step suits every optimum.  The map's noise (~2e-9 in omega, from the liftoff
    event) over a small step swamps the small eigenvalues of a margin optimum: at a
    relative step of 1e-4 the delta column's step is 1e-6 rad, and ``oc_max_margin``'s
    moduli came out 0.0127 against the NLP's 0.0082.  A large step can cross a corner of
    the map, where another leg lifts first (``oc_min_moment``'s v column at 1e-3).

    So each column is differenced at the steps of ``steps`` in turn, up to the first
    whose perturbed strides lift other legs than the stride at ``x``, or until the change
    between neighbouring steps grows again.  A step's error estimate is the larger change
    to its neighbours; the step with the smallest is kept (the smaller on a tie).  For a
    symmetric gait the half-stride map with the reflection, G, is differenced (half the
    integration) and the full-stride Jacobian is DG^2, exact at a fixed point of G.

    Returns
    -------
    dict
        ``J`` (3, 3) full-stride Jacobian, ``steps`` [the unknowns' units] and ``errors``
        (the kept estimate's max abs change, per column of DG or of the full-stride
        Jacobian; NaN where only one step was usable).
    """
    step_map = sm.half_map_legs if sm.symmetric else sm.full_map_legs
    legs = step_map(x)[1]
    D, chosen, errors = np.zeros((3, 3)), [], []
    for i in range(3):
        cols, changes = [], []
        for rel in steps:
            e, h = _step(x, i, rel)
            (fp, lp), (fm, lm) = step_map(x + e), step_map(x - e)
            if cols and (lp != legs or lm != legs):
                break  # across a corner: this step and larger ones are not used
            cols.append((h, (fp - fm) / (2 * h)))
            if len(cols) > 1:
                changes.append(float(np.max(np.abs(cols[-1][1] - cols[-2][1]))))
                if len(changes) > 1 and changes[-1] > changes[-2]:
                    break
        est = [max(changes[max(k - 1, 0):k + 1], default=math.nan) for k in range(len(cols))]
        k = min(range(len(cols)), key=lambda k: (est[k], k)) if changes else 0
        D[:, i] = cols[k][1]
        chosen.append(float(cols[k][0]))
        errors.append(est[k])
    return {"J": D @ D if sm.symmetric else D, "steps": chosen, "errors": errors}


def cluster_radius(moduli, width=1e-2):
    """Geometric mean of the eigenvalue moduli within ``width`` of the largest, and how
    many there are: a multiple eigenvalue's finite-difference estimates split like the
    k-th root of the Jacobian's error, their product (a coefficient of the characteristic
    polynomial) only like the error itself."""
    m = np.sort(np.asarray(moduli, float))[::-1]
    k = int(np.sum(m >= m[0] - width))
    return float(np.prod(m[:k]) ** (1.0 / k)), k


def recheck_schedules(directory, tol=1e-7, max_iter=12, fd_step=1e-4,
                      spectral_steps=SPECTRAL_STEPS) -> dict:
    """Find the gait of the exported schedules in ``directory`` and its spectral radius.

    Parameters
    ----------
    tol : float
        Newton stops when |G(x) - x| <= tol relative to each unknown (at least 1e-2): about
        twice the map's noise (~4e-9) over a small unknown (omega ~ 0.08 rad/s).  At 1e-8
        a Newton run stalled at 1.4e-8 after 12 iterations and the replay failed.
    fd_step : float
        Relative step of the Newton iteration's central differences.
    spectral_steps : tuple of float
        Relative steps of the spectral Jacobian (:func:`spectral_jacobian`: each column at
        the step that agrees best with the next, never one that switches the lifting leg;
        an optimum may keep a second force only 1e-4 N above zero at liftoff, where a step
        of 3e-3 switches it).

    Returns
    -------
    dict
        ``converged``, ``residual``, ``fixed_point`` {v [m/s], delta [rad], omega [rad/s]},
        ``fixed_point_error`` (max |difference| from the exported fixed point),
        ``stance_durations_s``, ``liftoff_legs`` (1-6), ``mean_speed_mps``,
        ``eigenvalues`` ([re, im] of the full-stride FD Jacobian), ``spectral_radius``,
        ``margin``, ``nlp_spectral_radius`` (from the metadata) and ``radius_difference``,
        ``jacobian_steps`` and ``jacobian_errors`` (per column, :func:`spectral_jacobian`),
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
    spectral = spectral_jacobian(sm, x, spectral_steps)
    lam = np.linalg.eigvals(spectral["J"])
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
           "jacobian_steps": spectral["steps"], "jacobian_errors": spectral["errors"],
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
