"""The per-interval derivative functions of an assembled NLP, compiled.

Each compiled piece is compared with the same piece in CasADi's virtual machine (bit for
bit: the generated C does the same operations), a Hessian in column blocks with CasADi's
Hessian of the whole expanded graph (to rounding), and a stack's Ipopt solve on compiled
pieces with its solve on uncompiled ones (the same iterations and iterates).
"""

import time

import casadi as ca
import numpy as np
import pytest

from hexopt import compiled
from hexopt.transcription import derivatives
from hexopt.transcription.derivatives import AssembledDerivatives
from hexopt.transcription.shooting import MappedCall

needs_cc = pytest.mark.skipif(compiled.compiler() is None, reason="no C compiler")


def _toy_nlp():
    """x (14), p (1); a call of ``toy(s[3], q[2])`` mapped over 4 intervals, its columns
    s from x[:12], q = x[12:] shared; f and g affine in the call's outputs."""
    s, q = ca.SX.sym("s", 3), ca.SX.sym("q", 2)
    out = ca.vertcat(ca.sin(s[0] * s[1]) * q[0], ca.exp(0.3 * s[2] * q[1]) + s[0] ** 3,
                     s[1] * s[2] * q[0] * q[1] + ca.cos(s[2]))
    fn = ca.Function("hx_toy_interval", [s, q], [out])
    x, p = ca.MX.sym("x", 14), ca.MX.sym("p")
    S, Q = ca.reshape(x[:12], 3, 4), x[12:]
    z = fn.map(4)(S, Q)
    call = MappedCall(fn, 4, (S, Q), (z,))
    f = p * ca.sum1(ca.vec(z)) + ca.sumsqr(x)
    g = ca.vertcat(ca.vec(z) - x[:12], x[12] * x[13])
    return x, p, f, g, [call]


def _reference(x, p, f, g):
    """CasADi's own Hessian (upper triangle) and Jacobian of the expanded graph."""
    F = ca.Function("fg", [x, p], [f, g]).expand()
    xs, ps = ca.SX.sym("x", x.shape[0]), ca.SX.sym("p", p.shape[0])
    lf, lg = ca.SX.sym("lam_f"), ca.SX.sym("lam_g", g.shape[0])
    fs, gs = F(xs, ps)
    H = ca.Function("H", [xs, ps, lf, lg], [ca.triu(ca.hessian(lf * fs + ca.dot(lg, gs), xs)[0])])
    J = ca.Function("J", [xs, ps], [ca.jacobian(gs, xs)])
    return H, J


def _point(seed=1):
    rng = np.random.default_rng(seed)
    return rng.uniform(-1, 1, 14), 0.7, 1.3, rng.standard_normal(13)


@pytest.fixture
def blocks(monkeypatch):
    """Any interval Hessian is split, into blocks of one or two columns."""
    monkeypatch.setattr(derivatives, "SPLIT_INSTRUCTIONS", 0)
    monkeypatch.setattr(derivatives, "BLOCK_INSTRUCTIONS", 40)


def _evaluate(x, p, f, g, calls):
    d = AssembledDerivatives(x, p, calls)
    H, J = d.hessian(f, g), d.jacobian(g)
    xv, pv, lf, lg = _point()
    return H(xv, pv, lf, lg).full(), J(xv, pv)[1].full(), d.pieces


def test_a_hessian_in_column_blocks_is_casadis_to_rounding(blocks, monkeypatch):
    """Split into blocks (uncompiled), the assembled Hessian and Jacobian equal CasADi's
    derivatives of the whole graph to 1e-14 of their largest entry."""
    monkeypatch.setenv("HEXOPT_COMPILE", "0")
    nlp = _toy_nlp()
    H, J, pieces = _evaluate(*nlp)
    names = [fn.name() for fn, _ in pieces.uncompiled]
    blocks = [n for n in names if n.startswith("hess_hx_toy_interval")]
    assert blocks == [f"hess_hx_toy_interval_{q}" for q in range(len(blocks))]
    assert len(blocks) >= 3 and sorted(set(names) - set(blocks)) == [
        "jac_hx_toy_interval", "jac_rest"]
    H_ref, J_ref = _reference(*nlp[:4])
    xv, pv, lf, lg = _point()
    Hr, Jr = H_ref(xv, pv, lf, lg).full(), J_ref(xv, pv).full()
    assert np.abs(Hr).max() > 1.0 and np.abs(Jr).max() > 1.0
    np.testing.assert_allclose(H, Hr, rtol=0, atol=1e-14 * np.abs(Hr).max())
    np.testing.assert_allclose(J, Jr, rtol=0, atol=1e-14 * np.abs(Jr).max())


@needs_cc
@pytest.mark.parametrize("split", [False, True])
def test_compiled_pieces_give_the_virtual_machines_numbers_bit_for_bit(tmp_path, monkeypatch,
                                                                       split):
    """Compiled (eager) and uncompiled, whole and in blocks: the same Hessian and Jacobian
    bit for bit; a later build finds every library by its recipe and loads it."""
    monkeypatch.setenv("HEXOPT_CACHE", str(tmp_path))
    if split:
        monkeypatch.setattr(derivatives, "SPLIT_INSTRUCTIONS", 0)
        monkeypatch.setattr(derivatives, "BLOCK_INSTRUCTIONS", 40)
    out = {}
    try:
        for mode in ("off", "eager", "auto"):
            compiled.configure(mode)
            out[mode] = _evaluate(*_toy_nlp())
    finally:
        compiled.configure()
    (H0, J0, p0), (H1, J1, p1), (H2, J2, p2) = out["off"], out["eager"], out["auto"]
    assert [fn.name() for fn, _ in p0.deferred] == ["hess_rest"]
    names = sorted(fn.name() for fn, _ in p0.uncompiled + p0.deferred)
    assert (len(names) > 4) == split
    assert sorted(p1.loaded) == names and not p1.uncompiled + p1.deferred  # compiled now
    assert sorted(p2.loaded) == names and not p2.uncompiled + p2.deferred  # from the cache
    assert np.abs(H0).max() > 1.0
    for A, B in ((H0, H1), (H0, H2), (J0, J1), (J0, J2)):
        np.testing.assert_array_equal(A, B)


@needs_cc
def test_a_detached_job_builds_every_piece_one_after_another(tmp_path, monkeypatch, blocks):
    """start_function_builds compiles the uncompiled pieces into the cache in one
    low-priority process (its markers and folder go when it is done); a second start
    meanwhile, or with nothing left to build, is refused; the libraries then load."""
    monkeypatch.setenv("HEXOPT_CACHE", str(tmp_path))
    H0, _, pieces = _evaluate(*_toy_nlp())
    assert pieces.uncompiled and not pieces.all_cached()
    assert compiled.start_function_builds(pieces.uncompiled)
    deadline = time.time() + 120
    while time.time() < deadline and not pieces.all_cached():
        time.sleep(0.2)
    assert pieces.all_cached()
    while time.time() < deadline and (list(tmp_path.glob("*.building"))
                                      or [p for p in tmp_path.iterdir() if p.is_dir()]):
        time.sleep(0.2)
    assert not list(tmp_path.glob("*.building"))
    assert not [p for p in tmp_path.iterdir() if p.is_dir()]
    assert not compiled.start_function_builds(pieces.uncompiled)  # nothing left to build
    H1, _, again = _evaluate(*_toy_nlp())
    assert not again.uncompiled and len(again.loaded) == len(pieces.uncompiled)
    np.testing.assert_array_equal(H0, H1)


@needs_cc
def test_a_deferred_piece_is_built_once_its_tally_passes_its_threshold(tmp_path, monkeypatch):
    """hess_rest (deferred) is not in the pieces' job; the time its SX function took to
    build (once) and its estimated time in the virtual machine add up over calls until
    DEFERRED_COMPILE_AFTER_S, then one detached build (avoid_stack) compiles it; the next
    assembly loads it and gives the virtual machine's Hessian bit for bit, and its tally
    no longer grows."""
    monkeypatch.setenv("HEXOPT_CACHE", str(tmp_path))
    H0, _, pieces = _evaluate(*_toy_nlp())
    (fn, key), = pieces.deferred
    assert fn.name() == "hess_rest" and fn.name() not in [f.name() for f, _ in pieces.uncompiled]
    tally = compiled._library_path(fn.name(), key).with_suffix(compiled.TALLY_SUFFIX)
    one = 1000 * fn.n_instructions() * derivatives.VM_SECONDS_PER_INSTRUCTION
    monkeypatch.setattr(derivatives, "DEFERRED_COMPILE_AFTER_S", 1e9)
    assert not pieces.tally_deferred(0)     # no Hessian yet: the build's seconds only
    built = float(tally.read_text())
    assert 0.0 < built < 10.0
    assert not pieces.tally_deferred(0) and float(tally.read_text()) == built  # counted once
    monkeypatch.setattr(derivatives, "DEFERRED_COMPILE_AFTER_S", built + 1.5 * one)
    assert not pieces.tally_deferred(1000)  # below the threshold: no build
    assert float(tally.read_text()) == pytest.approx(built + one, rel=1e-12)
    assert pieces.tally_deferred(1000)      # 2000 calls' worth: past it
    deadline = time.time() + 120
    while time.time() < deadline and not compiled.is_cached(fn.name(), key):
        time.sleep(0.2)
    assert compiled.is_cached(fn.name(), key)
    assert not pieces.tally_deferred(1000)  # built: not counted, not built again
    assert float(tally.read_text()) == pytest.approx(built + 2 * one, rel=1e-12)
    H1, _, again = _evaluate(*_toy_nlp())
    assert "hess_rest" in again.loaded and not again.deferred
    np.testing.assert_array_equal(H0, H1)


def test_a_job_is_not_started_for_pieces_being_built_or_past_the_cap(tmp_path, monkeypatch,
                                                                     blocks):
    """Fresh markers of every piece (another process builds them), or MAX_BACKGROUND_BUILDS
    markers of anything: no job starts."""
    monkeypatch.setenv("HEXOPT_CACHE", str(tmp_path))
    _, _, pieces = _evaluate(*_toy_nlp())
    if not compiled.enabled():
        pytest.skip("no compiler")
    markers = [compiled._library_path(fn.name(), key).with_suffix(".building")
               for fn, key in pieces.uncompiled]
    for m in markers:
        m.touch()
    assert not compiled.start_function_builds(pieces.uncompiled)
    for m in markers:
        m.unlink()
    others = [tmp_path / f"other_{i}.building" for i in range(compiled.MAX_BACKGROUND_BUILDS)]
    for m in others:
        m.touch()
    assert not compiled.start_function_builds(pieces.uncompiled)
    assert not [p for p in tmp_path.iterdir() if p.is_dir()]  # nothing was written


@needs_cc
def test_a_stack_switches_to_its_compiled_pieces_with_the_same_iterates(tmp_path, monkeypatch):
    """The lazy policy on a one-block stack with assembled derivatives (its shooting
    intervals): a slow enough uncompiled solve starts the detached build of its pieces;
    once they are in the cache the next solve rebuilds the nlpsol on them, and Ipopt takes
    the same steps (the same iterations, the solution bit for bit)."""
    from hexopt.analysis.gait import SolverOptions, solve_gait
    from hexopt.model.dynamics import model
    from hexopt.params import LAYOUT, Design, Params
    from hexopt.transcription import stack as stack_module
    from hexopt.transcription.periodic import GaitNLP, mean_speed
    from hexopt.transcription.stack import GaitStack, StackBlock
    from hexopt.transcription.terms import Objective, Variable
    monkeypatch.setenv("HEXOPT_CACHE", str(tmp_path))
    monkeypatch.setattr(stack_module, "COMPILE_AFTER_S", 0.0)
    P, D = Params(), Design(0.25, 10.0)
    g = solve_gait(P, D, SolverOptions(intervals=6, verify=False))
    assert g.success
    theta = ca.MX.sym("theta", 1)
    nlp = GaitNLP(model(P), "symmetric", g.grids[:1], free=("k_N_per_m",), design_symbol=theta)
    block = StackBlock(nlp, LAYOUT.pack(P, D), ((g.liftoff_legs[0] - 1) % 3,), D.omega)
    st = GaitStack([block], [Variable("theta", theta, 0.5, 2.0)],
                   [Objective("speed", (mean_speed(nlp) - 0.9 * g.mean_speed) ** 2)],
                   options={"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes",
                            "ipopt.tol": 1e-10}, calls=nlp.calls)
    x0 = np.r_[g.nlp_result.w, 1.0]
    ref = st.solve(x0)  # uncompiled; starts the build
    assert ref.success and not st.compiled and st._pieces.uncompiled
    # the deferred hess_rest: its build and its Hessians' estimated time tallied, far
    # below its threshold
    (rest, rest_key), = st._pieces.deferred
    hessians = st.solver.stats()["n_call_nlp_hess_l"]
    tally = compiled._library_path("hess_rest", rest_key).with_suffix(compiled.TALLY_SUFFIX)
    assert hessians >= ref.iterations > 0
    calls_s = hessians * rest.n_instructions() * derivatives.VM_SECONDS_PER_INSTRUCTION
    assert calls_s < float(tally.read_text()) < calls_s + 10.0
    assert not compiled.is_cached("hess_rest", rest_key)
    deadline = time.time() + 300
    while time.time() < deadline and not st._pieces.all_cached():
        time.sleep(0.5)
    assert st._pieces.all_cached()
    st.solve(x0)  # sees the libraries: the solver is rebuilt for the next solve
    res = st.solve(x0)
    assert st.compiled and res.success and res.iterations == ref.iterations
    np.testing.assert_array_equal(res.w, ref.w)
