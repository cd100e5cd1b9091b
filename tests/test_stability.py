"""The Poincare-map Jacobian machinery: a toy hybrid system with known multipliers, the
symmetries of the insect's exact Jacobian, bifurcation location and circling gaits.

Expected values come from closed forms (the toy), from invariances (rotation, mirror), from
independent solves, or from the paper's qualitative findings; none are copied from the
code under test.
"""

import math

import casadi as ca
import numpy as np
import pytest
from scipy.optimize import brentq

from hexopt.analysis.bifurcation import (circling_at, circling_family, circling_family_law,
                                         half_multipliers, locate_crossings)
from hexopt.results.records import BifurcationKind
from hexopt.analysis.gait import SolverOptions, solve_gait
from hexopt.maps.poincare import REFLECT, full_stride_function, map_function
from hexopt.model.dynamics import model
from hexopt.params import LAYOUT, Design, Params
from hexopt.sim.simulator import state_to_section
from hexopt.transcription.periodic import GaitNLP
from hexopt.transcription.shooting import StanceGrid, propagate_function

# ---------------------------------------------------------------------------------------
# A toy hybrid system with the insect model's interface.
#
# Each stance (tripod sigma = +-1, stance clock tau) is linear with damping:
#   xddot  = sigma A - C_U xdot           lateral velocity u relaxes to sigma A / C_U
#   yddot  = -C_Y (ydot - V)              forward speed relaxes to V
#   thddot = sigma ALPHA - C_W thdot      yaw rate w relaxes to sigma ALPHA / C_W
# and the stance ends when the "force" of leg 2, g = TAU0 - tau - sigma KAPPA u, reaches
# zero, so the stance duration depends on the state (a saltation term) and the right
# stance is the mirror image of the left one.  The symmetric orbit has u: -u* -> u*,
# w: -w* -> w*, T = TAU0 - KAPPA u*, u* = (A/C_U) tanh(C_U T / 2), w* = (ALPHA/C_W)
# tanh(C_W T / 2).  In (u, ydot, w, theta) the stride Jacobian is lower triangular, so its
# multipliers are closed forms:
#   lambda_u = exp(-2 C_U T) / (1 + KAPPA (A - C_U u*))^2     (flow times event correction)
#   lambda_y = exp(-2 C_Y T),  lambda_w = exp(-2 C_W T),  lambda_theta = 1.
# Without the event-time correction lambda_u would be exp(-2 C_U T).
A, C_U, KAPPA, TAU0 = 2.0, 20.0, 0.05, 0.05        # m/s^2, 1/s, s/(m/s), s
V, C_Y = 0.25, 5.0                                 # m/s, 1/s
ALPHA, C_W = 50.0, 30.0                            # rad/s^2, 1/s
GUARD_LEG = 1                                      # index of the lifting "leg" (0-2)


class ToyModel:
    """Duck-typed :class:`hexopt.model.dynamics.Model`: ``layout``, ``omega``, and ``rhs``
    and ``forces`` with the same signature ``(s[6], tau, td[3], sigma, p[LAYOUT.size])``."""

    layout = LAYOUT

    def omega(self, p):
        return 2 * ca.pi * LAYOUT.view(p).f_hz

    def __init__(self):
        s, td, p = ca.SX.sym("s", 6), ca.SX.sym("td", 3), LAYOUT.sym("p")
        tau, sigma = ca.SX.sym("tau"), ca.SX.sym("sigma")
        sdot = ca.vertcat(s[3], s[4], s[5], sigma * A - C_U * s[3], -C_Y * (s[4] - V),
                          sigma * ALPHA - C_W * s[5])
        one = 1.0 + 0 * tau  # the other two "legs" never lift off
        F = ca.vertcat(one, TAU0 - tau - sigma * KAPPA * s[3], one)
        args = [s, tau, td, sigma, p]
        self.rhs = ca.Function("toy_rhs", args, [sdot])
        self.forces = ca.Function("toy_forces", args, [F])


TOY = ToyModel()
# f_hz only bounds the stance duration (T < pi/Omega = 1/(2 f) = 0.07 s)
TOY_P = np.zeros(LAYOUT.size)
TOY_P[LAYOUT.slice("f_hz")] = 1 / 0.14
TOY_GRID = StanceGrid(40, kink=False, substeps=4)
E_GUARD = np.eye(3)[GUARD_LEG]


def toy_orbit():
    """Closed-form symmetric orbit: T [s], u*, w*, and theta at left touchdown."""
    T = brentq(lambda T: T - TAU0 + KAPPA * (A / C_U) * math.tanh(C_U * T / 2), 1e-6, TAU0,
               xtol=1e-15)
    u, w = A / C_U * math.tanh(C_U * T / 2), ALPHA / C_W * math.tanh(C_W * T / 2)
    dtheta = ALPHA / C_W * T - (w + ALPHA / C_W) * (1 - math.exp(-C_W * T)) / C_W
    return T, u, w, -dtheta / 2  # the reflected liftoff heading equals the touchdown one


def toy_section_point():
    T, u, w, th0 = toy_orbit()
    return np.array([math.hypot(u, V), math.atan2(u, V) - th0, th0, -w]), T


def _stance_end(z, sigma, T):
    """Closed-form flow of (theta, u, ydot, w) over a stance of length T."""
    th, u, yd, w = z
    ui, wi = sigma * A / C_U, sigma * ALPHA / C_W
    Ew = math.exp(-C_W * T)
    return np.array([th + wi * T + (w - wi) * (1 - Ew) / C_W, ui + (u - ui) * math.exp(-C_U * T),
                     V + (yd - V) * math.exp(-C_Y * T), wi + (w - wi) * Ew])


def _stance_jacobian(z, sigma, T):
    """d(end)/d(start) with the implicit stance duration: Phi + f(end) dT/dz, where
    dT/dz = -(dg/dz) / (dg/dT) for the guard g = TAU0 - T - sigma KAPPA u(T; z)."""
    Eu, Ey, Ew = math.exp(-C_U * T), math.exp(-C_Y * T), math.exp(-C_W * T)
    phi = np.diag([1.0, Eu, Ey, Ew])
    phi[0, 3] = (1 - Ew) / C_W
    ze = _stance_end(z, sigma, T)
    f = np.array([ze[3], sigma * A - C_U * ze[1], -C_Y * (ze[2] - V), sigma * ALPHA - C_W * ze[3]])
    dg_dz = np.array([0.0, -sigma * KAPPA * Eu, 0.0, 0.0])
    dg_dT = -1.0 - sigma * KAPPA * f[1]
    dT = -dg_dz / dg_dT
    return phi + np.outer(f, dT), dT, ze


def _to_state(x):
    v, d, th, w = x
    return np.array([th, -v * math.sin(th + d), v * math.cos(th + d), w])


def _d_to_state(x):
    v, d, th, _ = x
    c, s = math.cos(th + d), math.sin(th + d)
    return np.array([[0, 0, 1, 0], [-s, -v * c, -v * c, 0], [c, -v * s, -v * s, 0], [0, 0, 0, 1]])


def _d_to_section(z):
    _, u, yd, _ = z
    v2 = u * u + yd * yd
    v = math.sqrt(v2)
    return np.array([[0, u / v, yd / v, 0], [-1, -yd / v2, u / v2, 0], [1, 0, 0, 0], [0, 0, 0, 1]])


def toy_analytic_jacobian(x, T):
    """Analytic DP (section coordinates) and dT/dx (2 x 4) of the toy's full stride."""
    z0 = _to_state(x)
    ML, dTL, zm = _stance_jacobian(z0, 1.0, T)
    MR, dTR, ze = _stance_jacobian(zm, -1.0, T)
    G = _d_to_state(x)
    DP = _d_to_section(ze) @ MR @ ML @ G
    return DP, np.vstack([dTL @ G, dTR @ ML @ G])


def toy_multipliers():
    T, u, _, _ = toy_orbit()
    lam_u = math.exp(-2 * C_U * T) / (1 + KAPPA * (A - C_U * u)) ** 2
    return np.sort([lam_u, math.exp(-2 * C_Y * T), math.exp(-2 * C_W * T), 1.0])


def test_toy_transcription_finds_the_closed_form_orbit():
    """The symmetric multiple-shooting NLP (GaitNLP) on the toy returns the closed-form
    touchdown state (theta0, -u*, V, -w*) and duration T; RK4 with 160 steps per stance is
    accurate to ~1e-11 on these exponentials."""
    T, u, w, th0 = toy_orbit()
    nlp = GaitNLP(TOY, "symmetric", (TOY_GRID,))
    s_guess = np.array([0.0, 0.0, 0.0, -0.03, V, -1.0])  # not the orbit
    nodes = np.asarray(propagate_function(TOY, TOY_GRID)(s_guess, 0.045, 1.0, TOY_P))
    res = nlp.solve(TOY_P, [GUARD_LEG], nlp.pack(s_guess, [(nodes, 0.045)]))
    assert res.success, res.status
    s0, ((_, T_nlp),), _ = nlp.unpack(res.w)
    np.testing.assert_allclose(s0, [0.0, 0.0, th0, -u, V, -w], rtol=0, atol=1e-9)
    assert abs(T_nlp - T) < 1e-12


def test_toy_stride_map_jacobian_matches_analytic_saltation():
    """full_stride_function (propagation + guard implicit-function theorem) on the toy:
    the stride returns to the orbit, the guards vanish, and DP and dT/dx equal the
    analytic chain rule (closed-form flow Jacobian plus f(end) dT/dx)."""
    x, T = toy_section_point()
    fn = full_stride_function(TOY, TOY_GRID, TOY_GRID)
    x_next, DP, guards, dT_dx, _, _ = (np.asarray(v) for v in fn(x, T, T, TOY_P, E_GUARD, E_GUARD))
    np.testing.assert_allclose(x_next.ravel(), x, rtol=0, atol=1e-9)
    assert np.max(np.abs(guards)) < 1e-10
    DP_exact, dT_exact = toy_analytic_jacobian(x, T)
    np.testing.assert_allclose(DP, DP_exact, rtol=0, atol=1e-9)
    np.testing.assert_allclose(dT_dx, dT_exact, rtol=0, atol=1e-11)


def test_toy_multipliers_need_the_event_time_correction():
    """Eigenvalues of the exact DP equal the closed-form multipliers (see the module
    comment), and lambda_u differs clearly from the flow-only value exp(-2 C_U T), so a
    Jacobian without the saltation term would fail this test."""
    x, T = toy_section_point()
    DP = np.asarray(full_stride_function(TOY, TOY_GRID, TOY_GRID)(x, T, T, TOY_P, E_GUARD, E_GUARD)[1])
    lam = np.sort(np.linalg.eigvals(DP).real)
    assert np.max(np.abs(np.linalg.eigvals(DP).imag)) < 1e-12
    np.testing.assert_allclose(lam, toy_multipliers(), rtol=0, atol=1e-9)
    flow_only = math.exp(-2 * C_U * T)
    assert abs(toy_multipliers()[0] - flow_only) > 0.05


def test_toy_half_and_k_stride_maps_have_the_closed_form_multipliers():
    """The builder's other sequences on the toy: the reflected half stride R has the
    multipliers mu with mu^2 = the closed-form lambda (heading: mu = -1), and the map of
    k = 3 strides (6 stances) has lambda^3, all with the event-time correction."""
    x, T = toy_section_point()
    lam = toy_multipliers()
    half = map_function(TOY, (TOY_GRID,), True)
    x_half, DR, *_ = (np.asarray(v) for v in half(x, [T], TOY_P, E_GUARD))
    np.testing.assert_allclose(x_half.ravel()[[0, 1, 3]], x[[0, 1, 3]], rtol=0, atol=1e-9)
    mu = np.linalg.eigvals(DR)
    assert np.min(np.abs(mu + 1.0)) < 1e-9
    np.testing.assert_allclose(np.sort((mu * mu).real), lam, rtol=0, atol=1e-9)
    three = map_function(TOY, (TOY_GRID,) * 6)
    _, DP3, guards, *_ = (np.asarray(v) for v in three(x, [T] * 6, TOY_P, np.tile(E_GUARD, 6)))
    assert np.max(np.abs(guards)) < 1e-10
    np.testing.assert_allclose(np.sort(np.linalg.eigvals(DP3).real), lam ** 3, rtol=0, atol=1e-9)


# ---------------------------------------------------------------------------------------
# Symmetries of the insect's exact Jacobian at the preferred (symmetric) gait
P, DES = Params(), Design(0.25, 10.0)


@pytest.fixture(scope="module")
def preferred():
    g = solve_gait(P, DES, SolverOptions(verify=False))
    assert g.success, g.message
    return g


def _stride(g, x):
    e = np.eye(3)
    fn = full_stride_function(model(g.params), g.grids[0], g.grids[1])
    out = fn(x, g.stance_durations[0], g.stance_durations[1], LAYOUT.pack(g.params, g.design),
             e[g.liftoff_legs[0] - 1], e[g.liftoff_legs[1] - 4])
    return np.asarray(out[0]).ravel(), np.asarray(out[1]), np.asarray(out[4]).ravel()


def test_heading_column_vanishes_and_heading_eigenvalue_is_one(preferred):
    """Rotation invariance: the dynamics of a stride do not depend on the heading, so DP's
    theta column has zeros in the v, delta, omega rows and the heading eigenvalue is 1."""
    DP = preferred.spectrum.DP
    assert np.max(np.abs(DP[[0, 1, 3], 2])) < 1e-10
    assert abs(DP[2, 2] - 1.0) < 1e-10
    lam = preferred.spectrum.eigenvalues[preferred.spectrum.trivial]
    assert abs(lam - 1.0) < 1e-10


def test_rotated_touchdown_gives_rotated_stride(preferred):
    """Turning the touchdown state by 0.7 rad turns the whole stride: x_next shifts by
    0.7 in theta only, and DP is unchanged."""
    x = preferred.fixed_point
    x_rot = x + np.array([0.0, 0.0, 0.7, 0.0])
    x1, DP1, _ = _stride(preferred, x)
    x2, DP2, _ = _stride(preferred, x_rot)
    np.testing.assert_allclose(x2 - x1, [0.0, 0.0, 0.7, 0.0], rtol=0, atol=1e-12)
    np.testing.assert_allclose(DP2, DP1, rtol=0, atol=1e-10)


# ---------------------------------------------------------------------------------------
# Bifurcation location and circling gaits (protocol I, f = 10 Hz)
def design_at(V):
    return Design(V, 10.0)


@pytest.fixture(scope="module")
def pitchfork():
    """The crossing between two solves at V_des = 0.20 and 0.21 m/s."""
    opts = SolverOptions()
    g_hi = solve_gait(P, design_at(0.21), opts)
    g_lo = solve_gait(P, design_at(0.20), opts, guess=g_hi)
    assert g_hi.success and g_lo.success
    found = locate_crossings(P, design_at, [g_lo, g_hi], opts)
    assert len(found) == 1, found
    return found[0]


def test_pitchfork_is_located_on_the_unit_circle(pitchfork):
    """The paper (Sect. 3.2) finds a symmetry-breaking pitchfork as speed is reduced below
    the preferred one.  hexopt locates it near V_des = 0.2074 m/s (<v> = 0.224 m/s; the
    paper reports about 0.24 m/s in <v>): spectral radius 1 to 1e-6, the critical
    half-stride multiplier at -1 (the symmetry-breaking signature), and independent
    solves (no warm start) at V_des -+ 1e-4 m/s on either side of the unit circle."""
    b = pitchfork.crossing
    assert b.type is BifurcationKind.PITCHFORK and b.verified, b.message
    assert 0.20 < b.V_des < 0.21
    g = pitchfork.gait
    assert abs(g.spectral_radius - 1.0) < 1e-6
    mu = half_multipliers(g)
    assert np.min(np.abs(mu + 1.0)) < 1e-6
    below = solve_gait(P, design_at(b.V_des - 1e-4))
    above = solve_gait(P, design_at(b.V_des + 1e-4))
    assert below.success and above.success
    assert below.spectral_radius > 1.0 > above.spectral_radius  # unstable below, as in Fig. 11


@pytest.fixture(scope="module")
def circling_pair(pitchfork):
    """One verified circling gait of each mirror-image family, at the same V_des."""
    gaits = []
    V = None
    for da in (0.5, -0.5):
        family, stop = circling_family(pitchfork.gait, (0.10, 0.35), da=da, max_points=3)
        assert len(family) == 3, stop
        V = family[-1][1] if V is None else V
        found = circling_at(family, P, design_at, [V], SolverOptions())
        assert len(found) == 1
        gaits.append(found[0])
    return pitchfork, gaits


def test_circling_gaits_are_mirror_images(circling_pair):
    """Circling gaits (Fig. 12) break the symmetry: full-stride fixed points with a heading
    change per stride, verified by the event-detecting simulation.  The two families are
    reflections of each other, so at the same V_des their heading changes are opposite and
    their spectral radii equal (conjugate maps); both exist below the pitchfork speed,
    where the straight gait is unstable, and are stable, as the paper describes."""
    pitch, (g_plus, g_minus) = circling_pair
    for g in (g_plus, g_minus):
        assert g.success and g.verification["passed"], g.message
        assert not g.symmetric
        assert abs(g.delta_theta) > 1e-3
        assert g.design.V_des < pitch.crossing.V_des
        assert g.stable
    assert abs(g_plus.delta_theta + g_minus.delta_theta) < 1e-8
    assert abs(g_plus.spectral_radius - g_minus.spectral_radius) < 1e-8
    # the right-tripod touchdown of one is the reflected left touchdown of the other
    # (theta aside: each gait fixes its own heading gauge)
    _, _, s_mid = _stride(g_minus, g_minus.fixed_point)
    mid = state_to_section(s_mid)
    np.testing.assert_allclose((REFLECT @ g_plus.fixed_point)[[0, 1, 3]], mid[[0, 1, 3]],
                               rtol=0, atol=1e-8)


def test_law_following_family_matches_the_ipopt_family(pitchfork):
    """Two independent traces of the same circling family at protocol I's fixed frequency:
    the amplitude-constrained Ipopt NLP (circling_family) and Newton on the condensed
    equations with V_des as unknown (circling_family_law) give the same members."""
    fam_nlp, _ = circling_family(pitchfork.gait, (0.10, 0.35), da=0.5, max_points=3)
    fam_law, _ = circling_family_law(pitchfork.gait, design_at, (0.10, 0.35), da=0.5,
                                     max_points=3)
    assert len(fam_nlp) == len(fam_law) == 3
    for (a1, V1, z1, T1, _), (a2, V2, z2, T2, _) in zip(fam_nlp, fam_law):
        assert a1 == pytest.approx(a2)
        assert abs(V1 - V2) < 1e-8
        assert np.max(np.abs(np.asarray(z1) - z2)) < 1e-7
        assert np.max(np.abs(np.asarray(T1) - T2)) < 1e-9
