"""Interval-by-interval derivatives against CasADi's derivatives of the whole graph."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from hexopt.analysis.gait import SolverOptions
from hexopt.design.actuation.nlp import ActuationSpec, build
from hexopt.params import Design, Params
from hexopt.transcription.derivatives import (NotStructured, constraint_jacobian,
                                              lagrangian_hessian)
from hexopt.transcription.shooting import MappedCall


def _casadi_hessian(x, p, f, g):
    """CasADi's own: the expanded graph, hessian of lam_f f + lam_g' g, upper triangle."""
    F = ca.Function("fg", [x, p], [f, g]).expand()
    xs, ps = ca.SX.sym("x", x.shape[0]), ca.SX.sym("p", p.shape[0])
    lf, lg = ca.SX.sym("lam_f"), ca.SX.sym("lam_g", g.shape[0])
    fs, gs = F(xs, ps)
    return ca.Function("ref", [xs, ps, lf, lg],
                       [ca.triu(ca.hessian(lf * fs + ca.dot(lg, gs), xs)[0])])


def _casadi_jacobian(x, p, g):
    F = ca.Function("g", [x, p], [g]).expand()
    xs, ps = ca.SX.sym("x", x.shape[0]), ca.SX.sym("p", p.shape[0])
    gs = F(xs, ps)
    return ca.Function("ref", [xs, ps], [gs, ca.jacobian(gs, xs)])


def test_actuation_derivatives_equal_casadis():
    """Both calls (shooting intervals, sensitivity recursion), the feet free, the margin
    and the work slacks in: the Hessian and the constraint Jacobian equal CasADi's to
    rounding at random points and multipliers, the constraints themselves bitwise."""
    lo = [[-0.014, 0.017], [0.010, 0.004], [-0.016, -0.013]]
    hi = [[-0.008, 0.023], [0.016, 0.010], [-0.010, -0.007]]
    spec = ActuationSpec(weights=(("work", 1.0), ("margin", 0.5)), n_basis=4,
                         feet_lower_m=lo, feet_upper_m=hi, force_band=0.3, min_margin=0.1)
    anlp = build(Params(), Design(V_des=0.25, f_hz=10.0), spec, SolverOptions(intervals=8))
    st = anlp.stack
    assert [c.function.name() for c in st.calls] == ["interval", "sens_step"]
    mine = lagrangian_hessian(st.x, st.p, st.f, st.g, st.calls)
    ref = _casadi_hessian(st.x, st.p, st.f, st.g)
    jac, jac_ref = (constraint_jacobian(st.x, st.p, st.g, st.calls),
                    _casadi_jacobian(st.x, st.p, st.g))
    rng = np.random.default_rng(3)
    for _ in range(3):
        x = anlp.x0 * (1 + 1e-2 * rng.standard_normal(anlp.x0.size))
        lam = rng.standard_normal(st.g.shape[0])
        A = mine(x, st.p_value, 0.7, lam).full()
        B = ref(x, st.p_value, 0.7, lam).full()
        assert np.abs(B).max() > 1.0  # not a trivial 0 = 0
        np.testing.assert_allclose(A, B, rtol=0, atol=1e-13 * np.abs(B).max())
        (g, J), (g_ref, J_ref) = jac(x, st.p_value), jac_ref(x, st.p_value)
        np.testing.assert_array_equal(np.asarray(g), np.asarray(g_ref))
        J, J_ref = J.full(), J_ref.full()
        assert np.abs(J_ref).max() > 1.0
        np.testing.assert_allclose(J, J_ref, rtol=0, atol=1e-13 * np.abs(J_ref).max())


def test_threaded_intervals_give_the_serial_numbers_bit_for_bit(monkeypatch):
    """The per-interval maps shared among threads (derivatives.THREADS) evaluate every
    interval with the same operations: the same Hessian and Jacobian, bit for bit."""
    from hexopt.transcription import derivatives
    spec = ActuationSpec(weights=(("work", 1.0), ("margin", 0.5)), n_basis=4, force_band=0.3,
                         min_margin=0.1)
    st = build(Params(), Design(V_des=0.25, f_hz=10.0), spec, SolverOptions(intervals=6)).stack
    rng = np.random.default_rng(5)
    x = rng.standard_normal(st.x.shape[0]) * 1e-2 + 0.1
    lam = rng.standard_normal(st.g.shape[0])
    out = {}
    for threads in (1, 3):
        monkeypatch.setattr(derivatives, "THREADS", threads)
        H = lagrangian_hessian(st.x, st.p, st.f, st.g, st.calls)
        J = constraint_jacobian(st.x, st.p, st.g, st.calls)
        names = {n for k in range(H.n_instructions()) if H.instruction_MX(k).is_call()
                 for n in [H.instruction_MX(k).which_function().class_name()]}
        assert ("ThreadMap" in names) == (threads > 1)  # the threaded map is really used
        out[threads] = (H(x, st.p_value, 0.3, lam).full(), J(x, st.p_value)[1].full())
    assert np.abs(out[1][0]).max() > 1.0
    for a, b in zip(out[1], out[3]):
        np.testing.assert_array_equal(a, b)


def test_a_lagrangian_nonlinear_in_a_call_is_refused():
    s = ca.SX.sym("s", 2)
    fn = ca.Function("sq", [s], [ca.sin(s)])
    x, p = ca.MX.sym("x", 4), ca.MX.sym("p")
    inputs = (ca.reshape(x, 2, 2),)
    (z,) = (fn.map(2)(*inputs),)
    call = MappedCall(fn, 2, inputs, (z,))
    with pytest.raises(NotStructured, match="not affine in the mapped calls' outputs"):
        lagrangian_hessian(x, p, ca.sumsqr(z), ca.vec(z) * p, [call])
    with pytest.raises(NotStructured, match="not affine in the mapped calls' outputs"):
        constraint_jacobian(x, p, ca.vec(z) ** 2, [call])
    # a call recorded with other output nodes than the graph uses: it stays in the graph
    z2 = fn.map(2)(*inputs)
    with pytest.raises(NotStructured, match="still in the graph"):
        lagrangian_hessian(x, p, ca.sum1(ca.vec(z2)), ca.vec(z2), [call])
    # affine in z, but a call input is nonlinear in x
    inputs = (ca.reshape(x ** 2, 2, 2),)
    z = fn.map(2)(*inputs)
    with pytest.raises(NotStructured, match="inputs are not affine"):
        lagrangian_hessian(x, p, ca.sum1(ca.vec(z)), ca.vec(z), [MappedCall(fn, 2, inputs, (z,))])
