"""Stability region (Fig. 14) on small patches around boundaries.

Checks: a located boundary point has rho = 1 (to 1e-6), independent cold solves at
f -+ 2e-3 Hz lie on opposite sides of the unit circle in the located direction, the
crossing kind matches the eigenvalues of those independent solves, the boundary gaits pass
the simulation check, and the stable intervals and the JSON record are consistent.
"""

import json

import numpy as np
import pytest

from hexopt.analysis.gait import SolverOptions, solve_gait
from hexopt.results.io import to_jsonable
from hexopt.params import Params
from hexopt.plots.region import region_figure, rho_field
from hexopt.paper.region import region_column, region_design, stability_region, ColumnTask

P = Params()
FAST = SolverOptions(verify=False)
DF = 2e-3  # Hz


@pytest.fixture(scope="module")
def upper():
    """Protocol I crosses this (pitchfork) boundary near 0.24 m/s in the paper."""
    return stability_region(P, [0.25, 0.30], [10.0, 10.5, 11.0, 11.5, 12.0], progress=False)


@pytest.fixture(scope="module")
def lower():
    """The low-frequency boundary at 0.35 m/s (a complex pair in our model)."""
    return stability_region(P, [0.35], [6.5, 7.0], progress=False)


def _independent(V, f):
    g = solve_gait(P, region_design(P, V, f), FAST)  # cold start: no shared state
    assert g.success, g.message
    return g


@pytest.mark.parametrize("which", ["upper", "lower"])
def test_boundary_points_are_roots_and_bracket_independent_solves(which, request):
    res = request.getfixturevalue(which)
    assert all(c["status"] == "ok" for c in res.columns)
    assert len(res.boundary) == len(res.speeds)  # one crossing per column on these patches
    for b in res.boundary:
        assert b["status"] == "ok", b["message"]
        assert abs(b["spectral_radius"] - 1.0) < 1e-6
        assert b["verified"]
        a, c = b["bracket"]
        assert a < b["f_hz"] < c
        below, above = _independent(b["V_des"], b["f_hz"] - DF), _independent(b["V_des"], b["f_hz"] + DF)
        lo, hi = below.spectral_radius - 1.0, above.spectral_radius - 1.0
        assert lo * hi < 0
        assert (hi > 0) == (b["direction"] == "unstable above")
        # the kind of crossing, from the independent solves' critical eigenvalues
        lam = [g.spectrum.nontrivial[np.argmax(np.abs(g.spectrum.nontrivial))] for g in (below, above)]
        if b["crossing"] == "complex pair":
            assert all(abs(z.imag) > 1e-3 for z in lam)
        else:
            assert all(abs(z.imag) < 1e-9 for z in lam)
            assert all(np.sign(z.real) == (1 if b["crossing"] == "real +1" else -1) for z in lam)


def test_crossing_kinds(upper, lower):
    assert {b["crossing"] for b in upper.boundary} == {"real +1"}
    assert {b["crossing"] for b in lower.boundary} == {"complex pair"}
    # the paper: protocol I loses stability through a pitchfork as V_des decreases
    assert {b["type"] for b in upper.boundary} == {"pitchfork"}


def test_stable_intervals_agree_with_grid(upper):
    for V, col in zip(upper.speeds, upper.columns):
        ivs = upper.stable_intervals(V)
        for p in col["points"]:
            inside = any(a <= p["f_hz"] <= b for a, b in ivs)
            assert inside == (p["spectral_radius"] < 1.0)
        assert ivs[-1][1] == pytest.approx(col["boundary"][0]["f_hz"], abs=0)
    # the upper boundary moves to higher f with speed (the paper's channel rises)
    f25, f30 = (upper.column(V)["boundary"][0]["f_hz"] for V in (0.25, 0.30))
    assert f30 > f25


def test_record_plot_and_field(upper, lower, tmp_path):
    doc = json.loads(json.dumps(to_jsonable(upper.to_dict())))
    assert doc["n_solves"] == upper.n_solves > 0
    assert len(doc["curves"]) == 1 and doc["curves"][0]["V_des"] == [0.25, 0.30]
    # the interpolated field is 1 at the located boundary frequency
    b = upper.boundary[0]
    z = rho_field(doc, np.array([b["f_hz"]]))
    assert z[0, 0] == pytest.approx(1.0, abs=1e-12)
    path = region_figure([upper, lower], tmp_path / "fig.png")
    assert path.stat().st_size > 10_000


def test_failed_column_is_a_record():
    bad = ColumnTask(P, 0.25, (10.0, 10.5), touchdown="no such law")
    out = region_column(bad)
    assert out["status"] == "failed" and "no such law" in out["message"]
    with pytest.raises(ValueError, match="touchdown"):
        stability_region(P, [0.25], [10.0, 10.5], touchdown="sideways")
    with pytest.raises(ValueError, match="freqs"):
        stability_region(P, [0.25], [10.5, 10.0])


def test_continued_curve_agrees_with_brent_at_columns(upper):
    """One pitchfork curve through both column roots; at each column speed the curve point
    (Newton with V_des fixed) equals the column's independent Brent root."""
    curves = [c for c in upper.continued if c["status"] == "ok"]
    assert len(curves) == 1
    c = curves[0]
    assert c["kind"] == "pitchfork" and len(c["seeds"]) == 2  # the second seed is on it
    assert all(r.startswith("left the box") for r in c["stop_reasons"])
    rows = c["column_check"]
    assert sorted(r["V_des"] for r in rows) == [0.25, 0.30]
    for r in rows:
        assert r["on_boundary"] and r["verified"]
        assert r["abs_diff_hz"] < 1e-6  # both located to ~1e-8 Hz
        assert r["rho_error"] < 1e-9


def test_continued_points_are_verified_on_the_boundary(upper, lower):
    for res in (upper, lower):
        for c in res.continued:
            assert c["status"] == "ok"
            assert all(p["residual"] < 1e-9 for p in c["points"])
            for v in c["verification"]:
                assert v["verified"], v["message"]
                assert v["rho_error"] < 1e-9  # every point here is on the stability boundary
    ns, = lower.continued
    assert ns["kind"] == "neimark-sacker"
    assert all(p["pair_complex"] for p in ns["points"])
    doc = json.loads(json.dumps(to_jsonable(upper.to_dict())))
    assert doc["continued_curves"][0]["V_des"] == upper.continued[0]["V_des"]


def test_run_region_continues_the_laws_on_the_workers_with_the_same_curves(upper, tmp_path,
                                                                           monkeypatch):
    """run_region solves every law's columns in one map on its workers, the fastest speeds
    first, and traces each law's curves as a task there: the columns equal those of
    stability_region, law by law in this process, and the curves those traced here after
    the columns (stability_region's own continuation).

    Uncompiled (HEXOPT_COMPILE=0, inherited by the workers): with workers, run_region
    first compiles every function the columns share, a minute on a cold cache, which is
    not what this test is about (compiled and uncompiled calls agree: test_compiled.py)."""
    import json
    monkeypatch.setenv("HEXOPT_COMPILE", "0")
    from hexopt.paper.region import run_region
    from tests.test_reproduce_parallel import assert_same
    freqs = [10.0, 10.5, 11.0, 11.5, 12.0]
    regions = run_region(tmp_path, P, [0.25, 0.30], freqs, touchdown_laws=("nominal", "appendix"),
                         workers=2, progress=False)
    assert_same(regions["nominal"].columns, upper.columns)
    serial = stability_region(P, [0.25, 0.30], freqs, "appendix", progress=False,
                              continuation=False)
    assert_same(regions["appendix"].columns, serial.columns)
    doc = json.loads((tmp_path / "region.json").read_text())
    curves = doc["regions"]["nominal"]["continued_curves"]
    assert upper.continued and len(curves) == len(upper.continued)
    for a, b in zip(curves, upper.continued):
        assert a["status"] == b["status"] and a["n_points"] == b["n_points"]
        for p, q in zip(a["points"], b["points"]):  # the same arithmetic: bit for bit
            assert (p["V_des"], p["f_hz"], p["z"]) == (q["V_des"], q["f_hz"], q["z"])
