"""Per-point Ipopt budgets (issue 14): an iteration budget (``solver.max_iter``) and a
wall-time budget (``solver.max_wall_time``), each a named failure when exhausted.

Each budget is shown to be the cause: the same point with the budget lifted is found.
"""

import json
import os
import subprocess
import sys
from pathlib import Path

from hexopt import Design, Params
from hexopt.analysis.gait import SolverOptions, solve_gait
from hexopt.results.records import GaitStatus

ROOT = Path(__file__).resolve().parents[1]
PREFERRED = Design(V_des=0.25, f_hz=10.0)


def test_an_exhausted_iteration_budget_is_named():
    found = solve_gait(Params(), PREFERRED, SolverOptions(method="ipopt"))
    assert found.success and found.solver["iterations"] > 2     # needs more than the budget
    g = solve_gait(Params(), PREFERRED, SolverOptions(method="ipopt", max_iter=2))
    assert g.status is GaitStatus.ITERATION_LIMIT and not g.success
    assert "solver.max_iter = 2" in g.message
    assert all(a["iterations"] <= 2 for a in g.solver["attempts"])


def test_an_exhausted_time_budget_is_named_and_ends_the_attempts():
    """200 intervals through Ipopt take a few tenths of a second here; a 20 ms budget
    stops the first Ipopt call, and no other lifting leg is tried after it."""
    opts = SolverOptions(method="ipopt", intervals=200)
    assert solve_gait(Params(), PREFERRED, opts).success
    g = solve_gait(Params(), PREFERRED, SolverOptions(method="ipopt", intervals=200,
                                                      max_wall_time=0.02))
    assert g.status is GaitStatus.TIME_LIMIT and "solver.max_wall_time = 0.02 s" in g.message
    (attempt,) = g.solver["attempts"]
    assert attempt["status"] == "Maximum_WallTime_Exceeded"


def test_the_budget_failure_reaches_the_solution_and_the_console(tmp_path):
    out = tmp_path / "out"
    env = dict(os.environ, MPLBACKEND="Agg", PYTHONPATH=str(ROOT))
    proc = subprocess.run([sys.executable, "-m", "hexopt.cli", "solve", "problems/preferred.yaml",
                           "--set", "solver.method=ipopt", "--set", "solver.max_iter=2",
                           "--set", "output.figures=false", "--out", str(out), "-q"],
                          cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 1, proc.stderr
    assert "iteration budget exceeded" in proc.stderr and "Traceback" not in proc.stderr
    (gait,) = json.loads((out / "solution.json").read_text())["gaits"]
    assert gait["status"] == "iteration_limit"
