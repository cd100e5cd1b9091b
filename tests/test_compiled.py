"""Compiled functions, the Newton path of the gait NLP and the compiled verifier.

Each fast path is checked against the slow one it replaces, computed independently:
the uncompiled CasADi function, Ipopt on the full NLP, scipy's solve_ivp.
"""

import functools
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from hexopt import compiled
from hexopt.analysis.gait import SolverOptions, _guess, solve_gait
from hexopt.sim.verify import CompiledSimulator, compiled_simulator, verify_gait
from hexopt.model.dynamics import model
from hexopt.params import LAYOUT, Design, Params
from hexopt.sim.simulator import Simulator, design_touchdown_state
from hexopt.transcription.periodic import GaitNLP
from hexopt.transcription.shooting import StanceGrid

ROOT = Path(__file__).resolve().parents[1]
needs_cc = pytest.mark.skipif(compiled.compiler() is None, reason="no C compiler")
P = Params()
PREF = Design(0.25, 10.0)


def _toy():
    x, y = ca.SX.sym("x", 3), ca.SX.sym("y")
    return ca.Function("hx_test_toy", [x, y], [ca.sin(x) * y + ca.sqrt(1 + x ** 2), ca.dot(x, x)])


@needs_cc
def test_compiled_function_matches_uncompiled_and_is_cached(tmp_path, monkeypatch):
    monkeypatch.setenv("HEXOPT_CACHE", str(tmp_path))
    fn = _toy()
    before = compiled.STATS.misses
    fc = compiled.compile_function(fn)
    assert fc is not fn and compiled.STATS.misses == before + 1
    assert list(tmp_path.glob("hx_test_toy_*.so"))
    rng = np.random.default_rng(0)
    for _ in range(20):
        x, y = rng.normal(size=3), rng.normal()
        for a, b in zip(fn(x, y), fc(x, y)):
            np.testing.assert_allclose(np.asarray(b), np.asarray(a), rtol=1e-14, atol=1e-15)
    hits = compiled.STATS.hits
    compiled.compile_function(_toy())  # same serialization: loaded, not compiled
    assert compiled.STATS.hits == hits + 1 and compiled.STATS.misses == before + 1


def test_compile_off_returns_the_function_itself(monkeypatch):
    monkeypatch.setenv("HEXOPT_COMPILE", "0")
    fn = _toy()
    assert not compiled.enabled()
    assert compiled.compile_function(fn) is fn
    lazy = compiled.LazyFunction(fn)
    for _ in range(3):
        lazy([1.0, 2.0, 3.0], 0.5)
    assert not lazy.compiled


@needs_cc
def test_lazy_function_compiles_after_the_threshold(tmp_path, monkeypatch):
    monkeypatch.setenv("HEXOPT_CACHE", str(tmp_path))
    compiled.configure("auto", after=3)
    try:
        x, y = ca.SX.sym("x"), ca.SX.sym("y")
        lazy = compiled.LazyFunction(ca.Function("hx_test_lazy", [x, y], [x * ca.exp(y)]))
        values = [float(lazy(1.5, 0.25)) for _ in range(2)]
        assert not lazy.compiled and not lazy.building
        values.append(float(lazy(1.5, 0.25)))     # the threshold: gcc starts, the call does not wait
        assert lazy.building and not lazy.compiled
        lazy._build.wait()
        values.append(float(lazy(1.5, 0.25)))     # the first call after the build: compiled
        assert lazy.compiled and not lazy.building
        assert max(values) - min(values) <= 1e-15 * abs(values[0])
        # a new process (a new LazyFunction) finds the library and loads it at once
        again = compiled.LazyFunction(ca.Function("hx_test_lazy", [x, y], [x * ca.exp(y)]))
        assert again.compiled
    finally:
        compiled.configure()


@needs_cc
def test_a_function_that_costs_enough_uncompiled_is_compiled_for_later_runs(tmp_path,
                                                                            monkeypatch):
    """Called once (far below the call threshold), a function whose build took
    COMPILE_AFTER_S starts its background build after that call; the next process loads
    the library without building.  A cheap function called as often starts nothing."""
    monkeypatch.setenv("HEXOPT_CACHE", str(tmp_path))
    compiled.configure("auto", after=1000)
    try:
        def slow_build():
            time.sleep(compiled.COMPILE_AFTER_S)  # stands for seconds of symbolic work
            return _toy()

        x, y = np.array([0.3, -1.2, 2.0]), 0.7
        ref = [np.asarray(v) for v in _toy()(x, y)]
        slow = compiled.lazy_function(slow_build, "hx_test_toy", ("slow",))
        out = [np.asarray(v) for v in slow(x, y)]
        assert slow.calls == 1 and slow.uncompiled_s >= compiled.COMPILE_AFTER_S
        assert slow.building and not slow.compiled  # the call did not wait for gcc
        slow._build.wait()
        again = compiled.lazy_function(lambda: pytest.fail("built although cached"),
                                       "hx_test_toy", ("slow",))
        assert again.compiled
        for a, b, c in zip(ref, out, again(x, y)):
            np.testing.assert_array_equal(b, a)
            np.testing.assert_allclose(np.asarray(c), a, rtol=1e-14, atol=1e-15)
        cheap = compiled.lazy_function(_toy, "hx_test_toy", ("cheap",))
        cheap(x, y)
        assert cheap.uncompiled_s < compiled.COMPILE_AFTER_S
        assert not cheap.building and not cheap.compiled
    finally:
        compiled.configure()


@needs_cc
def test_a_recipe_keyed_function_loads_its_library_without_being_built(tmp_path, monkeypatch):
    monkeypatch.setenv("HEXOPT_CACHE", str(tmp_path))
    built = []

    def build():
        built.append(1)
        return _toy()

    key = compiled.recipe_key("hx_test_toy", "toy", "v1")
    first = compiled.lazy_function(build, "hx_test_toy", ("toy", "v1"))
    assert first.key == key and not built  # named by its recipe: nothing built yet
    x, y = np.array([0.3, -1.2, 2.0]), 0.7
    ref = [np.asarray(v) for v in _toy()(x, y)]
    out = [np.asarray(v) for v in first(x, y)]  # the first call builds it (no library yet)
    assert len(built) == 1 and not first.compiled
    assert first.compile() and len(built) == 1
    # a new process: the cached library is loaded at construction, never built
    again = compiled.lazy_function(lambda: pytest.fail("built although cached"),
                                   "hx_test_toy", ("toy", "v1"))
    assert again.compiled
    for a, b, c in zip(ref, out, again(x, y)):
        np.testing.assert_array_equal(b, a)
        np.testing.assert_allclose(np.asarray(c), a, rtol=1e-14, atol=1e-15)
    # another recipe, other sources or other flags name another library
    assert len({key, compiled.recipe_key("hx_test_toy", "toy", "v2"),
                compiled.recipe_key("hx_test_toy", "toy", "v1", flags=("-O0",))}) == 3
    monkeypatch.setattr(compiled, "source_digest", lambda module=None: "edited sources")
    assert compiled.recipe_key("hx_test_toy", "toy", "v1") != key
    # a builder that returns another function than named is a bug, not a silent miss
    wrong = compiled.lazy_function(_toy, "hx_other_name", ("toy", "v1"))
    with pytest.raises(ValueError, match="expected 'hx_other_name'"):
        wrong(x, y)


def test_only_the_papers_model_has_a_recipe():
    from hexopt.design.actuation.model import actuation_model
    from hexopt.design.alternatives import AltModel
    from hexopt.model.dynamics import recipe_of
    mdl = model(P)
    assert recipe_of(mdl, "full", "g") == mdl.recipe("full", "g") == (repr((mdl.harmonics, mdl.convention)), "full", "g")
    assert actuation_model(*P.structure_key(), 6).recipe("full") is None  # its own inputs
    assert recipe_of(AltModel(*P.structure_key(), "torque", 0.0), "full") is None
    # the plain gait NLP is named by its recipe without building Ipopt's functions
    nlp = GaitNLP(mdl, "symmetric", (StanceGrid(8, False),))
    assert nlp._key() == compiled.recipe_key("gait_nlp", *mdl.recipe(
        "symmetric", repr((StanceGrid(8, False),)), repr("exact")),
        builder="hexopt.transcription.periodic")
    assert nlp._uncompiled_solver is None


@needs_cc
def test_a_second_process_waits_for_a_running_build_instead_of_compiling_again(tmp_path,
                                                                              monkeypatch):
    """While one build runs (its marker is there), another LazyFunction of the same function
    does not start gcc; it loads the library once the first build has put it in place."""
    monkeypatch.setenv("HEXOPT_CACHE", str(tmp_path))
    compiled.configure("auto", after=1)
    try:
        x = ca.SX.sym("x")
        first = compiled.LazyFunction(ca.Function("hx_test_shared", [x], [ca.sin(x) * x]))
        second = compiled.LazyFunction(ca.Function("hx_test_shared", [x], [ca.sin(x) * x]))
        first(0.5)
        assert first.building
        second(0.5)
        assert not second.building and not second.compiled   # no second gcc
        first._build.wait()
        first(0.5)
        assert first.compiled and not list(tmp_path.glob("*.building"))
        values = [float(second(0.5)) for _ in range(50)]      # it looks again every 50 calls
        assert second.compiled
        assert values[0] == values[-1] == float(first(0.5))
    finally:
        compiled.configure()


@needs_cc
def test_a_background_build_lands_in_the_cache_after_its_process_exits(tmp_path):
    """The process that started gcc exits at once; the detached build still installs the
    library, so the next process finds it (nothing lost)."""
    script = tmp_path / "start.py"
    script.write_text(
        "import casadi as ca\n"
        "from hexopt import compiled\n"
        "compiled.configure('auto', after=1)\n"
        "x = ca.SX.sym('x', 40)\n"
        "f = ca.Function('hx_test_detached', [x], [ca.sum1(ca.sin(x) * ca.exp(x))])\n"
        "lazy = compiled.LazyFunction(f)\n"
        "lazy([0.1] * 40)\n"
        "assert lazy.building and not lazy.compiled\n"
        "print(lazy._build.lib)\n")
    env = dict(os.environ, HEXOPT_CACHE=str(tmp_path / "cache"), PYTHONPATH=str(ROOT))
    proc = subprocess.run([sys.executable, str(script)], env=env, capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    lib = Path(proc.stdout.strip())
    def left():  # the build folder goes once the library is in place
        return [d for d in lib.parent.iterdir() if d.is_dir()]
    deadline = time.monotonic() + 120
    while (not lib.exists() or left()) and time.monotonic() < deadline:
        time.sleep(0.2)
    assert lib.exists() and not left()


@pytest.mark.parametrize("form", ["symmetric", "full"])
def test_newton_root_is_the_ipopt_solution(form):
    """Without design variables the gait NLP is square: Newton on the condensed equations
    must land on Ipopt's solution of the full NLP, with zero multipliers."""
    mdl, p = model(P), LAYOUT.pack(P, PREF)
    grids = (StanceGrid(20, False),) * (1 if form == "symmetric" else 2)
    half = math.pi / PREF.omega
    fast = GaitNLP(mdl, form, grids)
    ref = GaitNLP(mdl, form, grids, newton=False)
    w0 = _guess(ref, mdl, design_touchdown_state(P, PREF), [0.95 * half] * len(grids), p)
    lift = [2] * len(grids)
    a, b = fast.solve(p, lift, w0), ref.solve(p, lift, w0)
    assert a.method == "newton" and b.method == "ipopt"
    assert a.success and b.success
    np.testing.assert_allclose(a.w, b.w, rtol=0, atol=1e-9)
    np.testing.assert_allclose(a.g, b.g, rtol=0, atol=1e-9)
    assert not np.any(a.lam_g) and not np.any(a.lam_x)
    assert np.max(np.abs(b.lam_g)) < 1e-6  # Ipopt's multipliers vanish too


def test_newton_declines_the_spurious_root():
    """Seeded at the spurious later root of F_3(T) = 0 (~0.0528 s, past the kink; F_3 < 0
    between the two roots), Newton on the condensed equations must not return it: the
    NLP forbids F < 0 at the RK4 steps, so the only acceptable answer is no answer (Ipopt
    then decides, see test_periodic)."""
    mdl, p = model(P), LAYOUT.pack(P, PREF)
    g = solve_gait(P, PREF, SolverOptions(verify=False))
    nlp = GaitNLP(mdl, "symmetric", (StanceGrid(40, True),))
    w0 = _guess(nlp, mdl, g.touchdown_state(), [0.0528], p)
    lbx, ubx, _, _ = nlp.bounds(PREF.omega, [2])
    assert nlp._solve_newton(p, [2], np.clip(w0, lbx, ubx), lbx, ubx) is None


@needs_cc
@pytest.mark.parametrize("V, f, strides", [(0.25, 10.0, 3), (0.3, 6.0, 1), (0.6, 10.0, 2)])
def test_compiled_simulator_reproduces_solve_ivp(V, f, strides):
    """Same liftoff legs, durations and states as the scipy simulator, from perturbed
    touchdown states; (0.3 m/s, 6 Hz) has stances that pass the kink at pi/Omega."""
    design = Design(V, f)
    sim = Simulator(P, design)
    fast = compiled_simulator(sim)
    assert isinstance(fast, CompiledSimulator)
    rng = np.random.default_rng(3)
    s0 = design_touchdown_state(P, design)
    for _ in range(3):
        s = s0 + rng.normal(size=6) * np.r_[0, 0, 0.03, 0.005, 0.005, 0.5]
        a, b = sim.run(s, strides), fast.run(s, strides)
        assert [st.liftoff_leg for st in a] == [st.liftoff_leg for st in b]
        for x, y in zip(a, b):
            assert abs(x.duration - y.duration) < 1e-10
            np.testing.assert_allclose(y.s1, x.s1, rtol=0, atol=1e-9)
    if f == 6.0:
        assert any(st.duration > math.pi / design.omega for st in a)


@needs_cc
def test_compiled_verification_agrees_with_scipy():
    g = solve_gait(P, PREF, SolverOptions(verify=False))
    sim = Simulator(P, PREF)
    args = (g.fixed_point, g.stance_durations, g.liftoff_legs, g.spectrum.DP)
    a, b = verify_gait(sim, *args, method="compiled"), verify_gait(sim, *args, method="scipy")
    assert a["method"] == "compiled" and b["method"] == "scipy"
    assert a["passed"] and b["passed"] and a["liftoff_legs"] == b["liftoff_legs"]
    assert abs(a["return_error"] - b["return_error"]) < 1e-9
    assert abs(a["jacobian_fd_error"] - b["jacobian_fd_error"]) < 1e-6


def test_no_compiled_twin_for_a_simulator_that_changes_the_scheme():
    class Other(Simulator):
        def stance(self, *args, **kwargs):
            return super().stance(*args, **kwargs)

    assert compiled_simulator(Other(P, PREF)) is None
    with pytest.raises(ValueError):
        verify_gait(Simulator(P, PREF), np.zeros(4), [0, 0], [3, 6], np.eye(4), method="fast")


def _small_stack():
    """A one-block GaitStack (8 intervals) with a free stiffness and an objective, and a
    start from the gait solve_gait finds."""
    from hexopt.transcription.periodic import mean_speed
    from hexopt.transcription.stack import GaitStack, StackBlock
    from hexopt.transcription.terms import Objective, Variable
    g = solve_gait(P, PREF, SolverOptions(intervals=8, verify=False))
    assert g.success
    theta = ca.MX.sym("theta", 1)
    nlp = GaitNLP(model(P), "symmetric", g.grids[:1], free=("k_N_per_m",), design_symbol=theta)
    lift = ((g.liftoff_legs[0] - 1) % 3,)
    block = StackBlock(nlp, LAYOUT.pack(P, PREF), lift, PREF.omega)
    stack = GaitStack([block], [Variable("theta", theta, 0.5, 2.0)],
                      [Objective("speed", (mean_speed(nlp) - 0.9 * g.mean_speed) ** 2)],
                      options={"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes",
                               "ipopt.tol": 1e-10})
    return stack, np.r_[g.nlp_result.w, 1.0]


@needs_cc
def test_a_stack_nlp_compiled_in_the_background_gives_the_uncompiled_iterates(tmp_path,
                                                                                monkeypatch):
    """start_nlp_build compiles the stack's Ipopt functions in its own low-priority
    process: the library appears in the cache, its marker and build folder go, a second
    start meanwhile is refused, and a stack built afterwards loads it; Ipopt then takes the
    same steps as on CasADi's virtual machine (the same operations in the same order): the
    same iterations and the solution to 1e-13."""
    monkeypatch.setenv("HEXOPT_CACHE", str(tmp_path))
    slow, x0 = _small_stack()
    ref = slow.solve(x0)  # uncompiled (policy auto, not cached; 2 s not reached)
    assert ref.success and not slow.compiled
    request = compiled.BuildRequest
    start = functools.partial(compiled.start_nlp_build, slow._oracle, slow._oracle_opts,
                              "stack_nlp")
    assert start(slow._nlp_key) is request.STARTED
    assert start(slow._nlp_key) is request.UNDER_WAY  # the marker: already building
    assert start("another") is request.SLOT_BUSY  # one NLP build at a time
    deadline = time.time() + 240
    while time.time() < deadline and list(tmp_path.glob("*.building")):
        time.sleep(0.5)
    assert list(tmp_path.glob("stack_nlp_*.so"))
    assert start(slow._nlp_key) is request.CACHED
    assert not [p for p in tmp_path.iterdir() if p.is_dir()]  # the build folder is gone
    fast, _ = _small_stack()
    res = fast.solve(x0)
    assert fast.compiled and res.success and res.iterations == ref.iterations
    np.testing.assert_allclose(res.w, ref.w, rtol=0, atol=1e-13 * np.abs(ref.w).max())


def _processes_mentioning(text: str) -> dict:
    """pid -> command line of the running processes whose command line contains text."""
    found = {}
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                cmd = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode()
            except OSError:  # ended meanwhile
                continue
            if text in cmd:
                found[int(d.name)] = cmd
    return found


@needs_cc
@pytest.mark.skipif(not Path("/proc").is_dir(), reason="reads /proc")
def test_a_stopped_detached_build_stops_its_compiler_too(tmp_path, monkeypatch):
    """SIGTERM to a detached job mid-gcc: the job cleans up and gcc's cc1 goes with it (it
    had run on for minutes, a GB or more, on a file whose folder was gone)."""
    monkeypatch.setenv("HEXOPT_CACHE", str(tmp_path))
    x = ca.SX.sym("x", 60)
    e = x
    for k in range(600):  # about 4 MB of C: 10 s or more of gcc -O1
        e = ca.sin(e * 1.0001 + k)
    fn = ca.Function("slow_probe", [x], [e])
    assert compiled.start_function_builds([(fn, compiled.function_key([fn]))])
    deadline = time.time() + 60
    while time.time() < deadline and not [c for c in _processes_mentioning(str(tmp_path)).values()
                                          if "cc1" in c]:
        time.sleep(0.05)
    jobs = [pid for pid, c in _processes_mentioning(str(tmp_path)).items() if "hexopt.compiled" in c]
    assert len(jobs) == 1, _processes_mentioning(str(tmp_path))
    os.kill(jobs[0], signal.SIGTERM)
    deadline = time.time() + 10
    while time.time() < deadline and jobs[0] in _processes_mentioning(str(tmp_path)):
        time.sleep(0.05)
    # The compiler's group is killed before the job exits.  A killed cc1 can take seconds
    # to go at the lowest priority on a loaded machine (a CI run beside a reproduce: still
    # there 0.5 s later); an orphaned one would run on for its whole compile, 10 s or more.
    deadline = time.time() + 5
    while time.time() < deadline and _processes_mentioning(str(tmp_path)):
        time.sleep(0.05)
    assert not _processes_mentioning(str(tmp_path))
    assert not list(tmp_path.iterdir())  # no folder, no marker, no library


def test_a_detached_build_runs_at_the_lowest_priority_of_its_own_session():
    """A detached build gets a new session, which Linux's autogroup schedules as a group
    with a full share of its own: the prefix must lower that group and the process to
    nice 19 (read back from /proc by the child itself)."""
    prefix = compiled._nice()
    if not prefix:
        pytest.skip("no sh")
    probe = ("import os, pathlib; g = pathlib.Path('/proc/self/autogroup'); "
             "print(os.nice(0), g.read_text().split()[-1] if g.exists() else 'none')")
    out = subprocess.run([*prefix, sys.executable, "-c", probe], capture_output=True,
                         text=True, start_new_session=True, timeout=60).stdout.split()
    assert int(out[0]) == 19
    if out[1] != "none":  # a kernel with autogroup: the session's group is lowered too
        assert int(out[1]) == 19


@needs_cc
def test_no_build_starts_while_the_cap_of_builds_runs(tmp_path, monkeypatch):
    """With MAX_BACKGROUND_BUILDS fresh markers in the cache a function that reaches its
    threshold starts no gcc (a cold reproduce had 20 at once, 18 of 24 GB in use); once
    they are gone it starts one at its next retry, RECHECK_CALLS calls later.  An
    NLP build is refused the same way."""
    monkeypatch.setenv("HEXOPT_CACHE", str(tmp_path))
    compiled.configure("auto", after=2)
    try:
        markers = [tmp_path / f"other_{i}.building" for i in range(compiled.MAX_BACKGROUND_BUILDS)]
        for m in markers:
            m.touch()
        assert compiled.builds_running() == compiled.MAX_BACKGROUND_BUILDS
        x = ca.SX.sym("x")
        lazy = compiled.LazyFunction(ca.Function("hx_test_capped", [x], [ca.cos(x) * x]))
        for _ in range(2 + compiled.RECHECK_CALLS - 1):
            lazy(0.3)
        assert not lazy.building and not list(tmp_path.glob("hx_test_capped_*"))
        oracle = ca.Function("nlp", [x, ca.SX.sym("p", 0)], [x ** 2, x])
        assert compiled.start_nlp_build(oracle, {}, "stack_nlp", "capped") \
            is compiled.BuildRequest.SLOT_BUSY
        for m in markers:
            m.unlink()
        lazy(0.3)  # the retry: a build starts now
        assert lazy.building
        lazy._build.wait()
        assert float(lazy(0.3)) == pytest.approx(math.cos(0.3) * 0.3, rel=1e-15)
        assert lazy.compiled
    finally:
        compiled.configure()


def test_many_stance_functions_are_compiled_at_O0():
    """A 20-stance orbit's Newton function (1600 intervals, 15 MB of C that gcc -O2 did
    not finish in 45 minutes) and its 20-stance map compile at -O0; a one-stride gait's
    at the default -O2.  No function is built to decide (the flags follow from the grids)."""
    from hexopt.maps.poincare import map_numeric
    from hexopt.transcription.periodic import newton_function
    from hexopt.transcription.shooting import LARGE_STEPS
    mdl = model(P)
    gait = (StanceGrid(80, True), StanceGrid(80, True))
    orbit = tuple(StanceGrid(80, False) for _ in range(20))
    assert sum(g.n_intervals for g in gait) <= LARGE_STEPS < 1600
    small, big = newton_function(mdl, "full", gait), newton_function(mdl, "full", orbit)
    small_map, big_map = map_numeric(mdl, gait), map_numeric(mdl, orbit)
    assert small.flags == small_map.flags == compiled.DEFAULT_FLAGS == ("-O2",)
    assert big.flags == big_map.flags == ("-O0",)
    assert all(f._function is None for f in (small, big, small_map, big_map))


def _package(root, files):
    for name, text in files.items():
        path = root / "hexopt" / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
    return root / "hexopt"


def test_a_recipe_follows_the_sources_its_builder_imports(tmp_path):
    """The source closure of a builder module holds every hexopt module it imports, in any
    import form and at any depth (also inside a function), with the packages on the way,
    and nothing else: an edit outside it keeps a recipe's library, one inside renames it."""
    root = _package(tmp_path, {
        "__init__.py": "", "compiled.py": "import os\n",
        "model/__init__.py": "", "model/dynamics.py": "from hexopt import compiled\n",
        "model/laws.py": "x = 1\n",
        "maps/__init__.py": "", "maps/poincare.py":
            "import numpy\nimport hexopt.compiled\n\ndef f():\n"
            "    from hexopt.model.dynamics import g\n",
        "app/__init__.py": "", "app/cli.py": "from hexopt.maps.poincare import f\n"})
    names = {p.relative_to(root).as_posix()
             for p in compiled.source_closure(root, "hexopt.maps.poincare")}
    assert names == {"__init__.py", "compiled.py", "maps/__init__.py", "maps/poincare.py",
                     "model/__init__.py", "model/dynamics.py"}
    before = compiled.sources_digest(root, "hexopt.maps.poincare")
    (root / "app" / "cli.py").write_text("# edited\n")
    (root / "model" / "laws.py").write_text("x = 2\n")
    assert compiled.sources_digest(root, "hexopt.maps.poincare") == before
    (root / "model" / "dynamics.py").write_text("from hexopt import compiled  # edited\n")
    assert compiled.sources_digest(root, "hexopt.maps.poincare") != before
    assert compiled.source_closure(root, "tests.test_compiled") is None
    assert compiled.source_closure(root, "hexopt.nowhere") is None
    # the package installed here: the model's builders never import the command line
    real = Path(compiled.__file__).resolve().parent
    for builder in ("hexopt.transcription.periodic", "hexopt.analysis.bifurcation",
                    "hexopt.maps.poincare", "hexopt.transcription.derivatives"):
        files = {p.relative_to(real).parts[0] for p in compiled.source_closure(real, builder)}
        assert files.isdisjoint({"app", "paper", "plots", "cli.py"}), builder
        assert "compiled.py" in files
    assert compiled.source_digest("hexopt.maps.poincare") != compiled.source_digest()
    assert compiled.source_digest("tests.test_compiled") == compiled.source_digest()


def test_every_source_closure_holds_what_an_ast_reading_of_the_imports_finds():
    """Independent of the closure's regular expression: for every module of the installed
    package, the hexopt modules it imports transitively, read with the ast module (the
    architecture test's :func:`~tests.test_architecture.import_statements`: every import,
    also inside functions, relative ones resolved), and the packages on the way, are all in
    its :func:`compiled.source_closure`.  A form of import the expression missed would
    leave a library's key unchanged after an edit of code that builds it."""
    import functools

    from tests.test_architecture import MODULES, import_statements, module_name
    real = Path(compiled.__file__).resolve().parent

    def path_of(name):
        p = real.joinpath(*name.split(".")[1:])
        return p / "__init__.py" if (p / "__init__.py").is_file() else \
            p.with_suffix(".py") if p.with_suffix(".py").is_file() else None

    @functools.lru_cache(maxsize=None)
    def imported(path):
        return [name for _, module, names in import_statements(path)
                for name in [module, *(f"{module}.{n}" for n in names)]]

    def closure(module):
        seen, todo = set(), [module]
        while todo:
            parts = todo.pop().split(".")
            for i in range(1, len(parts) + 1):
                name = ".".join(parts[:i])
                path = path_of(name) if name.split(".")[0] == "hexopt" else None
                if path is None or path in seen:
                    continue
                seen.add(path)
                todo += imported(path)
        return seen

    assert len(MODULES) > 50
    for path in MODULES:
        module = module_name(path)
        missed = closure(module) - set(compiled.source_closure(real, module))
        assert not missed, (module, sorted(str(p.relative_to(real)) for p in missed))
