"""Long kicked runs of the circling search: the C stride loop and the early stop.

Checks: ``CompiledSimulator.run_arrays`` (all strides in one C call) reproduces the
stance-by-stance C simulation bit for bit; a run stopped early on a settled attracting
orbit (protocol III at 0.35 m/s: a period-1 circling gait; protocol I at 0.16 m/s: period
3, with STOP_EARLY_PERIODS widened) gives every number of the whole 3000-stride
simulation (``stop_early=False``) to stated tolerances, with far fewer strides
integrated; a run that never settles, or settles with a period not in
STOP_EARLY_PERIODS, is the whole simulation bit for bit; and a repelling orbit (the unstable straight gait itself,
which repeats to far below the settle tolerance at first) is never taken for settled.
"""

import numpy as np
import pytest

import hexopt.analysis.circling_search as cs
from hexopt.analysis.gait import solve_gait
from hexopt.params import Design, Params
from hexopt.sim.simulator import Simulator, section_to_state, state_to_section
from hexopt.sim.verify import compiled_simulator

P = Params()
STRIDES = 3000


@pytest.fixture(scope="module")
def kicked():
    """(design, kicked section state) of the two settling cases."""
    out = {}
    for name, d in (("period3", Design(0.16, 10.0)), ("circling", Design(0.35, 13.0))):
        g = solve_gait(P, d)
        assert g.success, g.message
        x = g.fixed_point.copy()
        x[3] += cs.KICK
        out[name] = (d, x, g)
    return out


def _fast(d):
    fast = compiled_simulator(Simulator(P, d))
    if fast is None:
        pytest.skip("no C compiler")
    return fast


def test_run_arrays_is_the_stance_by_stance_simulation(kicked):
    d, x, _ = kicked["period3"]
    fast = _fast(d)
    arr = fast.run_arrays(section_to_state(x), 25)
    s = section_to_state(x)
    for n in range(50):
        st = fast.stance(s, 1 if n % 2 == 0 else -1)
        assert np.array_equal(arr.touchdown_states[n], st.s0)
        assert arr.durations[n] == st.duration and arr.liftoff_legs[n] == st.liftoff_leg
        s = st.s1
    assert np.array_equal(arr.final_state, s)


@pytest.mark.parametrize("name, period", [("period3", 3), ("circling", 1)])
def test_early_stop_gives_the_whole_run(kicked, name, period, monkeypatch):
    d, x, _ = kicked[name]
    _fast(d)
    monkeypatch.setattr(cs, "STOP_EARLY_PERIODS", (1, 2, 3))
    whole = cs.long_run(P, d, x, STRIDES, stop_early=False)
    early = cs.long_run(P, d, x, STRIDES)
    assert whole["period"] == early["period"] == period
    assert early["simulated_strides"] < STRIDES / 3 and whole["simulated_strides"] == STRIDES
    for key in ("n_past_kink", "liftoff_patterns", "liftoff_legs", "strides"):
        assert early[key] == whole[key], key
    # the whole run wanders by its own rounding (positions grow to ~1e3 m): ~1e-11
    assert abs(early["mean_turn_rad_per_stride"] - whole["mean_turn_rad_per_stride"]) < 1e-11
    assert abs(early["max_abs_turn_rate_rad_per_stride"]
               - whole["max_abs_turn_rate_rad_per_stride"]) < 1e-9
    Xe, Xw = early["section_states"], whole["section_states"]
    assert Xe.shape == Xw.shape == (STRIDES, 4)
    assert np.max(np.abs(Xe[:, [0, 1, 3]] - Xw[:, [0, 1, 3]])) < 1e-9
    # the heading is extrapolated over up to 3000 strides of turning (~1e3 rad)
    assert np.max(np.abs(Xe[:, 2] - Xw[:, 2]) / np.maximum(1.0, np.abs(Xw[:, 2]))) < 1e-11
    assert np.max(np.abs(early["durations_over_half"] - whole["durations_over_half"])) < 1e-9
    le, lw = early["last_stances"], whole["last_stances"]
    assert [s.liftoff_leg for s in le] == [s.liftoff_leg for s in lw]
    assert max(abs(a.duration - b.duration) for a, b in zip(le, lw)) < 1e-11
    # the seed states of the orbit solves, up to the gauge (position and heading)
    for a, b in zip(le, lw):
        ya, yb = state_to_section(a.s0), state_to_section(b.s0)
        assert np.max(np.abs(ya[[0, 1, 3]] - yb[[0, 1, 3]])) < 1e-9


def test_a_run_that_does_not_settle_is_simulated_bit_for_bit(kicked, monkeypatch):
    d, x, _ = kicked["period3"]
    _fast(d)
    whole = cs.long_run(P, d, x, 400, stop_early=False)
    monkeypatch.setattr(cs, "SETTLE_RHO", 0.0)  # no orbit counts as attracting
    chunked = cs.long_run(P, d, x, 400)
    assert chunked["simulated_strides"] == 400
    assert np.array_equal(chunked["section_states"], whole["section_states"])
    assert np.array_equal(chunked["durations_over_half"], whole["durations_over_half"])
    assert chunked["mean_turn_rad_per_stride"] == whole["mean_turn_rad_per_stride"]


def test_a_repelling_orbit_is_not_taken_for_settled(kicked):
    """The straight gait of protocol III at 0.35 m/s has a real eigenvalue above 1.  From
    its own fixed point the first strides repeat to far below SETTLE_TOL, yet the orbit
    repels: the multiplier test must refuse it, and the run goes on."""
    d, _, g = kicked["circling"]
    assert g.spectral_radius > 1.0
    fast = _fast(d)
    x = _simulator_fixed_point(fast, g.fixed_point)
    arr = fast.run_arrays(section_to_state(x), 4)
    X = np.array([state_to_section(s) for s in arr.touchdown_states[0::2]])
    assert np.max(np.abs(X[-2:, [0, 1, 3]] - X[-3:-1, [0, 1, 3]])) < cs.SETTLE_TOL
    assert cs.settled_period(fast, X, arr) is None
    with_rho = cs.SETTLE_RHO
    try:  # with a bound above the gait's multipliers it would have stopped: the test bites
        cs.SETTLE_RHO = 1.1 * g.spectral_radius
        assert cs.settled_period(fast, X, arr) == 1
    finally:
        cs.SETTLE_RHO = with_rho


def _simulator_fixed_point(fast, x0):
    """Newton on the compiled simulator's own stride map in (v, delta, omega), from the
    transcription's fixed point (which is the simulator's to ~1e-9 only)."""
    idx = [0, 1, 3]

    def stride(x):
        return state_to_section(fast.run_arrays(section_to_state(x), 1).final_state)[idx]

    x = np.asarray(x0, float).copy()
    for _ in range(6):
        r = stride(x) - x[idx]
        J = np.empty((3, 3))
        for c, j in enumerate(idx):
            e = np.zeros(4)
            e[j] = 1e-7
            J[:, c] = (stride(x + e) - stride(x - e)) / 2e-7
        x[idx] -= np.linalg.solve(J - np.eye(3), r)
    return x


def test_a_period_3_orbit_is_simulated_to_the_end(kicked):
    """Only period-1 orbits stop early (STOP_EARLY_PERIODS): the period-3 run is the whole
    simulation bit for bit, so its orbit solve gets the seed it always had."""
    d, x, _ = kicked["period3"]
    _fast(d)
    whole = cs.long_run(P, d, x, STRIDES, stop_early=False)
    run = cs.long_run(P, d, x, STRIDES)
    assert run["period"] == 3 and run["simulated_strides"] == STRIDES
    assert np.array_equal(run["section_states"], whole["section_states"])
    assert [s.s0.tolist() for s in run["last_stances"]] == \
        [s.s0.tolist() for s in whole["last_stances"]]


def test_a_broken_down_run_stops_where_it_freezes():
    """Protocol IV at 0.50 m/s: the kicked motion freezes in stances of (numerically) zero
    length.  The run stops at the first chunk whose every stance is below SHRUNK pi/Omega,
    with no period and no mean turn; the whole 3000-stride simulation, run independently,
    is frozen the same way over its last strides and from the stopping point on, so the
    verdict (breaks down) is the one the whole run gives."""
    from pathlib import Path
    from hexopt.app.problem import load_problem
    problem = load_problem(Path(__file__).resolve().parents[1] / "problems" / "protocol4.yaml",
                           ["protocol.speeds=[0.5]"])
    d = problem.designs()[0]
    g = solve_gait(problem.params(), d)
    assert g.success, g.message
    _fast(d)
    x = g.fixed_point.copy()
    x[3] += cs.KICK
    early = cs.long_run(problem.params(), d, x, STRIDES)
    whole = cs.long_run(problem.params(), d, x, STRIDES, stop_early=False)
    n = early["simulated_strides"]
    assert early["broken_down"] and not whole["broken_down"]
    assert n < STRIDES / 10 and n % cs.CHUNK == 0
    assert early["period"] is None and early["mean_turn_rad_per_stride"] is None
    frozen = whole["durations_over_half"]
    assert frozen[n - cs.CHUNK:].max() < cs.SHRUNK  # frozen from the stop to the end
    assert frozen[:n - cs.CHUNK].max() >= cs.SHRUNK  # and not a chunk earlier
    np.testing.assert_array_equal(early["durations_over_half"], frozen[:n])
