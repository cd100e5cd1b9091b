"""``hexopt solve`` end to end on the real solver: exit status, solution.json as
hexopt/results/schema.py defines it (docs/solution_reference.md), the --json copy on stdout,
schedules, and a --set override.

Values are checked against the paper or against each other (stride period = sum of the
stance durations, ...); the keys and types are the contract of hexopt/results/schema.py.
"""

import contextlib
import importlib.util
import io
import json
import math
from pathlib import Path

import pytest

from hexopt.cli import main
from hexopt.results.io import SCHEDULE_COLUMNS, read_json

PREFERRED = Path(__file__).resolve().parents[1] / "problems" / "preferred.yaml"
NUMBER = (int, float)


def _is_number(x):
    return isinstance(x, NUMBER) and not isinstance(x, bool)


def check_gait_entry(g):
    """Every field the schema (GaitRecord) lists for a gait, with its type."""
    for key in ("V_des", "f_hz", "mean_speed", "stride_period", "delta_theta_per_stride",
                "spectral_radius", "residual"):
        assert _is_number(g[key]), (key, g[key])
    for key in ("symmetric", "stable"):
        assert isinstance(g[key], bool), key
    assert g["status"] in {"found", "no_convergence", "verification_failed", "off_trace",
                           "worker_failed", "implausible", "iteration_limit", "time_limit"}
    assert (g["status"] == "found") == g["success"]
    assert set(g["fixed_point"]) >= {"v", "delta", "theta", "omega"}
    assert all(_is_number(g["fixed_point"][k]) for k in ("v", "delta", "theta", "omega"))
    assert isinstance(g["stance_durations"], list) and len(g["stance_durations"]) == 2
    assert all(_is_number(t) and t > 0 for t in g["stance_durations"])
    assert isinstance(g["liftoff_legs"], list) and len(g["liftoff_legs"]) == 2
    assert all(isinstance(leg, int) and 1 <= leg <= 6 for leg in g["liftoff_legs"])
    assert isinstance(g["eigenvalues"], list) and len(g["eigenvalues"]) == 4
    assert all(isinstance(z, list) and len(z) == 2 and all(map(_is_number, z))
               for z in g["eigenvalues"])
    assert isinstance(g["verification"], dict) and isinstance(g["verification"]["passed"], bool)
    solver = g["solver"]
    assert isinstance(solver["status"], str) and isinstance(solver["iterations"], int)
    assert _is_number(solver["time_s"]) and solver["time_s"] >= 0
    # internal consistency
    assert g["stride_period"] == pytest.approx(sum(g["stance_durations"]), abs=1e-12)
    moduli = sorted(math.hypot(*z) for z in g["eigenvalues"])
    assert g["spectral_radius"] <= moduli[-1] + 1e-12
    assert g["stable"] == (g["spectral_radius"] < 1.0)


@pytest.fixture(scope="module")
def preferred_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("solve") / "tmp"
    stdout, stderr = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(stdout), contextlib.redirect_stderr(stderr):
        status = main(["solve", str(PREFERRED), "--out", str(out), "--json"])
    return status, out, stdout.getvalue(), stderr.getvalue()


def test_solve_preferred_writes_the_solution_document(preferred_run):
    status, out, stdout, stderr = preferred_run
    assert status == 0, stderr
    doc = read_json(out / "solution.json")
    assert json.loads(stdout) == doc  # --json: stdout is exactly the document
    assert isinstance(doc["gaits"], list) and len(doc["gaits"]) == 1
    g = doc["gaits"][0]
    check_gait_entry(g)
    assert (g["V_des"], g["f_hz"]) == (0.25, 10.0)
    assert g["symmetric"] and g["stable"] and g["verification"]["passed"]
    assert g["mean_speed"] == pytest.approx(0.26, abs=0.01)  # paper, Sect. 3.1
    assert g["liftoff_legs"] == [3, 6]
    assert isinstance(doc["bifurcations"], list)
    for b in doc["bifurcations"]:
        assert isinstance(b["type"], str) and _is_number(b["V_des"]) and _is_number(b["mean_speed"])
    assert "optimum" not in doc  # preferred.yaml does not optimise
    assert doc["summary"]["n_failed"] == 0


def test_solve_preferred_writes_schedules(preferred_run):
    if importlib.util.find_spec("hexopt.app.export") is None:
        pytest.skip("hexopt.app.export is not written yet: hexopt solve writes no schedules")
    _, out, _, _ = preferred_run
    header = (out / "schedules.csv").read_text().splitlines()[0].split(",")
    assert header[:len(SCHEDULE_COLUMNS)] == list(SCHEDULE_COLUMNS)


def test_solve_two_speeds_with_set(tmp_path, capsys):
    out = tmp_path / "two"
    status = main(["solve", str(PREFERRED), "--out", str(out), "-q",
                   "--set", "protocol.speeds=[0.24,0.26]"])
    assert status == 0, capsys.readouterr().err
    doc = read_json(out / "solution.json")
    straight = [g for g in doc["gaits"] if g["symmetric"]]
    assert [g["V_des"] for g in straight] == [0.24, 0.26]
    for g in straight:
        check_gait_entry(g)
        assert g["verification"]["passed"]
    # a faster design speed gives a faster gait (Fig. 11: <v> increases with V_des)
    assert straight[0]["mean_speed"] < straight[1]["mean_speed"]
    assert doc["summary"]["n_points"] == 2 and doc["summary"]["n_failed"] == 0
