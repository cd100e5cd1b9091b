"""Basins of attraction: the bisection boundary checked by the independent scipy simulator,
and the finite-time extents of small kicks against the linearisation (the eigenvalues).

With N = 8 strides and tolerance 1e-3 the preferred gait (rho = 0.8895) can only bring
kicks of a few 1e-3 back in time, so the boundary lies in the linear regime: there the
extent along a coordinate c is tol / min_{k <= N} d(B^k e_c), B the exact (v, delta, omega)
block of the stride map's Jacobian and d the scaled max-norm of the return criterion.
"""

import contextlib
import io
import json

import numpy as np
import pytest
import yaml

from hexopt import Design, Params
from hexopt.analysis.basin import (COORDINATES, BasinSpec, figure_kicks, gait_basin,
                                   strides_to_return)
from hexopt.analysis.gait import solve_gait
from hexopt.cli import main
from hexopt.sim.simulator import Simulator

N, TOL = 8, 1e-3


@pytest.fixture(scope="module")
def gait():
    g = solve_gait(Params(), Design(0.25, 10.0))
    assert g.success
    return g


@pytest.fixture(scope="module")
def basin(gait):
    spec = BasinSpec(strides=N, tolerance=TOL, max_kick={"v": 0.02, "delta": 0.05, "omega": 0.2},
                     bisection_steps=24, slices=())
    return gait_basin(gait, spec)


def _linear_extent(gait, c):
    red = [0, 1, 3]
    B = gait.spectrum.DP[np.ix_(red, red)]
    scale = np.array([gait.fixed_point[0], 1.0, 1.0])
    e = np.zeros(3)
    e[red.index(COORDINATES[c])] = 1.0
    norms, y = [], e
    for _ in range(N):
        y = B @ y
        norms.append(np.max(np.abs(y) / scale))
    return TOL / min(norms)


def test_extents_match_the_linearisation(gait, basin):
    for c in COORDINATES:
        lin = _linear_extent(gait, c)
        lo, hi = basin.extents[c]
        assert hi == pytest.approx(lin, rel=0.03), c
        assert -lo == pytest.approx(lin, rel=0.03), c


def test_bisection_boundary_holds_in_the_scipy_simulation(gait, basin):
    """Just inside the bracket the gait returns, just outside it does not, by solve_ivp."""
    ref = Simulator(gait.params, gait.design)       # scipy DOP853 with events
    for c in ("v", "omega"):
        for sign in ("minus", "plus"):
            inside, outside = basin.brackets[c][sign]
            assert outside is not None
            assert abs(outside - inside) < 1e-6 * abs(inside)
            assert strides_to_return(ref, gait.fixed_point, {c: inside * (1 - 1e-4)}, N, TOL) \
                is not None, (c, sign)
            assert strides_to_return(ref, gait.fixed_point, {c: outside * (1 + 1e-4)}, N, TOL) \
                is None, (c, sign)


def test_record_and_figure_kicks(gait, basin):
    rec = basin.record().to_dict()
    assert set(rec["extents"]) == set(COORDINATES)
    assert rec["extents"]["omega"]["plus"] == basin.extents["omega"][1]
    kicks = figure_kicks(gait)
    # doubling theta at fixed velocity turns the velocity heading relative to the body
    # by -theta*: an analytic consequence of delta = heading - theta
    assert kicks["Fig. 9 (theta x2)"]["delta"] == pytest.approx(-gait.fixed_point[2], abs=1e-15)
    assert kicks["Fig. 9 (theta x2)"]["v"] == 0.0
    assert kicks["Fig. 10 (xdot x2)"]["omega"] == 0.0


def test_solve_with_sensitivity_and_basin_writes_them(tmp_path, gait):
    """From the problem file to solution.json and the figures; the file's derivative of
    <v> by V_des against a central difference of two independent solves."""
    prob = {"name": "sens_basin", "protocol": {"speeds": [0.25], "frequency": 10},
            "analysis": {"sensitivity": True, "bifurcations": False, "circling": False,
                         "basin": {"strides": 20, "grid": 3, "bisection_steps": 4,
                                   "slices": [{"x": "delta", "y": "omega"}]}}}
    path = tmp_path / "p.yaml"
    path.write_text(yaml.safe_dump(prob))
    out = tmp_path / "out"
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
        assert main(["solve", str(path), "--out", str(out)]) == 0
    doc = json.loads((out / "solution.json").read_text())
    g = doc["gaits"][0]
    sens = g["sensitivity"]
    assert {"spectral_radius", "margin", "mean_speed", "stride_period"} <= set(sens)
    assert len(sens["margin"]) == 29 and sens["margin"]["c1_e1"] == 0.0
    h = 1e-5
    hi = solve_gait(Params(), Design(0.25 + h, 10.0), guess=gait).mean_speed
    lo = solve_gait(Params(), Design(0.25 - h, 10.0), guess=gait).mean_speed
    assert sens["mean_speed"]["V_des"] == pytest.approx((hi - lo) / (2 * h), rel=1e-5)
    assert g["sensitivity_details"]["status"]["spectral_radius"] == "exact"
    assert g["sensitivity_details"]["elasticity"]["margin"]["d_shift1"] is None  # p = 0
    basin = g["basin"]
    assert basin["strides"] == 20 and len(basin["slices"]) == 1
    assert basin["slices"][0]["returns"][1][1] is True     # the gait itself
    assert (out / "sensitivity.png").exists() and (out / "basin_0.2500.png").exists()
    # results/basins.md is written from such documents
    from hexopt.paper.basins import basin_lines
    text = "\n".join(basin_lines({"basins_protocol1": doc, "basin_preferred": doc}))
    assert "| 0.25 |" in text and "rank correlation" in text
    assert f"{sens['margin']['b1_e2']:+.4g}" in text     # the sensitivity table, from the file


def test_analyses_of_records_read_back(gait, tmp_path):
    """Records from disk or a worker (no grids) are re-solved from themselves first: the
    sensitivities equal those of the live gait."""
    from hexopt.analysis.gait import SolverOptions
    from hexopt.analysis.sensitivity import gait_sensitivity
    from hexopt.app.gait_analysis import add_gait_analyses
    from hexopt.app.problem import Problem
    from hexopt.results.records import GaitRecord
    problem = Problem.model_validate({"analysis": {"sensitivity": True},
                                      "output": {"figures": False}})
    rec = GaitRecord.from_dict(json.loads(json.dumps(gait.record().to_dict())))
    out, jobs = add_gait_analyses(problem, Params(), lambda V: Design(V, 10.0), [rec], [rec],
                                  SolverOptions(), tmp_path, progress=False)
    assert jobs == []
    live = gait_sensitivity(gait)
    for res in ("margin", "mean_speed"):
        for name in ("k_N_per_m", "b2_e1"):
            assert out[0].sensitivity[res][name] == pytest.approx(live.derivative(res, name),
                                                                  rel=1e-9)
