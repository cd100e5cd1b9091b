"""Times of the optimal-control problems (issue 12): whole process and where it goes.

    python benchmarks/optimal_control.py                 # the three problem files + a front
    python benchmarks/optimal_control.py --only oc_min_work
    python benchmarks/optimal_control.py --front-points 10

Each problem file runs as one fresh ``python -m hexopt.cli solve`` process (all a user
waits for); the split between building (the paper's gait and the symbolic NLP), CasADi's
derivative functions (``nlpsol``), Ipopt, the export and the re-check is read from the
``optimum.solver`` entry of its solution.json.  The Pareto front (moment cost against
margin at a 25 % band, feet free) builds one NLP and solves it once per epsilon
(``min_margin``), each warm-started from the previous point, in this process.  Writes
``benchmarks/optimal_control.json``.  Absolute times on a shared machine are noisy.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
PROBLEMS = ("oc_min_moment", "oc_max_margin", "oc_min_work")


def run_problem(name: str) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        env = {**os.environ, "PYTHONPATH": str(ROOT), "MPLBACKEND": "Agg"}
        t = time.perf_counter()
        proc = subprocess.run([sys.executable, "-m", "hexopt.cli", "solve",
                               str(ROOT / "problems" / f"{name}.yaml"), "--out", tmp],
                              env=env, capture_output=True, text=True)
        wall = time.perf_counter() - t
        row = {"problem": name, "wall_s": wall, "returncode": proc.returncode}
        sol = Path(tmp) / "solution.json"
        if sol.exists():
            opt = json.loads(sol.read_text()).get("optimum") or {}
            row.update(solver=opt.get("solver"), margin=opt.get("margin"),
                       moment_cost_N2m2s=opt.get("moment_cost_N2m2s"), work_J=opt.get("work_J"),
                       force_deviation=opt.get("force_deviation"), success=opt.get("success"),
                       recheck_margin=(opt.get("recheck") or [{}])[0].get("margin"),
                       nlp_margin=(opt.get("nlp") or [{}])[0].get("margin"))
        else:
            row["stderr"] = proc.stderr[-2000:]
        return row


def run_front(points: int, band: float = 0.25) -> dict:
    sys.path.insert(0, str(ROOT))
    import numpy as np
    from hexopt.analysis.gait import SolverOptions
    from hexopt.design.actuation.nlp import ActuationSpec, build
    from hexopt.params import Design, Params
    lo = [[-0.014, 0.017], [0.010, 0.004], [-0.016, -0.013]]
    hi = [[-0.008, 0.023], [0.016, 0.010], [-0.010, -0.007]]
    t0 = time.perf_counter()
    anlp = build(Params(), Design(V_des=0.25, f_hz=10.0),
                 ActuationSpec(weights=(("moment", 1.0),), feet_lower_m=lo, feet_upper_m=hi,
                               force_band=band, min_margin=0.0), SolverOptions(intervals=20))
    anlp.stack.solver
    t1 = time.perf_counter()
    x, rows = anlp.x0, []
    for m in np.linspace(0.1, 0.6, points):
        res = anlp.solve(x, bounds=anlp.margin_bounds(float(m)))
        meas = anlp.measures(res.w)
        rows.append({"min_margin": float(m), "success": res.success, "time_s": res.time_s,
                     "iterations": res.iterations, "margin": meas["margin"],
                     "moment_cost_N2m2s": meas["moment_cost_N2m2s"]})
        if res.success:
            x = res.w
    return {"points": rows, "build_s": t1 - t0, "total_s": time.perf_counter() - t0}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--only", nargs="*", default=list(PROBLEMS), help="problem files to time")
    ap.add_argument("--front-points", type=int, default=10, help="points of the front (0: none)")
    args = ap.parse_args(argv)
    out = {"problems": [run_problem(n) for n in args.only]}
    for row in out["problems"]:
        print(json.dumps(row))
    if args.front_points:
        out["front"] = run_front(args.front_points)
        print(json.dumps(out["front"]))
    (HERE / "optimal_control.json").write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
