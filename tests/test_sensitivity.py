"""Exact gait sensitivities against central finite differences of the full solve.

Two gaits of protocol I (f = 10 Hz):
- the preferred gait, V_des = 0.25 m/s (spectral radius 0.8895, all eigenvalues real);
- V_des = 0.2085 m/s, 0.0011 m/s above the pitchfork at 0.20739 m/s (results/claims.md):
  the real eigenvalue is 0.998 (margin 0.0018, so margin elasticities are ~1000 times
  larger) and the other two form a complex pair, so the modulus derivative of a pair is
  checked too.  The pitchfork breaks the mirror symmetry, so the symmetric shooting
  system stays regular there and the fixed point keeps its derivative.

The finite differences re-solve the gait at p +- h (Newton warm-started from the gait,
tolerance 1e-12) and recompute every result from scratch; h = 1e-4 |p| gives
truncation and solver errors near 1e-8 relative, so 1e-5 relative is a real check.
"""

import numpy as np
import pytest

from hexopt import Design, Params
from hexopt.analysis.gait import SolverOptions, gait_nlp, solve_gait
from hexopt.analysis.sensitivity import (CONTRACT_RESULTS, eigenvalue_derivatives,
                                         gait_sensitivity, with_entry)
from hexopt.errors import ParameterError
from hexopt.maps.stability import spectrum, stride_map_numeric
from hexopt.model.dynamics import model as standard_model
from hexopt.params import LAYOUT
from hexopt.results.records import DerivativeStatus, GaitRecord
from hexopt.sim.simulator import state_to_section

RTOL = 1e-5
OPTS = SolverOptions(verify=False)


@pytest.fixture(scope="module")
def preferred():
    g = solve_gait(Params(), Design(0.25, 10.0))
    assert g.success
    return g, gait_sensitivity(g)


@pytest.fixture(scope="module")
def near_pitchfork():
    g = solve_gait(Params(), Design(0.2085, 10.0))
    assert g.success and 0.99 < g.spectral_radius < 1.0
    return g, gait_sensitivity(g)


def _results(g):
    lam = np.sort(np.abs(g.spectrum.nontrivial))[::-1]
    return {"spectral_radius": g.spectral_radius, "margin": 1 - g.spectral_radius,
            "mean_speed": g.mean_speed, "stride_period": g.stride_period,
            "fixed_point_v": g.fixed_point[0], "fixed_point_theta": g.fixed_point[2],
            "fixed_point_omega": g.fixed_point[3], "abs_eigenvalue_2": lam[1],
            "abs_eigenvalue_3": lam[2]}


def _check_full_solve(gait, sens, names):
    """Central differences of solve_gait (a new Params / Design at p +- h)."""
    worst = 0.0
    for name in names:
        p0 = sens.p[sens.parameters.index(name)]
        h = 1e-4 * abs(p0)
        hi = _results(solve_gait(*with_entry(gait.params, gait.design, name, p0 + h), OPTS,
                                 guess=gait))
        lo = _results(solve_gait(*with_entry(gait.params, gait.design, name, p0 - h), OPTS,
                                 guess=gait))
        for res in hi:
            fd = (hi[res] - lo[res]) / (2 * h)
            exact = sens.derivative(res, name)
            err = abs(exact - fd) / abs(fd)
            worst = max(worst, err)
            assert err < RTOL, (name, res, exact, fd)
    return worst


PARAMS_FULL = ("m_kg", "I_kg_m2", "k_N_per_m", "b1_e2", "f_hz", "V_des", "A2_x")


def test_preferred_gait_matches_full_solve_differences(preferred):
    _check_full_solve(*preferred, PARAMS_FULL)


def test_near_pitchfork_matches_full_solve_differences(near_pitchfork):
    g, s = near_pitchfork
    lam = g.spectrum.nontrivial
    assert np.count_nonzero(np.abs(lam.imag) > 1e-6) == 2  # the pair is checked
    _check_full_solve(g, s, ("m_kg", "k_N_per_m", "b1_e2", "f_hz", "V_des"))


def _resolve(gait, p):
    """The gait re-solved at the raw parameter vector p (any entry, even one no Params
    holds alone): Newton on the shooting equations, then the stride map."""
    mdl = standard_model(gait.params)
    grid = gait.grids[0]
    nlp = gait_nlp(mdl, "symmetric", (grid,), 1e-12, 200, "auto")
    lift = (gait.liftoff_legs[0] - 1) % 3
    res = nlp.solve(p, [lift], gait.nlp_result.w)
    assert res.success and res.method == "newton"
    s0, stances, _ = nlp.unpack(res.w)
    x, T = state_to_section(s0), stances[0][1]
    e = np.eye(3)[lift]
    _, DP, _, _, _, s_end = (np.asarray(v) for v in
                             stride_map_numeric(mdl, grid, grid)(x, T, T, p, e, e))
    rho = spectrum(DP).spectral_radius
    return {"spectral_radius": rho, "margin": 1 - rho,
            "mean_speed": float(np.hypot(s_end[0, 0], s_end[1, 0]) / (2 * T)),
            "stride_period": 2 * T, "fixed_point_v": x[0], "fixed_point_omega": x[3]}


def test_every_parameter_against_shooting_differences(preferred):
    """All 29 entries, by re-solving the shooting equations at p +- h."""
    g, s = preferred
    assert s.parameters == LAYOUT.names
    for j, name in enumerate(s.parameters):
        p0 = s.p[j]
        h = 1e-4 * abs(p0) if p0 != 0 else 1e-6
        p_hi, p_lo = s.p.copy(), s.p.copy()
        p_hi[j] += h
        p_lo[j] -= h
        hi, lo = _resolve(g, p_hi), _resolve(g, p_lo)
        for res in hi:
            fd = (hi[res] - lo[res]) / (2 * h)
            exact = s.derivative(res, name)
            # relative, with a floor for derivatives that vanish (joints: exactly 0)
            scale = abs(hi[res]) * 1e-7 / max(abs(p0), 1e-3)
            assert abs(exact - fd) <= RTOL * abs(fd) + scale, (name, res, exact, fd)
        if name.startswith("c"):  # joints only enter the moments, never the gait itself
            assert all(s.derivative(r, name) == 0.0 for r in CONTRACT_RESULTS)


def test_elasticities_and_contract(preferred):
    g, s = preferred
    el = s.elasticities("margin")
    for j, name in enumerate(s.parameters):
        if s.p[j] == 0.0:
            assert np.isnan(el[j]), name  # undefined at p = 0 (the hip shifts)
        else:
            assert el[j] == pytest.approx(s.p[j] * s.derivative("margin", name) / s.values["margin"])
    ranked = s.ranked("margin", top=5)
    assert [abs(e) for _, _, e in ranked] == sorted((abs(e) for _, _, e in ranked), reverse=True)
    contract = s.contract()
    assert set(CONTRACT_RESULTS) <= set(contract)
    assert set(contract["margin"]) == set(LAYOUT.names)
    for name in LAYOUT.names:
        assert contract["margin"][name] == -contract["spectral_radius"][name]
    # the record round trip (JSON form)
    rec = GaitRecord.from_dict({**g.record().to_dict(), "sensitivity": contract,
                                "sensitivity_details": s.details().to_dict()})
    assert rec.sensitivity["mean_speed"]["V_des"] == s.derivative("mean_speed", "V_des")
    assert rec.sensitivity_details.status["spectral_radius"] is DerivativeStatus.EXACT


# --- eigenvalue perturbation on matrices with known answers -----------------------------------
def test_complex_pair_modulus_derivative():
    # B = r R(phi) (+ a small third eigenvalue); |lambda| = r, d|lambda|/dr = 1, 0 for phi
    r, phi = 0.7, 0.4
    c, s_ = np.cos(phi), np.sin(phi)
    B = np.array([[r * c, -r * s_, 0], [r * s_, r * c, 0], [0, 0, 0.1]])
    dB = np.zeros((3, 3, 2))
    dB[:2, :2, 0] = [[c, -s_], [s_, c]]                       # d/dr
    dB[:2, :2, 1] = r * np.array([[-s_, -c], [c, -s_]])       # d/dphi
    lam, dlam, dabs, st = eigenvalue_derivatives(B, dB)
    assert st == [DerivativeStatus.EXACT] * 3
    np.testing.assert_allclose(dabs[:2], [[1, 0], [1, 0]], atol=1e-14)
    np.testing.assert_allclose(dabs[2], [0, 0], atol=1e-14)
    # d lambda = e^{i phi} dr + i r e^{i phi} dphi for the member with Im > 0
    k = int(np.argmax(lam[:2].imag))
    np.testing.assert_allclose(dlam[k], [np.exp(1j * phi), 1j * r * np.exp(1j * phi)], atol=1e-14)


def test_repeated_eigenvalues_are_reported_not_differentiated():
    from hexopt.analysis.sensitivity import _spectral_radius
    dB = np.random.default_rng(0).normal(size=(3, 3, 4))
    for B in (np.diag([0.5, 0.5, 0.1]),                        # semisimple
              np.array([[0.5, 1.0, 0], [0, 0.5, 0], [0, 0, 0.1]])):  # defective (Jordan)
        lam, dlam, dabs, st = eigenvalue_derivatives(B, dB)
        assert st[:2] == [DerivativeStatus.REPEATED] * 2
        assert np.all(np.isnan(dabs[:2])) and np.all(np.isfinite(dabs[2]))
        rho, drho, rst, one = _spectral_radius(lam, dabs, st)
        assert rho == pytest.approx(0.5) and rst is DerivativeStatus.REPEATED
        assert np.all(np.isnan(drho))


def test_tied_spectral_radius_has_one_sided_derivatives():
    from hexopt.analysis.sensitivity import _spectral_radius
    B = np.diag([0.5, -0.5, 0.1])
    dB = np.zeros((3, 3, 1))
    dB[0, 0, 0], dB[1, 1, 0] = 1.0, 1.0      # lambda_1 = 0.5 + t, lambda_2 = -0.5 + t
    lam, dlam, dabs, st = eigenvalue_derivatives(B, dB)
    rho, drho, rst, one = _spectral_radius(lam, dabs, st)
    assert rst is DerivativeStatus.TIED and np.isnan(drho[0])
    # rho(t) = 0.5 + |t|: slope -1 ... +1 -> one-sided (min, max) = (-1, +1)
    assert one[0][0] == pytest.approx(-1.0) and one[1][0] == pytest.approx(1.0)


def test_with_entry_refuses_entries_no_field_holds():
    with pytest.raises(ParameterError):
        with_entry(Params(), Design(0.25), "d_shift_l1", 0.001)
    with pytest.raises(ParameterError):  # the impulse balance of Params
        with_entry(Params(), Design(0.25), "A1_y", -0.005)
    p, d = with_entry(Params(), Design(0.25), "b2_e1", 0.014)
    assert LAYOUT.pack(p, d)[LAYOUT.slice("b2_e1")][0] == 0.014


def test_claims_foot_table_is_the_exact_derivative():
    """claims.md's foot-placement table (protocol III, 0.30 m/s) against re-solves at
    b +- 1e-6 m; the sign pattern is what the claim rests on."""
    from hexopt.paper.runs import foot_section, foot_sensitivity
    gait, rows = foot_sensitivity()
    for leg, ax, d, _, _ in rows[:3]:
        name = f"b{leg}_{ax}"
        p0 = dict(zip(LAYOUT.names, LAYOUT.pack(gait.params, gait.design)))[name]
        hi = solve_gait(*with_entry(gait.params, gait.design, name, p0 + 1e-6), OPTS, guess=gait)
        lo = solve_gait(*with_entry(gait.params, gait.design, name, p0 - 1e-6), OPTS, guess=gait)
        assert d == pytest.approx((hi.spectral_radius - lo.spectral_radius) / 2e-6, rel=RTOL)
    lines = foot_section()
    assert "every one of those moves raises the spectral radius" in lines[2]
    assert len([ln for ln in lines if ln.startswith("| 1 |") or ln.startswith("| 2 |")
                or ln.startswith("| 3 |")]) == 6


def test_circling_gait_full_formulation():
    """A circling gait of protocol I (V_des = 0.13 m/s, full-stride formulation, theta0 = 0
    gauge), started from a rounded guess of results/protocol1: derivatives of a gait
    without the mirror symmetry.  Its derivatives are large (rho = 0.97, near the pitchfork
    at 0.117 m/s) and curved, so h = 1e-5 |p| (the error falls as h^2: 6e-6 at 1e-4)."""
    from hexopt.sim.simulator import section_to_state
    g = solve_gait(Params(), Design(0.13, 10.0), OPTS, formulation="full",
                   initial_state=section_to_state([0.1596, -0.1633, 0.0, 3.445]),
                   initial_durations=[0.04554, 0.04864], initial_legs=[3, 6])
    assert g.success and not g.symmetric and abs(g.delta_theta) > 0.1
    s = gait_sensitivity(g)
    for name in ("m_kg", "b1_e2", "V_des"):
        p0 = s.p[s.parameters.index(name)]
        h = 1e-5 * abs(p0)
        hi, lo = (solve_gait(*with_entry(g.params, g.design, name, p0 + d), OPTS, guess=g,
                             formulation="full") for d in (h, -h))
        for res, get in (("spectral_radius", lambda x: x.spectral_radius),
                         ("mean_speed", lambda x: x.mean_speed),
                         ("stride_period", lambda x: x.stride_period),
                         ("fixed_point_delta", lambda x: x.fixed_point[1]),
                         ("fixed_point_omega", lambda x: x.fixed_point[3])):
            fd = (get(hi) - get(lo)) / (2 * h)
            assert s.derivative(res, name) == pytest.approx(fd, rel=RTOL), (name, res)
        assert s.derivative("fixed_point_theta", name) == 0.0  # the gauge


def test_moment_cost_derivatives(preferred):
    """The joints enter the moment cost only.  Its value matches the simulated stride's
    (hexopt.design.moments, DOP853 and Simpson on 401 samples per stance) to 1e-5; its
    derivatives match re-solves at p +- h both through the same node quadrature (1e-5)
    and through the independent simulation (3e-5: its quadrature differs by ~1e-6)."""
    from hexopt.design.moments import moment_summary
    g, s = preferred
    assert s.values["moment_cost"] == pytest.approx(moment_summary(g)["cost_N2m2s"], rel=1e-5)
    for name in ("c1_e1", "c2_e2", "b1_e2", "m_kg"):
        p0 = s.p[s.parameters.index(name)]
        h = 1e-4 * abs(p0)
        hi, lo = (solve_gait(*with_entry(g.params, g.design, name, p0 + d), OPTS, guess=g)
                  for d in (h, -h))
        fd = (gait_sensitivity(hi).values["moment_cost"]
              - gait_sensitivity(lo).values["moment_cost"]) / (2 * h)
        sim = (moment_summary(hi)["cost_N2m2s"] - moment_summary(lo)["cost_N2m2s"]) / (2 * h)
        exact = s.derivative("moment_cost", name)
        assert exact == pytest.approx(fd, rel=RTOL), name
        assert exact == pytest.approx(sim, rel=3e-5), name


def test_dominant_complex_pair_near_neimark_sacker():
    """V_des = 0.58 m/s, 0.01 m/s below protocol I's Neimark-Sacker point (0.5897): the
    spectral radius is the modulus of a complex pair (rho = 0.977), differentiated as one
    modulus.  Started from a rounded guess of results/basins_protocol1."""
    from hexopt.sim.simulator import section_to_state
    g = solve_gait(Params(), Design(0.58, 10.0), OPTS,
                   initial_state=section_to_state([0.6088, -0.04414, 0.07198, -0.0819]),
                   initial_durations=[0.04881], initial_legs=[3])
    assert g.success
    lam = g.spectrum.nontrivial
    top = lam[np.argsort(-np.abs(lam))][:2]
    assert abs(top[0].imag) > 0.1 and top[0] == pytest.approx(np.conj(top[1]))
    s = gait_sensitivity(g)
    assert s.status["spectral_radius"] is DerivativeStatus.EXACT
    for name in ("m_kg", "b1_e2", "k_N_per_m"):
        p0 = s.p[s.parameters.index(name)]
        h = 1e-5 * abs(p0)
        hi, lo = (solve_gait(*with_entry(g.params, g.design, name, p0 + d), OPTS, guess=g)
                  for d in (h, -h))
        fd = (hi.spectral_radius - lo.spectral_radius) / (2 * h)
        assert s.derivative("spectral_radius", name) == pytest.approx(fd, rel=RTOL), name
