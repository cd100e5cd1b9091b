"""Plausibility checks before a solve: the two ratios against hand computation from
Table 1, and the points of issue 14 that took minutes or "succeeded" meaninglessly."""

import math

import pytest

from hexopt.analysis.plausibility import Implausible, check_point
from hexopt.params import Design, Params

#: Table 1, typed from the paper: feet of legs 1-3 [m], amplitudes [N], mass [kg].
FEET = [(-0.011, 0.020), (0.013, 0.007), (-0.013, -0.010)]
AMPS = [(0.0051, -0.0049), (-0.0051, -0.0040), (0.0032, 0.0049)]
MASS = 0.0025


def test_the_ratios_at_the_preferred_gait():
    fig = check_point(Params(), Design(0.25, 10.0)).figures
    stance = 1 / (2 * 10.0)                                  # pi / Omega = half a stride
    leg = max(math.hypot(*b) for b in FEET)
    assert fig["stride_over_leg"] == pytest.approx(0.25 * stance / leg, rel=1e-12)
    impulse = stance * sum(math.hypot(*a) for a in AMPS)
    assert fig["relative_impulse"] == pytest.approx(impulse / (MASS * 0.25), rel=1e-12)


@pytest.mark.parametrize("V, f", [(0.1, 10.0), (0.6, 10.0), (0.6, 13.0), (0.6, 6.0), (0.1, 18.0)])
def test_every_speed_the_paper_studies_is_plausible(V, f):
    assert check_point(Params(), Design(V, f)).ok


@pytest.mark.parametrize("params, design, issue", [
    (Params(), Design(50.0, 10.0), Implausible.STRIDE_TOO_LONG),       # speeds=[50]
    (Params(), Design(0.25, 1e6), Implausible.IMPULSE_NEGLIGIBLE),     # frequency=1e6
    (Params(m=1000.0), Design(0.25, 10.0), Implausible.IMPULSE_NEGLIGIBLE),  # mass_kg=1000
])
def test_the_points_of_issue_14_are_implausible(params, design, issue):
    res = check_point(params, design)
    assert res.issue is issue and not res.ok
    assert "limit" in res.message and res.figures["stance_s"] == pytest.approx(
        math.pi / (2 * math.pi * design.f_hz), rel=1e-15)


def test_solve_gait_refuses_an_implausible_point_at_once():
    """No NLP is built or solved: the answer comes back in well under a second, with the
    status that says why and the numbers in the solver record."""
    import time

    from hexopt.analysis.gait import solve_gait
    from hexopt.results.records import GaitStatus
    t = time.perf_counter()
    g = solve_gait(Params(), Design(0.25, 1e6))
    assert time.perf_counter() - t < 0.5
    assert not g.success and g.status is GaitStatus.IMPLAUSIBLE
    assert g.solver["plausibility"]["relative_impulse"] < 1e-4
    assert g.record().to_dict()["status"] == "implausible"


def test_a_sweep_towards_implausible_speeds_fails_fast():
    """Issue 14: speeds [0.25, 5, 50] took 10 minutes (Ipopt at every intermediate speed
    the continuation tried).  Now the walk never starts towards a point without a gait."""
    import time

    from hexopt.analysis.continuation import next_point
    from hexopt.analysis.gait import SolverOptions, solve_gait
    from hexopt.results.records import GaitStatus
    start = solve_gait(Params(), Design(0.25, 10.0))
    t = time.perf_counter()
    for V in (5.0, 50.0):
        g = next_point(Params(), lambda v: Design(v, 10.0), V, SolverOptions(), start)
        assert g.status is GaitStatus.IMPLAUSIBLE
    assert time.perf_counter() - t < 1.0
