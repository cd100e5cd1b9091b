"""The replay's spectral Jacobian (:func:`hexopt.design.actuation.recheck.spectral_jacobian`)
on maps whose Jacobian is known in closed form.

Each map is an analytic stand-in for the stride map with the two defects the step choice
must survive: deterministic noise of ~2e-9 (the liftoff event's, measured on the replay)
and a corner past which another leg lifts and the map's slope changes.
"""

from __future__ import annotations

import numpy as np
import pytest

from hexopt.design.actuation.recheck import spectral_jacobian

X0 = np.array([0.25, 0.01, 1.5])  # (v m/s, delta rad, omega rad/s): a gait's section
A = np.array([[0.05, 0.30, -0.02],
              [-1.10, 0.04, 0.25],
              [2.00, -0.90, 0.03]])  # small eigenvalues (~0.1) from large entries, as at an optimum
NOISE = 2e-9


def _noise(x):
    """Reproducible noise of amplitude ``NOISE``, uncorrelated between nearby points."""
    seed = int(abs(hash(tuple(np.round(x, 15)))) % (2**32))
    return NOISE * np.random.default_rng(seed).uniform(-1, 1, 3)


class _Map:
    """G(x) = x0 + A (x - x0) + a quadratic term + noise, a fixed point at x0; beyond
    ``corner`` in v (relative to x0) another leg lifts and G's v column changes slope."""

    def __init__(self, symmetric, corner=None, quad=0.5):
        self.symmetric, self.corner, self.quad = symmetric, corner, quad

    def _g(self, x):
        dx = x - X0
        g = X0 + A @ dx + self.quad * np.array([dx[0] * dx[2], dx[1] ** 2, dx[0] ** 2])
        legs = 0
        if self.corner is not None and dx[0] > self.corner:
            g = g + 5.0 * (dx[0] - self.corner) * np.array([1.0, -1.0, 2.0])
            legs = 1
        return g + _noise(x), legs

    def half_map_legs(self, x):
        g, legs = self._g(x)
        return g, (legs,)

    def full_map_legs(self, x):
        g, legs = self._g(x)
        return g, (legs, 0)


def _fixed_step_jacobian(m, rel):
    """One step for every column: what the replay did before the step choice."""
    D = np.zeros((3, 3))
    for i in range(3):
        h = rel * max(abs(X0[i]), 1e-2)
        e = np.zeros(3)
        e[i] = h
        D[:, i] = (m.half_map_legs(X0 + e)[0] - m.half_map_legs(X0 - e)[0]) / (2 * h)
    return D


def test_symmetric_map_gives_the_square_of_the_half_map_jacobian():
    out = spectral_jacobian(_Map(symmetric=True), X0)
    # at x0 the exact full-stride Jacobian is A @ A; the chosen steps leave noise/h + O(h^2)
    np.testing.assert_allclose(out["J"], A @ A, rtol=0, atol=2e-4)
    assert all(np.isfinite(out["errors"]))
    lam = np.sort(np.abs(np.linalg.eigvals(out["J"])))
    np.testing.assert_allclose(lam, np.sort(np.abs(np.linalg.eigvals(A @ A))), atol=2e-4)


def test_asymmetric_map_is_differenced_directly():
    out = spectral_jacobian(_Map(symmetric=False), X0)
    np.testing.assert_allclose(out["J"], A, rtol=0, atol=1e-4)


def test_noise_pushes_the_delta_column_past_the_smallest_step():
    """delta ~0.01 rad: the smallest relative step is 1e-6 rad, where 2e-9 of noise is an
    error of ~1e-3 in the column; the chosen step must be larger and more accurate."""
    m = _Map(symmetric=True, quad=0.0)  # linear: only the noise is an error
    out = spectral_jacobian(m, X0)
    assert out["steps"][1] > 1e-6
    err_chosen = np.abs(out["J"] - A @ A).max()
    fixed = _fixed_step_jacobian(m, 1e-4)
    err_fixed = np.abs(fixed @ fixed - A @ A).max()
    assert err_chosen < err_fixed


def test_no_step_crosses_the_corner():
    """A corner 1e-4 m/s above the gait in v (relative 4e-4): steps of 1e-3 and 3e-3
    relative cross it and see the other slope; the v column must come from a smaller one."""
    m = _Map(symmetric=True, corner=1e-4)
    out = spectral_jacobian(m, X0)
    assert out["steps"][0] <= 3e-4 * X0[0] * (1 + 1e-12)
    np.testing.assert_allclose(out["J"], A @ A, rtol=0, atol=2e-4)


@pytest.mark.parametrize("steps", [(1e-3,), (3e-3, 1e-2)])
def test_few_steps_still_give_a_jacobian(steps):
    out = spectral_jacobian(_Map(symmetric=True, quad=0.0), X0, steps=steps)
    # the delta column's step is 1e-5 rad or more: noise/h <= 2e-4 per entry of DG, and
    # DG^2 roughly doubles it with A's row sums (~3)
    np.testing.assert_allclose(out["J"], A @ A, rtol=0, atol=1.5e-3)
    # a linear map: every step agrees with the next, and the tie goes to the smaller one
    assert out["steps"] == [pytest.approx(min(steps) * max(abs(x), 1e-2)) for x in X0]
    assert all(np.isnan(out["errors"])) == (len(steps) == 1)
