"""Whole-process times of the commands users run, beside the paper's method (issue 13).

    python benchmarks/commands.py                 # every command, warm cache (~5 min now)
    python benchmarks/commands.py --only main p1_26_gaits baseline_26
    python benchmarks/commands.py --reproduce     # also the whole `hexopt reproduce`
    python benchmarks/commands.py --profile       # cProfile summary of commands over target

Every entry is one fresh ``python -m hexopt.cli ...`` process (imports, problem loading,
solving, writing, figures: all a user waits for), run ``--repeat`` times after one warm-up
run that fills the compile cache; the median is reported.  Each timed process starts
once the background compiles of the one before it have ended (they would slow it; a cold
run's go on for minutes).  The baseline is the paper's
method (``baseline.py``: scipy events + finite-difference Newton) on the same 26 protocol-I
gaits, also as a whole process, in the same run, so the ratio compares like with like.
Writes ``benchmarks/commands.json`` and ``benchmarks/commands.md``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import pstats
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent

#: 26 speeds 0.10-0.60 m/s: the sweep the baseline is compared on.
SPEEDS_26 = "{start: 0.1, stop: 0.6, num: 26}"
GAITS_ONLY = ["--set", "analysis.bifurcations=false", "--set", "analysis.circling=false",
              "--set", "output.figures=false"]

#: name -> (description, argv after ``python``, target [s] or None, compared with)
COMMANDS = {
    "main": ("main job: hexopt solve problems/protocol4.yaml (every analysis on; by default the circling search on every core)",
             ["-m", "hexopt.cli", "solve", "problems/protocol4.yaml"], 5.0, None),
    "main_cold": ("main job on a fresh machine: an empty compile cache, compilation included",
                  ["-m", "hexopt.cli", "solve", "problems/protocol4.yaml"], 30.0, None),
    "main_w2": ("main job with --workers 2 (sweep and circling search in parallel)",
                ["-m", "hexopt.cli", "solve", "problems/protocol4.yaml", "--workers", "2"], 5.0,
                None),
    "p1_51": ("protocol I, 51 speeds, every analysis on",
              ["-m", "hexopt.cli", "solve", "problems/protocol1.yaml"], 5.0, None),
    "p1_26_gaits": ("protocol I, 26 speeds, gaits and eigenvalues only",
                    ["-m", "hexopt.cli", "solve", "problems/protocol1.yaml", "--set",
                     f"protocol.speeds={SPEEDS_26}", *GAITS_ONLY], None, "baseline_26"),
    "p1_1_gait": ("protocol I, 1 speed (0.10 m/s), gaits and eigenvalues only: start-up and "
                  "writing without the sweep",
                  ["-m", "hexopt.cli", "solve", "problems/protocol1.yaml", "--set",
                   "protocol.speeds=[0.1]", *GAITS_ONLY], None, None),
    "baseline_26": ("the paper's method (scipy events + FD Newton), the same 26 gaits",
                    [str(HERE / "baseline.py"), "--sweep-protocol1", "26"], None, None),
    "max_margin": ("hexopt solve problems/max_margin.yaml",
                   ["-m", "hexopt.cli", "solve", "problems/max_margin.yaml"], 2.0, None),
    "oc_max_margin": ("hexopt solve problems/oc_max_margin.yaml (optimal control of l_i, d_i: "
                      "Ipopt on compiled per-interval derivatives, then the replay)",
                      ["-m", "hexopt.cli", "solve", "problems/oc_max_margin.yaml"], None, None),
    "preferred": ("hexopt solve problems/preferred.yaml (one gait)",
                  ["-m", "hexopt.cli", "solve", "problems/preferred.yaml"], None, None),
    "imports": ("floor: python -c 'import numpy, casadi' (what any hexopt process imports "
                "before its own code)", ["-c", "import numpy, casadi"], None, None),
    "help": ("hexopt --help", ["-m", "hexopt.cli", "--help"], None, None),
    "validate": ("hexopt validate problems/protocol4.yaml",
                 ["-m", "hexopt.cli", "validate", "problems/protocol4.yaml"], None, None),
    "fig14": ("Fig. 14: hexopt reproduce --only region (default: every core)",
              ["-m", "hexopt.cli", "reproduce", "--only", "region"], 10.0, None),
    "fig14_w1": ("Fig. 14 on one process: hexopt reproduce --only region --workers 1",
                 ["-m", "hexopt.cli", "reproduce", "--only", "region", "--workers", "1"], 10.0,
                 None),
}
REPRODUCE = ("hexopt reproduce (every part; default: every core)", ["-m", "hexopt.cli", "reproduce"],
             120.0, None)
#: The ratio target of the gaits-only sweep against the baseline.
RATIO_TARGET = 50.0


#: Where the time of a command that misses its target goes, and why it stays (the
#: profile printed with it shows the numbers of the run).
WHY = {
    "main": "Most of it is the circling search: 28 kicked long runs, 8.1 s of CPU one "
            "after another, of which the 12 that never settle (chaotic, 0.26-0.32 and "
            "0.41-0.45 m/s) need all 3000 strides of the event-detecting DOP853 integrator "
            "(rtol 1e-12, in C: 0.33-0.71 s a run, 7 s in all), shared among the cores by "
            "default. Under perf the integrator's time is the model's right-hand side (34 %) "
            "and libm's sin/cos (32 %); inlining the generated code "
            "(-fno-semantic-interposition) gave the same bits and no measurable gain. A "
            "looser tolerance or events from the dense output would change every chaotic "
            "run's numbers (they amplify last-bit changes). The command's CPU time is about "
            "twice its wall time on two cores, so more overlap cannot make up the rest. The "
            "rest is the sweep (which the pool's start-up shares the cores with), the "
            "circling families (on the workers), the figures and the imports.",
    "main_w2": "As the main job; the split sweep saves little against the search.",
    "p1_51": "The circling search (four kicked long runs, one of which settles to a "
             "period-3 orbit) and the four circling families of two pitchforks, both on the "
             "workers, then the imports, the sweep and the figures.",
    "p1_26_gaits": "Start-up is a fixed cost (Python, CasADi, numpy, pydantic, writing "
                   "solution.json, the schedules and the .mat file: the 1-speed run), next "
                   "to which the 26 gaits add little (the CLI time per gait below). 50x would "
                   "need the whole process in a fiftieth of the baseline's time (0.16 s "
                   "against 7.9 s). Python with only numpy and CasADi imported (the floor "
                   "row) and the 26 gaits on the CLI's own clock already add up to more, "
                   "before pydantic, the problem file and the written files.",
    "max_margin": "The imports of this process (about 0.35 s: pydantic and the problem "
                  "models) and Ipopt on the one-speed design "
                  "NLP (about 0.55 s compiled, its Hessian 15 ms a call; the first run on a "
                  "machine compiles it in the background). matplotlib's import (0.7 s) and "
                  "the branch figure run in the figure process beside them.",
    "fig14": "About 2100 gait solves, 34-60 s of CPU on two cores (34 s at 14:37 on 2026-12-24 "
             "with more of its gait NLPs compiled, 40 s at 11:14 and 53 s at 13:25 with some "
             "still uncompiled, 60 s at 07:06 on a slower machine): the columns of the three "
             "laws in one map, costliest first (the workers busy 98 % of it), then the laws' "
             "curve continuations (2-4 s each), so half that CPU time is the floor without "
             "fewer or cheaper solves. The grid points where no gait exists cost most of it "
             "(85 % of the column at 0.575 m/s, 1.2-1.9 s a point against 0.01 s): each tries "
             "up to three lifting legs with Ipopt at 60 iterations, with and without the "
             "neighbour's guess. A smaller budget or fewer legs changes which points are found "
             "(two points need 44 and 50 iterations, four succeed only with a second leg), so "
             "they stay. Inside those failing solves the time is Ipopt's linear algebra, not "
             "the compiled functions (MUMPS's factorizations with dense fronts, under perf); a "
             "METIS ordering took four such points at 0.575 m/s from 3.4 s to 2.0 s but "
             "changed their iterates, so it could change which points are found.",
    "fig14_w1": "As Fig. 14, on one core.",
    "reproduce": "The sum of its parts, each shared among the cores by its independent pieces "
                 "(per part below). The optimal-control study is Ipopt on compiled "
                 "per-interval derivatives, most of it in the front points that end at 500 "
                 "iterations (the 10 % free-actuation front, walked point to point, is "
                 "the longest task: 47 s); the Sect. 4.3 optimisation is Ipopt on design "
                 "stacks. 188 s on 2026-12-24 14:43 with no background build beside it, "
                 "against 320-376 s in the runs before, which had builds beside them and "
                 "gait NLPs waiting for one.",
}

#: Commands timed with an empty compile cache of their own (no warm-up run).
COLD = ("main_cold",)


#: Whether this environment stops Python from writing bytecode caches (this sandbox sets
#: ``PYTHONDONTWRITEBYTECODE=1``).  A user's Python writes them at the first import, and an
#: editable install has no other: left set, every timed process would byte-compile
#: hexopt's own modules again (about 0.3 s a command), which no user waits for twice.
NO_BYTECODE_ENV = bool(os.environ.get("PYTHONDONTWRITEBYTECODE"))


def clear_bytecode() -> int:
    """Delete hexopt's own bytecode caches (a fresh clone has none); the number removed."""
    n = 0
    for d in (ROOT / "hexopt").rglob("__pycache__"):
        for f in d.glob("*.pyc"):
            f.unlink()
            n += 1
    return n


def run(argv, out_dir: Path, profile: Path | None = None,
        cache: Path | None = None) -> tuple[float, int, str, float]:
    """Wall time [s], exit status, stderr tail and CPU time [s] (user + system, summed over
    the process and its worker processes) of one fresh process.

    On a shared machine the wall time grows with the load; the CPU time much less, so the
    table gives both.  Python writes its bytecode caches as it does by default
    (:data:`NO_BYTECODE_ENV`), so a warm-up run leaves them as a user's first run would."""
    env = dict(os.environ, MPLBACKEND="Agg", PYTHONPATH=str(ROOT))
    env.pop("PYTHONDONTWRITEBYTECODE", None)
    if cache is not None:
        env["HEXOPT_CACHE"] = str(cache)
    cmd = [sys.executable]
    if profile is not None:
        cmd += ["-m", "cProfile", "-o", str(profile)]  # then "-m module" or a script, as python
    cmd += argv
    if "hexopt.cli" in argv and argv[argv.index("hexopt.cli") + 1] in ("solve", "reproduce"):
        cmd += ["--out", str(out_dir), "-q"]
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t = time.perf_counter()
    proc = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, proc.returncode, proc.stderr[-500:], cpu


def wait_for_builds(cache: Path | None = None, timeout_s: float = 900.0) -> float:
    """Wait until no background compile started in ``cache`` (default: hexopt's own) is
    running; return the seconds waited.

    A run's detached builds go on after it (at the lowest priority, but on the same two
    cores): left running they would slow the next command's timing, which is not theirs.
    Each command still pays for the builds it starts while it runs.
    """
    from hexopt.compiled import builds_running  # fresh markers: a killed build's is stale
    t = time.perf_counter()
    while builds_running(cache=cache) and time.perf_counter() - t < timeout_s:
        time.sleep(1.0)
    return time.perf_counter() - t


def profile_summary(path: Path, n: int = 12) -> list[str]:
    """The ``n`` functions with the largest cumulative time, as table rows."""
    stats = pstats.Stats(str(path))
    # the interpreter's and the CLI's own frames wrap everything: leave them out
    rows = sorted(((k, v) for k, v in stats.stats.items()
                   if not k[0].startswith(("<", "~")) and Path(k[0]).name != "cli.py"),
                  key=lambda kv: kv[1][3], reverse=True)
    out = []
    for (file, line, func), (cc, nc, tt, ct, _) in rows[:n]:
        where = f"{Path(file).name}:{line}" if line else file
        out.append(f"| `{func}` | {where} | {nc} | {ct:.2f} s |")
    return out


def measure(names, repeat: int = 3, profile: bool = True, reproduce: bool = False) -> dict:
    """Time the commands ``names`` (keys of :data:`COMMANDS`) as fresh processes.

    Each is run once to warm the compile cache, then ``repeat`` times (median; a command of
    :data:`COLD` has no warm-up and an empty cache of its own each time); with
    ``profile`` a command over its target is run once more under cProfile.  Returns the
    document written to ``commands.json`` (ratios against the baseline of the same run).
    """
    cmds = {k: COMMANDS[k] for k in names}
    if reproduce:
        cmds["reproduce"] = REPRODUCE
    load = os.getloadavg()[0]
    results = {}
    with tempfile.TemporaryDirectory() as tmp:
        for name, (desc, argv_, target, _) in cmds.items():
            out = Path(tmp) / name
            whole, cold = name == "reproduce", name in COLD
            n = 1 if whole else repeat
            # fills the compile cache; `reproduce` (minutes) runs once, after the others
            warm = (float("nan"), 0, "", 0.0) if whole or cold else run(argv_, out)
            waited = wait_for_builds()  # the warm-up's builds land before the timed runs
            times, cpus, solves, status, err = [], [], [], warm[1], warm[2]
            for k in range(n):
                cache = Path(tmp) / f"{name}_cache_{k}" if cold else None  # empty each time
                if cold:  # a fresh machine: no compiled libraries and no bytecode of hexopt
                    clear_bytecode()
                t, status, err, cpu = run(argv_, out, cache=cache)
                times.append(t)
                cpus.append(cpu)
                solves.append(solve_seconds(out))
                waited += wait_for_builds(cache)
            med = statistics.median(times)
            res = {"description": desc, "median_s": med, "times_s": times, "status": status,
                   "median_cpu_s": statistics.median(cpus), "cpu_s": cpus,
                   "warm_up_s": warm[0], "builds_waited_s": waited,
                   "target_s": target, "compared_with": cmds[name][3],
                   "met": None if target is None else med <= target}
            if None not in solves:
                res["solve_s"] = solves
                res["median_solve_s"] = statistics.median(solves)
            if status != 0:
                res["stderr"] = err
            if whole and (out / "reproduce.json").exists():  # its own per-part wall times
                rep = json.loads((out / "reproduce.json").read_text())
                res["parts_s"] = {k: v["time_s"] for k, v in rep["parts"].items()}
                res["workers"] = rep.get("workers")
            elif profile and target is not None and med > target and not cold:
                prof = Path(tmp) / f"{name}.prof"
                run(argv_, out, profile=prof)
                res["profile"] = profile_summary(prof)
            results[name] = res
            print(f"{name:12s} {med:8.2f} s wall, {res['median_cpu_s']:8.2f} s CPU  "
                  f"(status {status}; target {target})", flush=True)
    for name, res in results.items():
        ref = res["compared_with"]
        if ref in results:
            res["ratio"] = results[ref]["median_s"] / res["median_s"]
            res["cpu_ratio"] = results[ref]["median_cpu_s"] / res["median_cpu_s"]
            res["ratio_target"] = RATIO_TARGET
            res["met"] = res["ratio"] >= RATIO_TARGET
            if profile and not res["met"] and "profile" not in res:
                with tempfile.TemporaryDirectory() as tmp:
                    prof = Path(tmp) / f"{name}.prof"
                    run(COMMANDS[name][1], Path(tmp) / name, profile=prof)
                    res["profile"] = profile_summary(prof)
    return {"run": time.strftime("%Y-%m-%d %H:%M"), "machine": f"{platform.machine()} "
            f"{os.cpu_count()} cores, Python {platform.python_version()}",
            "load_average_at_start": load, "load_average_at_end": os.getloadavg()[0],
            "repeat": repeat, "bytecode_env_lifted": NO_BYTECODE_ENV, "commands": results}


def solve_seconds(out: Path) -> float | None:
    """The CLI's own clock of a ``hexopt solve`` run in ``out``: ``summary.time_s`` of its
    solution.json (the sweep, the analyses and the outputs; not Python's start-up, the
    imports or the problem's loading), or None."""
    try:
        return float(json.loads((out / "solution.json").read_text())["summary"]["time_s"])
    except (OSError, ValueError, KeyError, TypeError):
        return None


def cli_seconds_per_gait(doc: dict) -> dict | None:
    """Wall seconds one more gait costs in the CLI, the 26-speed gaits-only run less the
    1-speed run over 25, two ways: ``process``, the whole processes' medians, and
    ``solve``, the medians of the CLI's own clock (:func:`solve_seconds`), which leaves out
    start-up and imports, the same in both runs but varying by tens of milliseconds from
    run to run.  None if either run is missing."""
    res = doc["commands"]
    if "p1_26_gaits" not in res or "p1_1_gait" not in res:
        return None
    many, one = res["p1_26_gaits"], res["p1_1_gait"]
    out = {"process": (many["median_s"] - one["median_s"]) / 25}
    if "median_solve_s" in many and "median_solve_s" in one:
        out["solve"] = (many["median_solve_s"] - one["median_solve_s"]) / 25
    return out


def markdown(doc: dict) -> str:
    """The table of :func:`measure`'s document, and the profiles of missed targets."""
    results = doc["commands"]
    lines = [f"Run: {doc['run']}, {doc['machine']}, load average {doc['load_average_at_start']:.2f} "
             f"at start, {doc['load_average_at_end']:.2f} at end (a shared machine: compare "
             f"ratios within one run); median of {doc['repeat']} fresh processes after a "
             "warm-up run (warm cache), each started once the background compiles of the "
             "one before have landed." + (
                 " PYTHONDONTWRITEBYTECODE was set here and is lifted for the timed "
                 "processes: Python writes hexopt's bytecode caches at the first import, as "
                 "it does for a user (the fresh-machine run starts without them)."
                 if doc.get("bytecode_env_lifted") else ""), "",
             "| command | wall time | CPU time | target | baseline (wall; CPU) | ratio (wall; CPU) "
             "| met |", "|---|---|---|---|---|---|---|"]
    for name, res in results.items():
        ref = res.get("compared_with")
        base = (f"{results[ref]['median_s']:.2f} s; {results[ref]['median_cpu_s']:.2f} s"
                if ref in results else "")
        ratio = (f"{res['ratio']:.1f}x; {res['cpu_ratio']:.1f}x (>= {RATIO_TARGET:g}x)"
                 if "ratio" in res else "")
        target = f"<= {res['target_s']:g} s" if res["target_s"] else ""
        met = {None: "", True: "yes", False: "no"}[res["met"]]
        lines.append(f"| {res['description']} | {res['median_s']:.2f} s | "
                     f"{res['median_cpu_s']:.2f} s | {target} | {base} | {ratio} | {met} |")
    per_gait = cli_seconds_per_gait(doc)
    if per_gait is not None:
        lines += ["", "CLI time per gait ((26-speed run - 1-speed run) / 25: solve, "
                  "verification, records and point files of one more gait): "
                  + (f"{1e3 * per_gait['solve']:.1f} ms on the CLI's own clock "
                     "(solution.json's summary.time_s, start-up and imports left out), "
                     if "solve" in per_gait else "")
                  + f"{1e3 * per_gait['process']:.1f} ms from the whole processes' wall times."]
    for name, res in results.items():
        if "parts_s" in res:
            lines += ["", f"`hexopt reproduce` by part ({res.get('workers')} workers, wall time "
                      "from its `reproduce.json`):", "", "| part | wall time |", "|---|---|",
                      *[f"| {k} | {v:.1f} s |" for k, v in res["parts_s"].items()]]
        if "profile" in res:
            lines += ["", f"Profile of `{name}` (cumulative time, one run):", "",
                      "| function | where | calls | cumulative |", "|---|---|---|---|",
                      *res["profile"]]
        if res.get("met") is False and name in WHY:
            lines += ["", f"Why `{name}` misses its target: {WHY[name]}"]
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--only", nargs="+", choices=list(COMMANDS), help="only these commands")
    ap.add_argument("--repeat", type=int, default=3, help="timed runs per command (median)")
    ap.add_argument("--reproduce", action="store_true", help="also time `hexopt reproduce`")
    ap.add_argument("--profile", action="store_true",
                    help="profile every command that misses its target")
    ap.add_argument("--out", type=Path, default=HERE / "commands")
    args = ap.parse_args(argv)
    doc = measure(args.only or list(COMMANDS), args.repeat, args.profile, args.reproduce)
    args.out.with_suffix(".json").write_text(json.dumps(doc, indent=2) + "\n")
    md = markdown(doc)
    args.out.with_suffix(".md").write_text(md + "\n")
    print(md)
    return 0


if __name__ == "__main__":
    sys.exit(main())
