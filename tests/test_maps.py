"""The one Poincare-map builder (hexopt.maps.poincare) and the one Newton corrector
(hexopt.numerics.newton).

Expected values come from invariants (mirror symmetry, composition of strides, rotation
invariance), from an independent event-detecting simulator, from closed forms, or from
analytic systems; none are copied from the code under test.
"""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest

from hexopt.analysis.arclength import trace
from hexopt.analysis.gait import SolverOptions, solve_gait
from hexopt.maps.poincare import (REDUCED, REFLECT, half_stride_jacobian,
                                  lifted_half_stride_jacobian, map_function, map_numeric,
                                  section_to_state_sym)
from hexopt.maps.stability import spectrum
from hexopt.model.dynamics import model
from hexopt.numerics.newton import (Converged, Damping, Outcome, arclength_correct, augmented,
                                    newton)
from hexopt.params import LAYOUT, Design, Params
from hexopt.sim.simulator import Simulator
from hexopt.sim.verify import compiled_simulator, section_map
from hexopt.transcription.shooting import propagate_function

P, DES = Params(), Design(0.25, 10.0)


@pytest.fixture(scope="module")
def gait():
    """The preferred gait (symmetric), without the simulation check."""
    g = solve_gait(P, DES, SolverOptions(verify=False))
    assert g.success and g.symmetric, g.message
    return g


def _inputs(g):
    e = np.eye(3)
    T = np.asarray(g.stance_durations, float)
    sel = np.r_[e[g.liftoff_legs[0] - 1], e[g.liftoff_legs[1] - 4]]
    return model(g.params), T, LAYOUT.pack(g.params, g.design), sel


def _full(g, x, T=None):
    mdl, T0, p, sel = _inputs(g)
    out = map_function(mdl, tuple(g.grids[:2]))(x, T0 if T is None else T, p, sel)
    return [np.asarray(o) for o in out]


# ---------------------------------------------------------------------------------------
# The builder
def test_half_stride_squared_and_reflected_is_the_full_stride(gait):
    """Mirror symmetry: the right stance is the reflection of the left one, so P = R o R
    with R = S o H and DP = DR^2 at a symmetric gait; the fixed point of R is the gait's."""
    mdl, T, p, sel = _inputs(gait)
    x = gait.fixed_point
    x_half, DR, guard, *_ = (np.asarray(o) for o in
                             map_function(mdl, gait.grids[:1], True)(x, T[:1], p, sel[:3]))
    x_full, DP, guards, *_ = _full(gait, x)
    np.testing.assert_allclose(DR @ DR, DP, rtol=0, atol=1e-10)
    np.testing.assert_allclose(x_half.ravel()[[0, 1, 3]], x[[0, 1, 3]], rtol=0, atol=1e-10)
    assert abs(guard.item()) < 1e-12 and np.max(np.abs(guards)) < 1e-12  # [N]
    # the Jacobian-only half map is the same map
    DR2 = np.asarray(half_stride_jacobian(mdl, gait.grids[0])(x, T[0], p, sel[:3]))
    np.testing.assert_array_equal(DR2, DR)
    # reflection maps a heading change to its negative: DR's theta column is -e_theta
    np.testing.assert_allclose(DR[:, 2], [0.0, 0.0, -1.0, 0.0], atol=1e-10)
    np.testing.assert_array_equal(REFLECT @ REFLECT, np.eye(4))


def _consistent_durations(g, x, T0):
    """Stance durations [s] at which both guards vanish from section point x (Newton on
    the guards with dg/dT from CasADi)."""
    mdl, _, p, sel = _inputs(g)
    T = ca.MX.sym("T", 2)
    out = map_function(mdl, tuple(g.grids[:2]))(x, T, p, sel)
    fg = ca.Function("g", [T], [out[2], ca.jacobian(out[2], T)])
    sol = newton(lambda t: fg(t), T0, tol=1e-14, max_iter=20, relative=True)
    assert sol.converged, sol.outcome
    return sol.z


def test_two_stride_map_is_the_full_map_composed_with_itself(gait):
    """P^2 from four stances equals P o P from two stances twice, with DP2 = DP(x1) DP(x),
    at a point off the orbit (its durations solved from the guards)."""
    mdl, T0, p, sel = _inputs(gait)
    x = gait.fixed_point + np.array([2e-3, -5e-3, 0.1, 0.3])
    T_a = _consistent_durations(gait, x, T0)
    x1, DPa, ga, *_ = _full(gait, x, T_a)
    x1 = x1.ravel()
    T_b = _consistent_durations(gait, x1, T0)
    x2, DPb, gb, *_ = _full(gait, x1, T_b)
    grids = tuple(gait.grids[:2]) * 2
    x2k, DP2, g2, dT, ends = (np.asarray(o) for o in
                              map_function(mdl, grids)(x, np.r_[T_a, T_b], p, np.r_[sel, sel]))
    assert np.max(np.abs(g2)) < 1e-12  # [N]: the four guards hold
    np.testing.assert_allclose(x2k.ravel(), x2.ravel(), rtol=0, atol=1e-13)
    np.testing.assert_allclose(DP2, DPb @ DPa, rtol=0, atol=1e-10 * np.abs(DP2).max())
    assert ends.shape == (6, 4)
    # off the orbit the perturbation is not symmetric: the stride really changed x
    assert np.max(np.abs(x1[[0, 1, 3]] - x[[0, 1, 3]])) > 1e-4


def test_jacobian_matches_finite_differences_of_the_event_detecting_simulator(gait):
    """DP (exact derivative of the RK4 scheme, 40 intervals per stance) against central
    differences (step 1e-5) of the independent adaptive simulator with event detection:
    they differ by the discretisation error, measured at 1.4e-6 (the same for steps
    1e-4 to 1e-6); tolerance 1e-5."""
    sim = Simulator(gait.params, gait.design)
    sim = compiled_simulator(sim) or sim
    x, DP = gait.fixed_point, _full(gait, gait.fixed_point)[1]
    J = np.empty((4, 4))
    for j in range(4):
        h = 1e-5 * max(1.0, abs(x[j]))
        dx = np.zeros(4)
        dx[j] = h
        J[:, j] = (section_map(sim, x + dx)[0] - section_map(sim, x - dx)[0]) / (2 * h)
    assert np.max(np.abs(J - DP)) < 1e-5


def test_compiled_sample_states_match_scipys_dense_output(gait):
    """The compiled simulator's sampled stance states (steps ending on each sample time)
    against scipy's DOP853 dense output at the same times: two integrations at rtol 1e-12
    of one stance differ by their own error, measured at 1.4e-12 relative; tolerance
    1e-10.  The stance ends agree to 1e-14 s, and the last sample is the liftoff state."""
    sim = Simulator(gait.params, gait.design)
    fast = compiled_simulator(sim)
    if fast is None:
        pytest.skip("no C compiler")
    ref = sim.run(gait.touchdown_state(), strides=1, samples=101)
    got = fast.run(gait.touchdown_state(), strides=1, samples=101)
    for a, b in zip(ref, got):
        assert b.s.shape == (101, 6) and abs(a.duration - b.duration) < 1e-14
        np.testing.assert_allclose(b.t, a.t, rtol=0, atol=1e-14)
        assert np.max(np.abs(b.s - a.s) / (1 + np.abs(a.s))) < 1e-10
        assert np.max(np.abs(b.s[-1] - b.s1) / (1 + np.abs(b.s1))) < 1e-10
        assert np.array_equal(b.s[0], b.s0)


def test_heading_eigenvalue_is_one(gait):
    """Rotation invariance: DP has the eigenvalue 1 (heading), DR the eigenvalue -1, and
    the theta column of DP vanishes off the diagonal."""
    DP = _full(gait, gait.fixed_point)[1]
    sp = spectrum(DP)
    assert abs(sp.eigenvalues[sp.trivial] - 1.0) < 1e-10
    assert np.min(np.abs(np.linalg.eigvals(DP) - 1.0)) < 1e-8
    assert sp.invariance_error < 1e-10
    mdl, T, p, sel = _inputs(gait)
    DR = np.asarray(half_stride_jacobian(mdl, gait.grids[0])(gait.fixed_point, T[0], p, sel[:3]))
    assert np.min(np.abs(np.linalg.eigvals(DR) + 1.0)) < 1e-8


def test_symbolic_and_numeric_variants_agree(gait):
    """The map called on MX expressions inside another function (as an NLP does), its
    compiled numeric form, and the lifted half-stride Jacobian of the design NLP, all at
    the same gait."""
    mdl, T, p, sel = _inputs(gait)
    grids = tuple(gait.grids[:2])
    # symbolic: x and T as expressions of other symbols
    z = ca.MX.sym("z", 6)
    x_expr = ca.vertcat(z[0] * 1.0, z[1], z[2], z[3])
    out = map_function(mdl, grids)(x_expr, z[4:], p, sel)
    f = ca.Function("outer", [z], [out[0], out[1]])
    xs, DPs = (np.asarray(o) for o in f(np.r_[gait.fixed_point, T]))
    xn, DPn = (np.asarray(o) for o in map_numeric(mdl, grids)(gait.fixed_point, T, p, sel)[:2])
    np.testing.assert_allclose(DPs, DPn, rtol=0, atol=1e-13)
    np.testing.assert_allclose(xs, xn, rtol=0, atol=1e-15)
    # lifted: sensitivities as variables on node variables, as in the design NLP
    grid = gait.grids[0]
    z0, T_s, p_s = ca.MX.sym("z0", 4), ca.MX.sym("T"), LAYOUT.sym("p", "MX")
    nodes = ca.MX.sym("nodes", 6, grid.n_intervals)
    s0 = ca.vertcat(0, 0, z0)
    taus, hs = grid.taus_and_steps(T_s, mdl.omega(p_s))
    lifted = lifted_half_stride_jacobian(mdl, grid, s0, nodes, T_s, 1.0, p_s,
                                         gait.liftoff_legs[0] - 1, taus, hs)
    args = [z0, nodes, T_s, p_s]
    s0_num = gait.touchdown_state()
    vals = [s0_num[2:], np.asarray(propagate_function(mdl, grid)(s0_num, T[0], 1.0, p)), T[0], p]
    Y = np.asarray(ca.Function("Y", args, [lifted.Y_sequential])(*vals))
    DG, res = (np.asarray(o) for o in
               ca.Function("DG", args + [lifted.Y], [lifted.DG, lifted.residual])(*vals, Y))
    assert np.max(np.abs(res)) < 1e-14
    DR = np.asarray(half_stride_jacobian(mdl, grid)(gait.fixed_point, T[0], p, sel[:3]))
    np.testing.assert_allclose(DG, DR[np.ix_(REDUCED, REDUCED)], rtol=0, atol=1e-9)


def test_section_transform_round_trip():
    x = np.array([0.27, 0.13, -0.4, 1.7])
    s = np.asarray(ca.Function("s", [xs := ca.SX.sym("x", 4)], [section_to_state_sym(xs)])(x)).ravel()
    assert s[:2].tolist() == [0.0, 0.0]
    assert math.hypot(s[3], s[4]) == pytest.approx(x[0], rel=1e-15)
    assert math.atan2(-s[3], s[4]) - s[2] == pytest.approx(x[1], abs=1e-15)


def test_builder_checks_its_inputs(gait):
    mdl = model(P)
    with pytest.raises(ValueError):
        from hexopt.maps.poincare import map_expressions
        map_expressions(mdl, gait.grids[:2], ca.MX.sym("x", 4), [ca.MX.sym("T")],
                        LAYOUT.sym("p", "MX"), [ca.DM.zeros(3)] * 2)


# ---------------------------------------------------------------------------------------
# The corrector
def _circle_line(z):
    """z0^2 + z1^2 = 4, z0 = z1: root (sqrt 2, sqrt 2), nonsingular there."""
    r = np.array([z[0] ** 2 + z[1] ** 2 - 4.0, z[0] - z[1]])
    J = np.array([[2 * z[0], 2 * z[1]], [1.0, -1.0]])
    return r, J


def test_newton_converges_quadratically():
    root = np.full(2, math.sqrt(2.0))
    seen = []

    def fun(z):
        seen.append(np.linalg.norm(z - root))
        return _circle_line(z)

    sol = newton(fun, [3.0, 0.5], tol=1e-14, max_iter=20, relative=True)
    assert sol.converged and sol.outcome is Outcome.CONVERGED
    np.testing.assert_allclose(sol.z, root, rtol=0, atol=1e-15)
    e = [v for v in seen if v > 1e-12]
    assert len(e) >= 4
    ratios = [e[k + 1] / e[k] ** 2 for k in range(1, len(e) - 1)]
    assert max(ratios) < 1.0  # e_{k+1} <= C e_k^2 with C ~ 1/(2 sqrt 2)
    assert sol.iterations == len(seen) - 1  # one evaluation per step (no final step)


def test_newton_stopping_rules():
    z0 = [3.0, 0.5]
    a = newton(_circle_line, z0, tol=1e-10, max_iter=20, relative=True)
    b = newton(_circle_line, z0, tol=1e-10, max_iter=20, relative=True, take_last_step=True)
    c = newton(_circle_line, z0, tol=1e-12, max_iter=20, stop=Converged.RESIDUAL)
    assert a.converged and b.converged and c.converged
    assert b.iterations == a.iterations + 1  # the converged correction is applied
    assert np.max(np.abs(b.z - math.sqrt(2))) <= np.max(np.abs(a.z - math.sqrt(2)))
    assert c.residual_norm < 1e-12
    # max_iter bounds the steps taken
    d = newton(_circle_line, z0, tol=1e-14, max_iter=2, relative=True)
    assert d.outcome is Outcome.MAX_ITER and d.iterations == 2 and not d.converged


def test_newton_reports_singular_and_max_iter_and_not_finite():
    sing = newton(lambda z: (np.array([z[0] - 1.0]), np.zeros((1, 1))), [0.0], tol=1e-12,
                  max_iter=10)
    assert sing.outcome is Outcome.SINGULAR and sing.iterations == 0
    # z^2 + 1 has no real root: Newton wanders until max_iter
    wander = newton(lambda z: (z ** 2 + 1.0, np.array([[2 * z[0]]])), [0.3], tol=1e-12,
                    max_iter=7)
    assert wander.outcome is Outcome.MAX_ITER and wander.iterations == 7
    # log(z) + 1 from z = 3: the first full step lands at z < 0
    with np.errstate(invalid="ignore"):
        bad = newton(lambda z: (np.log(z) + 1.0, np.array([[1.0 / z[0]]])), [3.0], tol=1e-12,
                     max_iter=10)
    assert bad.outcome is Outcome.NOT_FINITE
    raised = newton(lambda z: (_ for _ in ()).throw(ValueError("outside")), [1.0], tol=1e-12,
                    max_iter=3, catch=(ValueError,))
    assert raised.outcome is Outcome.OUT_OF_DOMAIN


def test_newton_projection_into_bounds():
    """The same log(z) + 1 = 0 with iterates projected into [1e-3, 10]: every evaluation
    stays inside, and the root 1/e is found."""
    seen = []

    def fun(z):
        seen.append(float(z[0]))
        return np.log(z) + 1.0, np.array([[1.0 / z[0]]])

    sol = newton(fun, [3.0], tol=1e-13, max_iter=30, relative=True, bounds=([1e-3], [10.0]))
    assert sol.converged
    assert sol.z[0] == pytest.approx(math.exp(-1.0), rel=1e-12)
    assert min(seen) >= 1e-3 and max(seen) <= 10.0
    assert 1e-3 in seen  # the first step was cut by the bound


def test_damped_newton_backtracks_and_reports_a_failed_line_search():
    # damping on the scaled merit: converges from far away on a system whose full steps
    # overshoot (arctan), fails cleanly on a wrong Jacobian (ascent direction)
    atan = lambda z: (np.arctan(z), np.array([[1.0 / (1.0 + z[0] ** 2)]]))
    with np.errstate(over="ignore", invalid="ignore"):
        assert newton(atan, [3.0], tol=1e-12, max_iter=30).outcome is not Outcome.CONVERGED
    damped = newton(atan, [3.0], tol=1e-12, max_iter=30, damping=Damping(np.array([2.0])))
    assert damped.converged and abs(damped.z[0]) < 1e-12
    wrong = newton(lambda z: (z - 1.0, np.array([[-1.0]])), [0.0], tol=1e-12, max_iter=30,
                   damping=Damping())
    assert wrong.outcome is Outcome.LINE_SEARCH_FAILED and wrong.iterations == 0


def test_arclength_correction_lands_on_the_circle_at_the_step():
    circle = lambda y: (np.array([y @ y - 1.0]), 2.0 * y[None, :])
    y_prev, t = np.array([1.0, 0.0]), np.array([0.0, 1.0])
    ds = 0.3
    sol = arclength_correct(circle, y_prev + ds * t, y_prev, t, ds, np.ones(2), tol=1e-12,
                            max_iter=12)
    assert sol.converged
    y = sol.z
    assert abs(y @ y - 1.0) < 1e-14 and abs(t @ (y - y_prev) - ds) < 1e-14
    assert y[0] == pytest.approx(math.sqrt(1 - ds ** 2), rel=1e-14)
    # the augmented system is square and carries F for the caller
    r, A, F = augmented(circle, t, lambda yy: t @ (yy - y_prev) - ds)(y)
    assert A.shape == (2, 2) and F.shape == (1,)


def test_arclength_trace_goes_round_the_circle():
    circle = lambda y: (np.array([y @ y - 1.0]), 2.0 * y[None, :])
    angles = []

    def stop(y, t, k):
        angles.append(math.atan2(y[1], y[0]) % (2 * math.pi))
        return "closed" if k > 5 and y[1] < 0 < y[0] and abs(y[1]) < 0.2 else ""

    pts, why = trace(circle, np.array([1.0, 0.0]), np.array([0.0, 1.0]), ds=0.1,
                     max_points=200, stop=stop)
    assert why == "closed"
    assert max(abs(p.y @ p.y - 1.0) for p in pts) < 1e-12
    assert np.all(np.diff(angles[:-1]) > 0)  # counter-clockwise all the way round
    assert max(angles) > 1.9 * math.pi
