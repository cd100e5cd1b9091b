"""The optimal-control study (issue 12, item 6): ``results/optimal_control.md`` and figures.

At V_des = 0.25 m/s, f = 10 Hz, feet free within +-3 mm of Table 1 (as the problem files):

- Pareto fronts of the moment cost against the margin (epsilon constraint on the margin,
  one NLP per band and mode, from the band's maximum-margin gait down the margins, each
  point warm-started from the previous one), for free actuation and for the feet alone
  (every spline coefficient fixed at zero: the paper's inputs), at 10 % and 25 % force
  bands; the positive work of every front point (work against margin);
- the maximum margin at each band, and the optimal l_i, d_i and foot forces of the
  maximum-margin optimum against the paper's;
- the gain at a 5 % band: the minimum moment cost and the maximum margin there against the
  paper's gait;
- whether free actuation changes the Sect. 4.3 conclusion (low joint moments and a large
  margin pull against each other: the front's slope).

The study uses ``INTERVALS`` shooting intervals per stance (the problem files use 20) to
keep it within minutes; every optimum's margin is re-checked from its exported schedules
(:func:`hexopt.design.actuation.recheck.recheck_schedules`) for the maximum-margin points.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import numpy as np

from hexopt.analysis.gait import SolverOptions
from hexopt.design.actuation.model import coefficient_names
from hexopt.design.actuation.nlp import RHO_MIN_MAXIMISED, ActuationSpec, build, initial_gait
from hexopt.design.actuation.recheck import recheck_schedules
from hexopt.design.actuation.schedules import export_optimum
from hexopt.params import TABLE1_FEET, Design, Params
from hexopt.plots import actuation as figs
from hexopt.results.io import write_json_atomic, write_text_atomic

INTERVALS = 14
BANDS = (0.10, 0.25)
MARGINS = (0.2, 0.5, 0.8)
HALF = 0.003
#: Ipopt's status for a (locally) infeasible problem, and for a solve stopped at its
#: iteration limit.
INFEASIBLE = "Infeasible_Problem_Detected"
ITERATION_LIMIT = "Maximum_Iterations_Exceeded"


def _feet_box():
    lo = [[e1 - HALF, e2 - HALF] for e1, e2 in TABLE1_FEET]
    hi = [[e1 + HALF, e2 + HALF] for e1, e2 in TABLE1_FEET]
    return lo, hi


def _spec(objective, band):
    lo, hi = _feet_box()
    return ActuationSpec(weights=((objective, 1.0),), feet_lower_m=lo, feet_upper_m=hi,
                         force_band=band, min_margin=0.0 if objective != "margin" else None,
                         max_iter=500)


def _row(anlp, res, extra=None):
    m = anlp.measures(res.w)
    row = {"success": bool(res.success), "status": res.status, "iterations": res.iterations,
           "time_s": res.time_s, "margin": m.get("margin"),
           "moment_cost_N2m2s": m["moment_cost_N2m2s"], "work_J": m["work_nodes_J"],
           "force_deviation": m["force_deviation"], "mean_speed": m["mean_speed"]}
    row.update(extra or {})
    return row


MODES = ("free actuation", "feet only")
#: Objectives of the gain at a 5 % band (the force deviation's optimum is the measured
#: pattern itself, so it has no gain to show).
GAINS = ("moment", "margin", "work")


def _front(params, design, band, mode, gait, log):
    """One front: minimum moment cost at each margin of :data:`MARGINS`; ``mode`` "feet
    only" fixes every spline coefficient at zero (the paper's inputs).

    The front starts from the band's maximum-margin gait of the same mode, which meets
    every margin bound and the band (the paper's gait misses a 10 % band), and walks the
    margins downwards, each solve warm-started from the last success: every solution is
    then a feasible start of the next.  From the paper's gait directly, 3 of the 6 points
    at a 10 % band had hit the iteration limit.  Where a solve fails, or ends above a
    success at a larger margin bound (feasible here too), the row is that success, marked
    ``carried_from`` (its bound) with this solve's ``solve_status`` and ``solve_success``.
    """
    opts = SolverOptions(intervals=INTERVALS)
    anlp = build(params, design, _spec("moment", band), opts, gait)
    extra = {} if mode == "free actuation" else \
        {(0, n): (0.0, 0.0) for n in coefficient_names(anlp.spec.n_basis)}
    top = build(params, design, _spec("margin", band), opts, gait)
    start = top.solve(bounds=extra)
    log(f"band {band:.0%} {mode} start (max margin): {start.status}")
    if start.status == INFEASIBLE:
        return [_not_walked(m, start) for m in MARGINS]
    x = anlp.initial_guess(top.w_own(start.w)) if start.success else anlp.x0
    rows, best = [], None
    for m in sorted(MARGINS, reverse=True):
        res = anlp.solve(x, bounds={**anlp.margin_bounds(m), **extra})
        row = _row(anlp, res, {"min_margin": m})
        log(f"band {band:.0%} {mode} margin >= {m}: {res.status}, "
            f"cost {row['moment_cost_N2m2s']:.3g}")
        if res.success:
            x = res.w
        # a success at a larger margin bound is feasible here too: the front is the lower
        # envelope (an interior-point solve from a feasible start can end higher)
        if best is not None and (not row["success"]
                                 or row["moment_cost_N2m2s"] > best["moment_cost_N2m2s"]):
            row = {**best, "min_margin": m, "solve_status": res.status,
                   "solve_success": bool(res.success),
                   "carried_from": best.get("carried_from", best["min_margin"])}
        if row["success"]:
            best = row
        rows.append(row)
    return rows[::-1]


def _not_walked(min_margin, start) -> dict:
    """The row of a front point left unsolved: the band's maximum-margin problem is a
    relaxation of every point of the front (the same constraints without the margin
    bound; its rho >= 0.1 only raises a modulus bound any point can raise), and Ipopt
    found it infeasible.  Walked anyway, the 10 % feet-only front took 1310 iterations
    (135 s on 2 workers, the study's longest piece) and ended every point failed."""
    return {"success": False, "status": "not solved: the band's maximum-margin problem "
            f"is infeasible ({start.status}, {start.iterations} iterations)",
            "iterations": 0, "time_s": 0.0, "margin": None,
            "moment_cost_N2m2s": None, "work_J": None, "force_deviation": None,
            "mean_speed": None, "min_margin": min_margin, "start_infeasible": True}


def _max_margin(params, design, band, gait, out_dir, log):
    anlp = build(params, design, _spec("margin", band), SolverOptions(intervals=INTERVALS), gait)
    res = anlp.solve()
    d = out_dir / f"optimal_control_max_margin_{int(round(band * 100))}"
    export_optimum(anlp, res.w, d)
    check = recheck_schedules(d)
    row = _row(anlp, res, {"replay_margin": check["margin"],
                           "replay_radius_difference": check.get("cluster_difference",
                                                                 check["radius_difference"])})
    log(f"band {band:.0%} max margin: {res.status}, margin {row['margin']:.4f} "
        f"(replay {check['margin']:.4f})")
    return row, anlp, res


def _stance_curves(anlp, w):
    """l, d, F of legs 1-3 over the left stance from an NLP solution (for the figure)."""
    p = anlp.p_at(w)
    m = anlp.measures(w)
    T = m["stance_durations_s"][0]
    tau = np.linspace(0.0, T, 120)
    d, l, _, _ = (np.asarray(v) for v in anlp.mdl.actuation.map(tau.size)(tau[None, :], 1.0, p))
    # forces on the shooting nodes (the NLP's own states)
    s0, stances, _ = anlp.nlp.unpack(anlp.w_own(w))
    nodes, T = stances[0]
    grid = anlp.nlp.grids[0]
    taus = np.r_[0.0, np.cumsum([T / grid.n] * grid.n)]
    states = np.column_stack([s0, nodes])
    F = np.asarray(anlp.mdl.forces.map(taus.size)(states, taus[None, :], s0[:3], 1.0, p))
    Fi = np.vstack([np.interp(tau, taus, F[i]) for i in range(3)])
    return {"tau_s": tau, "l": l, "d": d, "F": Fi}


#: The study's independent pieces, slowest first (each builds its own NLP; with
#: ``workers > 1`` they run in parallel, each exactly as in one process).  Measured on 2
#: workers (2026-12-24): 115, 90, 20, 16, 10, 7, 7, 6 and 5 s.
TASKS = (("front", (0.10, "free actuation")), ("front", (0.25, "free actuation")),
         ("front", (0.10, "feet only")), ("gain", "work"), ("front", (0.25, "feet only")),
         ("max_margin", 0.10), ("max_margin", 0.25), ("gain", "margin"), ("gain", "moment"))


def _task(item) -> dict:
    """One piece of the study (a picklable point of :func:`run_optimal_control`)."""
    kind, arg, out_dir, progress = item
    t0 = time.perf_counter()
    log = (lambda s: print(f"[optimal_control {kind} {arg}: {time.perf_counter() - t0:4.0f} s] "
                           f"{s}", flush=True)) if progress else (lambda s: None)
    params, design = Params(), Design(V_des=0.25, f_hz=10.0)
    gait = initial_gait(params, design, SolverOptions(intervals=INTERVALS))
    if kind == "front":
        return {"status": "ok", "rows": _front(params, design, *arg, gait, log)}
    if kind == "max_margin":
        row, a_m, r_m = _max_margin(params, design, arg, gait, Path(out_dir), log)
        out = {"status": "ok", "row": row}
        if arg == BANDS[0]:  # the paper's measures and the schedule figure's curves
            out["paper"] = _row(a_m, _Fake(a_m.x0))
            out["curves"] = (_stance_curves(a_m, a_m.x0), _stance_curves(a_m, r_m.w))
        return out
    a = build(params, design, _spec(arg, 0.05), SolverOptions(intervals=INTERVALS), gait)
    row = _row(a, a.solve())
    log(f"band 5% {arg}: {row['status']}")
    return {"status": "ok", "row": row}


def run_optimal_control(out_dir="results", progress=True, workers=1) -> dict:
    """Run the study; write ``optimal_control.md``, ``optimal_control.json`` and figures.

    ``workers`` processes share the pieces of :data:`TASKS`; the numbers do not depend on it.
    """
    from hexopt.app.parallel import map_all
    t0 = time.perf_counter()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    res = map_all(_task, [(k, a, str(out), progress) for k, a in TASKS],
                  keys=[f"{k} {a}" for k, a in TASKS], what="optimal-control study",
                  workers=workers, progress=False)
    got = {task: r for task, r in zip(TASKS, res)}
    doc = {"intervals": INTERVALS, "bands": list(BANDS), "margins": list(MARGINS)}
    first = got[("max_margin", BANDS[0])]
    paper = first["paper"]
    doc["paper"] = paper
    fronts = {b: {mode: got[("front", (b, mode))]["rows"] for mode in MODES} for b in BANDS}
    doc["fronts"] = {f"{b:.2f}": f for b, f in fronts.items()}
    doc["max_margin"] = {f"{b:.2f}": got[("max_margin", b)]["row"] for b in BANDS}
    doc["gain_5pct"] = {obj: got[("gain", obj)]["row"] for obj in GAINS}
    doc["time_s"] = time.perf_counter() - t0
    doc["workers"] = workers
    write_json_atomic(out / "optimal_control.json", doc)
    series = {f"{mode}, band {b:.0%}": rows for b, f in fronts.items() for mode, rows in f.items()}
    figs.save(figs.fronts(series, paper, "moment_cost_N2m2s", "moment cost [N^2 m^2 s]",
                          "Moment cost against margin (min moment, margin >= m)"),
              out / "fig_oc_pareto.png")
    figs.save(figs.fronts(series, paper, "work_J", "positive actuator work [J]",
                          "Work of the min-moment optima against their margin"),
              out / "fig_oc_work.png")
    figs.save(figs.schedules(*first["curves"], f"max margin, band {BANDS[0]:.0%}"),
              out / "fig_oc_schedules.png")
    write_text_atomic(out / "optimal_control.md", report(doc))
    return doc


class _Fake:
    """An NLP result at a given decision vector (the paper's gait, for its measures)."""

    def __init__(self, w):
        self.w, self.success, self.status, self.iterations, self.time_s = w, True, "paper", 0, 0.0


def _fmt(v, f=".4g"):
    return "—" if v is None or (isinstance(v, float) and not math.isfinite(v)) else format(v, f)


def report(doc) -> str:
    """The Markdown report of the study document."""
    p = doc["paper"]
    lines = ["# Optimal control of the leg actuation (issue 12)", "",
             "Regenerate with `python -m hexopt.cli reproduce --only optimal_control`.  "
             f"V_des = 0.25 m/s, f = 10 Hz, feet free within ±3 mm of Table 1, "
             f"{doc['intervals']} shooting intervals per stance; the moment cost uses the "
             "documented default joints (`sect43_report.md`).  Free actuation: l_i, d_i are "
             "the paper's inputs plus cubic B-spline corrections (docs/design.md, Optimal "
             "control of the actuation); feet only: the corrections fixed at zero.", "",
             f"Paper's inputs and feet: margin {_fmt(p['margin'])}, moment cost "
             f"{_fmt(p['moment_cost_N2m2s'])} N² m² s, work {_fmt(p['work_J'])} J, force "
             f"deviation (RMS over the peaks) {_fmt(p['force_deviation'])}.", "",
             "## Pareto fronts: minimum moment cost subject to margin ≥ m", "",
             "![fronts](fig_oc_pareto.png)", "",
             "| band | mode | m | status | margin | moment cost [N² m² s] | work [J] | force dev. | <v> [m/s] |",
             "|---|---|---|---|---|---|---|---|---|"]
    for band, front in doc["fronts"].items():
        for mode, rows in front.items():
            for r in rows:
                status = r["status"] if "carried_from" not in r else \
                    f"the m = {r['carried_from']} point ({r['solve_status']} here)"
                lines.append(f"| {float(band):.0%} | {mode} | {r['min_margin']} | {status} | "
                             f"{_fmt(r['margin'])} | {_fmt(r['moment_cost_N2m2s'])} | "
                             f"{_fmt(r['work_J'])} | {_fmt(r['force_deviation'], '.3f')} | "
                             f"{_fmt(r['mean_speed'])} |")
    lines += ["", "## Work against margin", "", "![work](fig_oc_work.png)", "",
              "## Maximum margin", "",
              "| band | status | margin (NLP) | margin (replay of the export) | moment cost | work [J] | force dev. |",
              "|---|---|---|---|---|---|---|"]
    for band, r in doc["max_margin"].items():
        lines.append(f"| {float(band):.0%} | {r['status']} | {_fmt(r['margin'])} | "
                     f"{_fmt(r['replay_margin'])} | {_fmt(r['moment_cost_N2m2s'])} | "
                     f"{_fmt(r['work_J'])} | {_fmt(r['force_deviation'], '.3f')} |")
    floor = 1.0 - RHO_MIN_MAXIMISED ** 2
    on_floor = [b for b, r in doc["max_margin"].items() if r["margin"] >= floor - 1e-6]
    lines += ["", f"A maximised margin stops at {floor:.4g}: the half-stride modulus bound "
              f"rho stays >= {RHO_MIN_MAXIMISED} (at rho = 0 the root conditions degenerate "
              "and leave one eigenvalue free; docs/design.md).  "
              + (f"Every maximum-margin solve here ends on that bound "
                 f"({', '.join(f'{float(b):.0%}' for b in on_floor)} band): with free actuation "
                 "the gait can be made nearly deadbeat (every full-stride eigenvalue modulus "
                 f"<= {RHO_MIN_MAXIMISED ** 2:.2g}) even with every force within "
                 f"{min(float(b) for b in on_floor):.0%} of the measured pattern."
                 if len(on_floor) == len(doc["max_margin"]) else
                 f"The solves at {', '.join(f'{float(b):.0%}' for b in on_floor) or 'no band'} "
                 "end on that bound; the others are local optima below it.")]
    lines += ["", "Optimal l_i, d_i and axial forces of the maximum-margin optimum at the "
              "narrowest band against the paper's:", "", "![schedules](fig_oc_schedules.png)",
              "", "## Gain at a 5 % band", "",
              "| objective | status | margin | moment cost | work [J] | force dev. |",
              "|---|---|---|---|---|---|"]
    for obj, r in doc["gain_5pct"].items():
        lines.append(f"| {obj} | {r['status']} | {_fmt(r['margin'])} | "
                     f"{_fmt(r['moment_cost_N2m2s'])} | {_fmt(r['work_J'])} | "
                     f"{_fmt(r['force_deviation'], '.3f')} |")
    gm, gg = doc["gain_5pct"]["moment"], doc["gain_5pct"]["margin"]
    lines += ["", f"How far the measured pattern is from optimal, with every force within 5 % of "
              f"it: the moment cost can fall from {_fmt(p['moment_cost_N2m2s'])} to "
              f"{_fmt(gm['moment_cost_N2m2s'])} N² m² s "
              f"({p['moment_cost_N2m2s'] / gm['moment_cost_N2m2s']:.1f}-fold, at margin "
              f"≥ 0, which binds), the margin rise from {_fmt(p['margin'])} to "
              f"{_fmt(gg['margin'])}, and the positive work fall from {_fmt(p['work_J'])} to "
              f"{_fmt(doc['gain_5pct']['work']['work_J'])} J "
              f"({doc['gain_5pct']['work']['status']}).  (The paper's gait itself is outside "
              "a 5 % band.)"]
    lines += ["", "## Sect. 4.3 conclusion", "", _conclusion(doc), "",
              f"Study time {doc['time_s']:.0f} s with {doc.get('workers', 1)} worker(s)."]
    return "\n".join(lines) + "\n"


def _trend(rows) -> tuple | None:
    """(cost at the smallest margin bound, at the largest, those bounds) of the points of
    one front whose own solve converged (a carried row counts if its solve converged
    higher), or None with fewer than two."""
    ok = [r for r in rows if r.get("solve_success", r["success"])]
    if len(ok) < 2:
        return None
    return (ok[0]["moment_cost_N2m2s"], ok[-1]["moment_cost_N2m2s"], ok[0]["min_margin"],
            ok[-1]["min_margin"])


def _conclusion(doc) -> str:
    """Sect. 4.3's trade-off (low moments against a large margin), front by front, from
    the numbers: it holds on a front whose cost rises by more than 10 % with the bound."""
    parts, held = [], []
    for band, front in doc["fronts"].items():
        for mode, rows in front.items():
            t = _trend(rows)
            if rows and all(r.get("start_infeasible") for r in rows):
                parts.append(f"{mode} at a {float(band):.0%} band: infeasible (Ipopt found its "
                             "maximum-margin problem, a relaxation of every point, infeasible)")
                continue
            if t is None:
                parts.append(f"{mode} at a {float(band):.0%} band: fewer than two converged "
                             "points")
                continue
            lo, hi, m0, m1 = t
            rises = hi > 1.1 * lo
            held.append(rises)
            parts.append(f"{mode} at a {float(band):.0%} band: {lo:.3g} (margin ≥ {m0}) to "
                         f"{hi:.3g} N² m² s (margin ≥ {m1}), "
                         + f"{hi / lo:.2g}-fold: "
                         + ("the trade-off holds" if rises else "no trade-off"))
    caveat = ("  Every point is a local optimum, so each front is an upper bound of the true "
              "one, and a front walked from another start can differ (docs/design.md).")
    if any(r.get("status") == ITERATION_LIMIT
           for front in doc["fronts"].values() for rows in front.values() for r in rows):
        caveat += ("  A point at Ipopt's iteration limit is no optimum, and which points "
                   "reach it moves with the last bits of the NLP's evaluation (docs/design.md, "
                   "\"Fragile points\").")
    verdict = ("The trade-off holds on every front with two converged points." if all(held)
               else "It disappears on " + str(held.count(False)) + " of " + str(len(held))
               + " fronts with two converged points." if held else "")
    return ("Sect. 4.3 found that the legs with the smallest joint moments are not the most "
            "stable ones.  The minimum moment cost against the margin bound: "
            + "; ".join(parts) + ".  " + verdict + caveat)
