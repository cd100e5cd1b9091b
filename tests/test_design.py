"""Design optimisation: symbolic objectives against independent computations, optima
against their re-checks and against nearby designs, and the fixed-hip models."""

from __future__ import annotations

import dataclasses
import json

import casadi as ca
import numpy as np
import pytest

from hexopt.analysis.gait import solve_gait
from hexopt.design import objectives as obj
from hexopt.design.moments import moment_summary
from hexopt.design.optimize import DesignSpec, gait_block, optimize_design, spec_from_problem
from hexopt.model.dynamics import model
from hexopt.params import LAYOUT, TABLE1_FEET, Design, Params

BOX = (tuple(map(tuple, np.asarray(TABLE1_FEET) - 0.003)),
       tuple(map(tuple, np.asarray(TABLE1_FEET) + 0.003)))


@pytest.fixture(scope="module")
def preferred():
    g = solve_gait(Params(), Design(0.25, 10.0))
    assert g.success
    return g


@pytest.fixture(scope="module")
def block_values(preferred):
    """DG, moment cost and <v> of the NLP expressions at the preferred gait's solution."""
    P, D = Params(), Design(0.25, 10.0)
    nlp, hsj, out = gait_block(model(P), preferred.grids[0], 2, free=("feet",),
                               margin=True)
    p = LAYOUT.pack(P, D)
    feet = np.asarray(D.feet_of(P), float).ravel()
    w = np.r_[preferred.nlp_result.w, feet]
    Y = hsj.initial_Y(nlp, nlp.p_par, w, p)
    f = ca.Function("f", [nlp.w, nlp.p_par, hsj.Y],
                    [hsj.DG, hsj.residual, out["moment_cost"], out["mean_speed"]])
    res = f(w, p, Y.reshape(6, -1, order="F"))
    return [np.asarray(o) for o in res]


def test_half_stride_jacobian_squares_to_the_full_stride_map(preferred, block_values):
    # The full-stride eigenvalues come from stability.py (implicit function theorem on the
    # guards of a propagated stride); DG here from the lifted node sensitivities.
    DG, residual = block_values[0], block_values[1]
    assert np.abs(residual).max() < 1e-14
    lam = np.sort(np.abs(np.linalg.eigvals(DG)) ** 2)
    ref = np.sort(np.abs(preferred.spectrum.nontrivial))
    np.testing.assert_allclose(lam, ref, rtol=1e-8, atol=1e-10)


def test_nlp_moment_cost_and_speed_match_the_simulation(preferred, block_values):
    # Simpson on 40 RK4 nodes against Simpson on 401 points of an adaptive DOP853 run.
    cost_nlp, v_nlp = block_values[2].item(), block_values[3].item()
    assert cost_nlp == pytest.approx(moment_summary(preferred)["cost_N2m2s"], rel=1e-4)
    assert v_nlp == pytest.approx(preferred.mean_speed, rel=1e-10)


def test_joint_moments_equal_com_moments_with_joints_at_the_com(preferred):
    g = dataclasses.replace(preferred, params=Params(joints=((0.0, 0.0),) * 3))
    m = moment_summary(g)
    assert m["cost_N2m2s"] == pytest.approx(m["cost_com_N2m2s"], rel=1e-12)


def test_moments_of_the_compiled_simulation_match_scipys(preferred, monkeypatch):
    """moment_summary on the compiled simulator's samples against the scipy reference
    simulator's (the two differ by their integration error, about 1e-12 in the states);
    tolerance 1e-9 relative on every measure."""
    import hexopt.design.moments as moments
    fast = moment_summary(preferred)
    monkeypatch.setattr(moments, "compiled_simulator", lambda sim: None)
    ref = moment_summary(preferred)
    for key, value in ref.items():
        np.testing.assert_allclose(fast[key], value, rtol=1e-9, atol=0, err_msg=key)


def test_simpson_is_scipys_on_even_and_uneven_grids():
    from scipy.integrate import simpson as scipy_simpson
    from hexopt.design.moments import simpson
    rng = np.random.default_rng(3)
    for x in (np.linspace(0.0, 0.037, 401), np.linspace(1.0, 2.0, 3),
              np.linspace(0.0, 1.0, 10), np.sort(rng.uniform(0, 1, 21))):
        y = rng.normal(size=x.size)
        assert simpson(y, x) == pytest.approx(scipy_simpson(y, x=x), rel=1e-13, abs=1e-15)
    # exact for cubics on the composite rule
    x = np.linspace(0.0, 2.0, 11)
    assert simpson(x ** 3 - x, x) == pytest.approx(2.0 ** 4 / 4 - 2.0, rel=1e-14)


def test_charpoly_and_jury_conditions_against_numpy_roots():
    rng = np.random.default_rng(0)
    A, rho = ca.SX.sym("A", 3, 3), ca.SX.sym("rho")
    coeffs = ca.Function("c", [A], [ca.vertcat(*obj.charpoly3(A))])
    a = ca.SX.sym("a", 3)
    jury = ca.Function("j", [rho, a], [obj.jury_conditions(rho, a[0], a[1], a[2])])
    agree = 0
    for _ in range(400):
        M = rng.normal(size=(3, 3)) * rng.uniform(0.1, 1.0)
        c = np.asarray(coeffs(M)).ravel()
        np.testing.assert_allclose(np.r_[1.0, c], np.poly(M), atol=1e-12)
        r = rng.uniform(0.2, 2.0)
        radius = np.abs(np.roots(np.r_[1.0, c])).max()
        if abs(radius - r) < 1e-6:
            continue
        inside = bool(np.all(np.asarray(jury(r, c)) > 0))
        assert inside == (radius < r), (radius, r)
        agree += 1
    assert agree > 350


def test_deflated_root_conditions_against_numpy_roots():
    rng = np.random.default_rng(3)
    rho, a, z = ca.SX.sym("rho"), ca.SX.sym("a", 3), ca.SX.sym("z", 3)
    eq, ineq = obj.deflated_root_conditions(rho, a[0], a[1], a[2], z[0], z[1], z[2])
    f = ca.Function("f", [rho, a, z], [eq, ineq])
    for _ in range(400):
        lam = rng.uniform(-1, 1)
        if rng.random() < 0.5:
            pair = rng.uniform(-1, 1, 2)
        else:
            m, phi = rng.uniform(0, 1), rng.uniform(0, np.pi)
            pair = m * np.exp(1j * phi * np.array([1, -1]))
        roots = np.r_[lam, pair]
        c = np.real(np.poly(roots))[1:]
        b1, b0 = np.real(-pair.sum()), np.real(np.prod(pair))
        r = rng.uniform(0.05, 1.2)
        e, ineq_v = (np.asarray(v).ravel() for v in f(r, c, [lam, b1, b0]))
        np.testing.assert_allclose(e, 0, atol=1e-12)
        radius = np.abs(roots).max()
        if abs(radius - r) > 1e-9:
            assert bool(np.all(ineq_v >= 0)) == (radius < r), (roots, r)
    # the start values factor the characteristic polynomial of a matrix
    M = rng.normal(size=(3, 3))
    lam, b1, b0 = obj.deflation_start(M)
    e, _ = f(1.0, np.poly(M)[1:], [lam, b1, b0])
    np.testing.assert_allclose(np.asarray(e).ravel(), 0, atol=1e-10)


def test_spec_validation_names_the_problem():
    with pytest.raises(ValueError, match="objective"):
        DesignSpec("fastest")
    lo, hi = BOX
    with pytest.raises(ValueError, match=r"feet_lower_m\[1\]\[0\]"):
        DesignSpec("min_moment", ((-0.014, 0.017), (0.02, 0.004), (-0.016, -0.013)), hi)
    with pytest.raises(ValueError, match="frequency_bounds_hz"):
        DesignSpec("max_margin", frequency_bounds_hz=(12.0, 8.0))


@pytest.fixture(scope="module")
def min_moment():
    return optimize_design(Params(), [Design(0.25, 10.0)], DesignSpec("min_moment", *BOX))


def _nearby_gaits(feet, scale, seed, n=4):
    """Gaits at ``n`` random foot placements within ``scale`` [m] of ``feet``, inside BOX."""
    rng = np.random.default_rng(seed)
    lo, hi = np.asarray(BOX[0]), np.asarray(BOX[1])
    b = np.asarray(feet)
    for _ in range(n):
        nb = np.clip(b + rng.normal(scale=scale, size=(3, 2)), lo, hi)
        yield solve_gait(Params(), Design(0.25, 10.0, tuple(map(tuple, nb))))


def test_min_moment_optimum_is_verified_and_locally_optimal(min_moment, preferred):
    r = min_moment
    assert r.success, r.message
    check, nlp = r.recheck[0], r.nlp[0]
    assert check["verified"]
    assert nlp["moment_cost_N2m2s"] == pytest.approx(check["moment_cost_N2m2s"], rel=1e-4)
    assert check["moment_cost_N2m2s"] < moment_summary(preferred)["cost_N2m2s"]
    # independent local check: nearby feet inside the box cost more
    for g in _nearby_gaits(r.designs[0].feet, 3e-4, seed=1):
        assert moment_summary(g)["cost_N2m2s"] >= check["moment_cost_N2m2s"] * (1 - 1e-4)
    doc = r.to_dict()
    assert {"objective", "value", "variables", "feet_body_m", "margin", "moment_cost_N2m2s",
            "solver", "recheck"} <= set(doc)
    assert [v["name"] for v in doc["variables"]] == [f"b{i}_e{j}" for i in (1, 2, 3) for j in (1, 2)]
    from hexopt.results.io import to_jsonable
    json.dumps(to_jsonable(doc), allow_nan=False)


def test_max_margin_optimum_beats_its_neighbours():
    r = optimize_design(Params(), [Design(0.25, 10.0)], DesignSpec("max_margin", *BOX))
    assert r.success, r.message
    check, nlp = r.recheck[0], r.nlp[0]
    # the margin written smoothly in the NLP equals the one recomputed from scratch
    assert nlp["margin"] == pytest.approx(check["margin"], abs=1e-6)
    assert check["margin"] > 0.5           # the paper design has 0.11 (docs/design.md numbers)
    for g in _nearby_gaits(r.designs[0].feet, 2e-4, seed=2):
        assert 1 - g.spectral_radius <= check["margin"] + 1e-6


def test_epsilon_constraint_and_target_speed(min_moment):
    eps = 0.1
    r = optimize_design(Params(), [Design(0.25, 10.0)],
                        DesignSpec("min_moment", *BOX, min_margin=eps))
    assert r.success, r.message
    assert r.recheck[0]["margin"] >= eps - 1e-6
    assert r.moment_cost >= min_moment.moment_cost * (1 - 1e-6)
    r = optimize_design(Params(), [Design(0.25, 10.0)],
                        DesignSpec("max_margin", frequency_bounds_hz=(8.0, 12.0),
                                   target_speed_mps=0.265))
    assert r.success, r.message
    assert r.recheck[0]["mean_speed"] == pytest.approx(0.265, rel=1e-6)
    assert 8.0 <= r.designs[0].f_hz <= 12.0


def test_shipped_problems_map_to_specs():
    from hexopt.app.problem import load_problem
    for name, objective in (("max_margin", "max_margin"), ("min_moment", "min_moment")):
        prob = load_problem(f"problems/{name}.yaml")
        spec = spec_from_problem(prob)
        assert spec.objective == objective
        lo, hi = np.asarray(spec.feet_lower_m), np.asarray(spec.feet_upper_m)
        np.testing.assert_allclose(hi - lo, 0.006, atol=1e-12)
        np.testing.assert_allclose((hi + lo) / 2, TABLE1_FEET, atol=1e-12)
        assert [d.V_des for d in prob.designs()] == [0.25]


# --- fixed-hip protocols ----------------------------------------------------------------------

@pytest.mark.parametrize("kind,k_t", [("torque", None), ("torsion", 1e-4)])
def test_fixed_hip_models_reproduce_the_design_forces_on_the_design_path(kind, k_t):
    from hexopt.design.alternatives import alt_model
    P = Params()
    mdl = alt_model(P.harmonics, P.feet_convention, kind, k_t)
    for hips in ((0.0, 0.0, 0.0), (0.004, -0.002, 0.003)):
        p = LAYOUT.pack(P, Design(0.25, 10.0, d_shift=hips))
        for tau in np.linspace(0.002, 0.048, 7):
            x, y, xd, yd = (float(v) for v in model(P).design(tau, p)[:4])
            s = [x, y, 0.0, xd, yd, 0.0]
            Fx, Fy, _, _ = (np.asarray(o).ravel() for o in mdl.outputs(s, tau, [0, 0, 0], 1.0, p))
            dFx, dFy, _, _ = (np.asarray(o).ravel() for o in mdl.design(tau, p))
            np.testing.assert_allclose(np.r_[Fx, Fy], np.r_[dFx, dFy], atol=1e-12)


def test_prescribed_torques_with_hips_at_the_com_decouple_yaw():
    # With the stance durations held fixed, I theta'' = M(t) integrates directly: the omega
    # row of the stride map is (0, 0, 0, 1), a double unit eigenvalue with theta's.
    from hexopt.design.alternatives import fixed_duration_jacobian, solve_alternative
    P = Params()
    g = solve_alternative(P, 0.25, 10.0, "torque", "com")
    assert g.success, g.message
    J = fixed_duration_jacobian(P, g)
    np.testing.assert_allclose(J[3], [0, 0, 0, 1], atol=1e-10)
    np.testing.assert_allclose(J[2, :3], [0, 0, 1], atol=1e-10)
    assert J[2, 3] == pytest.approx(2 * g.stance_duration, rel=1e-10)


def test_stance_samples_put_a_node_on_the_kink():
    from hexopt.analysis.schedules import stance_samples
    t = stance_samples(0.06, 0.05, 100)
    assert t.size == 100 and 0.05 in t and t[0] == 0 and t[-1] == 0.06
    assert np.all(np.diff(t) > 0)


@pytest.mark.slow
def test_shipped_problems_give_verified_optima():
    from hexopt.app.problem import load_problem
    from hexopt.app.runner import solver_options
    for name in ("max_margin", "min_moment"):
        prob = load_problem(f"problems/{name}.yaml")
        r = optimize_design(prob.params(), prob.designs(), spec_from_problem(prob),
                            solver_options(prob))
        assert r.success, (name, r.message)
        assert all(c["verified"] for c in r.recheck)


@pytest.mark.slow
def test_stacked_speeds_share_a_touchdown_law():
    from hexopt.design.optimize import TouchdownLawTerm
    from hexopt.model.laws import APPENDIX_SLOPES, PROTOCOL_FREQUENCY
    P, law = Params(), PROTOCOL_FREQUENCY[3]
    speeds = (0.3, 0.4)
    # Slopes bounded by +-0.02 m/(m/s): Ipopt stops in seconds, several slopes on a bound
    # (at +-0.06 it took 131 iterations, 105 s uncompiled, for the same checks of the law).
    term = TouchdownLawTerm(P.feet, speeds, APPENDIX_SLOPES, 0.02)
    r = optimize_design(P, [Design(V, float(law(V))) for V in speeds], DesignSpec("max_margin"),
                        terms=[term])
    assert r.success, r.message
    worst_nlp = min(m["margin"] for m in r.nlp)
    assert r.margin == pytest.approx(worst_nlp, abs=1e-6)
    # each speed's feet follow the one law
    s = np.array([v["value"] for v in r.variables]).reshape(3, 2)
    for d in r.designs:
        np.testing.assert_allclose(d.feet, np.asarray(P.feet) + s * (d.V_des - 0.25), atol=1e-12)
