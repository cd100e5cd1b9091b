"""Period-k orbits (hexopt.analysis.multistride) and the study between the circling families.

Checks: a period-1 "orbit" solved by the multi-stride code is the straight gait of the
symmetric formulation (a different transcription and a different Jacobian route); the
period-3 orbit that protocol I's simulation settles to at V_des = 0.16 m/s is verified by
the event simulation, has the unit heading eigenvalue, and its six stances are two mirror
images of the same three (legs l <-> l + 3, equal durations), as the reflection symmetry of
the model allows; the force of the lifting leg integrated through pi/Omega agrees with the
event simulator's liftoff time.
"""

import math

import numpy as np
import pytest

from hexopt.analysis.gait import SolverOptions, solve_gait
from hexopt.analysis.multistride import solve_orbit
from hexopt.params import Design, Params
from hexopt.sim.simulator import Simulator, section_to_state
from hexopt.analysis.circling_search import force_past_kink, long_run

P = Params()


def test_period_one_orbit_is_the_straight_gait():
    d = Design(0.25, 10.0)
    g = solve_gait(P, d)
    s0 = section_to_state(g.fixed_point)
    o = solve_orbit(P, d, s0, list(g.stance_durations), list(g.liftoff_legs))
    assert o.success, o.message
    assert np.max(np.abs(o.section_states[0][[0, 1, 3]] - g.fixed_point[[0, 1, 3]])) < 1e-9
    assert np.max(np.abs(o.durations - g.stance_durations)) < 1e-11
    lam_gait = np.sort_complex(g.spectrum.eigenvalues)
    lam_orbit = np.sort_complex(o.spectrum.eigenvalues)
    assert np.max(np.abs(lam_gait - lam_orbit)) < 1e-8
    assert abs(o.delta_theta) < 1e-10


@pytest.fixture(scope="module")
def period3():
    """The orbit protocol I's straight gait at 0.16 m/s falls onto when kicked."""
    d = Design(0.16, 10.0)
    g = solve_gait(P, d)
    x = g.fixed_point.copy()
    x[3] += 0.05
    run = long_run(P, d, x, 3000)
    return d, run


def test_kicked_gait_settles_to_a_verified_period_3_orbit(period3):
    d, run = period3
    assert run["period"] == 3
    last = run["last_stances"]
    o = solve_orbit(P, d, last[0].s0, [s.duration for s in last], [s.liftoff_leg for s in last],
                    SolverOptions(intervals=80))
    assert o.success, o.message
    assert o.verification["return_error"] < 1e-6
    assert o.verification["jacobian_fd_error"] < 1e-3
    lam = o.spectrum.eigenvalues
    assert abs(lam[o.spectrum.trivial] - 1.0) < 1e-8        # heading invariance
    assert o.spectrum.spectral_radius < 1.0                 # it is an attractor
    half = math.pi / d.omega
    assert np.max(o.durations) > 1.5 * half                 # one stance runs past the kink
    # the second three stances mirror the first three
    assert np.max(np.abs(o.durations[:3] - o.durations[3:])) < 1e-9
    legs = o.liftoff_legs
    assert all((a - 1) % 3 == (b - 1) % 3 and (a <= 3) != (b <= 3) for a, b in zip(legs[:3], legs[3:]))
    assert abs(o.delta_theta) < 1e-9                        # so it does not turn


def test_force_past_kink_matches_the_event_simulation():
    """A stance from the preferred gait, integrated through pi/Omega without events: the
    first zero of the lifting leg's force is where the event simulator lifts it off."""
    d = Design(0.25, 10.0)
    g = solve_gait(P, d)
    s0 = section_to_state(g.fixed_point)
    half = math.pi / d.omega
    f = force_past_kink(P, d, s0, 1, g.liftoff_legs[0], span=(0.5, 2.2), n=3401)
    t, F = np.array(f["t_over_half"]), np.array(f["force_N"])
    first_zero = t[np.argmax(F <= 0)]
    st = Simulator(P, d).stance(s0, 1)
    assert abs(first_zero - st.duration / half) < 1e-3    # sampling step 5e-4
    assert f["force_at_kink_N"] < 0 and f["rises_after_kink"]
    assert f["next_liftoff_over_half"] > 1.5


def test_kicked_protocol3_gait_settles_onto_mirror_circling_gaits():
    """Protocol III at 0.35 m/s (13 Hz): the straight gait has a real eigenvalue above 1;
    the kicked gait settles onto a period-1 circling gait with front/middle liftoff legs.
    Solved from that stride and from its reflection, the two gaits must be mirror images:
    opposite heading changes, equal spectral radii (conjugate maps), mirrored legs."""
    from hexopt.analysis.circling_search import circling_from_simulation, real_eigenvalue_above_1
    d = Design(0.35, 13.0)
    g = solve_gait(P, d)
    assert real_eigenvalue_above_1(g.to_dict())
    res = circling_from_simulation(P, d, g.fixed_point, SolverOptions())
    assert res["record"].period == 1
    assert len(res["gaits"]) == 2, res["record"].message
    a, b = res["gaits"]
    assert a.success and b.success
    assert abs(a.delta_theta) > 0.01
    assert abs(a.delta_theta + b.delta_theta) < 1e-8
    assert abs(a.spectral_radius - b.spectral_radius) < 1e-8
    assert [a.liftoff_legs[1] - 3, a.liftoff_legs[0] + 3] == list(b.liftoff_legs)
