"""hexopt against the scipy baseline of the paper's method, and the speed targets of issue 7.

    python benchmarks/run.py            # full run (~10-15 min on 2 idle cores)
    python benchmarks/run.py --quick    # smaller workloads, extrapolated baseline (~2 min)
    python benchmarks/run.py --cold     # also measure compilation from an empty cache

Workloads (same work and matched accuracy in both, eigenvalues compared point by point):

A. the preferred gait (V_des = 0.25 m/s, f = 10 Hz) with its four eigenvalues, from the
   design touchdown state (hexopt: verified, exact eigenvalues; baseline: ``baseline.py``);
B. protocol I, 26 speeds 0.10-0.60 m/s at 10 Hz, each point warm-started from the previous;
C. (hexopt only) the four protocols, 51 speeds each, with bifurcations located;
D. Fig. 14: 41 x 41 (V_des, f) grid, V 0.10-0.60 m/s, f 6-18 Hz (hexopt: the whole region
   with located boundaries; baseline: a sub-grid, extrapolated per point);
E. the commands users run, as whole processes (``commands.py``: the table of issue 13,
   with the paper's method on the same 26 gaits as a process too, the ratio from the same
   run, and a cProfile summary of every command that misses its target).

Writes ``benchmarks/last_run.json`` and ``benchmarks/last_run.md`` (the table also printed).
Timings are wall clock on this machine; the load average at the start is recorded because
other processes on 2 cores change every number.
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import platform
import resource
import statistics
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE))


def _median_time(fn, n):
    times = []
    for _ in range(n):
        t = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times), min(times), out


def _eig_diff(a, b):
    """Max |a_i - b_pi(i)| over the best matching of two sets of 4 eigenvalues."""
    import numpy as np
    a, b = np.asarray(a, complex), np.asarray(b, complex)
    return float(min(np.max(np.abs(a - b[list(p)])) for p in itertools.permutations(range(len(a)))))


# --- build and compile -------------------------------------------------------------------

def bench_build(P, D):
    """Time of every one-off step before the first solve (this process, this cache)."""
    from hexopt import compiled
    from hexopt.analysis.gait import SolverOptions, gait_nlp
    from hexopt.maps.stability import precompile, stride_map_function
    from hexopt.sim.verify import compiled_simulator
    from hexopt.model.dynamics import model
    from hexopt.sim.simulator import Simulator
    from hexopt.transcription.periodic import condensed_function
    from hexopt.transcription.shooting import StanceGrid

    out = {}
    opts = SolverOptions()
    grids = (StanceGrid(opts.intervals, False, opts.substeps),)
    t = time.perf_counter()
    mdl = model(P)
    out["model_s"] = time.perf_counter() - t
    t = time.perf_counter()
    gait_nlp(mdl, "symmetric", grids, opts.tol, opts.max_iter)
    out["gait_nlp_s"] = time.perf_counter() - t
    t = time.perf_counter()
    condensed_function(mdl, "symmetric", grids)
    stride_map_function(mdl, grids[0], grids[0])
    out["newton_and_stride_map_s"] = time.perf_counter() - t
    s0 = compiled.CompileStats(**compiled.STATS.__dict__)
    t = time.perf_counter()
    done = precompile(mdl, opts.intervals, opts.substeps)
    lib = compiled_simulator(Simulator(P, D))
    out["compile_wall_s"] = time.perf_counter() - t
    st = compiled.STATS
    out.update(codegen_s=st.codegen_s - s0.codegen_s, gcc_cpu_s=st.gcc_s - s0.gcc_s,
               load_s=st.load_s - s0.load_s, libraries_compiled=st.misses - s0.misses,
               libraries_from_cache=st.hits - s0.hits, compiled_all=all(done.values())
               and lib is not None, cache_dir=str(compiled.cache_dir()))
    return out


# --- A: the preferred gait ---------------------------------------------------------------

def bench_preferred(P, D, n_hex, n_base, model, bmap):
    import numpy as np
    import baseline
    from hexopt.analysis.gait import solve_gait

    first_t = time.perf_counter()
    g = solve_gait(P, D)
    first = time.perf_counter() - first_t
    t_hex, t_hex_min, g = _median_time(lambda: solve_gait(P, D), n_hex)
    t_base, _, b = _median_time(lambda: baseline.solve(P, D, model=model, map=bmap), n_base)
    return {
        "hexopt_first_call_s": first, "hexopt_s": t_hex, "hexopt_min_s": t_hex_min,
        "hexopt_success": bool(g.success), "verification": g.verification["method"],
        "verification_passed": bool(g.verification["passed"]),
        "jacobian_fd_error": g.verification["jacobian_fd_error"],
        "nlp_method": g.nlp_result.method, "nlp_iterations": g.solver["iterations"],
        "baseline_s": t_base, "baseline_strides": b.strides, "baseline_success": b.success,
        "eigenvalue_moduli": np.abs(g.spectrum.eigenvalues).tolist(),
        "eigenvalue_diff": _eig_diff(g.spectrum.eigenvalues, b.eigenvalues) if b.success else None,
        "mean_speed": g.mean_speed, "mean_speed_diff": abs(g.mean_speed - b.mean_speed),
        "liftoff_legs": [list(g.liftoff_legs), list(b.liftoff_legs)],
        "ratio": t_base / t_hex,
    }


def profile_preferred(P, D, n=50):
    """Where one warm solve goes, and the floor (compiled evaluations x their count)."""
    import numpy as np
    from hexopt.analysis.gait import SolverOptions, _guess, gait_nlp, solve_gait
    from hexopt.maps.stability import spectrum, stride_map_numeric
    from hexopt.sim.verify import compiled_simulator, verify_gait
    from hexopt.model.dynamics import model
    from hexopt.params import LAYOUT
    from hexopt.sim.simulator import Simulator, design_touchdown_state
    from hexopt.transcription.periodic import newton_function

    opts = SolverOptions()
    g = solve_gait(P, D)
    mdl, p = model(P), LAYOUT.pack(P, D)
    nlp = gait_nlp(mdl, "symmetric", g.grids[:1], opts.tol, opts.max_iter)
    half = np.pi / D.omega
    s0 = design_touchdown_state(P, D)
    t_guess, _, w0 = _median_time(lambda: _guess(nlp, mdl, s0, [0.95 * half], p), n)
    t_nlp, _, res = _median_time(lambda: nlp.solve(p, [2], w0), n)
    fn = stride_map_numeric(mdl, g.grids[0], g.grids[1])
    e = np.eye(3)
    args = (g.fixed_point, *g.stance_durations, p, e[2], e[2])
    t_map, _, out = _median_time(lambda: fn(*args), n)
    t_eig, _, _ = _median_time(lambda: spectrum(np.asarray(out[1])), n)
    sim = Simulator(P, D)
    fast = compiled_simulator(sim)
    t_sim, _, _ = _median_time(lambda: fast.run(g.touchdown_state()), n)
    ver = lambda: verify_gait(fast, g.fixed_point, g.stance_durations, g.liftoff_legs,
                              g.spectrum.DP)
    t_ver, _, _ = _median_time(ver, n)
    t_scipy, _, _ = _median_time(lambda: verify_gait(sim, g.fixed_point, g.stance_durations,
                                                      g.liftoff_legs, g.spectrum.DP,
                                                      method="scipy"), 2)
    t_sim_init, _, _ = _median_time(lambda: compiled_simulator(Simulator(P, D)), n)
    t_total, _, _ = _median_time(lambda: solve_gait(P, D), n)
    newton = newton_function(mdl, "symmetric", g.grids[:1])
    ez = np.eye(3)[2]
    z = w0[nlp._z_index()]
    t_eval, _, _ = _median_time(lambda: newton.call([z, p, ez]), 200)
    evals = res.iterations + 1  # Newton iterations + the first evaluation (no backtracking here)
    parts = {"guess (propagate, uncompiled)": t_guess, "Newton (NLP)": t_nlp,
             "stride map + exact DP (compiled)": t_map, "eigenvalues (numpy)": t_eig,
             "liftoff check: 1 stride, compiled DOP853": t_sim,
             "verification: 9 strides, compiled DOP853": t_ver,
             "Simulator set-up": t_sim_init}
    # with gait.py reusing its liftoff-check stride in the verification: 1 + 8 strides
    floor = evals * t_eval + t_map + 9 * t_sim
    return {"parts_s": parts, "total_s": t_total,
            "rest_s": t_total - sum(parts.values()),
            "scipy_verification_s": t_scipy, "newton_evaluations": evals,
            "newton_evaluation_s": t_eval,
            "floor_s": floor,
            "floor_formula": f"{evals} x {t_eval * 1e6:.0f} us (half stride + Jacobian) + "
                             f"{t_map * 1e6:.0f} us (stride map + DP) + 9 x {t_sim * 1e6:.0f} us "
                             f"(DOP853 strides: the liftoff check, reused, + 8 finite "
                             f"differences)"}


# --- B: protocol I -------------------------------------------------------------------------

def _same_gait(g, b, tol=1e-5):
    """Whether hexopt's gait g and the baseline's b are the same fixed point (up to theta)."""
    import numpy as np
    d = np.abs(np.asarray(g.fixed_point) - np.asarray(b.fixed_point))
    d[2] = 0.0  # the full-stride baseline fixes theta = 0
    return bool(np.max(d) < tol)


def bench_protocol1(P, n_base, model, bmap, intervals=(40, 80)):
    import numpy as np
    import baseline
    from hexopt.analysis.continuation import continue_branch
    from hexopt.analysis.gait import SolverOptions
    from hexopt.params import Design

    speeds = np.round(np.linspace(0.10, 0.60, 26), 10)
    design_at = lambda V: Design(float(V), 10.0)
    hex_runs = {}
    for n in intervals:
        continue_branch(P, design_at, speeds[:2], SolverOptions(intervals=n))  # compile n
        t = time.perf_counter()
        branch = continue_branch(P, design_at, speeds, SolverOptions(intervals=n))
        hex_runs[n] = (time.perf_counter() - t, branch)
    sub = speeds[:n_base]
    t = time.perf_counter()
    base = baseline.sweep(P, [design_at(V) for V in sub], model=model, map=bmap)
    t_base_run = time.perf_counter() - t
    t_base = t_base_run * len(speeds) / len(sub)
    ok_s = [b.time_s for b in base if b.success]
    out = {"points": len(speeds), "baseline_points_run": len(sub), "baseline_run_s": t_base_run,
           "baseline_s": t_base, "baseline_extrapolated": len(sub) < len(speeds),
           "baseline_ok": len(ok_s), "baseline_map": bmap, "hexopt": {},
           # what the baseline would take if it converged everywhere as on its good points
           "baseline_s_if_no_failures": sum(ok_s) / max(len(ok_s), 1) * len(speeds),
           "baseline_s_on_failed_points": sum(b.time_s for b in base if not b.success)}
    for n, (t_hex, branch) in hex_runs.items():
        rows, worst, legs_ok, both, other = [], 0.0, True, 0, 0
        for g, b in zip(branch.gaits, base):
            row = {"V_des": g.design.V_des, "hexopt": bool(g.success), "baseline": bool(b.success)}
            if g.success and b.success and not _same_gait(g, b):
                other += 1  # the full-stride baseline found a circling gait here
                row["different_gait"] = True
            elif g.success and b.success:
                both += 1
                d = _eig_diff(g.spectrum.eigenvalues, b.eigenvalues)
                worst = max(worst, d)
                legs_ok &= list(g.liftoff_legs) == list(b.liftoff_legs)
                row.update(eig_diff=d, rho_hexopt=g.spectral_radius,
                           rho_baseline=b.spectral_radius,
                           mean_speed_diff=abs(g.mean_speed - b.mean_speed))
            rows.append(row)
        out["hexopt"][n] = {"hexopt_s": t_hex, "hexopt_ok": len(branch.ok), "compared": both,
                            "different_gait": other, "max_eigenvalue_diff": worst,
                            "liftoff_legs_agree": bool(legs_ok), "ratio": t_base / t_hex,
                            "ratio_if_no_failures": out["baseline_s_if_no_failures"] / t_hex,
                            "rows": rows}
    return out


# --- C: four protocols with bifurcations ----------------------------------------------------

def _one_protocol(args):
    name, n = args
    import numpy as np
    from hexopt.analysis.bifurcation import locate_crossings
    from hexopt.app.problem import load_problem
    from hexopt.app.runner import _design_at, solver_options, sweep

    over = [f"protocol.speeds={{start: 0.10, stop: 0.60, num: {n}}}"]
    problem = load_problem(HERE.parent / "problems" / f"{name}.yaml", over)
    t = time.perf_counter()
    gaits = sweep(problem, progress=False)
    t_sweep = time.perf_counter() - t
    bifs = locate_crossings(problem.params(), _design_at(problem), gaits, solver_options(problem))
    return {"protocol": name, "points": len(gaits), "ok": sum(g.success for g in gaits),
            "sweep_s": t_sweep, "total_s": time.perf_counter() - t,
            "bifurcations": [{"type": b.crossing.type.value, "V_des": b.crossing.V_des,
                              "verified": b.crossing.verified} for b in bifs],
            "stable": int(np.sum([g.stable for g in gaits]))}


def bench_protocols(n, workers):
    names = [f"protocol{i}" for i in (1, 2, 3, 4)]
    t = time.perf_counter()
    if workers > 1:
        from concurrent.futures import ProcessPoolExecutor
        import multiprocessing
        with ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn")) as ex:
            res = list(ex.map(_one_protocol, [(m, n) for m in names]))
    else:
        res = [_one_protocol((m, n)) for m in names]
    return {"points_per_protocol": n, "workers": workers, "wall_s": time.perf_counter() - t,
            "protocols": res}


# --- D: Fig. 14 ------------------------------------------------------------------------------

def bench_region(P, n, workers, base_every, model, bmap):
    import numpy as np
    import baseline
    from hexopt.analysis.gait import SolverOptions, solve_gait
    from hexopt.params import Design
    from hexopt.paper.region import stability_region

    speeds, freqs = np.linspace(0.10, 0.60, n), np.linspace(6.0, 18.0, n)
    t = time.perf_counter()
    reg = stability_region(P, speeds, freqs, workers=workers, progress=False)
    t_hex = time.perf_counter() - t
    cols = reg.columns
    grid_s = sum(c.get("time_s", 0.0) for c in cols)
    failed = reg.n_failed_points
    t_failed_cols = sum(c.get("time_s", 0.0) for c in cols
                        if any(not p["success"] for p in c.get("points", [])))
    # baseline on a sub-grid: every base_every-th speed and frequency, warm-started along f
    sub_v, sub_f = speeds[::base_every], freqs[::base_every]
    t = time.perf_counter()
    columns = [baseline.sweep(P, [Design(float(V), float(f)) for f in sub_f], model=model,
                              map=bmap) for V in sub_v]
    t_base_run = time.perf_counter() - t
    # the same sub-grid by hexopt (untimed), to compare gait by gait
    base_pts, base_ok, worst, both, other = 0, 0, 0.0, 0, 0
    for V, gaits in zip(sub_v, columns):
        prev = None
        for g, f in zip(gaits, sub_f):
            h = solve_gait(P, Design(float(V), float(f)), SolverOptions(verify=False), guess=prev)
            prev = h if h.success else None
            base_pts += 1
            base_ok += g.success
            if g.success and h.success:
                if _same_gait(h, g):
                    both += 1
                    worst = max(worst, _eig_diff(h.spectrum.eigenvalues, g.eigenvalues))
                else:
                    other += 1
    t_base = t_base_run / base_pts * n * n
    return {"grid": [n, n], "workers": workers, "hexopt_s": t_hex, "solves": reg.n_solves,
            "failed_grid_points": failed, "boundary_points": len(reg.boundary),
            "column_cpu_s": grid_s, "column_cpu_s_in_columns_with_failures": t_failed_cols,
            "baseline_points_run": base_pts, "baseline_ok": base_ok, "baseline_run_s": t_base_run,
            "baseline_s": t_base, "compared": both, "different_gait": other,
            "max_eigenvalue_diff": worst,
            "ratio": t_base / t_hex}


# --- report ---------------------------------------------------------------------------------

def peak_memory_mb():
    self_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    child_mb = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
    return {"self_mb": self_mb, "largest_child_mb": child_mb}


def table(r) -> str:
    A, B, C, D = (r.get(k) for k in ("preferred", "protocol1", "protocols", "region"))
    lines = ["| workload | hexopt | baseline (scipy) | ratio | target | met |",
             "|---|---|---|---|---|---|"]
    if A:
        lines.append(f"| A. preferred gait + eigenvalues (verified) | {A['hexopt_s'] * 1e3:.2f} ms "
                     f"| {A['baseline_s']:.2f} s | {A['ratio']:.0f}x | <= 5 ms warm "
                     f"| {'yes' if A['hexopt_s'] <= 5e-3 else 'no'} |")
    if B:
        ext = " (extrapolated from %d points)" % B["baseline_points_run"] if B["baseline_extrapolated"] else ""
        for n, h in B["hexopt"].items():
            lines.append(f"| B. protocol I, 26 points, warm-started ({n} intervals) "
                         f"| {h['hexopt_s']:.3f} s | {B['baseline_s']:.1f} s{ext} | {h['ratio']:.0f}x "
                         f"| >= 50x | {'yes' if h['ratio'] >= 50 else 'no'} |")
    if C:
        n = C["points_per_protocol"]
        lines.append(f"| C. 4 protocols x {n} points + bifurcations | {C['wall_s']:.2f} s "
                     f"({C['workers']} workers) | - | - | <= 10 s (51 points) "
                     f"| {'yes' if C['wall_s'] <= 10 and n >= 51 else ('n/a' if n < 51 else 'no')} |")
    if D:
        n = D["grid"][0]
        lines.append(f"| D. Fig. 14 region {n} x {n} + boundaries | {D['hexopt_s']:.1f} s "
                     f"({D['workers']} workers) | {D['baseline_s']:.0f} s (extrapolated from "
                     f"{D['baseline_points_run']} points) | {D['ratio']:.0f}x | <= 60 s (41 x 41) "
                     f"| {'yes' if D['hexopt_s'] <= 60 and n >= 41 else ('n/a' if n < 41 else 'no')} |")
    m = r["memory"]
    lines.append(f"| peak memory (this process; largest worker) | {m['self_mb']:.0f} MB; "
                 f"{m['largest_child_mb']:.0f} MB | | | < 2 GB "
                 f"| {'yes' if m['self_mb'] + 2 * m['largest_child_mb'] < 2048 else 'no'} |")
    return "\n".join(lines)


def accuracy_lines(r) -> str:
    out = []
    A, B, D = r.get("preferred"), r.get("protocol1"), r.get("region")
    if A:
        out.append(f"- A: eigenvalue moduli {', '.join(f'{v:.6f}' for v in A['eigenvalue_moduli'])}; "
                   f"max |lambda_hexopt - lambda_baseline| = {A['eigenvalue_diff']:.1e}; "
                   f"<v> differs by {A['mean_speed_diff']:.1e} m/s; liftoff legs {A['liftoff_legs']}; "
                   f"hexopt solver {A['nlp_method']} ({A['nlp_iterations']} iterations), verification "
                   f"{A['verification']} (passed {A['verification_passed']}, FD Jacobian error "
                   f"{A['jacobian_fd_error']:.1e})")
    if B:
        for n, h in B["hexopt"].items():
            out.append(f"- B ({n} intervals): {h['hexopt_ok']}/{B['points']} hexopt gaits, "
                       f"{B['baseline_ok']}/{B['baseline_points_run']} baseline ({B['baseline_map']} "
                       f"map); {h['compared']} compared, {h['different_gait']} where the baseline "
                       f"found another gait; max eigenvalue difference "
                       f"{h['max_eigenvalue_diff']:.1e}, liftoff legs agree: {h['liftoff_legs_agree']}"
                       f"; baseline time on its failed points {B['baseline_s_on_failed_points']:.1f} s, "
                       f"ratio as if it had none {h['ratio_if_no_failures']:.0f}x")
    if D:
        out.append(f"- D: {D['solves']} hexopt solves, {D['failed_grid_points']} grid points without "
                   f"a gait, {D['boundary_points']} boundary points; column CPU time "
                   f"{D['column_cpu_s']:.1f} s of which {D['column_cpu_s_in_columns_with_failures']:.1f} s "
                   f"in columns with failed points; baseline {D['baseline_ok']}/"
                   f"{D['baseline_points_run']} points; {D['compared']} compared with hexopt "
                   f"({D['different_gait']} other gaits): max eigenvalue difference "
                   f"{D['max_eigenvalue_diff']:.1e}")
    return "\n".join(out)


def profile_lines(r) -> str:
    out = []
    b = r.get("build")
    if b:
        out.append(f"- build (this run, cache {'cold' if r['cold'] else 'as found'}): model "
                   f"{b['model_s']:.3f} s, gait NLP (Ipopt, uncompiled) {b['gait_nlp_s']:.3f} s, "
                   f"Newton function + stride map (symbolic) {b['newton_and_stride_map_s']:.3f} s; "
                   f"compile/load of all numeric functions {b['compile_wall_s']:.1f} s wall "
                   f"(codegen {b['codegen_s']:.1f} s, gcc {b['gcc_cpu_s']:.1f} s summed over 2 "
                   f"threads, load {b['load_s']:.2f} s; {b['libraries_compiled']} compiled, "
                   f"{b['libraries_from_cache']} from the cache {b['cache_dir']})")
    p = r.get("profile")
    if p:
        out.append(f"- one warm verified solve: {p['total_s'] * 1e3:.2f} ms = " + " + ".join(
            f"{k} {v * 1e3:.2f}" for k, v in p["parts_s"].items()) + f" + rest {p['rest_s'] * 1e3:.2f} ms")
        out.append(f"- the scipy verification (method='scipy') alone: {p['scipy_verification_s']:.3f} s")
        out.append(f"- floor: {p['floor_formula']} = {p['floor_s'] * 1e3:.2f} ms")
    return "\n".join(out)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="small workloads (~2 min)")
    ap.add_argument("--cold", action="store_true", help="empty compile cache: measure gcc")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--baseline-model", choices=("port", "casadi"), default="port")
    ap.add_argument("--baseline-map", choices=("half", "full"), default="half",
                    help="root finding on the symmetric half-stride map (the straight gaits "
                         "hexopt computes) or on the paper's full-stride map")
    ap.add_argument("--only", default="ABCDE", help="subset of the workloads, e.g. AB")
    ap.add_argument("--repeat", type=int, default=None,
                    help="E: timed runs per command (default 3; 1 with --quick)")
    ap.add_argument("--reproduce", action="store_true", help="E: also time `hexopt reproduce`")
    ap.add_argument("--commands", nargs="+", default=None, metavar="NAME",
                    help="E: only these commands (benchmarks/commands.py COMMANDS), e.g. "
                         "p1_26_gaits p1_1_gait baseline_26")
    ap.add_argument("--out", default=str(HERE / "last_run"))
    args = ap.parse_args(argv)
    cold_dir = None
    if args.cold:  # an empty cache, removed at the end (loaded libraries stay mapped)
        cold_dir = tempfile.mkdtemp(prefix="hexopt-cache-")
        os.environ["HEXOPT_CACHE"] = cold_dir
    os.environ.setdefault("MPLBACKEND", "Agg")
    t_import = time.perf_counter()
    from hexopt import compiled
    from hexopt.params import Design, Params
    compiled.configure("eager")  # compile at first use; the build step below does it all
    r = {"quick": args.quick, "cold": args.cold, "load_average": os.getloadavg(),
         "machine": f"{platform.machine()} {os.cpu_count()} cores, Python {platform.python_version()}",
         "baseline_model": args.baseline_model, "baseline_map": args.baseline_map}
    P, D = Params(), Design(0.25, 10.0)
    r["import_s"] = time.perf_counter() - t_import
    q = args.quick
    print("build ...", flush=True)
    r["build"] = bench_build(P, D)
    if "A" in args.only:
        print("A: preferred gait ...", flush=True)
        r["preferred"] = bench_preferred(P, D, 20 if q else 200, 1 if q else 3,
                                         args.baseline_model, args.baseline_map)
        r["profile"] = profile_preferred(P, D, 20 if q else 100)
    if "B" in args.only:
        print("B: protocol I ...", flush=True)
        r["protocol1"] = bench_protocol1(P, 6 if q else 26, args.baseline_model,
                                         args.baseline_map)
    if "C" in args.only:
        print("C: four protocols ...", flush=True)
        r["protocols"] = bench_protocols(11 if q else 51, args.workers)
    if "D" in args.only:
        print("D: Fig. 14 region ...", flush=True)
        r["region"] = bench_region(P, 11 if q else 41, args.workers, 5, args.baseline_model,
                                   args.baseline_map)
    r["memory"] = peak_memory_mb()
    parts = [f"Run: {time.strftime('%Y-%m-%d %H:%M')}, {r['machine']}, load average at "
             f"start {r['load_average'][0]:.2f}, {'quick' if q else 'full'}, baseline "
             f"model {args.baseline_model}, baseline map {args.baseline_map}", table(r),
             accuracy_lines(r), profile_lines(r)]
    if "E" in args.only:
        print("E: commands as processes ...", flush=True)
        import commands
        names = args.commands or list(commands.COMMANDS)
        r["commands"] = commands.measure(names, args.repeat or (1 if q else 3), profile=True,
                                         reproduce=args.reproduce)
        parts += ["Commands (issue 13), whole processes:", commands.markdown(r["commands"])]
        cli = commands.cli_seconds_per_gait(r["commands"])
        lib = r.get("protocol1", {}).get("hexopt", {}).get(40)
        if cli is not None and lib is not None:
            per = lib["hexopt_s"] / r["protocol1"]["points"]
            # the CLI's own clock where there is one: the whole processes' difference
            # carries their start-ups' run-to-run spread, tens of ms over 25 gaits
            main = cli.get("solve", cli["process"])
            r["cli_over_library_per_gait"] = main / per
            r["cli_over_library_per_gait_process"] = cli["process"] / per
            parts.append(f"Per gait, CLI against library (issue 13 asks for at most 2x): "
                         f"{1e3 * main:.1f} ms in the CLI"
                         + (" (its own clock)" if "solve" in cli else "")
                         + f", {1e3 * per:.1f} ms in the library (workload B, the same 26 "
                         f"speeds, 40 intervals, verified): {main / per:.2f}x; from the "
                         f"whole processes' wall times {1e3 * cli['process']:.1f} ms, "
                         f"{cli['process'] / per:.2f}x.")
    md = "\n\n".join(p for p in parts if p)
    print("\n" + md)
    out = Path(args.out)
    out.with_suffix(".json").write_text(json.dumps(r, indent=1, default=str))
    out.with_suffix(".md").write_text(md + "\n")
    if cold_dir is not None:
        import shutil
        shutil.rmtree(cold_dir, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
