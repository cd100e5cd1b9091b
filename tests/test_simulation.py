"""The hybrid simulator and ``simulate_gait`` against closed forms, invariants and an
independent integration.

Independent checks here integrate the model's right-hand side with their own
``solve_ivp`` calls and find force roots on their own grids; expected values come from the
paper's equations (1) and (9) or from docs/design.md, never from the code under test.
"""

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

from hexopt.analysis.gait import SolverOptions, solve_gait
from hexopt.errors import ParameterError
from hexopt.model.dynamics import mirror_state, model
from hexopt.params import LAYOUT, Design, Params
from hexopt.sim.simulator import Simulator, design_touchdown_state
from hexopt.app.simulate import (run_simulate, save_trajectory,
                                     simulate_gait, trajectory_columns)

M, V, OMEGA = 0.0025, 0.25, 20 * math.pi
HALF = math.pi / OMEGA
AX = np.array([0.0051, -0.0051, 0.0032])  # Table 1, legs 1-3
AY = np.array([-0.0049, -0.0040, 0.0049])
CY = np.array([1, 2, 1])
DESIGN = Design(V_des=V, f_hz=10.0)


@pytest.fixture(scope="module")
def gait():
    g = solve_gait(Params(), DESIGN, SolverOptions(verify=False))
    assert g.success
    return g


def assert_close_scaled(got, want, scale, tol):
    """max |got - want| / scale per column below ``tol`` (scale: per-column magnitude)."""
    err = np.max(np.abs(np.asarray(got) - np.asarray(want)) / scale, axis=0)
    assert np.all(err < tol), f"scaled errors per column {err}"


def integrate_stance(params, design, s0, sigma, t_end, n=20001):
    """Independent integration of one stance (no events) to ``t_end``, split at the kink.

    Returns the stance times (n,), states (n, 6) and axial forces (n, 3).
    """
    mdl, p = model(params), LAYOUT.pack(params, design)
    td = np.asarray(s0[:3], float)
    rhs = lambda t, s: np.asarray(mdl.rhs(s, t, td, sigma, p)).ravel()
    half = math.pi / design.omega
    pieces, s, t0 = [], np.asarray(s0, float), 0.0
    for t1 in (half, t_end) if t_end > half else (t_end,):
        sol = solve_ivp(rhs, (t0, t1), s, method="Radau", rtol=1e-11, atol=1e-14, dense_output=True)
        pieces.append((t0, t1, sol.sol))
        s, t0 = sol.y[:, -1], t1
    ts = np.linspace(0.0, t_end, n)
    S = np.empty((n, 6))
    for lo, hi, f in pieces:
        sel = (ts >= lo) & (ts <= hi)
        S[sel] = f(ts[sel]).T
    force = lambda t, st: np.asarray(mdl.forces(st, t, td, sigma, p)).ravel()
    F = np.array([force(t, st) for t, st in zip(ts, S)])
    state_at = lambda t: next(f(t) for lo, hi, f in pieces if lo <= t <= hi)
    return ts, S, F, lambda t, j: force(t, state_at(t))[j]


# --- closed forms ----------------------------------------------------------------------

def test_large_inertia_gives_design_path_and_eq1_forces():
    """Sect. 3.1: with a very large I the simulated COM path is the design path of eq. (9)."""
    params = Params(I=1e3)
    res = simulate_gait(params, DESIGN, strides=2, samples=101)
    assert res.success
    np.testing.assert_allclose(res.durations, HALF, rtol=1e-9)  # every stance ends at the kink
    t = res.t
    x9 = -AX.sum() / (M * OMEGA ** 2) * np.sin(OMEGA * t)  # eq. (9): sum of A_ix is A_3x
    y9 = -AY[1] / (4 * M * OMEGA ** 2) * np.sin(2 * OMEGA * t) + V * t
    np.testing.assert_allclose(res.state[:, 0], x9, rtol=0, atol=1e-8 * np.abs(x9).max())
    np.testing.assert_allclose(res.state[:, 1], y9, rtol=0, atol=1e-8 * np.abs(y9).max())
    assert np.abs(res.state[:, 2]).max() < 1e-9  # no yaw to speak of
    # eq. (1) on the stance clock: legs 1-3 with Table 1, legs 4-6 with A_x mirrored
    scale = np.abs(np.r_[AX, AY]).max()
    for k in range(len(res.durations)):
        rows = res.stance == k
        tau = res.tau[rows]
        cols = slice(0, 3) if res.sigma[k] > 0 else slice(3, 6)
        fx = res.sigma[k] * AX[None, :] * np.sin(OMEGA * tau)[:, None]
        fy = AY[None, :] * np.sin(CY[None, :] * OMEGA * tau[:, None])
        np.testing.assert_allclose(res.Fx[rows, cols], fx, rtol=0, atol=1e-8 * scale)
        np.testing.assert_allclose(res.Fy[rows, cols], fy, rtol=0, atol=1e-8 * scale)
        other = slice(3, 6) if res.sigma[k] > 0 else slice(0, 3)
        assert np.all(np.isnan(res.F[rows, other]))  # swing legs carry no force


# --- invariants ------------------------------------------------------------------------

S_GENERIC = np.array([0.002, -0.001, 0.08, -0.012, 0.27, 1.3])


def test_mirror_symmetry_of_left_and_right_stance():
    sim = Simulator(Params(), DESIGN)
    left = sim.stance(S_GENERIC, 1, samples=60)
    right = sim.stance(mirror_state(S_GENERIC), -1, samples=60)
    assert right.liftoff_leg == left.liftoff_leg + 3
    assert abs(right.duration - left.duration) < 1e-12
    mirrored = np.array([mirror_state(s) for s in left.s])
    scale = np.abs(left.s).max(axis=0)
    assert_close_scaled(right.s, mirrored, scale, 1e-10)


@pytest.mark.parametrize("alpha, shift", [(0.7, (0.3, -0.2)), (-2.5, (-1.0, 4.0))])
def test_rotation_and_translation_invariance(alpha, shift):
    sim = Simulator(Params(), DESIGN)
    c, s = math.cos(alpha), math.sin(alpha)
    R = np.array([[c, -s], [s, c]])

    def move(state):
        out = np.array(state, float)
        out[:2] = R @ state[:2] + shift
        out[2] = state[2] + alpha
        out[3:5] = R @ state[3:5]
        return out

    ref = sim.stance(S_GENERIC, 1, samples=60)
    moved = sim.stance(move(S_GENERIC), 1, samples=60)
    assert moved.liftoff_leg == ref.liftoff_leg
    assert abs(moved.duration - ref.duration) < 1e-11
    want = np.array([move(st) for st in ref.s])
    scale = np.maximum(np.abs(want).max(axis=0), np.abs(ref.s).max(axis=0))
    assert_close_scaled(moved.s, want, scale, 1e-10)


# --- liftoff ---------------------------------------------------------------------------

def downward_roots(ts, f):
    i = np.flatnonzero((f[:-1] > 0) & (f[1:] <= 0))
    return ts[i]


def test_liftoff_is_the_first_crossing_not_a_later_root(gait):
    """At the preferred gait F_3 crosses zero at ~0.0472 s, comes back, and has later roots."""
    s0 = gait.touchdown_state()
    ts, _, F, force_at = integrate_stance(Params(), DESIGN, s0, 1, 0.1)
    down = downward_roots(ts[1:], F[1:, 2])
    up = ts[1:][np.flatnonzero((F[1:-1, 2] <= 0) & (F[2:, 2] > 0)) + 1]
    first = brentq(lambda t: force_at(t, 2), down[0] - 1e-5, down[0] + 1e-5, xtol=1e-14)
    print(f"\nhind-leg force roots: down {down}, up {up}; first {first:.6f} s")
    assert abs(first - 0.0472) < 5e-4          # docs/design.md: a little before pi/Omega
    assert len(up) >= 1 and up[0] > first      # F_3 comes back up (a spurious root of F_3 = 0)
    assert len(down) >= 2 and down[1] > up[0]  # and crosses downward again later
    # no leg of the tripod reaches zero before the first crossing
    before = (ts > 1e-6) & (ts < first - 1e-6)
    assert F[before].min() > 0
    st = Simulator(Params(), DESIGN).stance(s0, 1)
    assert st.liftoff_leg == 3
    assert abs(st.duration - first) < 1e-8


def test_design_touchdown_stance_outlasts_the_kink():
    """From the design touchdown state, all forces stay positive past pi/Omega; leg 3 lifts later."""
    params = Params()
    s0 = design_touchdown_state(params, DESIGN)
    st = Simulator(params, DESIGN).stance(s0, 1)
    ts, _, F, force_at = integrate_stance(params, DESIGN, s0, 1, st.duration + 2e-3)
    before = (ts > 1e-6) & (ts < st.duration - 1e-6)
    assert F[before].min() > 0                              # positive on a fine grid
    assert F[np.argmin(abs(ts - HALF))].min() > 1e-4        # clearly positive at the kink
    root = brentq(lambda t: force_at(t, 2), st.duration - 1e-4, st.duration + 1e-4, xtol=1e-14)
    assert st.liftoff_leg == 3 and abs(st.duration - root) < 1e-8
    assert st.duration > HALF


# --- simulate_gait ---------------------------------------------------------------------

@pytest.fixture(scope="module")
def run(gait):
    return simulate_gait(Params(), DESIGN, s0=gait.touchdown_state(), strides=2, samples=1001)


def test_outputs_agree_with_the_integrated_motion(run):
    """Leg forces and moments from model.outputs drive the simulated state: m a = sum F, I alpha = M."""
    params = Params()
    assert run.success and run.strides == 2
    for k in range(len(run.durations)):
        rows = np.flatnonzero(run.stance == k)
        t, s = run.t[rows], run.state[rows]
        acc = np.gradient(s[:, 3:6], t, axis=0, edge_order=2)[2:-2]
        fx, fy = np.nansum(run.Fx[rows], 1)[2:-2], np.nansum(run.Fy[rows], 1)[2:-2]
        Mz = run.M[rows][2:-2]
        np.testing.assert_allclose(acc[:, 0], fx / params.m, rtol=0, atol=1e-4 * np.abs(fx / params.m).max())
        np.testing.assert_allclose(acc[:, 1], fy / params.m, rtol=0, atol=1e-4 * np.abs(fy / params.m).max())
        np.testing.assert_allclose(acc[:, 2], Mz / params.I, rtol=0, atol=1e-4 * np.abs(Mz / params.I).max())
        cols = slice(0, 3) if run.sigma[k] > 0 else slice(3, 6)
        F = run.F[rows, cols]
        np.testing.assert_allclose(np.hypot(run.Fx[rows, cols], run.Fy[rows, cols]), np.abs(F), atol=1e-15)
        leg = run.liftoff_legs[k] - 1
        assert abs(run.F[rows[-1], leg]) < 1e-12  # the event: the lifting leg's force is zero
        assert run.F[rows[1:-1], cols].min() > 0
    speed = np.hypot(run.state[:, 3], run.state[:, 4])
    np.testing.assert_allclose(np.hypot(run.V_e1, run.V_e2), speed, rtol=1e-14)


def test_steady_gait_returns_to_its_fixed_point(run, gait):
    sec = run.section_states()
    np.testing.assert_allclose(sec[-1][[0, 1, 3]], gait.fixed_point[[0, 1, 3]], atol=1e-7)
    assert list(run.liftoff_legs) == [3, 6, 3, 6]
    # the paper's mean speed at the preferred gait, 0.26 m/s (Sect. 3.1), to its two digits
    assert abs(run.mean_speed() - 0.26) < 0.01


def test_perturbation_doubles_one_touchdown_condition(gait):
    s0 = gait.touchdown_state()
    ref = simulate_gait(Params(), DESIGN, s0=s0, strides=2, samples=5)
    for var, j in (("theta", 2), ("xdot", 3), ("ydot", 4), ("thetadot", 5)):
        res = simulate_gait(Params(), DESIGN, s0=s0, strides=2, samples=5,
                            perturbation={"stride": 1, "variable": var, "factor": 2.0})
        want = ref.touchdown_states[2].copy()
        want[j] *= 2.0
        np.testing.assert_array_equal(res.touchdown_states[2], want)
        i = res.perturbation_index
        np.testing.assert_array_equal(res.state[:i], ref.state[:i])  # untouched before it
        np.testing.assert_array_equal(res.state[i], want)
        assert res.t[i] == ref.touchdown_times[2]


@pytest.mark.parametrize("bad", [{"stride": 0, "variable": "y"}, {"stride": -1, "variable": "theta"},
                                 {"stride": 5, "variable": "theta"}])
def test_bad_perturbation_is_named(bad):
    with pytest.raises(ParameterError) as err:
        simulate_gait(Params(), DESIGN, strides=2, samples=5, perturbation=bad)
    assert err.value.name.startswith("perturbation.")


def test_save_trajectory_round_trip(run, tmp_path):
    npz, csv = save_trajectory(run, tmp_path / "traj.npz")
    data = np.load(npz)
    np.testing.assert_array_equal(data["t"], run.t)
    np.testing.assert_array_equal(data["F"], run.F)
    np.testing.assert_array_equal(data["liftoff_legs"], run.liftoff_legs)
    header = csv.read_text().splitlines()[0].split(",")
    assert header[:4] == ["t [s]", "stance [-]", "tau [s]", "x [m]"]
    assert "F1 [N]" in header and "M_com6 [N m]" in header and "V_e2 [m/s]" in header
    assert len(header) == len(trajectory_columns())
    table = np.genfromtxt(csv, delimiter=",", skip_header=1)
    assert table.shape == (len(run.t), len(header))
    np.testing.assert_array_equal(table[:, header.index("ydot [m/s]")], run.state[:, 4])
    np.testing.assert_array_equal(np.isnan(table[:, header.index("F4 [N]")]), np.isnan(run.F[:, 3]))


def test_run_simulate_writes_its_files(tmp_path):
    from pathlib import Path

    from hexopt.app.problem import load_problem

    root = Path(__file__).resolve().parents[1]
    problem = load_problem(root / "problems" / "preferred.yaml",
                           ["analysis.verify=false",
                            "simulate.perturbation={stride: 1, variable: xdot, factor: 2.0}"])
    summary = run_simulate(problem, tmp_path, strides=3, progress=False)
    for name in ("trajectory.npz", "trajectory.csv", "simulation.json", "trajectory.png",
                 "perturbation.png"):
        assert (tmp_path / name).is_file(), name
    assert summary["start"].startswith("fixed point")
    assert summary["strides"] == 3
    assert [s["liftoff_leg"] for s in summary["first_stances"][:2]] == [3, 6]


@pytest.mark.slow
def test_paper_figures(tmp_path):
    from hexopt.paper.simulation_figures import paper_figures

    facts = paper_figures(tmp_path, perturb_strides=10)
    for name in ("fig05_design_path.png", "fig06_inputs.png", "fig07_steady_gait.png",
                 "fig09_perturb_theta.png", "fig10_perturb_xdot.png", "simulation_facts.json"):
        assert (tmp_path / name).is_file(), name
    first = facts["design_touchdown"]
    assert first["first_liftoff_leg"] == 3 and first["first_stance_duration_s"] > HALF
    assert min(first["at_kink"]["forces_N"]) > 0
