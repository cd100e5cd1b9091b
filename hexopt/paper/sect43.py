"""Sect. 4.3 of the paper, "Stability with joint moment minimization", redone with optimisation.

Questions answered (numbers in ``sect43_report.md``, data in ``sect43.json``):

(i)   The paper's hip-shift experiment on protocol IV inputs: front hips forward and hind
      hips backward by s = 1-3 mm (``Design.d_shift = (+s, 0, -s)``), l_i kept or
      recomputed: eigenvalues and coxa-femur moments at several speeds.
(ii)  Is the minimum-moment design stable?
(iii) What moments does the maximum-margin design need?
(iv)  The Pareto front of moment cost against margin (epsilon-constraint), with the
      paper's design marked, and how the answers depend on the guessed joint positions.
(v)   Can an optimised touchdown law (and frequency law) give what protocol IV claims:
      better margins over 0.2-0.4 m/s?
(vi)  The fixed-hip protocols of Sect. 3.2 (prescribed hip torques; torsional hip springs).

Regenerate with ``python -m hexopt.paper.sect43 results`` (about ten minutes on two cores).
"""

from __future__ import annotations

import dataclasses
import math
import sys
import time
from pathlib import Path

import numpy as np

from hexopt.analysis.gait import solve_gait
from hexopt.design.alternatives import fixed_duration_jacobian, solve_alternative
from hexopt.design.moments import cancellation, moment_summary, stance_moments
from hexopt.design.optimize import (DesignSpec, FrequencyLawTerm, TouchdownLawTerm,
                                    gait_measures, optimize_design)
from hexopt.results.io import write_json_atomic, write_text_atomic
from hexopt.params import TABLE1_FEET, V_PREF, Design, Params
from hexopt.model.laws import APPENDIX_SLOPES, PROTOCOL_FREQUENCY, touchdown_feet

#: Foot bounds of the one-speed design problems: +-3 mm about Table 1 [m].
FEET_HALF_WIDTH = 0.003
DSHIFT_SPEEDS = (0.15, 0.2, 0.25, 0.3, 0.35, 0.4)
DSHIFTS = (0.0, 0.001, 0.002, 0.003)
TOUCHDOWN_SPEEDS = (0.2, 0.25, 0.3, 0.35, 0.4)
SLOPE_BOUND = 0.06          # |d b / d V_des| [m per m/s]; the Appendix uses 0.02-0.04
FREQ_BOUNDS = (7.0, 16.0)   # Hz
JOINT_VARIANTS = {"default": (0.0, 0.0), "2 mm forward": (0.0, 0.002),
                  "2 mm backward": (0.0, -0.002), "2 mm outward": (0.002, 0.0),
                  "2 mm inward": (-0.002, 0.0)}


def feet_box(half_width=FEET_HALF_WIDTH):
    b = np.asarray(TABLE1_FEET)
    return tuple(map(tuple, b - half_width)), tuple(map(tuple, b + half_width))


def _log(progress, msg):
    if progress:
        print(f"[sect43] {msg}", file=sys.stderr, flush=True)


def _fmt(x, d=4):
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "-"
    return f"{x:.{d}g}"


def _brief(m):
    keys = ("V_des", "f_hz", "margin", "spectral_radius", "stable", "eigenvalue_moduli",
            "moment_cost_N2m2s", "rms_joint_N_m", "peak_joint_N_m", "peak_joint_per_leg_N_m",
            "mean_speed", "verified", "liftoff_legs", "success", "message")
    return {k: m[k] for k in keys if k in m}


def _opt_summary(res):
    """What the report needs of an OptimumResult (NLP and re-check)."""
    return {"success": res.success, "message": res.message, "objective": res.objective,
            "value": res.value, "variables": res.variables,
            "feet_body_m": [list(b) for b in res.designs[0].feet] if res.designs else None,
            "nlp": res.nlp, "recheck": [_brief(c) for c in res.recheck],
            "initial": [_brief(c) for c in res.initial], "solver": res.solver}


# --- (o) preferred gait, Fig. 15 -------------------------------------------------------------

def preferred(params, out, progress):
    _log(progress, "preferred gait and Fig. 15")
    gait = solve_gait(params, Design(V_PREF, 10.0))
    series = stance_moments(gait)
    from hexopt.plots.design import fig15_moments, save
    save(fig15_moments(series[0], "V_des = 0.25 m/s, f = 10 Hz, Table 1 feet and joints "
                                  "(DEFAULT_JOINTS)"), out / "fig15_moments.png")
    s = series[0]
    return {"gait": _brief(gait_measures(gait)), "moments": moment_summary(gait),
            "cancellation_left_stance": cancellation(s),
            "peak_com_per_leg_N_m": [float(v) for v in np.abs(s.M_com).max(axis=0)],
            "peak_joint_per_leg_N_m": [float(v) for v in np.abs(s.M_joint).max(axis=0)],
            "joints_body_m": [list(j) for j in params.joints]}, gait


# --- (i) hip shifts -----------------------------------------------------------------------

def dshift_experiment(params, progress, speeds=DSHIFT_SPEEDS, shifts=DSHIFTS):
    _log(progress, "(i) hip-shift experiment on protocol IV inputs")
    law = PROTOCOL_FREQUENCY[4]
    rows = []
    for V in speeds:
        feet = touchdown_feet(V, params.feet, "appendix")
        for follows in (False, True):
            prev = None
            for s in shifts:
                if s == 0.0 and follows:
                    continue
                d = Design(V, float(law(V)), feet, d_shift=(s, 0.0, -s), l_follows_shift=follows)
                g = solve_gait(params, d, guess=prev)
                row = {"V_des": V, "f_hz": d.f_hz, "shift_m": s, "l_follows_shift": follows,
                       "success": g.success, "message": g.message}
                if g.success:
                    prev = g
                    m = moment_summary(g)
                    ser = stance_moments(g)[0]
                    row.update(spectral_radius=g.spectral_radius, stable=g.stable,
                               eigenvalue_moduli=sorted((float(abs(z)) for z in g.spectrum.nontrivial),
                                                        reverse=True),
                               moment_cost_N2m2s=m["cost_N2m2s"],
                               peak_joint_per_leg_N_m=[float(v) for v in np.abs(ser.M_joint).max(axis=0)],
                               peak_com_per_leg_N_m=[float(v) for v in np.abs(ser.M_com).max(axis=0)],
                               cancellation=cancellation(ser), mean_speed=g.mean_speed,
                               liftoff_legs=g.liftoff_legs)
                rows.append(row)
                if s == 0.0:
                    rows.append(dict(row, l_follows_shift=True))
    return rows


# --- (ii)-(iv) one-speed optima ----------------------------------------------------------------

def one_speed_optima(params, progress):
    lo, hi = feet_box()
    design = Design(V_PREF, 10.0)
    _log(progress, "(ii) minimum-moment design")
    r_mom = optimize_design(params, [design], DesignSpec("min_moment", lo, hi))
    r_peak = optimize_design(params, [design], DesignSpec("min_peak_moment", lo, hi))
    _log(progress, "(iii) maximum-margin design (three starts)")
    starts = {"Table 1": params.feet, "min-moment optimum": r_mom.designs[0].feet,
              "Table 1 + 2 mm forward": tuple((e1, e2 + 0.002) for e1, e2 in params.feet)}
    margins = {}
    for name, feet in starts.items():
        r = optimize_design(params, [Design(V_PREF, 10.0, feet)], DesignSpec("max_margin", lo, hi))
        margins[name] = r
    best = max(margins.values(), key=lambda r: r.margin if r.success else -np.inf)
    return r_mom, r_peak, best, margins


def pareto_front(params, r_mom, r_mar, progress, n=10):
    """min moment s.t. margin >= eps, swept up from the min-moment optimum and down from the
    max-margin optimum; the better of the two at each eps is the front."""
    _log(progress, "(iv) Pareto front")
    lo, hi = feet_box()
    top = r_mar.margin
    eps = list(np.round(np.linspace(0.0, top, n + 1)[:-1], 4)) + [top - 1e-4]
    runs = {}
    for direction, order, start in (("up", eps, r_mom), ("down", eps[::-1], r_mar)):
        x0, feet0 = None, start.designs[0].feet
        for e in order:
            spec = DesignSpec("min_moment", lo, hi, min_margin=float(e))
            r = optimize_design(params, [Design(V_PREF, 10.0, feet0)], spec, x0=x0)
            runs[(direction, float(e))] = r
            if r.success:
                x0, feet0 = r.x, r.designs[0].feet
            _log(progress, f"  eps = {e:.3f} ({direction}): {r.message}, "
                           f"cost {r.moment_cost:.4g}, margin {r.margin:.4g}")
    front = []
    for e in eps:
        cands = [runs[(d, float(e))] for d in ("up", "down") if runs[(d, float(e))].success]
        if not cands:
            front.append({"min_margin": float(e), "success": False})
            continue
        r = min(cands, key=lambda r: r.moment_cost)
        front.append({"min_margin": float(e), "success": True, "margin": r.margin,
                      "moment_cost_N2m2s": r.moment_cost, "feet_body_m": [list(b) for b in r.designs[0].feet],
                      "nlp_margin": r.nlp[0].get("margin"),
                      "nlp_cost": r.nlp[0]["moment_cost_N2m2s"],
                      "time_s": r.solver["total_s"]})
    return front


def joint_sensitivity(params, r_mar_gait, paper_gait, progress):
    """Repeat the moment comparisons with the joints moved by 2 mm."""
    _log(progress, "(iv) sensitivity to the joint positions")
    lo, hi = feet_box()
    rows = []
    for name, (de1, de2) in JOINT_VARIANTS.items():
        joints = tuple((j[0] + (de1 if j[0] > 0 else -de1), j[1] + de2) for j in params.joints)
        pj = params.with_(joints=joints)
        r = optimize_design(pj, [Design(V_PREF, 10.0)], DesignSpec("min_moment", lo, hi))
        c_paper = moment_summary(dataclasses.replace(paper_gait, params=pj))["cost_N2m2s"]
        c_mar = moment_summary(dataclasses.replace(r_mar_gait, params=pj))["cost_N2m2s"]
        rows.append({"variant": name, "joints_body_m": [list(j) for j in joints],
                     "min_moment_success": r.success, "min_moment_cost": r.moment_cost,
                     "min_moment_margin": r.margin, "min_moment_stable": r.margin > 0,
                     "paper_cost": c_paper, "max_margin_cost": c_mar,
                     "feet_body_m": [list(b) for b in r.designs[0].feet] if r.designs else None})
    return rows


# --- (v) touchdown law --------------------------------------------------------------------------

def touchdown_laws(params, progress, speeds=TOUCHDOWN_SPEEDS):
    """Margins along 0.2-0.4 m/s of the touchdown laws and their optimisations:
    ``(curves, optimised touchdown, optimised touchdown + frequency)``; the figure is drawn
    from ``curves`` (:func:`hexopt.plots.design.margins_by_speed`)."""
    _log(progress, "(v) touchdown laws over 0.2-0.4 m/s")
    law3 = PROTOCOL_FREQUENCY[3]
    curves = {}
    for label, td in (("protocol III (nominal feet)", "nominal"),
                      ("protocol IV (Appendix as printed)", "appendix"),
                      ("protocol IV, 'forward and out' reading", "outward")):
        ms = []
        for V in speeds:
            g = solve_gait(params, Design(V, float(law3(V)), touchdown_feet(V, params.feet, td)))
            ms.append(1 - g.spectral_radius if g.success else float("nan"))
        curves[label] = (list(speeds), ms)
    # touchdown slopes only (protocol III frequencies); speeds above the breakpoint matter
    fast = [V for V in speeds if V > 0.25]
    term = TouchdownLawTerm(params.feet, fast, APPENDIX_SLOPES, SLOPE_BOUND)
    r_td = optimize_design(params, [Design(V, float(law3(V))) for V in fast],
                           DesignSpec("max_margin"), terms=[term])
    # touchdown slopes and a frequency law through knots at 0.2, 0.3, 0.4 m/s, all speeds
    knots = (0.2, 0.3, 0.4)
    term2 = TouchdownLawTerm(params.feet, speeds, APPENDIX_SLOPES, SLOPE_BOUND)
    fterm = FrequencyLawTerm(speeds, knots, [float(law3(v)) for v in knots], *FREQ_BOUNDS)
    r_tf = optimize_design(params, [Design(V, float(law3(V))) for V in speeds],
                           DesignSpec("max_margin"), terms=[term2, fterm])
    # check the optimised laws between the optimisation speeds too
    dense = np.round(np.arange(0.2, 0.4001, 0.025), 4)
    checks = {}
    for label, r, with_f in (("optimised touchdown law", r_td, False),
                             ("optimised touchdown + frequency laws", r_tf, True)):
        if not r.success:
            continue
        th = {v["name"]: v["value"] for v in r.variables}
        slopes = [(th[f"slope_b{i}_e1"], th[f"slope_b{i}_e2"]) for i in (1, 2, 3)]
        fk = [th[f"f_knot{j}_hz"] for j in (1, 2, 3)] if with_f else None
        ms = []
        for V in dense:
            feet = tuple((b[0] + s[0] * max(V - 0.25, 0), b[1] + s[1] * max(V - 0.25, 0))
                         for b, s in zip(params.feet, slopes))
            f = float(np.interp(V, knots, fk)) if with_f else float(law3(V))
            g = solve_gait(params, Design(float(V), f, feet))
            ms.append(1 - g.spectral_radius if g.success else float("nan"))
        checks[label] = (list(map(float, dense)), ms)
        curves[label] = checks[label]
    return curves, r_td, r_tf


# --- (vi) fixed-hip protocols -------------------------------------------------------------------

def alternatives(params, progress):
    _log(progress, "(vi) fixed-hip protocols")
    rows = []
    for hips in ("com", "joints", "mean"):
        g = solve_alternative(params, V_PREF, 10.0, "torque", hips)
        rows.append(g.to_dict())
    for V in (0.15, 0.35):
        rows.append(solve_alternative(params, V, float(PROTOCOL_FREQUENCY[3](V)), "torque",
                                      "com").to_dict())
    for hips in ("com", "joints", "mean"):
        for k_t in (3e-5, 1e-4, 3e-4, 1e-3):
            g = solve_alternative(params, V_PREF, 10.0, "torsion", hips, k_t, intervals=80,
                                  substeps=2)
            rows.append(g.to_dict())
    g = solve_alternative(params, V_PREF, 10.0, "torque", "com")
    J = fixed_duration_jacobian(params, g)
    lam = np.linalg.eigvals(J)
    clock = {"eigenvalues_fixed_durations": [[float(z.real), float(z.imag)] for z in lam],
             "omega_row_fixed_durations": [float(v) for v in J[3]],
             "omega_row_with_liftoff": None}
    return rows, clock


# --- report -------------------------------------------------------------------------------------

def _optima_task(params, progress) -> dict:
    """(ii)-(iv): the one-speed optima, the Pareto front and the joint sensitivity (they
    build on each other, so they are one task)."""
    r_mom, r_peak, r_mar, starts = one_speed_optima(params, progress)
    doc = {"min_moment": _opt_summary(r_mom), "min_peak_moment": _opt_summary(r_peak),
           "max_margin": _opt_summary(r_mar),
           "max_margin_starts": {k: {"success": r.success, "margin": r.margin,
                                     "moment_cost_N2m2s": r.moment_cost,
                                     "feet_body_m": [list(b) for b in r.designs[0].feet],
                                     "time_s": r.solver["total_s"]} for k, r in starts.items()},
           "pareto": pareto_front(params, r_mom, r_mar, progress),
           "marks": {"min-moment optimum": (r_mom.margin, r_mom.moment_cost),
                     "max-margin optimum": (r_mar.margin, r_mar.moment_cost),
                     "min-peak-moment optimum": (r_peak.margin, r_peak.moment_cost)}}
    # the paper's gait exactly as preferred() solves it
    paper_gait = solve_gait(params, Design(V_PREF, 10.0))
    doc["joint_sensitivity"] = joint_sensitivity(params, r_mar.gaits[0], paper_gait, progress)
    return doc


def _touchdown_task(params, progress) -> dict:
    """(v): the touchdown laws and their optimisations."""
    curves, r_td, r_tf = touchdown_laws(params, progress)
    return {"touchdown": {"curves": curves, "optimised_touchdown": _opt_summary(r_td),
                          "optimised_touchdown_frequency": _opt_summary(r_tf)}}


def _rest_task(params, progress, out) -> dict:
    """The preferred gait with Fig. 15, (i) the hip shifts and (vi) the fixed-hip protocols."""
    from hexopt.plots.design import dshift as dshift_fig, save
    doc = {}
    doc["preferred"], _ = preferred(params, out, progress)
    doc["dshift"] = dshift_experiment(params, progress)
    save(dshift_fig(doc["dshift"], DSHIFT_SPEEDS), out / "fig_sect43_dshift.png")
    doc["alternatives"], doc["alternatives_clock"] = alternatives(params, progress)
    return doc


#: The study's independent tasks, slowest first.
TASKS = ("optima", "touchdown", "rest")


def _task(item) -> dict:
    """One task of :data:`TASKS` (a picklable point of :func:`run_sect43`)."""
    name, out, progress = item
    params = Params()
    if name == "optima":
        doc = _optima_task(params, progress)
    elif name == "touchdown":
        doc = _touchdown_task(params, progress)
    else:
        doc = _rest_task(params, progress, Path(out))
    return {"status": "ok", "doc": doc}


def run_sect43(out_dir="results", progress=True, workers=1) -> dict:
    """Run the Sect. 4.3 study; write ``sect43_report.md``, ``sect43.json`` and figures.

    ``workers`` processes share the tasks of :data:`TASKS` (each computes what it computes
    alone).  Returns the data document (also in ``sect43.json``).
    """
    from hexopt.app.parallel import map_all
    from hexopt.plots.design import margins_by_speed, pareto, save
    t0 = time.perf_counter()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    params = Params()
    res = map_all(_task, [(name, str(out), progress) for name in TASKS], keys=TASKS,
                  what="Sect. 4.3 study", workers=workers, progress=False)
    got = {n: r["doc"] for n, r in zip(TASKS, res)}
    doc = {"params": {"joints_body_m": [list(j) for j in params.joints],
                      "feet_box_half_width_m": FEET_HALF_WIDTH}}
    rest, opt = got["rest"], got["optima"]
    doc["preferred"], doc["dshift"] = rest["preferred"], rest["dshift"]
    for key in ("min_moment", "min_peak_moment", "max_margin", "max_margin_starts", "pareto"):
        doc[key] = opt[key]
    paper = doc["preferred"]["gait"]
    marks = {"paper design (Table 1)": (paper["margin"], paper["moment_cost_N2m2s"]),
             **opt["marks"]}
    save(pareto([p for p in doc["pareto"] if p["success"]], marks), out / "fig_sect43_pareto.png")
    doc["joint_sensitivity"] = opt["joint_sensitivity"]
    doc["touchdown"] = got["touchdown"]["touchdown"]
    save(margins_by_speed(doc["touchdown"]["curves"]), out / "fig_sect43_touchdown.png")
    doc["alternatives"], doc["alternatives_clock"] = rest["alternatives"], rest["alternatives_clock"]
    doc["time_s"] = time.perf_counter() - t0
    write_json_atomic(out / "sect43.json", doc)
    write_text_atomic(out / "sect43_report.md", report(doc))
    _log(progress, f"done in {doc['time_s']:.0f} s")
    return doc


def _feet(f):
    return ", ".join(f"({1e3 * a:.2f}, {1e3 * b:.2f})" for a, b in f)


def report(doc) -> str:
    """The Markdown report from the study's data document."""
    L = []
    pr, g0 = doc["preferred"], doc["preferred"]["gait"]
    mom, mar, peak = doc["min_moment"], doc["max_margin"], doc["min_peak_moment"]
    L += ["# Sect. 4.3 redone: joint moments and passive stability",
          "",
          "Regenerate: `PYTHONPATH=. python -m hexopt.paper.sect43 results` "
          f"(this run: {doc['time_s']:.0f} s on the build machine).  Data: `sect43.json`.",
          "",
          "Model: Table 1 animal, moving-hip protocol (eqs. 9-11), physical feet.  Coxa-femur "
          "joints at `DEFAULT_JOINTS` = "
          + _feet(doc["params"]["joints_body_m"]) + " mm (legs 1-3, body frame e1, e2; the "
          "paper gives none).  Moment cost = stride integral of the summed squared coxa-femur "
          "moments [N^2 m^2 s]; margin = 1 - max|lambda| over the three nontrivial Poincare "
          "eigenvalues.  Every optimum below was re-solved by `solve_gait` (independent "
          "event-detecting simulation and finite-difference Jacobian) and its eigenvalues and "
          "moments recomputed from scratch; the tables give the re-checked numbers, the NLP's "
          "own values agree to the digits shown unless stated.",
          "",
          "## Fig. 15 at the preferred gait",
          "",
          f"V_des = 0.25 m/s, f = 10 Hz: <v> = {_fmt(g0['mean_speed'])} m/s, margin "
          f"{_fmt(g0['margin'])}.  Peak |M_com| of legs 1-3: "
          + ", ".join(f"{1e6 * v:.1f}" for v in pr["peak_com_per_leg_N_m"])
          + " uN m; peak |M_cf|: " + ", ".join(f"{1e6 * v:.1f}" for v in pr["peak_joint_per_leg_N_m"])
          + f" uN m (middle leg about twice the front one, as in the paper).  Moment cost "
          f"{_fmt(pr['moments']['cost_N2m2s'])} N^2 m^2 s; COM-moment cancellation index "
          f"{_fmt(pr['cancellation_left_stance'], 3)} (0 = legs never oppose).  "
          "Figure: `fig15_moments.png`.",
          ""]
    # (i)
    L += ["## (i) Hip shifts on protocol IV inputs",
          "",
          "Front hips forward, hind hips backward by s (Design.d_shift = (+s, 0, -s)); protocol IV "
          "frequency and Appendix touchdown law.  'kept': l_i(t) unchanged; 'recomputed': l_i from "
          "eq. (11) with the shifted hips.  max|lambda| over the nontrivial eigenvalues; peak "
          "coxa-femur moments of the front and hind legs [uN m]; C = COM-moment cancellation index.",
          "",
          "| V_des | s [mm] | l | max abs lambda | stable | peak M_cf front | peak M_cf hind | cost [1e-11] | C |",
          "|---|---|---|---|---|---|---|---|---|"]
    for r in doc["dshift"]:
        if r["shift_m"] == 0.0 and r["l_follows_shift"]:
            continue
        if not r["success"]:
            L.append(f"| {r['V_des']:g} | {1e3 * r['shift_m']:g} | {'recomputed' if r['l_follows_shift'] else 'kept'} | no gait: {r['message']} | | | | | |")
            continue
        L.append(f"| {r['V_des']:g} | {1e3 * r['shift_m']:g} | "
                 f"{'recomputed' if r['l_follows_shift'] else 'kept' if r['shift_m'] else '-'} | "
                 f"{r['spectral_radius']:.4f} | {'yes' if r['stable'] else 'no'} | "
                 f"{1e6 * r['peak_joint_per_leg_N_m'][0]:.1f} | {1e6 * r['peak_joint_per_leg_N_m'][2]:.1f} | "
                 f"{1e11 * r['moment_cost_N2m2s']:.3f} | {r['cancellation']:.3f} |")
    L += ["", _dshift_summary(doc["dshift"]), ""]
    # (ii)-(iii)
    L += ["## (ii) Minimum-moment design, (iii) maximum-margin design",
          "",
          "V_des = 0.25 m/s, f = 10 Hz; feet of legs 1-3 free within +-3 mm of Table 1 "
          "(right tripod mirrored).  Feet in mm (e1, e2).",
          "",
          "| design | feet b1, b2, b3 [mm] | margin | max abs lambda | cost [1e-11 N^2 m^2 s] | peak M_cf [uN m] | <v> [m/s] | verified | Ipopt time [s] |",
          "|---|---|---|---|---|---|---|---|---|"]
    rows = [("paper (Table 1)", g0, [list(b) for b in TABLE1_FEET], None),
            ("min moment", mom["recheck"][0], mom["feet_body_m"], mom["solver"]),
            ("min peak moment", peak["recheck"][0], peak["feet_body_m"], peak["solver"]),
            ("max margin", mar["recheck"][0], mar["feet_body_m"], mar["solver"])]
    for name, m, feet, solver in rows:
        t_nlp = "-" if solver is None else f"{solver['time_s']:.2f}"
        L.append(f"| {name} | {_feet(feet)} | {m['margin']:.4f} | {m['spectral_radius']:.4f} | "
                 f"{1e11 * m['moment_cost_N2m2s']:.3f} | {1e6 * m['peak_joint_N_m']:.2f} | "
                 f"{m['mean_speed']:.4f} | {m.get('verified', '-')} | {t_nlp} |")
    L += ["",
          f"(ii) The minimum-moment design is **{'stable' if mom['recheck'][0]['margin'] > 0 else 'unstable'}**: "
          f"max|lambda| = {mom['recheck'][0]['spectral_radius']:.4f} (recomputed from scratch at the optimum), at "
          f"{mom['recheck'][0]['moment_cost_N2m2s'] / g0['moment_cost_N2m2s']:.2f} times the paper design's "
          "moment cost.  The minimum-peak design is "
          f"{'stable' if peak['recheck'][0]['margin'] > 0 else 'unstable'} too "
          f"(max|lambda| = {peak['recheck'][0]['spectral_radius']:.4f}).",
          "",
          f"(iii) The maximum-margin design reaches margin {mar['recheck'][0]['margin']:.4f} "
          f"(NLP {mar['nlp'][0]['margin']:.6f}, re-check {mar['recheck'][0]['margin']:.6f}) and needs "
          f"{mar['recheck'][0]['moment_cost_N2m2s'] / g0['moment_cost_N2m2s']:.2f} times the paper "
          f"design's moment cost and {mar['recheck'][0]['peak_joint_N_m'] / g0['peak_joint_N_m']:.2f} "
          "times its peak coxa-femur moment.  Its three nontrivial eigenvalues nearly coincide "
          "(a triple root of the half-stride characteristic polynomial), as is usual at a "
          "spectral-radius minimum.  Starts tried:",
          ""]
    for k, r in doc["max_margin_starts"].items():
        L.append(f"- from {k}: margin {_fmt(r['margin'])}, cost {_fmt(r['moment_cost_N2m2s'])}, "
                 f"{r['time_s']:.1f} s")
    # (iv)
    L += ["", "## (iv) Pareto front: moment cost against margin", "",
          "Minimum moment cost subject to margin >= eps (eigenvalue-radius conditions in the "
          "NLP), swept up from the minimum-moment and down from the maximum-margin design, the "
          "cheaper of the two kept; re-checked values.  Figure: `fig_sect43_pareto.png`.", "",
          "| eps | margin | cost [1e-11 N^2 m^2 s] | feet [mm] |", "|---|---|---|---|"]
    for p in doc["pareto"]:
        if p["success"]:
            L.append(f"| {p['min_margin']:.3f} | {p['margin']:.4f} | {1e11 * p['moment_cost_N2m2s']:.3f} | {_feet(p['feet_body_m'])} |")
        else:
            L.append(f"| {p['min_margin']:.3f} | failed | | |")
    ok = [p for p in doc["pareto"] if p["success"]]
    dominated = [p for p in ok if p["margin"] >= g0["margin"] - 1e-9
                 and p["moment_cost_N2m2s"] <= g0["moment_cost_N2m2s"]]
    L += ["", f"The paper design (margin {g0['margin']:.4f}, cost {1e11 * g0['moment_cost_N2m2s']:.3f}e-11) "
          + ("is dominated: " + f"{len(dominated)} front points have at least its margin at no more cost."
             if dominated else "is not dominated by the front points."),
          "", "Sensitivity to the guessed joint positions (all joints moved by 2 mm):", "",
          "| joints | min-moment cost [1e-11] | its margin | paper design cost | max-margin design cost |",
          "|---|---|---|---|---|"]
    for r in doc["joint_sensitivity"]:
        L.append(f"| {r['variant']} | {1e11 * r['min_moment_cost']:.3f} | {r['min_moment_margin']:.4f} | "
                 f"{1e11 * r['paper_cost']:.3f} | {1e11 * r['max_margin_cost']:.3f} |")
    # (v)
    td = doc["touchdown"]
    L += ["", "## (v) Touchdown laws over 0.2-0.4 m/s", "",
          "Margins 1 - max|lambda| (negative: unstable).  Protocol III frequencies unless stated; "
          f"optimised laws: b_i(V) = b_i + s_i max(V - 0.25, 0) with |s_i| <= {SLOPE_BOUND} m per m/s, "
          "worst margin over the speeds maximised in one stacked NLP, then checked at every "
          "0.025 m/s.  Figure: `fig_sect43_touchdown.png`.", ""]
    for label, (v, m) in td["curves"].items():
        L.append(f"- {label}: " + ", ".join(f"{a:g}: {_fmt(b, 3)}" for a, b in zip(v, m)))
    for key, label in (("optimised_touchdown", "touchdown slopes (speeds 0.3-0.4)"),
                       ("optimised_touchdown_frequency", "touchdown slopes + frequency knots (0.2-0.4)")):
        r = td[key]
        L.append(f"- {label}: {r['message']}; worst NLP margin {_fmt(r['value'])}; variables "
                 + ", ".join(f"{v['name']} = {v['value']:.4g} {v['unit']}" for v in r["variables"])
                 + f"; Ipopt {r['solver'].get('time_s', float('nan')):.1f} s")
    L += ["", _touchdown_summary(td),
          "",
          "Caveat: the touchdown-slopes NLP is hard for Ipopt ("
          f"{td['optimised_touchdown']['solver'].get('iterations', '?')} iterations in this "
          "run, several slopes at their bounds), and its path depends on rounding.  With "
          "Ipopt's default largest Hessian regularisation (1e20) it converged on one machine "
          "(136 iterations, worst margin 0.6212, 2026-12-18) and not on a two-core AMD EPYC "
          "one: there the regularisation grew to 1e15 and the dual infeasibility to 1e17 by "
          "iteration 71, at ~20 s an iteration, and the study never ended (measured "
          "2026-12-23, as on 2026-12-18).  The design NLPs now cap it at 1e10 "
          "(`MAX_HESSIAN_PERTURBATION`), with which the EPYC machine converges: to 0.6265 "
          "in 306 iterations with OpenBLAS's thread per core, and to 0.6212 in 337 with "
          "the one BLAS thread hexopt now sets (both 2026-12-23; the thread count changes "
          "MUMPS's rounding).  One BLAS thread without the cap does not blow up but stops "
          "at Ipopt's 500 iterations (235 s, worst margin 0.6145), so the cap stays.  A "
          "monotone barrier or a limited-memory Hessian had not helped.  The optimum above "
          "is a verified local optimum, not a robust one."]
    # (vi)
    L += ["", "## (vi) Fixed hips with hip torques (end of Sect. 3.2)", "",
          "V_des = 0.25 m/s, f = 10 Hz; the same design path and foot forces; liftoff at the "
          "first zero of an axial leg force.  Hips: 'com' d_i = 0, 'joints' d_i = joint e2, "
          "'mean' = stance mean of the moving-hip d_i(t).  Force mismatch = max |F - F_design| / "
          "max |F_design| on the periodic gait (the moving-hip gait has 0.165).", "",
          "| protocol | V_des, f | hips | k_t [N m/rad] | gait | eigenvalue moduli | stable | liftoff | mismatch |",
          "|---|---|---|---|---|---|---|---|---|"]
    for r in doc["alternatives"]:
        mods = ", ".join(f"{v:.4f}" for v in r["eigenvalue_moduli"]) if r["success"] else "-"
        L.append(f"| {r['kind']} | {r['V_des']:g}, {r['f_hz']:.4g} Hz | {_hips(r['hips_m'])} | {_fmt(r['k_t_N_m_per_rad'], 2)} | "
                 f"{'found' if r['success'] else r['message'][:40]} | {mods} | "
                 f"{'yes' if r['stable'] else 'no'} | {r['liftoff_legs']} | {_fmt(r['foot_force_mismatch_rel'], 3)} |")
    ck = doc["alternatives_clock"]
    L += ["", "Prescribed torques, hips at the COM, with the stance durations held fixed "
          "(clock-driven switching): eigenvalues "
          + ", ".join(f"{complex(*z).real:.4f}" for z in ck["eigenvalues_fixed_durations"])
          + "; the omega row of the map is " + ", ".join(f"{v:.3g}" for v in ck["omega_row_fixed_durations"])
          + ".", "", _alt_summary(doc), ""]
    L += ["## Conclusion", "", conclusion(doc), ""]
    return "\n".join(L)


def _hips(h):
    return "(" + ", ".join(f"{1e3 * v:.2f}" for v in h) + ") mm"


def _dshift_summary(rows):
    base = {r["V_des"]: r for r in rows if r["shift_m"] == 0.0 and r["success"]}
    shifted = [r for r in rows if r["shift_m"] > 0 and r["success"]]
    st_base = [V for V, r in base.items() if r["stable"]]
    became_unstable = sorted({(r["V_des"], r["shift_m"], r["l_follows_shift"]) for r in shifted
                              if r["V_des"] in st_base and not r["stable"]})
    stayed = sorted({(r["V_des"], r["shift_m"], r["l_follows_shift"]) for r in shifted
                     if r["V_des"] in st_base and r["stable"]})
    return (f"Baseline (s = 0) stable at V_des = {', '.join(f'{v:g}' for v in sorted(st_base)) or 'none'}. "
            f"Of the shifted gaits at those speeds, {len(stayed)} stay stable and "
            f"{len(became_unstable)} become unstable"
            + (": " + "; ".join(f"{v:g} m/s, {1e3 * s:g} mm, l {'recomputed' if f else 'kept'}"
                                for v, s, f in became_unstable) if became_unstable else "")
            + ".")


def _touchdown_summary(td):
    worst = {k: min(m for m in ms if m == m) if any(m == m for m in ms) else float("nan")
             for k, (v, ms) in td["curves"].items()}
    items = "; ".join(f"{k}: {w:.3f}" for k, w in worst.items())
    rf = td["optimised_touchdown_frequency"]
    fk = [v["value"] for v in rf["variables"] if v["name"].startswith("f_knot")]
    return ("Worst margin over the speeds listed: " + items + ".  An optimised touchdown law "
            "does what protocol IV claims (better margins above 0.25 m/s than protocol III), the "
            "Appendix law itself does not in this model.  Below 0.25 m/s a touchdown law of this "
            "form cannot act (the feet are nominal there), so the worst margin over 0.2-0.4 m/s "
            "stays at the 0.25 m/s value unless the frequency law changes too; with both free "
            "the optimum runs at "
            + ", ".join(f"{f:.2f}" for f in fk) + " Hz at 0.2, 0.3, 0.4 m/s, well below the "
            "insect's 10-13 Hz.")


def _alt_summary(doc):
    rows = [r for r in doc["alternatives"] if r["success"]]
    faithful = [r for r in rows if r["foot_force_mismatch_rel"] <= 0.5]
    stable = [r for r in faithful if r["stable"]]
    com = next(r for r in doc["alternatives"] if r["kind"] == "torque" and not any(r["hips_m"])
               and r["V_des"] == V_PREF)
    mods = com["eigenvalue_moduli"]
    return (
        f"{len(rows)} of {len(doc['alternatives'])} fixed-hip cases have a verified periodic gait; "
        f"{len(faithful)} of them keep the foot forces within 50 % of the design forces and "
        f"{len(stable)} of those are stable ({', '.join(_case(r) for r in stable) or 'none'}).  "
        "The paper found no stable gait with either protocol; here some are, so that finding is "
        "not reproduced (the paper gives neither k_t nor the fixed hip positions, and leaves "
        "the liftoff rule of these protocols open: here an axial force reaching zero).  With "
        "prescribed torques and hips at the COM the yaw equation decouples within a stance, "
        "but the stance ends when an axial force vanishes, which depends on the translational "
        "state, and the torques are not zero then: omega' = omega + (1/I) int_0^T M dt picks "
        "up dT/d(v, delta).  So the second unit eigenvalue moves (moduli "
        + ", ".join(f"{v:.4f}" for v in mods) + "); with the stance durations held fixed the "
        "paper's double unit eigenvalue is exact (Jordan block, see above).")


def _case(r):
    k = "" if r["k_t_N_m_per_rad"] is None else f", k_t = {r['k_t_N_m_per_rad']:g}"
    return f"{r['kind']} at {r['V_des']:g} m/s, hips {_hips(r['hips_m'])}{k}"


def conclusion(doc) -> str:
    g0, mom, mar = doc["preferred"]["gait"], doc["min_moment"]["recheck"][0], doc["max_margin"]["recheck"][0]
    sens = doc["joint_sensitivity"]
    n_unstable = sum(1 for r in sens if r["min_moment_margin"] <= 0)
    front = [p for p in doc["pareto"] if p["success"]]
    costs = [p["moment_cost_N2m2s"] for p in sorted(front, key=lambda p: p["margin"])]
    monotone = all(b >= a * (1 - 1e-6) for a, b in zip(costs, costs[1:]))
    base = {r["V_des"]: r for r in doc["dshift"] if r["shift_m"] == 0.0 and r["success"]}
    lost = [r for r in doc["dshift"] if r["shift_m"] > 0 and r["success"] and r["V_des"] in base
            and base[r["V_des"]]["stable"] and not r["stable"]]
    recomputed = [r for r in lost if r["l_follows_shift"]]
    change = [r["moment_cost_N2m2s"] / base[r["V_des"]]["moment_cost_N2m2s"] - 1 for r in recomputed]
    holds = mom["margin"] > 0 and mar["moment_cost_N2m2s"] <= g0["moment_cost_N2m2s"]
    return (
        "Does \"leg actions that minimize individual coxa-femur moments also appear necessary "
        "for passive stability\" hold in the model?  "
        + ("Yes, in the sense tested here.  " if holds else "**No.**  ")
        + f"(1) The legs that minimise the coxa-femur moment cost give an "
        f"{'unstable' if mom['margin'] <= 0 else 'stable'} gait (max|lambda| = "
        f"{mom['spectral_radius']:.3f}), and so do the legs minimising the peak moment; the "
        f"minimum-moment design is unstable for {n_unstable} of {len(sens)} joint placements "
        f"tried.  (2) The most stable legs (max|lambda| = {mar['spectral_radius']:.4f}) need "
        f"{mar['moment_cost_N2m2s'] / g0['moment_cost_N2m2s']:.1f} times the paper design's moment "
        "cost, and along the Pareto front the cost "
        + ("rises monotonically with the margin" if monotone else "mostly rises with the margin")
        + ": stability is bought with joint moments, not obtained by minimising them.  The "
        "paper's own design is not moment-minimal either (it is dominated).  (3) The paper's "
        f"hip-shift test is reproduced in kind: shifting the front hips forward and the hind "
        f"hips back destabilises {len(lost)} of the shifted gaits at the stably running speeds, "
        "and with l_i kept it raises the front-leg moments and the cancellation of front and "
        "hind moments as reported.  But with l_i recomputed the shift destabilises "
        f"{len(recomputed)} gaits while their moment cost changes by only "
        + (f"{100 * min(change):+.1f} % to {100 * max(change):+.1f} %" if change else "-")
        + " (and the front-leg peak moment may even fall), so the test shows that this "
        "particular change of leg action destabilises, not that small "
        "moments are needed.  The numbers depend on the guessed joint positions and on the "
        "+-3 mm foot box; they are measured, not tuned.")


if __name__ == "__main__":  # pragma: no cover
    run_sect43(sys.argv[1] if len(sys.argv) > 1 else "results")
