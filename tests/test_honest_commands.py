"""``simulate`` and ``export`` say exactly what they did, or fail (issue 14): ``simulate``
silently took the first speed or the design state; ``export`` listed files it did not
write."""

import json
import os

import numpy as np
import pytest

from hexopt import Design, Params
from hexopt.analysis.gait import SolverOptions, solve_gait
from hexopt.cli import main

SPEEDS = ["--set", "protocol.speeds=[0.2,0.3]"]


def written(root):
    """Every file under ``root`` except hexopt's own bookkeeping, relative, sorted."""
    return sorted(os.path.relpath(os.path.join(d, f), root).replace(os.sep, "/")
                  for d, _, names in os.walk(root) for f in names if not f.startswith(".hexopt"))


def test_simulate_with_several_speeds_requires_one(tmp_path, capsys):
    out = tmp_path / "sim"
    assert main(["simulate", "problems/protocol1.yaml", *SPEEDS, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "2 speeds (0.2, 0.3 m/s)" in err and "--speed" in err
    assert not out.exists()                                      # refused before writing
    assert main(["simulate", "problems/protocol1.yaml", *SPEEDS, "--speed", "0.25",
                 "--out", str(out)]) == 2
    assert "not a speed of protocol1" in capsys.readouterr().err


def test_simulate_at_the_chosen_speed_starts_from_that_speeds_gait(tmp_path, capsys):
    out = tmp_path / "sim"
    assert main(["simulate", "problems/protocol1.yaml", *SPEEDS, "--speed", "0.3",
                 "--strides", "2", "--set", "output.figures=false", "--out", str(out)]) == 0
    said = capsys.readouterr().out
    doc = json.loads((out / "simulation.json").read_text())
    assert doc["V_des"] == 0.3 and doc["gait_found"]
    assert "V_des = 0.3 m/s" in said and "fixed point of the periodic gait" in said
    assert sorted(doc["files"]) == written(out)
    gait = solve_gait(Params(), Design(V_des=0.3, f_hz=10.0), SolverOptions())  # independent
    s0 = np.array([doc["initial_state"][k] for k in ("x", "y", "theta", "xdot", "ydot",
                                                     "thetadot")])
    np.testing.assert_allclose(s0, gait.touchdown_state(), rtol=0, atol=1e-9)


def test_simulate_without_a_gait_says_it_starts_from_the_design_state(tmp_path, capsys):
    out = tmp_path / "sim"
    assert main(["simulate", "problems/preferred.yaml", "--set", "solver.intervals=10",
                 "--strides", "1", "--set", "output.figures=false", "--out", str(out)]) == 0
    cap = capsys.readouterr()
    assert "warning: no periodic gait at V_des = 0.25 m/s" in cap.err
    assert "design touchdown state" in cap.out
    assert json.loads((out / "simulation.json").read_text())["gait_found"] is False


@pytest.mark.parametrize("extra, status", [(SPEEDS, 0), (["--set", "solver.intervals=10"], 1)])
def test_export_lists_exactly_the_files_it_wrote(tmp_path, capsys, extra, status):
    problem = "problems/protocol1.yaml" if extra is SPEEDS else "problems/preferred.yaml"
    out = tmp_path / "exp"
    assert main(["export", problem, *extra, "--out", str(out)]) == status
    said = capsys.readouterr().out.strip()
    listed = said.split(": ", 1)[1].split(", ")
    assert sorted(listed) == written(out)
    assert sorted(json.loads((out / "export.json").read_text())["files"]) == written(out)
    if status:  # no gait: nothing but the report
        assert listed == ["export.json"]
