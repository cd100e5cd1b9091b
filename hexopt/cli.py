"""The ``hexopt`` command line: a thin layer over the library.

Exit status: 0 success, 1 a solve that failed, 2 bad input (message on stderr, no
traceback).  The heavy modules are imported inside each command, so ``hexopt validate`` and
``--help`` stay fast.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
from pathlib import Path

from hexopt import __version__, interrupt
from hexopt.cores import usable_cores
from hexopt.errors import ParameterError, ProblemError, SolveError

EXIT_OK, EXIT_FAILED, EXIT_BAD_INPUT = 0, 1, 2


# ---------------------------------------------------------------------------------------
# Commands
def _load(args):
    from hexopt.app.problem import load_problem
    return load_problem(args.file, args.set)


def _out_dir(args, problem, sub=None) -> Path:
    if args.out is not None:
        return Path(args.out)
    out = problem.default_out_dir()
    return out / sub if sub else out


#: What to do when the command ends, however it ends (see :func:`main`).
_AT_END: list = []


def _prepare(out, args, markers=None):
    """Lock the output directory for this process, move or remove earlier outputs, and
    when the command ends record what it wrote (its manifest) and release the lock."""
    from hexopt.results.io import (SOLVE_MARKERS, OutDirBusy, lock_out_dir, prepare_out_dir,
                                   snapshot, unlock_out_dir, unwritable, write_manifest)
    given, out = out, Path(out).absolute()  # the command may change directory before it ends
    # Before any solve: every directory the command writes into must take a file.
    for d in [out] + [out / m for m in (markers or SOLVE_MARKERS)]:
        why = unwritable(d)
        if why is not None:
            raise ProblemError(f"--out {given}: {d} is not writable ({why}); nothing was "
                               f"solved; choose another --out or make it writable")
    try:
        out.mkdir(parents=True, exist_ok=True)
        lock_out_dir(out)
    except OutDirBusy as err:
        raise ProblemError(str(err)) from None
    except OSError as err:
        raise ProblemError(f"--out {given}: cannot use it as the output directory: {err}") from None
    state = {"before": None}

    def finish():
        try:
            if state["before"] is not None:
                write_manifest(out, state["before"])
        except OSError:
            pass  # a read-only or vanished directory: nothing to record
        unlock_out_dir(out)

    _AT_END.append(finish)
    try:
        moved = prepare_out_dir(out, resume=getattr(args, "resume", False),
                                overwrite=getattr(args, "overwrite", False),
                                markers=markers or SOLVE_MARKERS)
        state["before"] = snapshot(out)  # after the old outputs left: the rest is not ours
        return moved
    except OSError as err:
        raise ProblemError(f"--out {given}: cannot use it as the output directory: {err}") from None


def cmd_validate(args) -> int:
    from hexopt.app.problem import is_scan_file
    if is_scan_file(args.file):
        from hexopt.app.scan_problem import load_scan  # the scan machinery only for scans
        problem = load_scan(args.file, args.set)
    else:
        problem = _load(args)
    print(f"{args.file}: valid")
    if not args.quiet:
        print(problem.summary())
    return EXIT_OK


def cmd_solve(args) -> int:
    problem = _load(args)
    out = _out_dir(args, problem)
    _prepare(out, args)
    from hexopt.app.runner import run_solve
    # By default the independent pieces (circling search, basins) use every core and the
    # sweep stays one continuation (the same numbers as one process); an explicit
    # --workers N (or a --scheduler) also splits the sweep into chunks (agreeing to solver
    # tolerance).
    workers = usable_cores() if args.workers is None else args.workers
    split = args.workers is not None or args.scheduler is not None
    doc = run_solve(problem, out, workers=workers, scheduler=args.scheduler,
                    resume=args.resume, progress=not args.quiet, verbose=args.verbose,
                    split_sweep=split)
    # With --json, stdout carries only the document; the table goes to stderr.
    if args.json:
        print(json.dumps(_jsonable(doc), indent=2, allow_nan=False))
    if not args.quiet:
        stream = sys.stderr if args.json else sys.stdout
        print_gait_table(doc, stream)
        opt = doc.get("optimum")
        if opt and str(opt.get("objective", "")).startswith("actuation_"):
            r = (opt.get("recheck") or [{}])[0]
            print(f"optimum ({opt.get('objective')}): {opt.get('status')}, value "
                  f"{opt.get('value'):.6g}; margin {opt.get('margin', float('nan')):.4f} from the "
                  f"exported schedules (NLP {(opt.get('nlp') or [{}])[0].get('margin', float('nan')):.4f}), "
                  f"moment cost {opt.get('moment_cost_N2m2s'):.4g} N^2 m^2 s, work "
                  f"{opt.get('work_J'):.4g} J, force deviation {opt.get('force_deviation'):.4f}; "
                  f"{opt.get('message')}", file=stream)
        elif opt:
            checks = opt.get("recheck") or []
            check = "; ".join(f"V_des {r.get('V_des')}: " + ("verified" if r.get("verified") else
                              str(r.get("message"))) + f", margin {r.get('margin', float('nan')):.4f}"
                              for r in (checks if isinstance(checks, list) else [checks]))
            print(f"optimum ({opt.get('objective')}): {opt.get('status')}, value "
                  f"{opt.get('value'):.6g}; re-check from scratch: {check}", file=stream)
        print(f"results in {out}/", file=stream)
    failed_optimum = bool(doc.get("optimum")) and not doc["optimum"].get("success")
    return _failures(doc) or (EXIT_FAILED if failed_optimum else EXIT_OK)


def cmd_scan(args) -> int:
    from hexopt.app.scan_problem import load_scan
    from hexopt.results.io import PointStoreMismatch
    scan = load_scan(args.file, args.set)
    out = Path(args.out) if args.out is not None else scan.default_out_dir()
    _prepare(out, args, markers=("scan.parquet", "parts"))
    from hexopt.app.scan import run_scan
    try:
        summary = run_scan(scan, out, workers=args.workers, scheduler=args.scheduler,
                           resume=args.resume, progress=not args.quiet)
    except PointStoreMismatch as err:
        raise ProblemError(str(err)) from None
    if args.json:
        print(json.dumps(_jsonable(summary.to_dict()), indent=2, allow_nan=False))
    if not args.quiet:
        stream = sys.stderr if args.json else sys.stdout
        print_scan_summary(summary, stream)
        print(f"results in {out}/", file=stream)
    return EXIT_OK


def print_scan_summary(summary, stream=None):
    """A few lines: counts, stable fraction, Sobol' indices."""
    stream = stream or sys.stdout
    s = summary
    reasons = ", ".join(f"{k} {v}" for k, v in s.reasons.items() if v)
    print(f"{s.n_samples} samples: {reasons}; {s.solved_here} solved now in {s.time_s:.1f} s",
          file=stream)
    print(f"stable: {s.n_stable}/{s.n_samples} = {s.stable_fraction:.4f} "
          f"({s.stable_fraction_of_gaits:.4f} of the gaits)", file=stream)
    for name, table in s.indices.items():
        print(f"Sobol' indices of {name} ({table['blocks_used']} blocks, "
              f"{table['blocks_dropped']} with a failed sample left out; "
              f"+- {table['conf_level']:.0%} CI):", file=stream)
        for p, v in sorted(table["indices"].items(), key=lambda kv: -kv[1]["ST"]):
            print(f"  {p:<12} S1 {v['S1']:7.4f} +- {v['S1_conf']:.4f}   "
                  f"ST {v['ST']:7.4f} +- {v['ST_conf']:.4f}", file=stream)


def cmd_simulate(args) -> int:
    overrides = list(args.set) + ([f"simulate.strides={args.strides}"] if args.strides else [])
    from hexopt.app.problem import load_problem
    problem = load_problem(args.file, overrides)
    from hexopt.app.simulate import simulated_design
    design = simulated_design(problem, args.speed)  # before anything is written
    out = _out_dir(args, problem, "simulate")
    _prepare(out, args, markers=("simulation.json",))
    from hexopt.app.runner import run_simulate
    doc = run_simulate(problem, out, strides=problem.simulate.strides, progress=not args.quiet,
                       speed=design.V_des)
    if not doc["gait_found"]:
        print(f"hexopt: warning: no periodic gait at V_des = {design.V_des:g} m/s; simulated "
              f"from the {doc['start']}", file=sys.stderr)
    if not args.quiet:
        print(f"simulated {problem.simulate.strides} strides at V_des = {design.V_des:g} m/s, "
              f"f = {design.f_hz:g} Hz, from the {doc['start']}; wrote "
              f"{', '.join(doc['files'])} in {out}/")
    return EXIT_OK


def cmd_export(args) -> int:
    problem = _load(args)
    out = _out_dir(args, problem, "export")
    _prepare(out, args, markers=("schedules.csv",))
    from hexopt.app.runner import run_export
    doc = run_export(problem, out)
    if not args.quiet:
        print(f"wrote in {out}/: {', '.join(doc['files'])}")
    return _failures(doc)


def cmd_animate(args) -> int:
    from hexopt.app.animate import animate
    perturb = None
    if args.perturb is not None:
        from hexopt.app.simulate import Perturbation
        perturb = Perturbation(args.perturb_stride, args.perturb, args.perturb_factor)
    doc = animate(args.file, args.gait, out=args.out, strides=args.strides, slow=args.slow,
                  fps=args.fps, camera=args.camera, compare=args.compare, perturb=perturb,
                  fmt=args.format, overrides=args.set, dpi=args.dpi)
    if not args.quiet:
        gaits = " beside ".join(g["label"] for g in doc["gaits"])
        print(f"{gaits}: {doc['strides']} strides, {doc['frames']} frames at {doc['fps']} fps, "
              f"real time slowed {doc['slow_down']:g}x ({doc['model_time_s'] * 1e3:.1f} ms of "
              f"motion in {doc['video_s']:.2f} s)")
        print(f"wrote {doc['path']} ({doc['bytes'] / 1e6:.2f} MB, rendered in "
              f"{doc['time_s']['total']:.1f} s) and {doc['sidecar']}")
    return EXIT_OK


def cmd_reproduce(args) -> int:
    from hexopt.paper.reproduce import PARTS, run_reproduce
    unknown = [name for name in args.only or () if name not in PARTS]
    if unknown:
        raise ProblemError(f"--only {' '.join(unknown)}: no such part; choose from "
                           f"{', '.join(PARTS)}")
    doc = run_reproduce(Path(args.out), only=args.only, workers=args.workers or usable_cores(),
                        progress=not args.quiet)
    if not args.quiet:
        for name, part in doc["parts"].items():
            print(f"{name:16s} {part['status']:7s} {part['time_s']:7.1f} s"
                  + (f"  {part['message']}" if part["status"] != "ok" else ""))
        print(f"figures and tables in {args.out}/ ({doc['time_s']:.0f} s, "
              f"{doc['workers']} workers)")
    return _failures(doc)


def cmd_cache(args) -> int:
    from hexopt import cache
    if args.days is not None and args.action != "prune":
        raise ProblemError(f"--days is an option of 'hexopt cache prune', not of "
                           f"'hexopt cache {args.action}'")
    from hexopt.transcription.periodic import IPOPT_COMPILE_AFTER_S as after_s
    report = cache.survey()
    if args.action != "info":
        days = 0.0 if args.action == "clear" else (
            cache.DEFAULT_UNUSED_DAYS if args.days is None else args.days)
        removed = cache.prune(report, unused_days=days)
        if not args.quiet:
            print(f"removed {len(removed)} entries, {_mb(removed)} from {report.root}")
        report = cache.survey()
    if args.json:
        print(json.dumps(report.to_dict(waiting_after_s=after_s), indent=2))
    elif not args.quiet or args.action == "info":
        _print_cache(report, cache, after_s)
    return EXIT_OK


def _ago(seconds: float) -> str:
    """A duration [s] for people: "40 s", "25 min", "5 h" or "3 days"."""
    for unit, size in (("days", 86400.0), ("h", 3600.0), ("min", 60.0)):
        if seconds >= 2 * size:
            return f"{seconds / size:.0f} {unit}"
    return f"{seconds:.0f} s"


def _mb(entries) -> str:
    return f"{sum(e.size_bytes for e in entries) / 1e6:.1f} MB"


def _print_cache(report, cache, after_s):
    libs = [e for e in report.of(cache.EntryState.CACHED) if e.kind is cache.EntryKind.LIBRARY]
    unused = [e for e in report.unused(cache.DEFAULT_UNUSED_DAYS)
              if e.kind is cache.EntryKind.LIBRARY]
    building = report.of(cache.EntryState.BUILDING)
    left = report.of(cache.EntryState.ABANDONED)
    print(f"compile cache: {report.root} (set HEXOPT_CACHE to move it)")
    if report.problem:
        print(f"  not usable: {report.problem}; everything runs uncompiled")
    print(f"  {len(libs)} libraries, {_mb(libs)}; {len(unused)} of them, {_mb(unused)}, not "
          f"loaded for {cache.DEFAULT_UNUSED_DAYS:g} days or more")
    print(f"  {len(building)} entries of builds under way, {_mb(building)}")
    print(f"  {len(left)} leftovers of stopped builds, {_mb(left)}")
    waiting = report.waiting(after_s)
    if waiting:  # after a change of hexopt's model code, until the rebuilds have landed
        n = len(waiting)
        print(f"  {n} gait NLP{'s' if n > 1 else ''} over {after_s:g} s of uncompiled Ipopt "
              f"and no library yet ({sum(e.seconds for e in waiting):.0f} s in all, the "
              f"latest tallied {_ago(min(e.idle_s for e in waiting))} ago): a run that "
              f"solves one starts its build when no other build holds the slot")
    if left or unused:
        print("  'hexopt cache prune' removes the leftovers and the unused libraries")


# ---------------------------------------------------------------------------------------
# Output helpers
def _jsonable(doc):
    from hexopt.results.io import to_jsonable
    return to_jsonable(doc)


def _failures(doc) -> int:
    """Exit status from a result document's ``summary`` (``n_points``, ``n_failed`` and
    ``failed_points``: ``[{V_des, f_hz?, message}]``, listed on stderr)."""
    summary = (doc or {}).get("summary", {}) if isinstance(doc, dict) else {}
    n_failed = int(summary.get("n_failed", 0) or 0)
    if n_failed == 0:
        return EXIT_OK
    n_points = summary.get("n_points", "?")
    print(f"hexopt: error: {n_failed} of {n_points} points failed", file=sys.stderr)
    for point in summary.get("failed_points", doc.get("failed", [])):
        where = ", ".join(f"{k} = {point[k]:g}" for k in ("V_des", "f_hz")
                          if isinstance(point.get(k), (int, float)))
        print(f"  {where or point.get('key', '?')}: {point.get('message', 'no message')}",
              file=sys.stderr)
    return EXIT_FAILED


def _fmt(value, spec):
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, (int, float)):
        return format(value, spec)
    return "-" if value is None else str(value)


def gait_label(g: dict) -> str:
    """What a gait entry is, for the table: ``straight``, ``circling left`` (heading
    change per stride > 0, counter-clockwise) or ``circling right``; a straight gait
    traced by arclength adds its ``branch`` (``straight (design)``, ``straight (past fold
    0.09997 m/s)``)."""
    if g.get("symmetric", True):
        branch = g.get("branch")
        return "straight" if branch is None else f"straight ({branch})"
    turn = g.get("delta_theta_per_stride")
    side = "" if not isinstance(turn, (int, float)) or turn != turn else \
        " left" if turn > 0 else " right"
    return "circling" + side


def print_gait_table(doc, stream=None):
    """Print one row per gait: what it is (:func:`gait_label`), V_des, f, <v>, spectral
    radius, stable, solver status."""
    stream = stream or sys.stdout
    columns = (("gait", "label", ""), ("V_des [m/s]", "V_des", ".4f"), ("f [Hz]", "f_hz", ".3f"),
               ("<v> [m/s]", "mean_speed", ".4f"), ("spectral radius", "spectral_radius", ".4f"),
               ("stable", "stable", ""), ("status", "status", ""))
    def cell(g, key):
        if key == "label":
            return gait_label(g)
        return g.get("solver", {}).get("status") if key == "status" else g.get(key)

    rows = [[_fmt(cell(g, key), spec) for _, key, spec in columns] for g in doc.get("gaits", [])]
    widths = [max([len(title)] + [len(r[j]) for r in rows]) for j, (title, _, _) in enumerate(columns)]
    def line(cells):  # the label left-aligned, the numbers right-aligned
        return "  ".join(c.ljust(w) if j == 0 else c.rjust(w)
                         for j, (c, w) in enumerate(zip(cells, widths)))

    print(line([t for t, _, _ in columns]), file=stream)
    for row in rows:
        print(line(row), file=stream)
    summary = doc.get("summary", {})
    if summary:
        print(f"{summary.get('n_points', len(rows))} points, {summary.get('n_failed', 0)} failed",
              file=stream)


# ---------------------------------------------------------------------------------------
# Parser
def _positive_int(text):
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"{value} is not >= 1")
    return value


def _positive_float(text):
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not value > 0 or value == float("inf"):
        raise argparse.ArgumentTypeError(f"{value} is not a finite number > 0")
    return value


def _command(sub, name, func, help, example, *, parents):
    parser = sub.add_parser(name, help=help, description=f"{help}.", parents=parents,
                            epilog=f"example:\n  {example}",
                            formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.set_defaults(func=func)
    return parser


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``hexopt`` (exposed for documentation and tests)."""
    common = argparse.ArgumentParser(add_help=False)
    talk = common.add_mutually_exclusive_group()
    talk.add_argument("-q", "--quiet", action="store_true",
                      help="no progress bars or summaries (errors are still shown)")
    talk.add_argument("-v", "--verbose", action="store_true", help="log debugging detail")

    problem = argparse.ArgumentParser(add_help=False)
    problem.add_argument("file", metavar="FILE", help="YAML problem file")
    problem.add_argument("--set", metavar="KEY=VALUE", action="append", default=[],
                         help="override one entry of FILE by its dotted path; VALUE is YAML "
                              "(repeatable), e.g. --set protocol.speeds=[0.2,0.3]")

    out = argparse.ArgumentParser(add_help=False)
    out.add_argument("--out", metavar="DIR", default=None,
                     help="output directory (default: results/<problem name>/...)")
    rerun = out.add_mutually_exclusive_group()
    rerun.add_argument("--resume", action="store_true",
                       help="continue an interrupted run in DIR, keeping its finished points")
    rerun.add_argument("--overwrite", action="store_true",
                       help="reuse DIR in place (default: earlier results move to DIR/previous/)")

    parser = argparse.ArgumentParser(
        prog="hexopt", description="Periodic gaits, stability and optimal designs of the "
        "hexapedal lateral-leg-spring model (Seipel, Holmes & Full 2004).",
        epilog="example:\n  hexopt solve problems/preferred.yaml\n"
               "run 'hexopt COMMAND --help' for the options of a command",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--version", action="version", version=f"hexopt {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    p = _command(sub, "solve", cmd_solve, "find the gaits, their stability and bifurcations, "
                 "and the optimum if the problem asks for one",
                 "hexopt solve problems/protocol4.yaml --set protocol.speeds=[0.2,0.3] --workers 4",
                 parents=[problem, out, common])
    p.add_argument("--json", action="store_true",
                   help="also print the solution document (solution.json) to stdout")
    _parallel_options(p, "the sweep's chunks, the circling search and the basins",
                      "the sweep's chunks and the circling search",
                      default_help=f"default: the circling search and the basins on every core, "
                                   f"here {usable_cores()}, and the sweep one continuation; N also "
                                   f"splits the sweep into N chunks")

    p = _command(sub, "scan", cmd_scan, "solve the gait at every sample of a parameter scan "
                 "(grid, Sobol' or Latin hypercube over named parameters), stream the rows to "
                 "Parquet, and compute the stable fraction and Sobol' indices",
                 "hexopt scan problems/scan_variability.yaml --workers 2\n"
                 "  hexopt scan problems/scan_map.yaml --set sampler.points_per_axis=11\n"
                 "  hexopt scan problems/scan_variability.yaml --scheduler tcp://head:8786 --resume",
                 parents=[problem, out, common])
    p.add_argument("--json", action="store_true",
                   help="also print the summary (summary.json) to stdout")
    _parallel_options(p, "the batches", "the batches")

    p = _command(sub, "simulate", cmd_simulate, "simulate strides from the gait found, with "
                 "the perturbation of the problem file if any",
                 "hexopt simulate problems/preferred.yaml --strides 20\n"
                 "  hexopt simulate problems/protocol1.yaml --speed 0.3",
                 parents=[problem, out, common])
    p.add_argument("--strides", type=_positive_int, default=None, metavar="N",
                   help="number of strides (same as --set simulate.strides=N)")
    p.add_argument("--speed", type=float, default=None, metavar="V",
                   help="V_des [m/s] to simulate, one of FILE's speeds (required when FILE "
                        "has several)")

    _command(sub, "validate", cmd_validate, "check a problem file and summarise it, without "
             "solving", "hexopt validate problems/protocol1.yaml --set solver.intervals=60",
             parents=[problem, common])

    _command(sub, "export", cmd_export, "write the l_i(t), d_i(t) schedules only (CSV, JSON "
             "metadata, MAT)", "hexopt export problems/preferred.yaml --out schedules/",
             parents=[problem, out, common])

    p = _command(sub, "animate", cmd_animate, "animate a gait over a few strides (top view: "
                 "body, hips, spring legs to the fixed feet, forces, COM path), alone or beside "
                 "another",
                 "hexopt animate problems/preferred.yaml\n"
                 "  hexopt animate results/protocol4/solution.json --gait circling@0.35 "
                 "--compare circling-@0.35\n"
                 "  hexopt animate results/protocol1/solution.json --gait orbit@0.16 --strides 3 "
                 "--camera fixed\n"
                 "  hexopt animate problems/max_margin.yaml --gait optimum --compare straight@0.25\n"
                 "  hexopt animate problems/preferred.yaml --perturb theta --strides 6",
                 parents=[common])
    p.add_argument("file", metavar="FILE", help="solution.json written by 'hexopt solve' (or "
                   "its folder), or a YAML problem file (solved now)")
    p.add_argument("--set", metavar="KEY=VALUE", action="append", default=[],
                   help="override one entry of a problem FILE by its dotted path (repeatable)")
    p.add_argument("--gait", metavar="SELECTOR", default=None,
                   help="straight@V, circling@V (turning left), circling-@V (right), orbit@V "
                        "(period-k orbit) or optimum; V = V_des in m/s (default: the optimum "
                        "if any, else the straight gait nearest 0.25 m/s)")
    p.add_argument("--strides", type=_positive_int, default=3, metavar="N",
                   help="strides to draw (default 3)")
    p.add_argument("--slow", type=_positive_float, default=20.0, metavar="FACTOR",
                   help="real time slowed by FACTOR: one frame advances the model by "
                        "1/(fps*FACTOR) s (default 20)")
    p.add_argument("--fps", type=_positive_int, default=20, metavar="N",
                   help="video frames per second (default 20)")
    p.add_argument("--camera", choices=("follow", "fixed"), default="follow",
                   help="follow the body (default) or stay fixed in the world")
    p.add_argument("--compare", metavar="SELECTOR|FILE[:SELECTOR]", default=None,
                   help="draw a second gait beside the first over the same time: a selector in "
                        "FILE, or another file with an optional selector")
    p.add_argument("--perturb", metavar="VARIABLE", nargs="?", const="theta", default=None,
                   choices=("theta", "xdot", "ydot", "thetadot"),
                   help="multiply this touchdown condition (default theta) at the left "
                        "touchdown of stride --perturb-stride and draw the recovery (Figs. 9-10)")
    p.add_argument("--perturb-factor", type=float, default=2.0, metavar="X",
                   help="factor of --perturb (default 2, as in the paper)")
    p.add_argument("--perturb-stride", type=int, default=1, metavar="K",
                   help="stride (0-based) of --perturb (default 1)")
    p.add_argument("--out", metavar="PATH", default=None,
                   help="animation file (default results/<name>/animate/<gait>.gif); a JSON "
                        "sidecar with frames, fps, slow-down and the gaits goes next to it")
    p.add_argument("--format", choices=("gif", "mp4"), default=None,
                   help="gif (Pillow, default) or mp4 (needs ffmpeg); default from --out")
    p.add_argument("--dpi", type=_positive_int, default=72, metavar="N",
                   help="frame resolution (default 72: 300 x 300 pixels per panel)")

    p = _command(sub, "cache", cmd_cache, "show or prune the cache of compiled functions "
                 "(info: what it holds, and the gait NLPs still waiting for their build; "
                 "prune: the leftovers of stopped builds and the "
                 "libraries not loaded for --days; clear: every library, which later runs "
                 "compile again)",
                 "hexopt cache info\n  hexopt cache prune --days 7\n  hexopt cache clear",
                 parents=[common])
    p.add_argument("action", nargs="?", choices=("info", "prune", "clear"), default="info",
                   help="info (default), prune or clear; builds under way are never touched")
    p.add_argument("--days", type=_positive_float, default=None, metavar="D",
                   # the default is hexopt.cache.DEFAULT_UNUSED_DAYS, not imported here:
                   # it imports CasADi, which --help does without (a test keeps them equal)
                   help="prune: remove the libraries no run has loaded for D days "
                        "(default 30)")
    p.add_argument("--json", action="store_true",
                   help="print the state of the cache afterwards as JSON (entries and bytes "
                        "per state)")

    p = _command(sub, "reproduce", cmd_reproduce, "regenerate every figure and table of the "
                 "paper in results/", "hexopt reproduce --only paper --workers 2",
                 parents=[common])
    p.add_argument("--out", metavar="DIR", default="results", help="output root (default results)")
    p.add_argument("--only", metavar="NAME", nargs="+", default=None,
                   help="regenerate only these figures/tables")
    p.add_argument("--workers", type=_positive_int, default=None, metavar="N",
                   help="parallel processes (default: every core, here "
                        f"{usable_cores()}); the results do not depend on it")
    return parser


def _parallel_options(p, local: str, remote: str, default_help: str | None = None):
    """``--workers`` (local processes for ``local``) and ``--scheduler`` (``remote`` on dask).

    With ``default_help`` the default is None (the command decides, as that text says),
    else 1."""
    p.add_argument("--workers", type=_positive_int, default=None if default_help else 1,
                   metavar="N", help=f"local worker processes for {local} "
                                     f"({default_help or 'default 1'})")
    p.add_argument("--scheduler", metavar="ADDRESS", default=None,
                   help=f"run {remote} on this dask.distributed scheduler, e.g. tcp://host:8786")


def _configure_logging(args):
    # Only hexopt's own logger: dask and friends stay at their defaults.
    level = logging.DEBUG if args.verbose else logging.WARNING if args.quiet else logging.INFO
    logger = logging.getLogger("hexopt")
    logger.setLevel(level)
    if not logger.handlers:
        handler = logging.StreamHandler(sys.stderr)
        handler.setFormatter(logging.Formatter("%(levelname)s %(name)s: %(message)s"))
        logger.addHandler(handler)


def main(argv=None) -> int:
    """Run ``hexopt`` with ``argv`` (default ``sys.argv[1:]``); return the exit status."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as stop:  # --help, --version, or a usage error (status 2)
        return EXIT_OK if stop.code is None else stop.code if isinstance(stop.code, int) else EXIT_BAD_INPUT
    if args.command is None:
        parser.print_help(sys.stderr)
        return EXIT_BAD_INPUT
    _configure_logging(args)
    try:
        with interrupt.remembered():
            return args.func(args)
    except (ProblemError, ParameterError) as err:
        print(f"hexopt: error: {err}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except SolveError as err:
        print(f"hexopt: solve failed: {err}", file=sys.stderr)
        return EXIT_FAILED
    except OSError as err:  # an output that could not be written mid-run (a disk full, a
        # directory in a file's place); the files written before it stay
        print(f"hexopt: error: cannot write: {err}", file=sys.stderr)
        return EXIT_FAILED
    except KeyboardInterrupt:
        hint = " (rerun with --resume to keep the finished points)" if args.command in ("solve", "scan") else ""
        print(f"hexopt: interrupted{hint}", file=sys.stderr)
        return interrupt.exit_status()
    finally:  # the manifest of what was written, and the output directory's lock
        while _AT_END:
            _AT_END.pop()()


def entry() -> None:
    """The ``hexopt`` console script: :func:`main`, then an exit without the interpreter's
    teardown.

    Freeing every loaded module at exit cost a short command about a quarter of a second
    (matplotlib's alone 0.13 s), and nothing of it matters once the command has returned:
    its files are written and closed.  The exit handlers still run (logging, dask,
    multiprocessing, temporary directories) and both streams are flushed.  The ordinary
    exit is kept while a non-daemon thread is alive (Python's waits for it) and under a
    profiler or tracer (``python -m cProfile -m hexopt.cli``, coverage), which write their
    data after this function returns.
    """
    import atexit
    import threading
    code = main()
    # what the interpreter runs first at exit (private CPython API: without it, the
    # ordinary exit)
    run_exit_handlers = getattr(atexit, "_run_exitfuncs", None)
    if run_exit_handlers is None or sys.getprofile() is not None or \
            sys.gettrace() is not None or any(
                t.is_alive() and not t.daemon for t in threading.enumerate()
                if t is not threading.main_thread()):
        sys.exit(code)
    try:
        run_exit_handlers()
    finally:
        for stream in (sys.stdout, sys.stderr):
            try:
                stream.flush()
            except (OSError, ValueError):  # a closed pipe: the reader is gone
                pass
        os._exit(code)


if __name__ == "__main__":
    entry()
