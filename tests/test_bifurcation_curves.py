"""Test functions of the bifurcation curves and their derivatives.

Checks: the three test functions equal their expressions in the eigenvalues (numpy) on
random matrices and vanish on matrices built with a multiplier -1, +1 or a unit-modulus
pair; at a pitchfork located by the column's Brent root, det(B + I) ~ 0 and numpy finds
mu = -1 twice in DR (the trivial heading one and the critical one); the CasADi gradients
agree with central differences.
"""

import numpy as np
import pytest

from hexopt.analysis.bifurcation_curves import KINDS, seed_kind, tau_function, tau_values
from hexopt.analysis.gait import SolverOptions, solve_gait
from hexopt.model.dynamics import model
from hexopt.params import LAYOUT, Params
from hexopt.plots.region import boundary_runs
from hexopt.paper.region import region_design, stability_region

P = Params()
RNG = np.random.default_rng(7)


def _with_multipliers(mu):
    """A real 3x3 matrix with eigenvalues ``mu`` (a conjugate pair first, or three reals)."""
    mu = np.asarray(mu, complex)
    if abs(mu[0].imag) > 0:
        a, b = mu[0].real, mu[0].imag
        D = np.array([[a, -b, 0], [b, a, 0], [0, 0, mu[2].real]])
    else:
        D = np.diag(mu.real)
    Q = RNG.normal(size=(3, 3))
    return Q @ D @ np.linalg.inv(Q)


def test_test_values_are_the_eigenvalue_products():
    for _ in range(20):
        B = RNG.normal(size=(3, 3))
        mu = np.linalg.eigvals(B)
        pairs = [(0, 1), (0, 2), (1, 2)]
        expected = [np.prod(1 + mu).real, np.prod(mu - 1).real,
                    np.prod([1 - mu[i] * mu[j] for i, j in pairs]).real]
        assert np.allclose(tau_values(B), expected, rtol=1e-10, atol=1e-12)
        assert tau_values(B)[0] == pytest.approx(np.linalg.det(B + np.eye(3)), rel=1e-10, abs=1e-12)
        assert tau_values(B)[1] == pytest.approx(np.linalg.det(B - np.eye(3)), rel=1e-10, abs=1e-12)


@pytest.mark.parametrize("mu, kind", [([-1.0, 0.4, -0.2], "pitchfork"), ([1.0, 0.3, 0.5], "fold"),
                                      ([np.exp(0.7j), np.exp(-0.7j), 0.3], "neimark-sacker"),
                                      ([1j, -1j, -0.6], "neimark-sacker")])
def test_test_value_vanishes_at_its_bifurcation(mu, kind):
    tau = tau_values(_with_multipliers(mu))
    i = KINDS.index(kind)
    assert abs(tau[i]) < 1e-10
    assert all(abs(t) > 1e-3 for j, t in enumerate(tau) if j != i)
    assert seed_kind(mu) == kind


@pytest.fixture(scope="module")
def pitchfork():
    """The column root of the upper (pitchfork) boundary at 0.25 m/s, solved again."""
    res = stability_region(P, [0.25], [10.5, 11.0], progress=False, continuation=False)
    b, = res.boundary
    g = solve_gait(P, region_design(P, 0.25, b["f_hz"]), SolverOptions())
    assert g.success and abs(g.spectral_radius - 1.0) < 1e-8
    z = np.r_[g.touchdown_state()[2:], g.stance_durations[0]]
    e = np.eye(3)[g.liftoff_legs[0] - 1]
    return g, z, LAYOUT.pack(P, g.design), e


def test_pitchfork_test_function_vanishes_at_brent_root(pitchfork):
    g, z, p, e = pitchfork
    fn = tau_function(model(P), g.grids[0])
    tau, _, _, DR = (np.asarray(a) for a in fn(z, p, e))
    assert abs(tau[0, 0]) < 1e-7  # det(B + I); |d tau / d f| ~ 1 per Hz
    assert abs(tau[1, 0]) > 0.1 and abs(tau[2, 0]) > 0.1
    mu = np.linalg.eigvals(DR)
    assert np.sum(np.abs(mu + 1.0) < 1e-6) == 2  # the heading multiplier and the critical one
    assert np.max(np.abs(mu[np.abs(mu + 1.0) >= 1e-6])) < 1.0  # the others inside: rho = 1


def test_test_function_gradients_match_central_differences(pitchfork):
    g, z, p, e = pitchfork
    fn = tau_function(model(P), g.grids[0])
    _, tau_z, tau_p, _ = (np.asarray(a) for a in fn(z, p, e))
    for k, h in [(1, 1e-6), (2, 1e-6), (3, 1e-5), (4, 1e-8)]:
        dz = np.zeros(5)
        dz[k] = h
        fd = (np.asarray(fn(z + dz, p, e)[0]) - np.asarray(fn(z - dz, p, e)[0])).ravel() / (2 * h)
        assert np.allclose(tau_z[:, k], fd, rtol=1e-5, atol=1e-6 * np.abs(tau_z).max())
    for k, h in [(0, 1e-6), (1, 1e-4)]:  # V_des, Omega
        dp = np.zeros_like(p)
        dp[k] = h
        fd = (np.asarray(fn(z, p + dp, e)[0]) - np.asarray(fn(z, p - dp, e)[0])).ravel() / (2 * h)
        assert np.allclose(tau_p[:, k], fd, rtol=1e-5, atol=1e-6 * np.abs(tau_p).max())


def test_boundary_runs_share_end_points():
    curve = {"V_des": [0, 1, 2, 3, 4], "f_hz": [5, 6, 7, 8, 9],
             "on_boundary": [True, True, False, False, True]}
    runs = boundary_runs(curve)
    assert [r[0] for r in runs] == [True, False, True]
    assert [list(r[1]) for r in runs] == [[0, 1, 2], [2, 3, 4], [4]]
