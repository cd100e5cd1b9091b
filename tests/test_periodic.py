"""The periodic-gait solver at the preferred gait: the paper's values, convergence at the
order of the scheme, agreement with the independent event-detecting integrator, the
spurious later root of the liftoff equation, and the two formulations.

Reference values are the paper's (Sect. 3.1: <v> = 0.26 m/s at V_des = 0.25 m/s, a stable
gait), docs/design.md's (hind legs lift off first, a little before pi/Omega), or independent
computations (finer grids, scipy integrations written here).
"""

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

from hexopt.analysis.gait import SolverOptions, solve_gait
from hexopt.sim.verify import section_map
from hexopt.model.dynamics import model
from hexopt.params import LAYOUT, Design, Params
from hexopt.results.records import GaitStatus
from hexopt.sim.simulator import RTOL, ATOL, Simulator

P = Params()
D = Design(V_des=0.25, f_hz=10.0)
HALF = math.pi / D.omega  # pi / Omega = 0.05 s


@pytest.fixture(scope="module")
def gait():
    """The preferred gait with the default options (N = 40, verification on)."""
    return solve_gait(P, D)


def test_preferred_gait_matches_the_paper(gait):
    """Sect. 3.1: a stable straight gait whose true speed is 0.26 m/s for V_des = 0.25 m/s.
    hexopt finds 0.2667 m/s; the tolerance 0.01 m/s covers the paper's two printed digits
    and this difference.  The heading eigenvalue is 1 (rotation invariance; the paper
    accepts 0.005 %, we ask 1e-9), the hind legs 3 and 6 lift off first, before pi/Omega."""
    assert gait.success, gait.message
    assert gait.verification["passed"], gait.verification["message"]
    assert gait.symmetric and gait.stable
    assert gait.mean_speed == pytest.approx(0.26, abs=0.01)
    lam = gait.spectrum.eigenvalues
    assert abs(lam[gait.spectrum.trivial] - 1.0) < 1e-9
    assert gait.spectral_radius < 1.0
    assert gait.liftoff_legs == [3, 6]
    assert np.all(gait.stance_durations < HALF)
    assert gait.stance_durations[0] == pytest.approx(gait.stance_durations[1], abs=1e-12)
    assert abs(gait.delta_theta) < 1e-12  # straight


@pytest.fixture(scope="module")
def by_intervals():
    """Gaits for N = 10, 20, 40 intervals per stance and the reference N = 160."""
    return {n: solve_gait(P, D, SolverOptions(intervals=n, verify=False)) for n in (10, 20, 40, 160)}


def test_convergence_at_the_order_of_rk4(by_intervals):
    """Errors against N = 160 fall by 2^4 per halving of the step: the observed order of
    the fixed point and of the eigenvalues is between 3.5 and 4.5 (classic RK4)."""
    ref = by_intervals[160]
    assert all(g.success for g in by_intervals.values())
    err_x = {n: np.max(np.abs(by_intervals[n].fixed_point - ref.fixed_point)) for n in (10, 20, 40)}
    err_l = {n: np.max(np.abs(by_intervals[n].spectrum.eigenvalues - ref.spectrum.eigenvalues))
             for n in (10, 20, 40)}
    for err in (err_x, err_l):
        for n in (10, 20):
            order = math.log2(err[n] / err[2 * n])
            assert 3.5 < order < 4.5, (err, order)
    assert err_x[40] < 1e-6 and err_l[40] < 1e-6


def test_eigenvalues_agree_with_finite_differences_of_the_scipy_integrator(gait):
    """At the default N = 40 the moduli of the exact eigenvalues agree to 1e-6 with those
    of a central-difference Jacobian of the event-detecting DOP853 stride map (rtol 1e-12),
    computed here with its own steps."""
    sim = Simulator(P, D)
    x = gait.fixed_point
    J = np.empty((4, 4))
    for j in range(4):
        h = 1e-5 * (x[0] if j == 0 else max(1.0, abs(x[j])))
        e = np.zeros(4)
        e[j] = h
        J[:, j] = (section_map(sim, x + e)[0] - section_map(sim, x - e)[0]) / (2 * h)
    fd = np.sort(np.abs(np.linalg.eigvals(J)))
    exact = np.sort(np.abs(gait.spectrum.eigenvalues))
    np.testing.assert_allclose(fd, exact, rtol=0, atol=1e-6)


def test_liftoff_is_the_first_root_not_the_later_one(gait):
    """Continue the left stance past liftoff with no events (scipy, the model's rhs,
    restarting at the kink pi/Omega) and find the roots of the hind-leg force F_3(tau).

    F_3 crosses zero downwards at tau_1, turns negative (the leg would pull) and comes back
    through zero at a later root tau_2 beyond pi/Omega: a spurious solution of the guard
    equation F_3(T) = 0.  docs/design.md places it near 0.053 s; we find it at about 0.0528 s.
    The event-detecting simulator and the NLP both give tau_1."""
    mdl, p = model(P), LAYOUT.pack(P, D)
    s0 = gait.touchdown_state()
    td = s0[:3]
    rhs = lambda t, s: np.asarray(mdl.rhs(s, t, td, 1.0, p)).ravel()
    first = solve_ivp(rhs, (0.0, HALF), s0, method="DOP853", rtol=RTOL, atol=ATOL,
                      dense_output=True)
    second = solve_ivp(rhs, (HALF, 1.3 * HALF), first.y[:, -1], method="DOP853", rtol=RTOL,
                       atol=ATOL, dense_output=True)

    def force(t, leg=2):
        s = first.sol(t) if t <= HALF else second.sol(t)
        return float(mdl.forces(s, t, td, 1.0, p)[leg])

    ts = np.linspace(1e-4, 1.3 * HALF, 1301)
    f3 = np.array([force(t) for t in ts])
    flips = np.nonzero(np.sign(f3[:-1]) != np.sign(f3[1:]))[0]
    roots = [brentq(force, ts[k], ts[k + 1], xtol=1e-15) for k in flips]
    assert len(roots) == 2, roots
    tau1, tau2 = roots
    assert f3[flips[0]] > 0 > f3[flips[1]]            # down, then back up
    assert tau1 < HALF < tau2 and abs(tau2 - 0.054) < 0.002
    assert force(0.5 * (tau1 + tau2)) < 0             # tension between the roots
    # the other legs stay in compression up to tau_1
    assert min(force(t, leg) for t in ts[ts < tau1] for leg in (0, 1)) > 0
    stance = Simulator(P, D).stance(s0, +1)
    assert stance.liftoff_leg == 3
    assert abs(stance.duration - tau1) < 1e-9
    assert abs(gait.stance_durations[0] - tau1) < 1e-8  # RK4, N = 40


def test_seed_near_the_spurious_root_is_not_returned():
    """A stance-duration seed of 0.054 s (past pi/Omega, near the spurious root) puts a
    node at the kink and asks for F_3(T) = 0 with F_i >= 0 on the whole stance.  Since F_3
    is negative between the two roots no such stance exists near the seed: Ipopt reports
    the hind-leg problem infeasible and solve_gait returns a failure, not the spurious
    root.  (It does not recover the first root from this seed.)"""
    g = solve_gait(P, D, SolverOptions(max_attempts=1), initial_durations=[0.054])
    assert not g.success
    first = g.solver["attempts"][0]
    assert first["lift_legs"] == [3, 6] and first["kinks"] == [True]
    assert first["status"] == "Infeasible_Problem_Detected"


@pytest.mark.slow
def test_seed_near_the_spurious_root_fails_with_every_leg():
    """With the default attempts solve_gait also tries the front and middle legs as the
    lifting leg from the same seed; none gives a gait (and so none gives the spurious
    root): the result is a reported failure."""
    g = solve_gait(P, D, initial_durations=[0.054])
    assert not g.success and g.status in (GaitStatus.NO_CONVERGENCE, GaitStatus.ITERATION_LIMIT)
    assert [a["lift_legs"] for a in g.solver["attempts"]] == [[3, 6], [1, 4], [2, 5]]


def test_full_and_symmetric_formulations_agree(gait):
    """The full-stride formulation (left and right stances free, theta0 = 0 gauge) finds the
    same straight gait as the symmetric half stride: equal (v, delta, omega), durations,
    mean speed and eigenvalues to 1e-8, no heading change, verified."""
    full = solve_gait(P, D, formulation="full")
    assert full.success and not full.symmetric, full.message
    assert full.verification["passed"]
    np.testing.assert_allclose(full.fixed_point[[0, 1, 3]], gait.fixed_point[[0, 1, 3]],
                               rtol=0, atol=1e-8)
    assert full.fixed_point[2] == 0.0
    np.testing.assert_allclose(full.stance_durations, gait.stance_durations, rtol=0, atol=1e-8)
    np.testing.assert_allclose(full.spectrum.eigenvalues, gait.spectrum.eigenvalues,
                               rtol=0, atol=1e-8)
    assert abs(full.mean_speed - gait.mean_speed) < 1e-8
    assert abs(full.delta_theta) < 1e-8
    assert full.liftoff_legs == gait.liftoff_legs
