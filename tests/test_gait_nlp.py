"""The open gait NLP (hexopt.transcription.periodic): design variables, objectives, controls,
per-solve bounds and outputs added from outside, each checked against an independent
computation (solve_gait's Newton path with its exact stride map, finite differences of
solve_gait, separate NLP objects)."""

from __future__ import annotations

import dataclasses
import functools

import casadi as ca
import numpy as np
import pytest

from hexopt.analysis.bifurcation import _asymmetry_nlp
from hexopt.analysis.gait import SolverOptions, solve_gait
from hexopt.model.dynamics import model
from hexopt.params import LAYOUT, Design, Params
from hexopt.transcription.periodic import GaitNLP, mean_speed
from hexopt.transcription.stack import GaitStack, StackBlock
from hexopt.transcription.terms import (Constraint, Control, ControlHook, DesignMap, Objective,
                                        Variable, p_read, p_slot)
from hexopt.transcription.shooting import StanceGrid

QUICK = SolverOptions(verify=False)
D = Design(0.25, 10.0)


@pytest.fixture(scope="module")
def gait():
    g = solve_gait(Params(), D, QUICK)
    assert g.success
    return g


def _lift(g):
    return [(g.liftoff_legs[0] - 1) % 3]


def _nlp(g, **kw):
    return GaitNLP(model(g.params), "symmetric", g.grids[:1], **kw)


def test_parameter_names_reach_the_parameter_vector():
    """p_slot is the one translation of layout names to positions of p: every entry of a
    packed p reads back by name, values pass in the layout's units (f_hz in Hz), a whole
    parameter is not one slot, and positions are not accepted as free variables."""
    P = Params()
    p = LAYOUT.pack(P, D)
    typed = {"V_des": D.V_des, "f_hz": D.f_hz, "m_kg": 0.0025, "b2_e1": 0.013, "A3_y": 0.0049}
    for name, value in typed.items():
        assert p_read(p, name) == value, name
    assert p_slot("f_hz", 10.0) == (LAYOUT.slice("f_hz").start, 10.0)
    with pytest.raises(KeyError):
        p_slot("feet", 0.0)                   # a parameter of six entries, not one slot
    with pytest.raises(TypeError):
        GaitNLP(model(P), "symmetric", (StanceGrid(40, False),), free=(0,))


def test_without_free_variables_ipopt_returns_solve_gaits_gait(gait):
    """Ipopt on the full NLP (Newton path off), started away from the gait, returns the
    gait solve_gait found by Newton on the condensed equations, and the registered output
    is the Gait's <v> (chord of its exact stride map over the period)."""
    nlp = _nlp(gait, newton=False, outputs={"mean_speed": mean_speed})
    p = LAYOUT.pack(gait.params, gait.design)
    w0 = gait.nlp_result.w * (1 + 1e-3)
    res = nlp.solve(p, _lift(gait), w0)
    assert res.success and res.method == "ipopt"
    np.testing.assert_allclose(res.w, gait.nlp_result.w, rtol=0, atol=1e-10)
    assert abs(res.outputs["mean_speed"] - gait.mean_speed) < 1e-12


def test_full_formulation_output_is_the_gaits_mean_speed():
    g = solve_gait(Params(), D, dataclasses.replace(QUICK, formulation="full"))
    assert g.success and not g.symmetric
    nlp = GaitNLP(model(g.params), "full", g.grids, outputs={"mean_speed": mean_speed,
                                                            "T_L": lambda n: n.durations[0]})
    out = nlp.evaluate(g.nlp_result.w, LAYOUT.pack(g.params, g.design))
    assert abs(out["mean_speed"] - g.mean_speed) < 1e-12
    assert out["T_L"] == g.stance_durations[0]


def test_a_free_stiffness_and_an_objective_of_the_test_alone(gait):
    """k (a model parameter) as a design variable and J(k) = T(k) + c (k - 1)^2 as the
    objective, both defined here: the optimum satisfies T'(k) + 2 c (k - 1) = 0 with T'
    from central differences of solve_gait at fixed k, and the NLP's T is solve_gait's."""
    c = 1e-2

    def cost(n):
        return n.stance(0).T + c * (n.variable("k_N_per_m") - 1.0) ** 2

    nlp = _nlp(gait, free=("k_N_per_m",), objectives=[Objective("duration", cost)])
    p = LAYOUT.pack(gait.params, gait.design)
    res = nlp.solve(p, _lift(gait), np.r_[gait.nlp_result.w, 1.0],
                    bounds={"k_N_per_m": (0.5, 2.0)})
    assert res.success, res.status
    k = float(res.w[nlp.index["k_N_per_m"]])
    assert 1.01 < k < 1.5                                  # interior, away from k = 1

    def T(kk):
        g = solve_gait(dataclasses.replace(gait.params, k=kk), gait.design, QUICK)
        assert g.success and g.grids == gait.grids
        return g.stance_durations[0]

    h = 1e-4
    dT = (T(k + h) - T(k - h)) / (2 * h)
    assert abs(dT + 2 * c * (k - 1.0)) < 1e-6 * abs(dT)
    assert res.w[nlp.index["T0"]] == pytest.approx(T(k), abs=1e-12)


def test_a_new_variable_setting_two_entries(gait):
    """A hip shift "hip" that sets both d_shift1 and d_shift_l1 (the rest lengths follow
    the shifted hip): minimising (<v> - v*)^2 with v* the <v> that solve_gait finds at a
    1 mm shift returns that shift."""
    P = gait.params
    target = solve_gait(P, Design(0.25, 10.0, d_shift=(1e-3, 0.0, 0.0), l_follows_shift=True),
                        QUICK)
    assert target.success and target.grids == gait.grids
    hip = DesignMap(("hip",), lambda v: {"d_shift1": v["hip"], "d_shift_l1": v["hip"]})
    nlp = _nlp(gait, design=hip, outputs={"v": mean_speed},
               objectives=[Objective("speed", lambda n: (mean_speed(n) - target.mean_speed) ** 2,
                                     weight=1e4)])
    res = nlp.solve(LAYOUT.pack(P, gait.design), _lift(gait), np.r_[gait.nlp_result.w, 0.0],
                    bounds={"hip": (-3e-3, 3e-3)})
    assert res.success, res.status
    assert abs(res.w[nlp.index["hip"]] - 1e-3) < 1e-9
    assert abs(res.outputs["v"] - target.mean_speed) < 1e-12
    p_opt = nlp.p_value(LAYOUT.pack(P, gait.design), res.w[nlp.index["q"]])
    assert p_read(p_opt, "d_shift1") == p_read(p_opt, "d_shift_l1") == res.w[nlp.index["hip"]]
    assert p_read(p_opt, "d_shift2") == 0.0


def test_free_frequency_bounds_the_phase(gait):
    """With f_hz free the durations are bounded through their phase T Omega / pi (the
    kink side), and fixing f_hz by its bounds gives solve_gait's gait at that frequency
    (to Ipopt's stopping test: started from the 10 Hz gait it stops within 6e-9 of it, a
    start at the 11 Hz gait stays within 1e-13)."""
    nlp = _nlp(gait, free=("f_hz",), newton=False)
    assert nlp.omega_free and "phase" in nlp.constraint_index
    g11 = solve_gait(gait.params, Design(0.25, 11.0), QUICK)
    assert g11.success and g11.grids == gait.grids
    res = nlp.solve(LAYOUT.pack(gait.params, gait.design), _lift(gait),
                    np.r_[gait.nlp_result.w, 11.0], bounds={"f_hz": (11.0, 11.0)})
    assert res.success
    np.testing.assert_allclose(res.w[:-1], g11.nlp_result.w, rtol=0, atol=1e-8)
    assert res.w[-1] == 11.0
    assert 0.2 <= res.constraints["phase"].item() <= 1.0
    near = nlp.solve(LAYOUT.pack(gait.params, gait.design), _lift(gait),
                     np.r_[g11.nlp_result.w, 11.0], bounds={"f_hz": (11.0, 11.0)})
    np.testing.assert_allclose(near.w[:-1], g11.nlp_result.w, rtol=0, atol=1e-12)


@functools.lru_cache(maxsize=None)
def _speed_nlp(mdl, grid):
    """A cached NLP (as the analysis layer caches them): V_des free, <v> fixed by a named
    constraint whose bounds each caller sets per solve."""
    return GaitNLP(mdl, "symmetric", (grid,), free=("V_des",),
                   constraints=[Constraint("speed", mean_speed, 0.0, 0.0)])


def test_per_solve_bounds_leave_a_cached_nlp_unchanged(gait):
    """Interleaved solves with different bounds on one cached object give exactly the
    results of separate objects, and the object's own bounds never change."""
    mdl, grid, lift = model(gait.params), gait.grids[0], _lift(gait)
    p = LAYOUT.pack(gait.params, gait.design)
    w0 = np.r_[gait.nlp_result.w, 0.25]
    shared = _speed_nlp(mdl, grid)
    assert _speed_nlp(mdl, grid) is shared
    before = shared.bounds(gait.design.omega, lift)
    targets = (0.26, 0.28, 0.26)
    on_shared = [shared.solve(p, lift, w0, bounds={"speed": (v, v)}) for v in targets]
    separate = [_speed_nlp.__wrapped__(mdl, grid).solve(p, lift, w0, bounds={"speed": (v, v)})
                for v in targets]
    for a, b, v in zip(on_shared, separate, targets):
        assert a.success and b.success
        np.testing.assert_array_equal(a.w, b.w)
        assert abs(a.constraints["speed"].item() - v) < 1e-12
    np.testing.assert_array_equal(on_shared[0].w, on_shared[2].w)
    for x, y in zip(before, shared.bounds(gait.design.omega, lift)):
        np.testing.assert_array_equal(x, y)
    # per-solve terms run on a derived NLP; the cached one keeps its terms
    res = shared.solve(p, lift, w0, bounds={"speed": (0.27, 0.27)},
                       objectives=[Objective("V", lambda n: n.variable("V_des"))])
    assert res.success and shared.objectives == () and len(shared.constraints) == 1


def test_interleaved_circling_solves_on_the_cached_nlp():
    """The cached circling NLP (V_des free, asymmetry A = a per solve): solves with
    different amplitudes, interleaved on the one shared object, equal those of separate
    objects; the mirror-image amplitudes -+a give the same V_des (the two families are
    reflections); and the shared object's default A = 0 is untouched."""
    g = solve_gait(Params(), Design(0.21, 10.0), dataclasses.replace(QUICK, formulation="full"))
    assert g.success
    mdl = model(g.params)
    nlp = _asymmetry_nlp(mdl, g.grids)
    assert _asymmetry_nlp(mdl, g.grids) is nlp
    p = LAYOUT.pack(g.params, g.design)
    lift = [(leg - 1) % 3 for leg in g.liftoff_legs]
    w0 = np.r_[g.nlp_result.w, 0.21]

    def run(obj, a):
        res = obj.solve(p, lift, w0, bounds={"asymmetry": (a, a), "V_des": (0.1, 0.35)})
        assert res.success, res.status
        assert abs(res.constraints["asymmetry"].item() - a) < 1e-9
        return res

    amps = (0.05, 0.3, -0.05, 0.05)
    shared = [run(nlp, a) for a in amps]
    alone = [run(_asymmetry_nlp.__wrapped__(mdl, g.grids), a) for a in amps]
    for x, y in zip(shared, alone):
        np.testing.assert_array_equal(x.w, y.w)
    np.testing.assert_array_equal(shared[0].w, shared[3].w)
    V = [r.w[nlp.index["V_des"]] for r in shared]
    assert abs(V[0] - V[2]) < 1e-9 and abs(V[0] - V[1]) > 1e-5
    _, _, lbg, ubg = nlp.bounds(g.design.omega, lift)
    sl = nlp.constraint_index["asymmetry"]
    assert lbg[sl].tolist() == ubg[sl].tolist() == [0.0]


def _push(mdl, s, tau, td, sigma, p, u):
    """A trivial control: an extra forward acceleration u [m/s^2] of the body."""
    f = mdl.rhs(s, tau, td, sigma, p)
    return f + ca.vertcat(0, 0, 0, u["push"], 0, 0)


def test_a_control_fixed_at_zero_gives_the_gait_without_controls(gait):
    hook = ControlHook(_push)
    nlp = _nlp(gait, controls=[Control("push")], hook=hook)
    n = gait.grids[0].n_intervals
    assert nlp.control("push").shape == (1, n + 1)
    assert nlp.index["push"].size == n + 1
    p = LAYOUT.pack(gait.params, gait.design)
    w0 = nlp.pack(*nlp.unpack(np.r_[gait.nlp_result.w])[:2]) * (1 + 1e-4)
    res = nlp.solve(p, _lift(gait), w0, bounds={"push": (0.0, 0.0)})
    assert res.success
    np.testing.assert_allclose(res.w[:-(n + 1)], gait.nlp_result.w, rtol=0, atol=1e-10)
    np.testing.assert_array_equal(nlp.controls_of(res.w)["push"][0], np.zeros((1, n + 1)))


def test_a_control_changes_the_gait_as_a_constant_push(gait):
    """Independent check of how the control enters: a constant push u0 on the grid gives
    the gait of a model whose rhs has the push built in (a separate NLP without
    controls)."""
    u0 = 0.05
    nlp = _nlp(gait, controls=[Control("push")], hook=ControlHook(_push))
    n = gait.grids[0].n_intervals
    p = LAYOUT.pack(gait.params, gait.design)
    res = nlp.solve(p, _lift(gait), nlp.pack(*nlp.unpack(gait.nlp_result.w)[:2]),
                    bounds={"push": (u0, u0)})
    assert res.success

    class Pushed:
        """The model with the push in its rhs (hashable for the function caches)."""

        def __init__(self, mdl):
            self.mdl = mdl

        def __getattr__(self, name):
            return getattr(self.mdl, name)

        def rhs(self, s, tau, td, sigma, pp):
            return self.mdl.rhs(s, tau, td, sigma, pp) + ca.DM([0, 0, 0, u0, 0, 0])

    ref = GaitNLP(Pushed(model(gait.params)), "symmetric", gait.grids[:1], newton=False)
    r2 = ref.solve(p, _lift(gait), gait.nlp_result.w)
    assert r2.success
    np.testing.assert_allclose(res.w[:-(n + 1)], r2.w, rtol=0, atol=1e-10)
    assert np.max(np.abs(r2.w - gait.nlp_result.w)) > 1e-6        # the push does something


def test_a_stack_of_two_blocks_shares_its_design_variable(gait):
    """Two speeds sharing one free stiffness through a GaitStack: the first block's <v> is
    fixed by a named constraint at the <v> solve_gait finds with k = 1.2, so the stack
    returns k = 1.2 and, at the shared k, solve_gait's gaits at both speeds."""
    P = gait.params
    mdl, grid, lift = model(P), gait.grids[0], tuple(_lift(gait))
    k_true = 1.2
    gaits = [solve_gait(dataclasses.replace(P, k=k_true), Design(V, 10.0), QUICK)
             for V in (0.25, 0.27)]
    assert all(g.success and g.grids == gait.grids for g in gaits)
    theta = ca.MX.sym("theta", 1)
    blocks, x0 = [], []
    for i, (V, g) in enumerate(zip((0.25, 0.27), gaits)):
        design = Design(V, 10.0)
        nlp = GaitNLP(mdl, "symmetric", (grid,), free=("k_N_per_m",), design_symbol=theta)
        speed = (Constraint("speed", mean_speed(nlp), g.mean_speed, g.mean_speed),)
        blocks.append(StackBlock(nlp, LAYOUT.pack(P, design), lift, design.omega,
                                 constraints=speed if i == 0 else (),
                                 outputs={"T": nlp.stance(0).T}))
        x0.append(solve_gait(P, design, QUICK).nlp_result.w)
    stack = GaitStack(blocks, [Variable("theta", theta, 0.5, 2.0)],
                      [Objective("zero", 0 * theta[0])],
                      options={"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes",
                               "ipopt.tol": 1e-12})
    assert stack.blocks[0].nlp._uncompiled_solver is None      # blocks never build an nlpsol
    res = stack.solve(np.r_[x0[0], x0[1], 1.0])
    assert res.success, res.status
    assert abs(res.w[stack.index["theta"]].item() - k_true) < 1e-8
    for k, g in enumerate(gaits):
        np.testing.assert_allclose(stack.block_w(res.w, k), g.nlp_result.w, rtol=0, atol=1e-9)
        assert res.outputs[f"T[{k}]"] == pytest.approx(g.stance_durations[0], abs=1e-11)


def test_control_interpolation_inside_an_interval(gait):
    """A ramp u(tau) = c tau is reproduced exactly by linear interpolation of its node
    values, and a zero-order hold (a custom ``interpolate``) sees only the start value:
    one controlled interval against the uncontrolled interval of a model with that push
    written into its rhs."""
    from hexopt.transcription.shooting import interval_function
    from hexopt.transcription.terms import controlled_interval_function
    mdl = model(gait.params)
    p = LAYOUT.pack(gait.params, gait.design)
    s = np.r_[0.0, 0.0, 0.05, 0.0, 0.27, 1.7]      # a touchdown state near the gait's
    tau0, h, c = 0.01, 0.004, 3.0

    class Pushed:
        def __init__(self, mdl, push):
            self.mdl, self.push = mdl, push

        def __getattr__(self, name):
            return getattr(self.mdl, name)

        def rhs(self, x, tau, td, sigma, pp):
            return self.mdl.rhs(x, tau, td, sigma, pp) + ca.vertcat(0, 0, 0, self.push(tau), 0, 0)

    for interp, push in ((None, lambda t: c * t), (lambda ua, ub, r, hh: ua, lambda t: c * tau0)):
        ctrl = (Control("push", interpolate=interp),)
        fn = controlled_interval_function(mdl, 2, ctrl, ControlHook(_push))
        x_c, F_c = fn(s, tau0, h, s[:3], 1.0, p, c * tau0, c * (tau0 + h))
        x_r, F_r = interval_function(Pushed(mdl, push), 2)(s, tau0, h, s[:3], 1.0, p)
        np.testing.assert_allclose(np.asarray(x_c), np.asarray(x_r), rtol=1e-14, atol=1e-15)
        np.testing.assert_allclose(np.asarray(F_c), np.asarray(F_r), rtol=1e-14, atol=1e-18)
