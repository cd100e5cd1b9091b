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


def test_a_megahertz_gait_past_the_plausibility_check_warns_of_its_short_stride(monkeypatch):
    """The plausibility check refuses f = 1 MHz before solving; with it switched off the
    solve "succeeds" and the warning says why the answer means nothing: the stride is a
    thousandth of a leg.  Its eigenvalues are 1e-10 to 6e-8 from 1 and their distances fall
    smoothly, by 30 to 100 per decade of f from 10 kHz on: resolved, not rounding noise,
    so no eigenvalue warning."""
    monkeypatch.setattr(gait_module, "check_point", lambda p, d: Plausibility(None, "", {}))
    dist = {}
    for f in (1e4, 1e5, 1e6):
        g = gait_module.solve_gait(Params(), Design(V_des=0.25, f_hz=f))
        assert g.success and kinds(g) == ["short_stride"]
        dist[f] = np.sort(np.abs(np.delete(g.spectrum.eigenvalues, g.spectrum.trivial) - 1))
    for lo, hi in ((1e4, 1e5), (1e5, 1e6)):
        ratio = dist[lo] / dist[hi]
        assert np.all((ratio > 25) & (ratio < 120)), ratio


def test_an_eigenvalue_at_a_pitchfork_cannot_be_told_from_one():
    """Protocol I's pitchfork lies at 0.2074 m/s (located by bisection in the bifurcation
    module).  There an eigenvalue is within its error of 1 and the gait warns; 0.01 m/s to
    either side it is told apart and no warning is given."""
    at = gait_module.solve_gait(Params(), Design(V_des=0.2074, f_hz=10.0))
    lam = np.delete(at.spectrum.eigenvalues, at.spectrum.trivial)
    assert np.min(np.abs(lam - 1)) < 1e-3 and kinds(at) == ["eigenvalue_at_one"]
    for V in (0.1974, 0.2174):
        assert gait_module.solve_gait(Params(), Design(V_des=V, f_hz=10.0)).warnings == ()


def test_the_warning_is_in_the_solution_and_on_the_console(tmp_path, caplog):
    """On the console through the logger ``hexopt`` at WARNING level (shown with -q)."""
    import logging
    caplog.set_level(logging.WARNING, logger="hexopt")
    out = tmp_path / "out"
    assert main(["solve", "problems/preferred.yaml", "--set", "protocol.frequency=1e4",
                 "--set", "output.figures=false", "--out", str(out), "-q"]) == 0
    err = "\n".join(r.getMessage() for r in caplog.records if r.levelno == logging.WARNING)
    (g,) = json.loads((out / "solution.json").read_text())["gaits"]
    (w,) = g["warnings"]
    assert w["kind"] == "short_stride" and "short_stride" in err and "10000 Hz" in err
    stride = g["mean_speed"] * g["stride_period"]          # from the record's own numbers
    leg = max(math.hypot(*b) for b in g["feet_body_m"])
    assert f"({stride:.3g} m)" in w["message"] and stride / leg < 0.01


def test_eigenvalue_condition_numbers_match_scipys_left_eigenvectors():
    """kappa_i from the rows of inv(X) equals 1 / |y_i^H x_i| with scipy's unit left and
    right eigenvectors (an independent computation); the non-normal [[1, 1], [0, 2]] has
    kappa = sqrt(2) for both eigenvalues (error estimate kappa n E = 2 sqrt(2) at E = 1)."""
    import scipy.linalg
    from hexopt.analysis.numerical_warnings import eigenvalue_errors
    rng = np.random.default_rng(7)
    for _ in range(20):
        A = rng.normal(size=(4, 4))
        lam, err = eigenvalue_errors(A, 1.0)
        w, vl, vr = scipy.linalg.eig(A, left=True, right=True)
        dots = np.abs(np.einsum("ij,ij->j", vl.conj(), vr)) / (
            np.linalg.norm(vl, axis=0) * np.linalg.norm(vr, axis=0))
        ref = {complex(z): 4.0 / d for z, d in zip(w, dots)}
        for z, e in zip(lam, err):
            near = min(ref, key=lambda r: abs(r - z))
            assert abs(near - z) < 1e-12 * max(1.0, abs(z))
            assert e == pytest.approx(ref[near], rel=1e-9)
    lam, err = eigenvalue_errors(np.array([[1.0, 1.0], [0.0, 2.0]]), 1.0)
    assert np.allclose(err, 2 * np.sqrt(2.0), rtol=1e-12)
