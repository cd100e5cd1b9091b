"""Free actuation (issue 12): spline basis, model, work definition, NLP, export and replay.

Small cases (few intervals and knots) keep this module fast; the claims are checked
against invariants (partition of unity, C2, energy balance), the paper's model and gait
(solved independently by hexopt's gait solver) and the independent replay of the
exported files (scipy CubicSpline + solve_ivp, :mod:`hexopt.design.actuation.recheck`).
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from hexopt.analysis.gait import SolverOptions, solve_gait
from hexopt.app.problem import load_problem
from hexopt.design.actuation.model import actuation_model, coefficient_names
from hexopt.design.actuation.nlp import ActuationSpec, build
from hexopt.design.actuation.recheck import recheck_schedules
from hexopt.design.actuation.schedules import export_optimum
from hexopt.design.actuation.splines import CubicBSpline
from hexopt.model.dynamics import model
from hexopt.params import Design, Params

ROOT = Path(__file__).resolve().parents[1]
P, D = Params(), Design(V_des=0.25, f_hz=10.0)


def _basis_fn(b, nu=0):
    u = ca.SX.sym("u")
    e = ca.vertcat(*b.expr(u))
    for _ in range(nu):
        e = ca.jacobian(e, u)
    return ca.Function("B", [u], [e])


@pytest.mark.parametrize("n", [4, 6, 9])
def test_basis_is_a_nonnegative_partition_of_unity(n):
    b = CubicBSpline(n)
    f = _basis_fn(b)
    u = np.linspace(0.0, 1.0, 301)
    B = np.hstack([np.asarray(f(x)) for x in u])
    assert np.all(B >= -1e-15)
    np.testing.assert_allclose(B.sum(axis=0), 1.0, atol=1e-14)
    # only B_0 is nonzero at touchdown (u = 0): a correction without it starts from zero
    assert B[0, 0] == pytest.approx(1.0) and np.all(np.abs(B[1:, 0]) < 1e-15)


def test_basis_is_C2_but_not_C3_at_the_interior_knots():
    b = CubicBSpline(7)
    fns = [_basis_fn(b, nu) for nu in range(4)]
    h = 1e-9
    for k in b.interior_knots:
        jumps = [np.abs(np.asarray(f(k + h)) - np.asarray(f(k - h))).max() for f in fns]
        scale = [np.abs(np.asarray(f(k))).max() for f in fns]
        for nu in range(3):  # value, slope, curvature continuous (to O(h) of the next one)
            assert jumps[nu] < 1e-6 * max(scale[nu], 1.0), (k, nu, jumps)
        assert jumps[3] > 1.0  # the third derivative jumps: a real cubic spline


def test_symbolic_basis_matches_scipy_bspline_everywhere():
    b = CubicBSpline(8)
    f = _basis_fn(b, 1)
    u = np.linspace(0.0, 1.0, 97)
    dB = np.hstack([np.asarray(f(x)) for x in u]).T
    np.testing.assert_allclose(dB, b.basis(u, 1), atol=1e-9)


def test_zero_coefficients_are_the_papers_model():
    mdl = actuation_model(*P.structure_key(), 6)
    p1, p0 = mdl.layout.pack(P, D), model(P).layout.pack(P, D)
    rng = np.random.default_rng(1)
    for _ in range(5):
        s = np.r_[rng.normal(0, 1e-3, 2), rng.normal(0, 0.1), rng.normal(0, 0.2, 3)]
        tau = rng.uniform(0, 0.05)
        for sigma in (1.0, -1.0):
            np.testing.assert_array_equal(np.asarray(mdl.rhs(s, tau, s[:3] * 0.5, sigma, p1)),
                                          np.asarray(model(P).rhs(s, tau, s[:3] * 0.5, sigma, p0)))


def test_actuator_power_is_the_rate_of_mechanical_energy():
    """sum_i F_i dl_i/dt - (F_i . e2) dd_i/dt = d/dt (kinetic + elastic energy), the
    definition of the actuator powers (docs/design.md), with random spline corrections."""
    mdl = actuation_model(*P.structure_key(), 6)
    rng = np.random.default_rng(2)
    p = mdl.layout.pack(P, D, act_d=rng.normal(0, 2e-3, (3, 5)), act_l=rng.normal(0, 2e-3, (3, 5)))
    m, I, k = P.m, P.I, P.k
    td = np.array([0.0, 0.0, 0.05])

    def energy(s, tau, sigma):
        F = np.asarray(mdl.forces(s, tau, td, sigma, p)).ravel()
        return 0.5 * m * (s[3] ** 2 + s[4] ** 2) + 0.5 * I * s[5] ** 2 + np.sum(F ** 2) / (2 * k)

    for sigma in (1.0, -1.0):
        s = np.array([1e-4, 4e-3, 0.06, -0.01, 0.28, 1.5])
        tau = 0.017
        F, Fx, Fy = (np.asarray(v).ravel() for v in mdl.outputs(s, tau, td, sigma, p)[:3])
        d, l, dd, dl = (np.asarray(v).ravel() for v in mdl.actuation(tau, sigma, p))
        e2 = np.array([-np.sin(s[2]), np.cos(s[2])])
        power = np.sum(F * dl) - np.sum((Fx * e2[0] + Fy * e2[1]) * dd)
        sdot = np.asarray(mdl.rhs(s, tau, td, sigma, p)).ravel()
        h = 1e-7
        rate = (energy(s + h * sdot, tau + h, sigma) - energy(s - h * sdot, tau - h, sigma)) / (2 * h)
        assert power == pytest.approx(rate, rel=1e-6, abs=1e-12)
        assert abs(power) > 1e-6  # not a trivial 0 = 0


@pytest.fixture(scope="module")
def fixed_inputs():
    """An actuation NLP with the margin, solved with every coefficient fixed: at zero (the
    paper's inputs) and at a small nonzero schedule; both exported."""
    opts = SolverOptions(intervals=12)
    spec = ActuationSpec(weights=(("moment", 1.0),), n_basis=5, min_margin=-5.0)
    anlp = build(P, D, spec, opts)
    names = coefficient_names(5)
    zero = anlp.solve(bounds={(0, n): (0.0, 0.0) for n in names})
    bent = {(0, n): ((v := 3e-4 * np.sin(i)), v) for i, n in enumerate(names)}
    moved = anlp.solve(zero.w, bounds=bent)
    gait = solve_gait(P, D, replace(opts, verify=False), formulation="symmetric")
    return anlp, zero, moved, gait


def test_paper_inputs_give_todays_gait(fixed_inputs):
    anlp, zero, _, gait = fixed_inputs
    assert zero.success, zero.status
    w_own = anlp.w_own(zero.w)
    n = len(gait.nlp_result.w)
    np.testing.assert_allclose(w_own[:n], gait.nlp_result.w, rtol=0, atol=1e-9)
    m = anlp.measures(zero.w)
    assert m["spectral_radius"] == pytest.approx(gait.spectral_radius, abs=1e-8)


@pytest.mark.parametrize("which", ["zero", "moved"])
def test_exported_schedules_replay_to_the_nlp_gait(fixed_inputs, tmp_path, which):
    anlp, zero, moved, _ = fixed_inputs
    res = {"zero": zero, "moved": moved}[which]
    assert res.success, res.status
    m = anlp.measures(res.w)
    export_optimum(anlp, res.w, tmp_path)
    check = recheck_schedules(tmp_path)
    assert check["converged"]
    # 12 RK4 intervals per stance against an adaptive 1e-13 integration: the NLP's fixed
    # point (v ~0.28 m/s, omega ~1.75 rad/s) is ~1e-5 off the exact one (O(h^4))
    assert check["fixed_point_error"] < 3e-5
    np.testing.assert_allclose(check["stance_durations_s"], m["stance_durations_s"] * 2, rtol=1e-5)
    assert check["spectral_radius"] == pytest.approx(m["spectral_radius"], abs=1e-3)
    assert check["mean_speed_mps"] == pytest.approx(m["mean_speed"], rel=1e-5)
    # the NLP's Simpson sums on 13 nodes against the replay's 2001-point integrals
    assert check["work_J"] == pytest.approx(m["work_nodes_J"], rel=2e-2)
    assert check["moment_cost_N2m2s"] == pytest.approx(m["moment_cost_N2m2s"], rel=2e-2)
    assert check["force_deviation"] == pytest.approx(m["force_deviation"], rel=2e-2)


def test_moved_schedule_is_another_gait(fixed_inputs):
    anlp, zero, moved, _ = fixed_inputs
    a, b = anlp.measures(zero.w), anlp.measures(moved.w)
    assert abs(a["spectral_radius"] - b["spectral_radius"]) > 1e-3
    assert abs(a["work_nodes_J"] - b["work_nodes_J"]) > 1e-3 * a["work_nodes_J"]


def test_minimum_work_slacks_are_the_positive_parts_of_the_powers():
    """Where the work is minimised, u >= 0, u >= P are variables: at the optimum every u is
    max(0, P) of its node and actuator, so the work is the exact one (the Simpson sum of
    max(0, P), ``work_nodes``), and no larger than the paper's inputs' (a feasible start)."""
    spec = ActuationSpec(weights=(("work", 1.0),), n_basis=4, target_speed_mps="initial")
    anlp = build(P, D, spec, SolverOptions(intervals=8))
    assert anlp.uses_power_slacks
    res = anlp.solve()
    assert res.success, res.status
    st, out = anlp.stack, anlp.stack.evaluate(res.w)
    scale = max(np.abs(out["P_l[0]"]).max(), np.abs(out["P_d[0]"]).max())
    # the interior point leaves each u ~1e-8 W above max(0, P) (measured; Ipopt's last
    # barrier parameter): 1e-3 of the largest power
    for part in ("P_l", "P_d"):
        u = res.w[st.block_index[0][f"{part}_positive"]]
        np.testing.assert_allclose(u, np.maximum(0.0, np.ravel(out[f"{part}[0]"])),
                                   rtol=0, atol=1e-3 * scale)
    m, m0 = anlp.measures(res.w), anlp.measures(anlp.x0)
    assert m["work_J"] == pytest.approx(m["work_nodes_J"], rel=1e-3)
    assert m0["work_J"] == pytest.approx(m0["work_nodes_J"], rel=1e-12)  # the start: exact
    assert m["work_J"] < 0.99 * m0["work_J"]


@pytest.mark.parametrize("name,band,margin,objective", [
    ("oc_min_moment", 0.25, 0.5, "moment"), ("oc_max_margin", 0.10, None, "margin"),
    ("oc_min_work", 0.25, 0.2, "work")])
def test_problem_files_validate(name, band, margin, objective):
    prob = load_problem(ROOT / "problems" / f"{name}.yaml")
    spec = prob.actuation.spec()
    assert spec.force_band == band and spec.min_margin == margin
    assert dict(spec.weights) == {objective: 1.0}
    assert prob.designs()[0].f_hz == 10.0 and prob.designs()[0].V_des == 0.25
    if name == "oc_min_work":
        assert spec.target_speed_mps == "initial" and spec.feet_lower_m is None
    else:
        lo, hi = np.asarray(spec.feet_lower_m), np.asarray(spec.feet_upper_m)
        np.testing.assert_allclose(hi - lo, 0.006, atol=1e-12)  # +-3 mm
        np.testing.assert_allclose((hi + lo) / 2, np.asarray(P.feet), atol=1e-12)


@pytest.mark.parametrize("overrides,key", [
    (["actuation.objective=weighted"], "actuation.weights"),
    (["actuation.independent_tripods=true"], "actuation.independent_tripods"),
    (["design.objective=max_margin"], "actuation.objective"),
    (["actuation.feet_upper_m=null"], "actuation.feet"),
])
def test_bad_actuation_sections_are_refused_by_name(overrides, key):
    from hexopt.errors import ProblemError
    with pytest.raises(ProblemError, match=key.replace(".", r"\.")):
        load_problem(ROOT / "problems" / "oc_min_moment.yaml", overrides)


def test_maximised_margin_bounds_every_eigenvalue():
    """rho bounds every half-stride eigenvalue modulus at the optimum.  With rho free down to
    0 the root conditions degenerate there (lam = b0 = 0, b1 free): this solve then ended
    at rho = -1e-8 with a modulus of 0.09 left unbounded."""
    from hexopt.design.actuation.nlp import RHO_MIN_MAXIMISED
    spec = ActuationSpec(weights=(("margin", 1.0),), n_basis=4, force_band=0.3)
    anlp = build(P, D, spec, SolverOptions(intervals=8))
    res = anlp.solve()
    assert res.success, res.status
    rho = float(res.w[anlp.stack.index["rho"]][0])
    assert rho >= RHO_MIN_MAXIMISED - 1e-8
    half_moduli = np.sqrt(anlp.measures(res.w)["eigenvalue_moduli"])  # full stride = half^2
    assert half_moduli.max() <= rho + 1e-6


def test_min_margin_is_refused_above_the_rho_floor():
    from hexopt.app.problem import MAX_MARGIN
    from hexopt.design.actuation.nlp import RHO_MIN_MAXIMISED
    from hexopt.errors import ProblemError
    assert MAX_MARGIN == 1.0 - RHO_MIN_MAXIMISED ** 2
    with pytest.raises(ProblemError, match=r"actuation\.min_margin"):
        load_problem(ROOT / "problems" / "oc_min_moment.yaml", ["actuation.min_margin=0.999"])


def test_weighted_objective_reads_its_weights():
    prob = load_problem(ROOT / "problems" / "oc_min_moment.yaml",
                        ["actuation.objective=weighted",
                         "actuation.weights={moment: 1.0, margin: 0.5}"])
    assert dict(prob.actuation.spec().weights) == {"moment": 1.0, "margin": 0.5}


def test_free_names_follow_the_models_layout():
    from hexopt.transcription.terms import entry_names
    mdl = actuation_model(*P.structure_key(), 5)
    names = entry_names(("act_l", "b1_e1"), mdl.layout)
    assert names[:4] == ("cl1_1", "cl1_2", "cl1_3", "cl1_4") and names[-1] == "b1_e1"
    assert len(names) == 3 * 4 + 1
    with pytest.raises(KeyError):
        entry_names(("act_l",))  # not in the paper's layout


@pytest.mark.slow
def test_max_margin_problem_solves_and_its_export_replays(tmp_path):
    """``hexopt solve problems/oc_max_margin.yaml`` as a user runs it (~9 s): exit 0, and the
    replay of the exported files finds the NLP's nearly deadbeat gait.  Its three moduli
    (~0.008) are small against entries of the Jacobian up to ~30: at one fixed relative
    step of 1e-4 the map's noise put the replay's largest modulus at 0.0127 against the
    NLP's 0.0082 (cluster difference 3.9e-3) and the solve exited 1 (found 2026-12-23)."""
    import json
    from hexopt.cli import main
    from hexopt.design.actuation.solve import RADIUS_TOL
    assert main(["solve", str(ROOT / "problems" / "oc_max_margin.yaml"), "--out",
                 str(tmp_path), "-q"]) == 0
    opt = json.loads((tmp_path / "solution.json").read_text())["optimum"]
    assert opt["success"] and opt["status"] == "Solve_Succeeded"
    (check,) = opt["recheck"]
    assert check["converged"] and check["cluster_size"] == 3
    assert check["cluster_difference"] <= RADIUS_TOL
    # the margin the replay measures, against the NLP's to the re-check's tolerance
    assert check["margin"] == pytest.approx(1 - check["nlp_spectral_radius"], abs=RADIUS_TOL)
