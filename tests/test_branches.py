"""A gait belongs to the branch it was continued on, and where two straight gaits exist at
one speed both are reported, each named by its sheet (issue 14).

The upright posture (problems/upright.yaml) has a fold of its straight branch just below
0.10 m/s; above it every speed has two straight gaits: the stable one continued from the
design state (at 0.41 m/s <v> 0.427) and an unstable one (at 0.41 m/s <v> 0.241).
"""

import io
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

from hexopt.analysis import continuation
from hexopt.app.problem import load_problem
from hexopt.app.runner import _design_at, solver_options, sweep
from hexopt.cli import print_gait_table

ROOT = Path(__file__).resolve().parents[1]


def upright(speeds, *extra):
    return load_problem(ROOT / "problems" / "upright.yaml",
                        [f"protocol.speeds={list(speeds)}", "analysis.circling=false",
                         "output.figures=false", *extra])


def test_a_step_that_lands_on_the_other_branch_is_rejected_and_halved(monkeypatch):
    """0.25 -> 0.41 m/s in one step (no intermediate points) lands on the unstable branch;
    the on-branch check rejects it, and halving the step reaches the gait that steps of
    0.02 m/s find.  With the check switched off the same call lands on the other branch,
    so the check is what keeps the gait on its branch."""
    problem = upright([0.25, 0.41])
    params, opts, design_at = problem.params(), solver_options(problem), _design_at(problem)
    start = continuation.next_point(params, design_at, 0.25, opts, None)
    small = continuation.next_point(params, design_at, 0.41, opts, start)   # 8 steps of 0.02
    one = continuation.next_point(params, design_at, 0.41, opts, start, max_step=10.0)
    assert one.success and small.success
    np.testing.assert_allclose(one.fixed_point, small.fixed_point, rtol=0, atol=1e-8)
    assert abs(one.mean_speed - 0.4267) < 1e-4
    monkeypatch.setattr(continuation, "off_branch", lambda prev, g, before=None: "")
    jumped = continuation.next_point(params, design_at, 0.41, opts, start, max_step=10.0)
    assert jumped.success and abs(jumped.mean_speed - small.mean_speed) > 0.1


def test_the_on_branch_check_accepts_every_step_of_the_paper_sweeps():
    """The check must not reject points on the branch: each step of an upright sweep at
    0.01 m/s, down to near the fold, passes with the secant prediction."""
    gaits = sweep(upright(np.round(np.arange(0.11, 0.56, 0.01), 2).tolist()), progress=False)
    assert all(g.success for g in gaits)
    for before, prev, g in zip(gaits, gaits[1:], gaits[2:]):
        assert continuation.off_branch(prev, g, before) == "", g.V_des


def test_both_straight_gaits_at_one_speed_are_reported_by_sheet(tmp_path):
    out = tmp_path / "fold"
    env = dict(os.environ, MPLBACKEND="Agg", PYTHONPATH=str(ROOT))
    proc = subprocess.run([sys.executable, "-m", "hexopt.cli", "solve",
                           "problems/upright_fold.yaml", "--set",
                           "protocol.speeds=[0.05,0.12,0.2,0.41]", "--set",
                           "analysis.circling=false", "--set", "output.figures=false",
                           "--out", str(out), "-q"], cwd=ROOT, env=env, capture_output=True,
                          text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    doc = json.loads((out / "solution.json").read_text())
    (fold,) = [b for b in doc["bifurcations"] if b["type"] == "fold"]
    past = f"past fold {fold['V_des']:.4g} m/s"
    by_sheet = {"design": {}, past: {}}
    for g in doc["gaits"]:
        by_sheet[g["branch"]][g["V_des"]] = g
    assert sorted(by_sheet["design"]) == sorted(by_sheet[past]) == [0.12, 0.2, 0.41]
    # the design sheet is the natural continuation's branch, solved independently here
    natural = {round(g.V_des, 9): g for g in sweep(upright([0.12, 0.2, 0.41]), progress=False)}
    for V, g in by_sheet["design"].items():
        fp = [g["fixed_point"][k] for k in ("v", "delta", "theta", "omega")]
        np.testing.assert_allclose(fp, natural[V].fixed_point, rtol=0, atol=1e-7)
        assert g["stable"]
    for V, g in by_sheet[past].items():  # the other sheet: another gait, unstable
        assert not g["stable"] and abs(g["mean_speed"] - by_sheet["design"][V]["mean_speed"]) > 0.04
    table = io.StringIO()
    print_gait_table(doc, table)
    rows = table.getvalue().splitlines()[1:1 + len(doc["gaits"])]
    assert sum(r.startswith(f"straight ({past})") for r in rows) == 3
    assert sum(r.startswith("straight (design)") for r in rows) == 3
