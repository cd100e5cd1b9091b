"""Pseudo-arclength continuation: an analytic fold, agreement with natural-parameter
continuation on protocol I, a fold of the model (upright posture) and the schema option."""

import numpy as np
import pytest

from hexopt.analysis.arclength import trace
from hexopt.analysis.bifurcation import half_multipliers
from hexopt.analysis.continuation import arclength_branch, continue_branch, locate_fold
from hexopt.analysis.gait import SolverOptions, solve_gait
from hexopt.cli import main
from hexopt.params import Design, Params
from hexopt.app.problem import load_problem

OPTS = SolverOptions()


def test_tracer_passes_and_locates_an_analytic_fold():
    # x^2 = c: one fold at (x, c) = (0, 0), where dc/ds changes sign.
    parabola = lambda y: (np.array([y[0] ** 2 - y[1]]), np.array([[2 * y[0], -1.0]]))
    pts, why = trace(parabola, np.array([1.0, 1.0]), np.array([0.0, -1.0]), ds=0.1,
                     max_points=100, stop=lambda y, t, k: "past" if y[0] < -1 else "")
    assert why == "past"
    assert all(abs(p.y[0] ** 2 - p.y[1]) < 1e-10 for p in pts)
    k = next(i for i, (a, b) in enumerate(zip(pts, pts[1:])) if a.tangent[1] * b.tangent[1] < 0)
    y = locate_fold(parabola, pts[k], pts[k + 1], np.ones(2))
    assert abs(y[0]) < 1e-9 and abs(y[1]) < 1e-12


def test_arclength_agrees_with_natural_on_protocol1():
    params, design_at = Params(), lambda V: Design(V, 10.0)
    speeds = np.round(np.arange(0.10, 0.3001, 0.01), 10)
    start = solve_gait(params, design_at(0.25), OPTS)
    down = arclength_branch(params, design_at, (0.10, 0.30), OPTS, start, direction=-1,
                            step=0.01, report=speeds)
    up = arclength_branch(params, design_at, (0.10, 0.30), OPTS, start, direction=1,
                          step=0.01, report=speeds)
    arc = down.gaits[::-1] + [start] + up.gaits
    nat = continue_branch(params, design_at, speeds[::-1], OPTS).gaits[::-1]
    assert [g.design.V_des for g in arc] == pytest.approx(list(speeds), abs=1e-12)
    assert all(g.success for g in arc) and not down.folds and not up.folds
    assert "left [0.1, 0.3]" in down.ended and "left [0.1, 0.3]" in up.ended
    for a, n in zip(arc, nat):  # the same roots of the same equations: agree to rounding
        assert np.max(np.abs(a.fixed_point - n.fixed_point)) < 1e-9
        assert abs(a.stance_durations[0] - n.stance_durations[0]) < 1e-11
    assert all(g.solver["continuation"]["distance_to_trace"] < 1e-6 for g in arc if g is not start)


@pytest.fixture(scope="module")
def upright_fold():
    """The upright straight branch traced down from 0.12 m/s through its fold."""
    params, design_at = Params.upright(), lambda V: Design(V, 10.0)
    start = solve_gait(params, design_at(0.12), OPTS)
    assert start.success
    b = arclength_branch(params, design_at, (0.05, 0.12), OPTS, start, direction=-1,
                         step=0.005, report=[0.11, 0.10, 0.12])
    return params, b


def test_upright_branch_folds_with_half_map_multiplier_one(upright_fold):
    params, b = upright_fold
    assert len(b.folds) == 1
    fold = b.folds[0]
    # invariant of a fold of straight gaits: the reflected half map has mu = +1
    assert fold.located and abs(complex(*fold.half_map_multiplier) - 1.0) < 1e-8
    assert 0.09 < fold.V_des < 0.10
    # both sheets next to it are verified gaits, distinct, with a DR multiplier near +1
    g1, g2 = b.fold_gaits[0]
    assert fold.verified and g1.success and g2.success
    assert np.max(np.abs(g1.fixed_point - g2.fixed_point)) > 1e-8
    for g in (g1, g2):
        assert abs(g.design.V_des - fold.V_des) < 1e-4
        assert np.min(np.abs(half_multipliers(g) - 1.0)) < 0.1
    # past the fold the branch comes back: every reported speed is passed on each sheet
    Vs = [round(g.design.V_des, 9) for g in b.gaits]
    assert Vs == [0.11, 0.10, 0.10, 0.11, 0.12]  # the start (0.12) is not reported again
    assert all(g.success for g in b.gaits)
    lower, upper = b.gaits[1], b.gaits[2]  # the two gaits at 0.10 m/s
    assert np.max(np.abs(lower.fixed_point - upper.fixed_point)) > 1e-4


def _write(tmp_path, text):
    path = tmp_path / "p.yaml"
    path.write_text(text)
    return path


def test_schema_accepts_arclength_and_rejects_other_values(tmp_path, capsys):
    base = "name: t\nprotocol:\n  speeds: [0.25]\n  frequency: {protocol: 1}\n"
    ok = _write(tmp_path, base + "analysis:\n  continuation: arclength\n")
    assert load_problem(ok).analysis.continuation == "arclength"
    assert main(["validate", str(ok), "--quiet"]) == 0
    bad = _write(tmp_path, base + "analysis:\n  continuation: spline\n")
    assert main(["validate", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "analysis.continuation" in err and "spline" in err and "arclength" in err


def test_resume_is_refused_with_arclength(tmp_path, capsys):
    path = _write(tmp_path, "name: t\nprotocol:\n  speeds: [0.24, 0.25]\n  frequency: {protocol: 1}\n"
                            "analysis:\n  continuation: arclength\n")
    assert main(["solve", str(path), "--out", str(tmp_path / "out"), "--resume", "--quiet"]) == 2
    assert "--resume is not supported with analysis.continuation: arclength" in capsys.readouterr().err
