"""Numerically meaningless results carry a warning, in solution.json and on the console
(issue 14: ``--set protocol.frequency=1e6`` "succeeded" with every eigenvalue about 1)."""

import json
import math

import numpy as np
import pytest

from hexopt import Design, Params
from hexopt.analysis import gait as gait_module
from hexopt.analysis.plausibility import Plausibility
from hexopt.cli import main


def kinds(g):
    return sorted(w["kind"] for w in g.warnings)


def test_the_preferred_gait_has_no_warning():
    g = gait_module.solve_gait(Params(), Design(V_des=0.25, f_hz=10.0))
    assert g.success and g.warnings == ()


def test_a_megahertz_gait_past_the_plausibility_check_warns_twice(monkeypatch):
    """The plausibility check refuses f = 1 MHz before solving; with it switched off the
    solve "succeeds", and both warnings say why the answer means nothing: the stride is
    a thousandth of a leg, and an eigenvalue is within its error of 1."""
    monkeypatch.setattr(gait_module, "check_point", lambda p, d: Plausibility(None, "", {}))
    g = gait_module.solve_gait(Params(), Design(V_des=0.25, f_hz=1e6))
    assert g.success
    assert kinds(g) == ["eigenvalue_at_one", "short_stride"]
    lam = np.delete(g.spectrum.eigenvalues, g.spectrum.trivial)
    assert np.min(np.abs(lam - 1)) < 1e-9          # the map is the identity to rounding
    # 100 kHz: still a short stride, but its eigenvalues are told from 1 (1e-8 away,
    # a thousand times the Jacobian's error)
    g5 = gait_module.solve_gait(Params(), Design(V_des=0.25, f_hz=1e5))
    assert kinds(g5) == ["short_stride"]


def test_the_warning_is_in_the_solution_and_on_the_console(tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["solve", "problems/preferred.yaml", "--set", "protocol.frequency=1e4",
                 "--set", "output.figures=false", "--out", str(out), "-q"]) == 0
    err = capsys.readouterr().err
    (g,) = json.loads((out / "solution.json").read_text())["gaits"]
    (w,) = g["warnings"]
    assert w["kind"] == "short_stride" and "short_stride" in err and "10000 Hz" in err
    stride = g["mean_speed"] * g["stride_period"]          # from the record's own numbers
    leg = max(math.hypot(*b) for b in g["feet_body_m"])
    assert f"({stride:.3g} m)" in w["message"] and stride / leg < 0.01
