"""The solve pipeline's circling search: in parallel, on frozen motions, and the lazy
compile of Ipopt's NLPs.

Checks: the search with two worker processes returns the records, gaits and orbits of the
serial search, in the same order (protocol III at 0.34 and 0.35 m/s: straight gaits with
a real eigenvalue above 1 that settle onto circling gaits), and so do the circling
families from protocol I's pitchfork near 0.207 m/s; protocol IV at 0.46 m/s settles
to a period-1 "orbit" of stances that last nothing (the motion breaks down and repeats),
reported without gait solves; and a gait NLP under policy ``auto`` switches Ipopt to
compiled code once it has cost IPOPT_COMPILE_AFTER_S (a detached build the solves do not
wait for), with the same solution.
"""

import math
import time

import numpy as np
import pytest

from hexopt import compiled
from hexopt.analysis import circling_search as cs
from hexopt.analysis.gait import _guess, solve_gait
from hexopt.app.problem import load_problem
from hexopt.analysis.bifurcation import locate_crossings
from hexopt.app.parallel import LocalPool
from hexopt.app.runner import _circling, _circling_search, _design_at, solver_options
from hexopt.model.dynamics import model
from hexopt.params import LAYOUT, Design, Params
from hexopt.results.records import SearchStatus
from hexopt.sim.simulator import design_touchdown_state
from hexopt.transcription import periodic
from hexopt.transcription.periodic import GaitNLP
from hexopt.transcription.shooting import StanceGrid

needs_cc = pytest.mark.skipif(compiled.compiler() is None, reason="no C compiler")


def test_parallel_search_is_the_serial_search():
    prob = load_problem("problems/protocol3.yaml", ["protocol.speeds=[0.34, 0.35]"])
    params, design_at, opts = prob.params(), _design_at(prob), solver_options(prob)
    gaits = [solve_gait(params, design_at(V), opts).record() for V in (0.34, 0.35)]
    assert all(g.success for g in gaits)
    serial = _circling_search(params, design_at, gaits, opts, False)
    parallel = _circling_search(params, design_at, gaits, opts, False, problem=prob, workers=2)
    assert len(serial[0]) == 2
    assert [r.status for r in serial[0]] == [SearchStatus.CIRCLING] * 2
    for a, b in zip(serial, parallel):
        assert [_answer(x.to_dict()) for x in a] == [_answer(x.to_dict()) for x in b]


def test_circling_families_on_workers_are_the_serial_families():
    """The two families from protocol I's pitchfork near 0.207 m/s, each on a worker of a
    LocalPool, give the serial families and circling gaits, in the same order."""
    speeds = [0.19, 0.2, 0.21]
    prob = load_problem("problems/protocol1.yaml", [f"protocol.speeds={speeds}"])
    params, design_at, opts = prob.params(), _design_at(prob), solver_options(prob)
    gaits = [solve_gait(params, design_at(V), opts) for V in speeds]
    located = locate_crossings(params, design_at, gaits, opts)
    serial = _circling(params, design_at, located, speeds, opts)
    with LocalPool(2) as pool:
        parallel = _circling(params, design_at, located, speeds, opts, problem=prob, pool=pool)
    assert [f.side for f in serial[0]] == ["below", "below"] and len(serial[1]) >= 2
    assert all(not g.symmetric and g.success for g in serial[1])
    for a, b in zip(serial, parallel):
        assert [_answer(x.to_dict()) for x in a] == [_answer(x.to_dict()) for x in b]


def _answer(doc):
    """A record without what measures the run (wall times), not the answer."""
    if isinstance(doc, dict):
        return {k: _answer(v) for k, v in doc.items() if not k.endswith("time_s")}
    if isinstance(doc, list):
        return [_answer(v) for v in doc]
    return doc


def test_a_frozen_period_one_motion_seeds_no_solves(monkeypatch):
    prob = load_problem("problems/protocol4.yaml", ["protocol.speeds=[0.46]"])
    params, design_at, opts = prob.params(), _design_at(prob), solver_options(prob)
    d = design_at(0.46)
    g = solve_gait(params, d, opts)
    assert g.success and cs.real_eigenvalue_above_1(g.to_dict())
    calls = []
    monkeypatch.setattr(cs, "solve_gait", lambda *a, **k: calls.append(a))
    res = cs.circling_from_simulation(params, d, g.fixed_point, opts)
    run = cs.kicked_run(params, d, g.fixed_point, 3000)
    half = math.pi / d.omega
    # the motion freezes in zero-length stances: the run stops there, a breakdown
    assert run["broken_down"] and run["period"] is None
    assert max(s.duration for s in run["last_stances"]) < cs.SHRUNK * half
    assert res["record"].status is SearchStatus.BREAKS_DOWN and res["record"].period is None
    assert res["gaits"] == [] and calls == []


def test_the_uncompiled_time_of_earlier_runs_counts_towards_the_build(tmp_path, monkeypatch):
    """The threshold is on the tally over runs: an NLP whose earlier runs passed it starts
    its build at its first solve in a new process (a process that solves it once still
    asks), one whose earlier runs spent all but a millisecond of it at its second solve,
    and one without a tally (a few milliseconds in this process) not at all."""
    monkeypatch.setenv("HEXOPT_CACHE", str(tmp_path))
    started = []
    monkeypatch.setattr(compiled, "start_nlp_build",
                        lambda oracle, opts, name, key, flags: started.append(key)
                        or compiled.BuildRequest.STARTED)
    compiled.configure("auto")
    try:
        P, d = Params(), Design(0.25, 10.0)
        mdl, p = model(P), LAYOUT.pack(P, d)
        after = periodic.IPOPT_COMPILE_AFTER_S
        for intervals, earlier, first in ((4, None, False), (5, after - 1e-3, False),
                                          (6, after + 1.0, True)):
            started.clear()
            nlp = GaitNLP(mdl, "symmetric", (StanceGrid(intervals, False),), newton=False)
            if earlier is not None:
                compiled.add_uncompiled_time("gait_nlp", nlp._key(), earlier)
            w0 = _guess(nlp, mdl, design_touchdown_state(P, d), [0.95 * math.pi / d.omega], p)
            nlp.solve(p, [2], w0)
            assert started == ([nlp._key()] if first else []), intervals
            nlp.solve(p, [2], w0)
            assert nlp.ipopt_seconds < after - 1e-3
            assert started == ([] if earlier is None else [nlp._key()]), intervals
    finally:
        compiled.configure()


def _four_interval_nlp():
    """A symmetric gait NLP on 4 intervals at (0.25 m/s, 10 Hz), its parameters and guess."""
    P, d = Params(), Design(0.25, 10.0)
    mdl, p = model(P), LAYOUT.pack(P, d)
    nlp = GaitNLP(mdl, "symmetric", (StanceGrid(4, False),), newton=False)
    return nlp, p, _guess(nlp, mdl, design_touchdown_state(P, d), [0.95 * math.pi / d.omega], p)


@needs_cc
def test_a_refused_nlp_build_is_asked_for_again_in_the_same_run(tmp_path, monkeypatch):
    """While another build holds the slot (start_nlp_build answers SLOT_BUSY), the NLP
    asks again once BUILD_RETRY_S has passed, not only in the next run; a build it
    started, or one under way in another process, is not asked for twice, and neither is
    one that could not start.  No compiler runs here: the build request is recorded, not
    carried out."""
    monkeypatch.setenv("HEXOPT_CACHE", str(tmp_path))
    monkeypatch.setattr(periodic, "IPOPT_COMPILE_AFTER_S", 1e-9)  # any solve is enough
    request = compiled.BuildRequest
    answers, asked = [request.SLOT_BUSY, request.SLOT_BUSY, request.STARTED], []

    def start(oracle, opts, name, key, flags):
        asked.append(key)
        return answers[len(asked) - 1]
    monkeypatch.setattr(compiled, "start_nlp_build", start)
    compiled.configure("auto")
    try:
        nlp, p, w0 = _four_interval_nlp()
        nlp.solve(p, [2], w0)  # the first solve makes the tally
        assert asked == []
        monkeypatch.setattr(periodic, "BUILD_RETRY_S", 3600.0)
        nlp.solve(p, [2], w0)  # refused
        nlp.solve(p, [2], w0)  # within BUILD_RETRY_S: not asked again
        assert len(asked) == 1
        nlp._retry_build_at = 0.0  # BUILD_RETRY_S has passed
        nlp.solve(p, [2], w0)  # refused again
        nlp._retry_build_at = 0.0
        nlp.solve(p, [2], w0)  # started
        assert len(asked) == 3 and nlp._awaiting_build
        nlp._retry_build_at = 0.0
        nlp.solve(p, [2], w0)  # its own build under way: waits for the library, asks no more
        assert len(asked) == 3 and not nlp.compiled
        # another process is building this very library: wait for it (a new NLP of the
        # same key, past the threshold by the tally, asks at its first solve)
        other = _four_interval_nlp()[0]
        answers.append(request.UNDER_WAY)
        other.solve(p, [2], w0)
        assert len(asked) == 4 and other._awaiting_build
        other.solve(p, [2], w0)
        assert len(asked) == 4
        # no process could start: nothing to wait for, and no new request
        third = _four_interval_nlp()[0]
        answers.append(request.FAILED)
        third.solve(p, [2], w0)
        third._retry_build_at = 0.0
        third.solve(p, [2], w0)
        assert len(asked) == 5 and not third._awaiting_build and not third.compiled
    finally:
        compiled.configure()


@pytest.mark.slow  # gcc on even a 4-interval gait NLP takes ~30-50 s at -O2 on two busy cores
@needs_cc
def test_ipopt_switches_to_compiled_code_once_it_has_cost_enough(tmp_path, monkeypatch):
    monkeypatch.setenv("HEXOPT_CACHE", str(tmp_path))
    monkeypatch.setattr(periodic, "IPOPT_COMPILE_AFTER_S", 1e-9)  # any solve is enough
    # the switch is under test, not the optimiser: -O0 builds the same library's code
    # several times faster (153 s at -O2 in a suite run beside other tests' builds)
    monkeypatch.setattr(periodic, "GAIT_NLP_FLAGS", ("-O0",))
    compiled.configure("auto")
    try:
        nlp, p, w0 = _four_interval_nlp()
        a = nlp.solve(p, [2], w0)
        assert not nlp.compiled and a.method == "ipopt" and nlp.ipopt_seconds > 0
        # the next solve starts the detached build and does not wait for it ...
        t = time.perf_counter()
        nlp.solve(p, [2], w0)
        assert not nlp.compiled and time.perf_counter() - t < 20
        while not compiled.is_cached("gait_nlp", nlp._key()):  # ... which installs the
            # library under the NLP's key
            assert time.perf_counter() - t < 900, "the detached gait_nlp build did not finish"
            time.sleep(1)
        b = nlp.solve(p, [2], w0)  # the first solve after the build loads it
        assert nlp.compiled
        assert a.success and b.success
        np.testing.assert_allclose(b.w, a.w, rtol=0, atol=1e-10)
        # a new NLP of the same structure (a new process) loads the library at once
        again = _four_interval_nlp()[0]
        again.solve(p, [2], w0)
        assert again.compiled
    finally:
        compiled.configure()
