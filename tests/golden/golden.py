"""Golden files of hexopt's outputs, and the comparison that guards refactors.

The files in this folder were frozen from the outputs of commit 3f8ab71 (before the core
redesign of issue 11) by running every problem file and the region and Sect. 4.3 studies:

    python tests/golden/golden.py freeze            # every problem file + region + sect43
    python tests/golden/golden.py freeze --quick    # only the cases the test suite runs

One file was frozen again since, on purpose: ``protocol4.json``, when kicked long runs
that break down (every stance of a 50-stride chunk below 0.05 pi/Omega) began to stop
there instead of simulating 3000 frozen strides (``python tests/golden/golden.py freeze
--only protocol4``).  Against the 3f8ab71 file the only differences were the circling-search
records of 0.45-0.60 m/s: their mean turn (2.6e-8 rad per stride of a frozen motion, an
artefact of the event search's step floor) is now None, the shorter runs list fewer liftoff
patterns and stances past the kink, and 0.46 m/s is ``breaks_down`` where it was
``no_verified_gait`` (a "period-1 orbit" of zero-length stances).  Every other number of the
file agreed to 3.75e-11 relative.

**The files hold one machine's numbers.**  On an AMD EPYC machine (2026-12-18) the full
check of the unchanged code (3dda7a0) failed in dshift, protocol1-4 and upright_fold, while
the same code's outputs there agreed bit for bit with this stop's (dshift, protocol1-4 and
upright_fold compared whole; ``last_check.md``).  What moves is what amplifies a last-bit difference of the
machine's arithmetic (its libm, BLAS kernels): the kicked long runs that do not settle
(chaotic: their mean turn and stances past the kink after 3000 strides), which of a mirror
pair of circling gaits a run settles to first (their order in ``gaits``), and the
arclength continuation's step sequence near upright_fold's fold (Ipopt iterations,
distances to the trace at 1e-16, the fold's speed at 1e-8).  So compare with files
frozen on the same machine; the quick cases (the test suite's) hold no such quantity
and pass on both machines.

``check`` runs the same commands with today's code and compares (the test suite runs the
quick cases, tests/test_golden.py; the full check takes about 8 minutes on two cores):

    python tests/golden/golden.py check [--quick] [--report results/golden_comparison.md]

Comparison rules (see :func:`compare`):
- numbers agree to ``RTOL`` = 1e-9 relative to the larger of |golden| and the largest
  magnitude the same key takes anywhere in the file (so a delta near zero in a branch of
  deltas of 0.1 rad is held to 1e-10 rad, not to 1e-9 of itself);
- diagnostics of numerical error (``DIAGNOSTICS``: residuals, verification errors) agree to
  1e-6 relative or 1e-12 absolute: they measure rounding, and legitimately move with the
  order of floating-point operations;
- the verification's finite-difference Jacobian error (``FD_DIAGNOSTICS``) agrees to 1e-3
  relative or 1e-8 absolute: it is itself the error of a central difference (about 1e-6 of
  entries of order 1), so its own rounding noise is about 1e-9 absolute; the named layout
  (f_hz in p where the old vector held 2 pi f) moved it by up to 1.8e-9;
- documented exceptions (``LOOSE``: path prefix -> relative tolerance) where an iterative
  result legitimately moves: the Sect. 4.3 optimum of the touchdown slopes and frequency
  knots together (``touchdown.optimised_touchdown_frequency``, and the margin curves drawn
  from it) maximises the smallest margin over five speeds, a flat optimum in the directions
  that do not set that minimum.  With f_hz in p (the named layout) where the old vector
  held 2 pi f, Ipopt takes the same 22 iterations to the same objective (0.663221445955325
  against ...3232, 2.7e-15), but one knot frequency moves by 3.0e-7 Hz, the slopes by up to
  2.6e-8 m/(m/s), and the per-speed eigenvalues and re-checks by up to 2.2e-6 relative.
  Those are held to 1e-5; the objective value itself stays at 1e-9;
- one case's own exceptions (``CASE_LOOSE``): the maximum-margin design (``max_margin``)
  is an Ipopt optimum at ``tol`` 1e-9 whose three nontrivial eigenvalues form a near-triple
  cluster (moduli 0.010793-0.010834), and a cluster spreads a perturbation of the gait as
  about its cube root.  On an AMD EPYC machine (2026-12-18; the files were frozen on
  another) the same code reached the same feet to 1e-9, the objective and margins within
  6.4e-9 and the cluster's moduli within 1.2e-6 relative.  Those are held to 1e-8 and 1e-5;
  every other number of the case to 1e-9 as before;
- heading changes (``ZERO_BY_SYMMETRY``) are exactly zero on a straight gait, where their
  value is rounding noise (1e-16 rad); differences below 1e-12 rad pass.  The mean turn of
  a kicked long run is one of them: where the run settles on a non-turning period-1 orbit
  (upright_fold's kicked runs, about 1e-14 rad per stride) it is rounding, and the early
  stop of settled runs (the rest of the run repeats the settled orbit) moved it by up to
  5.5e-13 rad; a turning run's mean turn (0.3 rad) is held to 1e-9 relative as before;
- keys that measure the run, not the answer (``IGNORED``: times, versions, paths) are skipped,
  and so are messages (``MESSAGES``, text for people, compared and reported but not failing);
- iteration counts are reported, not failed;
- new keys in today's output are allowed (additions to the schema); missing keys, different
  list lengths, different strings, booleans and integers are differences.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]

RTOL = 1e-9
DIAG_RTOL, DIAG_ATOL = 1e-6, 1e-12
IGNORED = {"time_s", "total_time_s", "hexopt_version", "source", "time", "elapsed_s",
           "schema_version", "compile_s", "build_s", "total_s", "ipopt_s", "newton_s",
           "wall_time_s", "workers", "figure", "columns_time_s", "continuation_time_s",
           "pid"}
MESSAGES = {"message", "stopped", "reason", "explanation", "note"}
FD_DIAGNOSTICS = {"jacobian_fd_error"}
FD_RTOL, FD_ATOL = 1e-3, 1e-8
DIAGNOSTICS = {"residual", "return_error", "duration_error",
               # the region study's checks: differences of two independent computations
               "rho_error", "rho_curve_error", "abs_diff_hz", "state_error",
               "duration_error_s", "invariance_error", "max_residual", "return_error_m"}
LOOSE = {".touchdown.optimised_touchdown_frequency": 1e-5, ".touchdown.curves": 1e-5}
#: Exceptions of one case only (see the module docstring).
CASE_LOOSE = {"max_margin": {".optimum.value": 1e-8, ".optimum.margin": 1e-8,
                             ".optimum.nlp": 1e-5, ".optimum.recheck": 1e-5}}
STRICT = {".touchdown.optimised_touchdown_frequency.value"}
ZERO_BY_SYMMETRY = {"delta_theta_per_stride", "delta_theta_per_period", "mean_turn_rad_per_stride"}
SYMMETRY_ATOL = 1e-12
COUNTS = {"iterations", "ipopt_iterations", "newton_iterations", "iter_count"}

#: name -> (command arguments after ``hexopt``, output file relative to the out dir).
QUICK = {
    "preferred": (["solve", "problems/preferred.yaml"], "solution.json"),
    "min_moment": (["solve", "problems/min_moment.yaml"], "solution.json"),
    "max_margin": (["solve", "problems/max_margin.yaml"], "solution.json"),
    "upright": (["solve", "problems/upright.yaml"], "solution.json"),
    "protocol1_short": (["solve", "problems/protocol1.yaml", "--set",
                         "protocol.speeds=[0.19,0.2,0.21,0.22,0.25]"], "solution.json"),
}
FULL = {
    **QUICK,
    **{name: (["solve", f"problems/{name}.yaml"], "solution.json")
       for name in ("dshift", "protocol1", "protocol2", "protocol3", "protocol4",
                    "upright_fold")},
    "region": (["reproduce", "--only", "region"], "region.json"),
    "sect43": (["reproduce", "--only", "sect43"], "sect43.json"),
}


def run_case(name: str, args: list, out_file: str, workdir: Path) -> dict:
    """Run ``hexopt ARGS --out DIR -q`` in a subprocess and return the JSON it wrote."""
    out = workdir / name
    env = dict(os.environ, MPLBACKEND="Agg", PYTHONPATH=str(ROOT))
    cmd = [sys.executable, "-m", "hexopt.cli", *args, "--out", str(out), "-q"]
    proc = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} exited {proc.returncode}:\n{proc.stderr[-2000:]}")
    return json.loads((out / out_file).read_text())


def _scales(doc, path=(), scales=None) -> dict:
    """Largest |value| of every key path (list indices folded) in ``doc``."""
    scales = {} if scales is None else scales
    if isinstance(doc, dict):
        for k, v in doc.items():
            _scales(v, path + (k,), scales)
    elif isinstance(doc, list):
        for v in doc:
            _scales(v, path + ("[]",), scales)
    elif isinstance(doc, (int, float)) and not isinstance(doc, bool) and doc is not None:
        if math.isfinite(doc):
            scales[path] = max(scales.get(path, 0.0), abs(float(doc)))
    return scales


def compare(golden, new, loose=None) -> dict:
    """Differences of ``new`` from ``golden``.

    ``loose`` adds path prefixes -> relative tolerances to :data:`LOOSE` (a case's own
    exceptions, :data:`CASE_LOOSE`).

    Returns
    -------
    dict
        ``failures`` (list of (path, golden, new, what)), ``notes`` (messages and iteration
        counts that differ), ``worst`` (largest relative difference of a compared number, its
        path), ``n_numbers`` (numbers compared).
    """
    scales = _scales(golden)
    loose = {**LOOSE, **(loose or {})}
    out = {"failures": [], "notes": [], "worst": (0.0, ""), "n_numbers": 0}

    def fail(path, g, n, what):
        out["failures"].append((path, g, n, what))

    def walk(g, n, path, folded):
        key = folded[-1] if folded else ""
        if key in IGNORED:
            return
        if isinstance(g, dict):
            if not isinstance(n, dict):
                return fail(path, type(g).__name__, type(n).__name__, "type")
            for k, v in g.items():
                if k not in n:
                    if k not in IGNORED:
                        fail(f"{path}.{k}", v, None, "missing")
                    continue
                walk(v, n[k], f"{path}.{k}", folded + (k,))
        elif isinstance(g, list):
            if not isinstance(n, list) or len(g) != len(n):
                return fail(path, f"list[{len(g)}]",
                            f"list[{len(n)}]" if isinstance(n, list) else type(n).__name__, "length")
            for i, (a, b) in enumerate(zip(g, n)):
                walk(a, b, f"{path}[{i}]", folded + ("[]",))
        elif isinstance(g, bool) or g is None or isinstance(g, str):
            if g != n:
                if key in MESSAGES:
                    out["notes"].append((path, g, n, "message"))
                else:
                    fail(path, g, n, "value")
        elif isinstance(g, int) and isinstance(n, int) and not isinstance(n, bool):
            if g != n:
                (out["notes"] if key in COUNTS else out["failures"]).append(
                    (path, g, n, "count" if key in COUNTS else "integer"))
        elif isinstance(g, (int, float)):
            if not isinstance(n, (int, float)) or isinstance(n, bool):
                return fail(path, g, n, "type")
            g, n = float(g), float(n)
            if math.isnan(g) or math.isnan(n):
                if not (math.isnan(g) and math.isnan(n)):
                    fail(path, g, n, "nan")
                return
            if math.isinf(g) or math.isinf(n):
                if g != n:
                    fail(path, g, n, "inf")
                return
            out["n_numbers"] += 1
            if key in FD_DIAGNOSTICS:
                if abs(g - n) > max(FD_RTOL * max(abs(g), abs(n)), FD_ATOL):
                    fail(path, g, n, "finite-difference diagnostic")
                return
            if key in DIAGNOSTICS:
                if abs(g - n) > max(DIAG_RTOL * max(abs(g), abs(n)), DIAG_ATOL):
                    fail(path, g, n, "diagnostic")
                return
            if key in ZERO_BY_SYMMETRY and abs(g - n) <= SYMMETRY_ATOL:
                return
            scale = max(abs(g), scales.get(tuple(folded), 0.0))
            rel = abs(g - n) / scale if scale > 0 else abs(g - n)
            if rel > out["worst"][0]:
                out["worst"] = (rel, path)
            tol = RTOL if path in STRICT else next(
                (t for prefix, t in loose.items() if path.startswith(prefix)), RTOL)
            if rel > tol:
                fail(path, g, n, f"relative difference {rel:.2e}")

    walk(golden, new, "", ())
    return out


def golden_path(name: str) -> Path:
    return HERE / f"{name}.json"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("action", choices=["freeze", "check"])
    ap.add_argument("--quick", action="store_true", help="only the cases the test suite runs")
    ap.add_argument("--only", nargs="+", help="only these cases")
    ap.add_argument("--from-dir", type=Path,
                    help="freeze/check from outputs already in DIR/<case>/ instead of running")
    ap.add_argument("--report", type=Path, help="write a Markdown summary here")
    ap.add_argument("--keep", type=Path, help="keep the outputs in KEEP/<case>/ (for --from-dir)")
    args = ap.parse_args(argv)
    cases = QUICK if args.quick else FULL
    if args.only:
        cases = {k: FULL[k] for k in args.only}
    rows, bad = [], 0
    with tempfile.TemporaryDirectory() as tmp:
        for name, (cmd, out_file) in cases.items():
            if args.from_dir:
                doc = json.loads((args.from_dir / name / out_file).read_text())
            else:
                doc = run_case(name, cmd, out_file, args.keep or Path(tmp))
            if args.action == "freeze":
                golden_path(name).write_text(json.dumps(doc, indent=1, sort_keys=True) + "\n")
                print(f"froze {golden_path(name).relative_to(ROOT)}")
                continue
            res = compare(json.loads(golden_path(name).read_text()), doc, CASE_LOOSE.get(name))
            bad += bool(res["failures"])
            rel, where = res["worst"]
            rows.append((name, res, rel, where))
            print(f"{name}: {res['n_numbers']} numbers, worst relative difference {rel:.2e} at "
                  f"{where or '-'}; {len(res['failures'])} failures, {len(res['notes'])} notes")
            for f in res["failures"][:20]:
                print("   FAIL", *f)
            for n in res["notes"][:5]:
                print("   note", *n)
    if args.report and rows:
        lines = ["# Golden comparison", "",
                 "`python tests/golden/golden.py check` against the files frozen from commit "
                 "3f8ab71. Rules in `tests/golden/golden.py`.", "",
                 "| case | numbers | worst relative difference | where | failures | notes |",
                 "|---|---|---|---|---|---|"]
        for name, res, rel, where in rows:
            lines.append(f"| {name} | {res['n_numbers']} | {rel:.2e} | `{where or '-'}` | "
                         f"{len(res['failures'])} | {len(res['notes'])} |")
        args.report.write_text("\n".join(lines) + "\n")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
