"""A gait at a speed is the same whatever other speeds are requested (issue 14).

The continuation joins requested speeds farther apart than
:data:`~hexopt.analysis.continuation.MAX_STEP` by unreported intermediate points, so a sweep
of any subset of speeds finds, at each of them, the gait the full sweep finds there.
Property tests (hypothesis) draw subsets of the speed grid of two problem files and compare
each gait with the full sweep's (fixed point and spectral radius to 1e-8).
"""

from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hexopt.app.problem import load_problem
from hexopt.app.runner import sweep

ROOT = Path(__file__).resolve().parents[1]
GRID = [round(float(v), 2) for v in np.arange(0.15, 0.551, 0.05)]   # 0.15 ... 0.55 m/s
FAST = ["analysis.circling=false", "analysis.bifurcations=false", "output.figures=false"]


def _sweep(name, speeds):
    problem = load_problem(ROOT / "problems" / f"{name}.yaml",
                           [f"protocol.speeds={[float(v) for v in speeds]}", *FAST])
    return {round(g.V_des, 9): g for g in sweep(problem, progress=False)}


@pytest.fixture(scope="module")
def full():
    return {name: _sweep(name, GRID) for name in ("protocol1", "upright")}


def test_the_upright_jump_of_issue_14(full):
    """[0.25, 0.41] continued in one step of 0.16 m/s landed on the second, unstable
    straight branch (<v> 0.241, rho 1.77); 0.41 alone gives <v> 0.427, rho 0.651."""
    alone = _sweep("upright", [0.41])[0.41]
    pair = _sweep("upright", [0.25, 0.41])[0.41]
    assert alone.success and pair.success
    assert pair.mean_speed == pytest.approx(alone.mean_speed, abs=1e-9)
    assert pair.spectral_radius == pytest.approx(alone.spectral_radius, abs=1e-8)
    assert pair.spectral_radius < 1.0 and pair.mean_speed > 0.42


@settings(max_examples=6, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(name=st.sampled_from(["protocol1", "upright"]),
       subset=st.lists(st.sampled_from(GRID), min_size=1, max_size=3, unique=True))
def test_any_subset_of_speeds_gives_the_full_sweeps_gaits(full, name, subset):
    part = _sweep(name, sorted(subset))
    for V, g in part.items():
        ref = full[name][V]
        assert g.success == ref.success, V
        if g.success:
            np.testing.assert_allclose(g.fixed_point, ref.fixed_point, rtol=0, atol=1e-8)
            assert g.spectral_radius == pytest.approx(ref.spectral_radius, abs=1e-8)
