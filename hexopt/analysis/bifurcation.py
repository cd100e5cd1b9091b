"""Bifurcations along a branch: located by root finding, classified, and branch switching.

A straight gait is a fixed point of R = S o H (half-stride map H then the reflection S),
and the full-stride map is P = R^2, so DP = DR^2 at a symmetric gait.  A multiplier mu of
DR crossing -1 gives lambda = +1 for P with an antisymmetric eigenvector: the symmetry-
breaking pitchfork in which the circling gaits of Fig. 12 are born.  mu crossing +1 is a
fold of straight gaits; lambda = -1 (mu = +-i) a flip; a complex pair a Neimark-Sacker
(the map's Hopf) bifurcation.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

from hexopt.analysis.gait import Gait, SolverOptions, solve_gait
from hexopt.compiled import LazyFunction, lazy_function
from hexopt.maps.poincare import half_stride_multipliers
from hexopt.model.dynamics import Model, recipe_of
from hexopt.numerics.newton import Converged, newton
from hexopt.results.records import BifurcationKind, Crossing, CurveEnd, Stop
from hexopt.sim.simulator import section_to_state
from hexopt.transcription.periodic import GaitNLP
from hexopt.transcription.shooting import StanceGrid
from hexopt.transcription.terms import Constraint

#: Tolerance in V_des [m/s] to which crossings are located.
XTOL = 1e-7


def half_multipliers(gait: Gait) -> np.ndarray:
    """Multipliers mu of DR (heading one, mu = -1, removed), sorted by modulus."""
    from hexopt.model.dynamics import model
    mdl = model(gait.params)
    mu = half_stride_multipliers(mdl, gait.grids[0], gait.fixed_point, gait.stance_durations[0],
                                 mdl.layout.pack(gait.params, gait.design),
                                 gait.liftoff_legs[0] - 1)
    mu = np.delete(mu, np.argmin(np.abs(mu + 1.0)))
    return mu[np.argsort(-np.abs(mu))]


def critical_eigenvalue(gait: Gait) -> complex:
    """The nontrivial eigenvalue of DP closest to the unit circle."""
    lam = gait.spectrum.nontrivial
    return complex(lam[np.argmin(np.abs(np.abs(lam) - 1.0))])


def classify(gait: Gait) -> str:
    """Type of the crossing at ``gait`` (assumed to sit on the unit circle)."""
    lam = critical_eigenvalue(gait)
    if abs(lam.imag) > 1e-4:
        return "neimark-sacker"
    if lam.real < 0:
        return "flip"
    if gait.symmetric:
        mu = half_multipliers(gait)
        crit = mu[np.argmin(np.abs(np.abs(mu) - 1.0))]
        return "pitchfork" if crit.real < 0 else "fold"
    return "fold"


@dataclass(frozen=True)
class LocatedCrossing:
    """A located crossing: its record and, in-process, the gait solved there.

    Attributes
    ----------
    crossing : Crossing
        What ``solution.json`` holds (:class:`~hexopt.results.records.Crossing`).
    gait : Gait or None
        The verified-or-not gait solved at the crossing in this process (None where it
        was only bracketed).  A circling family is continued from it
        (:func:`circling_family_law` needs its shooting grid and state); it is never
        written.
    """

    crossing: Crossing
    gait: Gait | None = None


def locate_crossings(params, design_at, gaits, options: SolverOptions,
                     xtol=XTOL) -> list[LocatedCrossing]:
    """Locate every unit-circle crossing of the spectral radius between neighbours.

    Parameters
    ----------
    gaits : list of Gait or GaitRecord
        A branch in order of V_des (failed points are skipped).  Records (points read back
        from an earlier run) warm-start the root finding from their state.
    design_at : callable
        V_des -> Design.

    Returns
    -------
    list of LocatedCrossing
        The record has ``type``, ``V_des``, ``mean_speed`` [m/s], ``f_hz``, ``eigenvalue``
        [re, im], ``symmetric``, ``verified``, ``message``; ``gait`` the Gait there.
    """
    ok = [g for g in gaits if g.success]
    found = []
    fast = SolverOptions(**{**options.__dict__, "verify": False})
    for a, b in zip(ok, ok[1:]):
        fa, fb = a.spectral_radius - 1.0, b.spectral_radius - 1.0
        if fa * fb > 0:
            continue
        state = {"guess": a}

        def rho_minus_1(V):
            g = solve_gait(params, design_at(V), fast, guess=state["guess"],
                           formulation="symmetric" if a.symmetric else "full")
            if not g.success:
                raise RuntimeError(f"no gait at V_des = {V:.6g}: {g.message}")
            state["guess"], state["gait"] = g, g
            return g.spectral_radius - 1.0

        try:
            from scipy.optimize import brentq  # lazily: 0.5 s of imports
            V = brentq(rho_minus_1, a.V_des, b.V_des, xtol=xtol, rtol=1e-12)
            g = solve_gait(params, design_at(V), options, guess=state["guess"],
                           formulation="symmetric" if a.symmetric else "full")
            lam = critical_eigenvalue(g)
            found.append(LocatedCrossing(Crossing(
                type=BifurcationKind(classify(g)), V_des=V, mean_speed=g.mean_speed,
                f_hz=g.design.f_hz, eigenvalue=(lam.real, lam.imag), symmetric=g.symmetric,
                verified=bool(g.success), message="located to %.0e m/s" % xtol), g))
        except (RuntimeError, ValueError) as exc:
            found.append(LocatedCrossing(Crossing(
                type=BifurcationKind.UNKNOWN, V_des=0.5 * (a.V_des + b.V_des),
                mean_speed=0.5 * (a.mean_speed + b.mean_speed), f_hz=a.f_hz,
                eigenvalue=None, symmetric=a.symmetric, verified=False,
                message=f"bracketed only: {exc}")))
    return found


def asymmetry(nlp):
    """A = omega_R + omega_L [rad/s]: the yaw rate at right touchdown (the left liftoff
    state) plus the one at left touchdown; zero on a straight gait."""
    return nlp.stance(0).nodes[5, -1] + nlp.touchdown[5]


#: The named constraint A = a of the circling family (its bounds are set per solve).
ASYMMETRY = Constraint("asymmetry", asymmetry, 0.0, 0.0)


@functools.lru_cache(maxsize=None)
def _asymmetry_nlp(mdl: Model, grids: tuple):
    """Full-stride NLP with V_des free and the asymmetry A = omega_R + omega_L fixed.

    For a straight gait the right touchdown state mirrors the left one, so A = 0; fixing
    A = a != 0 (``bounds={"asymmetry": (a, a)}`` of a solve) excludes the straight gait and
    traces the circling family born at a pitchfork, parameterised by its amplitude a
    [rad/s] (V_des follows).  Cached and shared: no solve changes it.
    """
    return GaitNLP(mdl, "full", grids, free=("V_des",), constraints=[ASYMMETRY])


def _jumped(family, V) -> bool:
    """Whether a new member at V_des = V left the family: a step of the amplitude that moves
    V_des much more than the last one has ended the family (e.g. at the kink) and landed on
    another with the same amplitude."""
    return len(family) >= 2 and \
        abs(V - family[-1][1]) > max(5 * abs(family[-1][1] - family[-2][1]), 1e-3)


def circling_family(pitchfork: Gait, v_range, da=0.05, max_points=200):
    """Trace the circling gaits from a pitchfork point in one direction of amplitude.

    Along the family only V_des moves: the frequency and the feet stay at their values at
    the pitchfork (exact for protocol I; for speed-dependent laws the family is a guide),
    and :func:`circling_at` re-solves each reported gait with the protocol's own design.

    Parameters
    ----------
    pitchfork : Gait
        The straight gait at (or next to) the pitchfork.
    v_range : (float, float)
        V_des interval [m/s] to stay in.
    da : float
        Amplitude step [rad/s].

    Returns
    -------
    family : list of (a, V_des, z, durations, lift)
        Members ordered by |a| (da < 0 gives the mirror-image family); z = (xdot0, ydot0,
        thetadot0) at left touchdown with theta0 = 0.
    stop : Stop
        Why the continuation in a ended (a message; ``stop.end`` the
        :class:`~hexopt.results.records.CurveEnd`).
    """
    from hexopt.analysis.gait import _guess
    from hexopt.model.dynamics import model
    mdl = model(pitchfork.params)
    grids = pitchfork.grids[:1] * 2
    nlp = _asymmetry_nlp(mdl, grids)
    p = mdl.layout.pack(pitchfork.params, pitchfork.design)
    x = pitchfork.fixed_point.copy()
    x[2] = 0.0
    lift = [(leg - 1) % 3 for leg in pitchfork.liftoff_legs]
    w = np.r_[_guess(nlp, mdl, section_to_state(x), list(pitchfork.stance_durations), p),
              mdl.layout.view(p).V_des]
    family, a = [], 0.0
    stop = Stop(CurveEnd.MAX_POINTS, "max_points reached")
    half = math.pi / pitchfork.design.omega
    while len(family) < max_points:
        a += da
        res = nlp.solve(p, lift, w, bounds={"asymmetry": (a, a), "V_des": tuple(v_range)})
        if not res.success:
            # A stance that reached pi/Omega continues past the kink: add the kink node.
            at_kink = [k for k, T in enumerate(family[-1][3]) if family and T > half * (1 - 2e-3)
                       and not grids[k].kink] if family else []
            if not at_kink:
                last = ", ".join(f"{T / half:.4f}" for T in family[-1][3]) if family else "-"
                stop = Stop(CurveEnd.CORRECTOR_FAILED,
                            f"no solution at amplitude a = {a:.3g} rad/s ({res.status}); last "
                            f"stance durations / (pi/Omega) = {last}")
                break
            grids = tuple(StanceGrid(g.n, g.kink or k in at_kink, g.substeps) for k, g in enumerate(grids))
            nlp = _asymmetry_nlp(mdl, grids)
            _, V, z, T, _ = family[-1]
            T = [max(t, half * (1 + 1e-3)) if k in at_kink else t for k, t in enumerate(T)]
            w = np.r_[_guess(nlp, mdl, np.r_[0.0, 0.0, 0.0, z], T, p), V]
            a -= da
            continue
        s0, stances, _ = nlp.unpack(res.w)
        V = float(res.w[nlp.index["V_des"]])
        if family and (V <= v_range[0] + 1e-9 or V >= v_range[1] - 1e-9):
            stop = Stop(CurveEnd.LEFT_BOX, "left the speed range")
            break
        if _jumped(family, V):
            stop = Stop(CurveEnd.JUMPED,
                        f"jump at amplitude a = {a:.3g} rad/s: V_des {family[-1][1]:.5g} -> "
                        f"{V:.5g} m/s (another family); last stance durations / (pi/Omega) = "
                        + ", ".join(f"{T / half:.4f}" for T in family[-1][3]))
            break
        family.append((a, V, np.r_[s0[3:6]], [T for _, T in stances], lift))
        w = res.w
    return family, stop


def circling_at(family, params, design_at, speeds, options: SolverOptions):
    """Verified circling gaits at requested speeds, warm-started from the family."""
    out = []
    if len(family) < 2:
        return out
    for V in speeds:
        # the family member nearest in V_des is the warm start
        a, Vf, z, T, lift = min(family, key=lambda m: abs(m[1] - V))
        g = solve_gait(params, design_at(V), options, formulation="full",
                       initial_state=np.r_[0.0, 0.0, 0.0, z], initial_durations=T)
        if g.success and abs(g.delta_theta) > 1e-6:
            out.append(g)
    return out


@functools.lru_cache(maxsize=None)
def _asymmetry_equations(mdl: Model, grids: tuple) -> ca.Function:
    """``(z[5], p, dp, e[6]) -> (r[5], r_z, r_V, A, A_z, A_V)``: full-stride gait equations.

    z = [xdot0, ydot0, thetadot0, T_L, T_R] (theta0 = 0), r the condensed residuals of
    :func:`~hexopt.transcription.periodic.condensed_function`, and A = omega_R + omega_L
    the asymmetry of the touchdown yaw rates (zero on a straight gait), with exact
    derivatives; r_V, A_V are the directional derivatives along dp = dp/dV_des (forward
    mode: far cheaper than the full parameter Jacobian).
    """
    from hexopt.transcription.periodic import condensed_expressions, condensed_symbols
    z, p, e = condensed_symbols(mdl, "full", grids)
    dp = mdl.layout.sym("dp", "MX")
    r, nodes, _ = condensed_expressions(mdl, "full", grids, z, p, e)
    A = nodes[5, grids[0].n_intervals - 1] + z[2]
    return ca.Function("asymmetry_equations", [z, p, dp, e],
                       [r, ca.jacobian(r, z), ca.jtimes(r, p, dp), A, ca.jacobian(A, z),
                        ca.jtimes(A, p, dp)])


@functools.lru_cache(maxsize=None)
def _asymmetry_numeric(mdl: Model, grids: tuple) -> LazyFunction:
    """:func:`_asymmetry_equations` for numeric use: a family takes hundreds of Newton
    steps, so it is compiled once its call count says a sweep is under way (gcc ~4 s),
    and loaded from the cache afterwards."""
    return lazy_function(lambda: _asymmetry_equations(mdl, grids), "asymmetry_equations",
                         recipe_of(mdl, repr(tuple(grids))))


def circling_family_law(pitchfork: Gait, design_at, v_range, da=0.05, max_points=200,
                        tol=1e-11, max_iter=20):
    """Trace the circling gaits from a pitchfork with the protocol's own design law.

    Like :func:`circling_family`, but the design follows ``design_at(V_des)`` along the
    family (frequency and feet change with V_des as the protocol says), so every member is
    a gait of the protocol.  For each amplitude a of A = omega_R + omega_L the square system
    [r(z, p(V)); A(z) - a] = 0 in (z, V_des) is solved by Newton's method with the exact
    Jacobian (dp/dV by central differences of the affine design law): full steps until
    max |residual| < ``tol``, at most ``max_iter`` steps.

    Returns ``(family, stop)`` as :func:`circling_family`.
    """
    from hexopt.model.dynamics import model
    mdl, params = model(pitchfork.params), pitchfork.params
    grids = pitchfork.grids[:1] * 2
    lift = [(leg - 1) % 3 for leg in pitchfork.liftoff_legs]
    e = np.r_[np.eye(3)[lift[0]], np.eye(3)[lift[1]]]
    x = pitchfork.fixed_point.copy()
    x[2] = 0.0
    y = np.r_[section_to_state(x)[3:], pitchfork.stance_durations[:2], pitchfork.design.V_des]

    def p_of(V):
        return mdl.layout.pack(params, design_at(V))

    def solve(y, a, grids):
        fn = _asymmetry_numeric(mdl, grids)

        def system(y):
            V = float(y[5])
            h = 1e-6
            dp = (p_of(V + h) - p_of(V - h)) / (2 * h)
            r, rz, rV, A, Az, AV = (np.asarray(o, float) for o in fn(y[:5], p_of(V), dp, e))
            return (np.r_[r.ravel(), A.item() - a],
                    np.vstack([np.hstack([rz, rV]), np.r_[Az.ravel(), AV.item()]]))

        sol = newton(system, y, tol=tol, max_iter=max_iter, stop=Converged.RESIDUAL)
        return sol.z if sol.converged else None

    # The system is singular at the pitchfork itself (both branches cross there): start
    # along the antisymmetric null vector phi of r_z, scaled so that A = da.
    fn0 = _asymmetry_numeric(mdl, grids)
    _, rz, _, _, Az, _ = (np.asarray(o, float) for o in fn0(y[:5], p_of(float(y[5])),
                                                            np.zeros(mdl.layout.size), e))
    phi = np.linalg.svd(rz)[2][-1]
    step0 = np.r_[phi / float(Az.ravel() @ phi), 0.0]

    def member(m):
        return np.r_[m[2], m[3], m[1]]

    family, a, stop, h = [], 0.0, Stop(CurveEnd.MAX_POINTS, "max_points reached"), da
    while len(family) < max_points:
        a_prev = family[-1][0] if family else 0.0
        a = a_prev + h
        if len(family) >= 2:  # secant predictor along the family
            d_prev = family[-1][0] - family[-2][0]
            guess = member(family[-1]) + (h / d_prev) * (member(family[-1]) - member(family[-2]))
        else:  # from the pitchfork (or the first member) along phi
            guess = y + h * step0
        new = solve(guess, a, grids)
        if new is None and abs(h) > abs(da) / 16:
            h /= 2  # a smaller step before giving up
            continue
        if new is not None:
            half = math.pi / design_at(float(new[5])).omega
            kinks = tuple(bool(t > half) for t in new[3:5])
            if kinks != tuple(g.kink for g in grids):
                # a stance crossed pi/Omega: move the kink node and solve again from there
                grids = tuple(StanceGrid(g.n, k, g.substeps) for k, g in zip(kinks, grids))
                new = solve(new, a, grids)
        if new is None:
            last = ", ".join(f"{t * design_at(family[-1][1]).omega / math.pi:.4f}"
                             for t in family[-1][3]) if family else "-"
            stop = Stop(CurveEnd.CORRECTOR_FAILED, f"no solution at amplitude a = {a:.3g} rad/s; "
                        f"last stance durations / (pi/Omega) = {last}")
            break
        V = float(new[5])
        if not v_range[0] < V < v_range[1]:
            stop = Stop(CurveEnd.LEFT_BOX, "left the speed range")
            break
        if _jumped(family, V):
            stop = Stop(CurveEnd.JUMPED,
                        f"jump at amplitude a = {a:.3g} rad/s: V_des {family[-1][1]:.5g} -> {V:.5g} m/s")
            break
        family.append((a, V, new[:3].copy(), list(new[3:5]), lift))
        y, h = new, (min(2 * abs(h), abs(da)) * np.sign(da))
    return family, stop
