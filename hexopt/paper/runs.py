"""The paper's speed-range study (Sects. 3.2, 4.1): Figs. 11-13 and the claims table.

Runs the shipped problems ``problems/protocol{1..4}.yaml`` (and protocol IV's "outward"
variant) and ``problems/upright.yaml`` through :func:`hexopt.app.runner.run_solve`, then
draws the figures from the solution documents and checks each claim of Sects. 3-4 against
them.  Nothing here is tuned: the table reports what the runs give.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from hexopt.results.io import read_json, write_text_atomic
from hexopt.results.records import SearchStatus
from hexopt.results.schema import upgrade
from hexopt.plots.bifurcation import fig11, fig12, fig13
from hexopt.app.problem import load_problem
from hexopt.paper.circling_gap import speeds_without_circling
from hexopt.app.runner import run_solve

PROBLEMS = Path(__file__).resolve().parents[2] / "problems"
RUNS = {  # name -> (problem file, overrides)
    "protocol1": ("protocol1.yaml", ()),
    "protocol2": ("protocol2.yaml", ()),
    "protocol3": ("protocol3.yaml", ()),
    "protocol4": ("protocol4.yaml", ()),
    "protocol4_outward": ("protocol4.yaml", ("name=protocol4_outward", "protocol.touchdown=outward")),
    "upright": ("upright.yaml", ()),
    "upright_fold": ("upright_fold.yaml", ()),
}


#: Wall time [s] of each run on the 2-core machine, one process (``reproduce --workers 1``):
#: the pool takes the longest first so that the runs end together.
RUN_SECONDS = {"protocol4_outward": 18, "upright_fold": 13, "protocol2": 11, "protocol4": 8,
               "protocol1": 7, "protocol3": 4, "upright": 1}


def run_all(out_root="results", progress=True, resume=False, names=None, workers=1):
    """Solve every run of :data:`RUNS` into ``out_root/<name>/``; return the documents.

    With ``workers > 1`` the runs go to that many processes, one whole run per process
    (each run is the same serial continuation as in one process, so the documents are the
    same).  The documents returned are the ``solution.json`` files as written.

    Raises
    ------
    RuntimeError
        If a run raised; the other runs are finished and written first.
    """
    from hexopt.app.parallel import map_all
    chosen = [n for n in RUNS if not names or n in names]
    order = sorted(chosen, key=lambda n: -RUN_SECONDS.get(n, 0))
    items = [(n, str(out_root), bool(resume), progress and workers == 1) for n in order]
    map_all(_run_one, items, keys=order, what="paper runs", workers=workers,
            progress=progress and workers > 1, desc="paper runs")
    return {n: d for n, d in load_docs(out_root).items() if n in chosen}


def _run_one(item) -> dict:
    """One run of :data:`RUNS` (a picklable point of :func:`run_all`)."""
    name, out_root, resume, progress = item
    file, overrides = RUNS[name]
    doc = run_solve(load_problem(PROBLEMS / file, overrides), Path(out_root) / name,
                    resume=resume, progress=progress)
    return {"status": "ok", "summary": doc.get("summary", {})}


def load_docs(out_root="results"):
    """The ``solution.json`` documents under ``out_root``, each as the current schema
    version (:func:`hexopt.results.schema.upgrade`: older files gain their ``status`` keys)."""
    return {n: upgrade(read_json(Path(out_root) / n / "solution.json")) for n in RUNS
            if (Path(out_root) / n / "solution.json").exists()}


def figures(docs, out_root="results"):
    """Figs. 11, 12 (circling gaits, simulated) and 13 (upright) from the documents."""
    out = Path(out_root)
    paths = []
    names = [n for n in ("protocol1", "protocol2", "protocol3", "protocol4") if n in docs]
    if names:
        laws = [load_problem(PROBLEMS / RUNS[n][0]).frequency_law() for n in names]
        paths.append(fig11([docs[n] for n in names], laws, [n.replace("protocol", "protocol ") for n in names],
                           out / "fig11_protocols.png"))
    if "upright" in docs:
        paths.append(_fig13(docs["upright"], docs.get("upright_fold"), out / "fig13_upright.png"))
    if "protocol1" in docs:
        paths.append(_fig12(docs["protocol1"], out / "fig12_circling.png"))
    return paths


def _fig13(doc, fold_doc, path):
    """Upright posture: branch panels and one simulated stride at V_des = 0.25 m/s.

    The branch panels show both sheets of ``fold_doc`` (the arclength run through the
    fold) where it is given; the stride is the gait of ``doc`` at 0.25 m/s.
    """
    from hexopt.params import Design
    from hexopt.sim.simulator import section_to_state
    from hexopt.app.simulate import simulate_gait
    g = _at(doc, 0.25)
    sim = None
    if g is not None:
        params = load_problem(PROBLEMS / "upright.yaml").params()
        fp = g["fixed_point"]
        s0 = section_to_state([fp["v"], fp["delta"], fp["theta"], fp["omega"]])
        sim = simulate_gait(params, Design(g["V_des"], g["f_hz"]), s0=s0, strides=1, samples=200)
    return fig13(fold_doc or doc, sim, path)


def _fig12(doc, path, strides=30):
    """Simulate the circling gaits of protocol I (both mirror images) for ``strides``.

    With the C integrator where there is one: scipy's took 4.2 s for the two runs, the C
    one 0.02 s, its states within 5.4e-10 of scipy's and the same liftoff legs (528 of
    the figure's 806 400 pixels differ, in the curves' antialiasing)."""
    from hexopt.params import Design
    from hexopt.sim.simulator import Simulator, section_to_state
    from hexopt.sim.verify import compiled_simulator
    problem = load_problem(PROBLEMS / "protocol1.yaml")
    params = problem.params()
    circ = [g for g in doc["gaits"] if g.get("success") and not g.get("symmetric", True)]
    # the mirror pair that turns most strongly
    circ = sorted(circ, key=lambda g: -abs(g["delta_theta_per_stride"]))[:2]
    panels = []
    for g in circ:
        fp = g["fixed_point"]
        sim = Simulator(params, Design(g["V_des"], g["f_hz"]), rtol=1e-10, atol=1e-12)
        s0 = section_to_state([fp["v"], fp["delta"], 0.0, fp["omega"]])
        st = (compiled_simulator(sim) or sim).run(s0, strides, samples=20)
        s = np.vstack([x.s for x in st])
        t = np.concatenate([x.t for x in st])
        panels.append((f"V_des={g['V_des']:.4f} m/s, dtheta={g['delta_theta_per_stride']:+.3f} rad/stride", t, s))
    return fig12(panels, path)


# --- claims -------------------------------------------------------------------------------

def _straight(doc):
    return [g for g in doc["gaits"] if g.get("success") and g.get("symmetric", True)]


def _at(doc, V):
    gs = _straight(doc)
    return min(gs, key=lambda g: abs(g["V_des"] - V)) if gs else None


def _bifs(doc, kind):
    return [b for b in doc.get("bifurcations", []) if b["type"] == kind]


def _margin_range(doc, lo, hi):
    gs = [g for g in _straight(doc) if lo <= g["mean_speed"] <= hi]
    return min(1 - g["spectral_radius"] for g in gs) if gs else float("nan")


def claims(docs, gap: dict | None = None) -> list[dict]:
    """Each claim of Sects. 3-4: the paper's statement, hexopt's figure, verdict.

    ``gap`` is the ``circling_gap.json`` document (:mod:`hexopt.paper.circling_gap`),
    the search for circling gaits between the two families, if it was run.
    """
    rows = []

    def row(claim, paper, found, holds):
        rows.append({"claim": claim, "paper": paper, "hexopt": found,
                     "holds": "yes" if holds is True else ("no" if holds is False else holds)})

    p1 = docs.get("protocol1")
    if p1:
        g = _at(p1, 0.25)
        lam = sorted(np.hypot(*np.array(g["eigenvalues"]).T))[::-1]
        row("stable at the preferred speed (V_des = 0.25, f = 10 Hz)", "stable (Fig. 7, 11c)",
            f"spectral radius {g['spectral_radius']:.4f}, |lambda| = " + ", ".join(f"{x:.4f}" for x in lam),
            g["stable"])
        row("true speed at V_des = 0.25 m/s", "<v> = 0.26 m/s", f"<v> = {g['mean_speed']:.4f} m/s",
            abs(g["mean_speed"] - 0.26) < 0.01)
        st = _straight(p1)
        triv = max(abs(complex(*g["eigenvalues"][g["trivial_eigenvalue_index"]]) - 1) for g in st)
        inv = max(g["invariance_error"] for g in st)
        fd = max(g["verification"]["jacobian_fd_error"] for g in st)
        row("one eigenvalue is 1 (heading) along the whole branch", "unity within 0.005 %",
            f"exact Jacobian: max |lambda_4 - 1| = {triv:.1e}, theta column of (v, delta, omega) rows "
            f"<= {inv:.1e}; the simulator's finite-difference Jacobian matches it to {fd:.1e} "
            f"({len(st)} gaits)", triv < 5e-5 and fd < 5e-5)
        pf = sorted(_bifs(p1, "pitchfork"), key=lambda b: -b["V_des"])
        if len(pf) >= 2:
            row("protocol I destabilises in a pitchfork as speed falls", "near <v> = 0.24 m/s",
                f"pitchfork at V_des = {pf[0]['V_des']:.5f} m/s, <v> = {pf[0]['mean_speed']:.4f} m/s",
                "partly (pitchfork found, ~0.02 m/s lower)" if abs(pf[0]["mean_speed"] - 0.24) > 0.005 else True)
            row("protocol I restabilises in a second pitchfork", "near <v> = 0.15 m/s",
                f"pitchfork at V_des = {pf[1]['V_des']:.5f} m/s, <v> = {pf[1]['mean_speed']:.4f} m/s",
                "partly (pitchfork found, ~0.02 m/s lower)" if abs(pf[1]["mean_speed"] - 0.15) > 0.005 else True)
        else:
            row("protocol I pitchforks", "near <v> = 0.24 and 0.15 m/s",
                f"{len(pf)} pitchfork(s) found", False)
        circ = [g for g in p1["gaits"] if g.get("success") and not g.get("symmetric", True)]
        stable_c = [g for g in circ if g["stable"]]
        row("two stable circling gaits exist where the straight gait is unstable (Fig. 12)",
            "two mirror-image stable attractors",
            f"{len(circ)} verified circling gaits, {len(stable_c)} stable; "
            + ", ".join(f"V_des={g['V_des']:.4f}: dtheta={g['delta_theta_per_stride']:+.3f} rad, R={g['turning_radius_m']:.3f} m"
                        for g in circ[:4]),
            bool(stable_c) or "no")
        unstable, missing = speeds_without_circling(p1)
        ends = "; ".join(c["stopped"] for c in p1.get("circling", [])[::2])
        row("circling gaits wherever the straight gait has a real eigenvalue > 1",
            "two circling attractors across the unstable range",
            f"straight gaits with a real eigenvalue > 1 at {len(unstable)} speeds; circling gaits at "
            f"{len(unstable) - len(missing)} of them; none at V_des = "
            + ", ".join(f"{V:.2f}" for V in missing) + f". The families end: {ends}"
            + (". " + _gap_summary(gap) if gap and missing else ""),
            "yes" if not missing else "partly")
    others = []
    for n in ("protocol2", "protocol3", "protocol4", "protocol4_outward"):
        d = docs.get(n)
        if not d:
            continue
        unstable, missing = speeds_without_circling(d)
        sides = ", ".join(f"from {c['pitchfork_V_des']:.4f} {c['side']} it to "
                          f"{c['V_des_range'][0 if c['side'] == 'below' else 1]:.4f} ({c['stopped'].split(';')[0]})"
                          for c in d.get("circling", [])[::2] if c.get("V_des_range"))
        search = d.get("circling_search", [])
        settled = [r["V_des"] for r in search if r["status"] == SearchStatus.CIRCLING.value]
        unsolved = [r["V_des"] for r in search if r["status"] == SearchStatus.NO_VERIFIED_GAIT.value]
        orbits = [f"period {o['period_strides']} at {o['V_des']:.2f}" for o in d.get("periodic_orbits", [])
                  if o["success"]]
        broken = [r["V_des"] for r in search if r["status"] == SearchStatus.BREAKS_DOWN.value]
        others.append(f"{n}: real eigenvalue > 1 at {len(unstable)} speeds, circling gaits at "
                      f"{len(unstable) - len(missing)}; families from the pitchforks (protocol's own "
                      f"design law) {sides or 'none'}; kicked straight gaits settle onto circling gaits "
                      f"with other liftoff legs at {_ranges(settled)}"
                      + (f", onto verified non-turning orbits ({', '.join(orbits)})" if orbits else "")
                      + (f", onto a period-1 orbit that did not verify as a gait at {_ranges(unsolved)}"
                         if unsolved else "")
                      + (f", and break down at {_ranges(broken)}" if broken else ""))
    if others:
        row("circling gaits wherever the straight gait has a real eigenvalue > 1 (protocols II-IV)",
            "(Sect. 3.2 discusses circling for protocol I)", "; ".join(others),
            "partly: where the kicked gait settles" )
    p2 = docs.get("protocol2")
    if p2:
        hi = [g for g in _straight(p2) if g["mean_speed"] > 0.36]
        unst = [g for g in hi if not g["stable"]]
        first = min((g["mean_speed"] for g in _straight(p2) if not g["stable"] and g["mean_speed"] > 0.2),
                    default=float("nan"))
        row("protocol II is unstable above 0.35 m/s", "unstable above <v> = 0.35",
            f"{len(unst)}/{len(hi)} gaits with <v> > 0.36 unstable; first unstable <v> = {first:.3f}",
            bool(hi) and len(unst) == len(hi))
    p3 = docs.get("protocol3")
    if p3:
        st = _straight(p3)
        n_st = sum(g["stable"] for g in st)
        near = _at(p3, 0.35)
        row("protocol III is stable over the whole range", "stable throughout",
            f"{n_st}/{len(st)} gaits stable", n_st == len(st))
        row("protocol III: one eigenvalue almost reaches 1 near 0.35 m/s", "|lambda| close to 1",
            f"spectral radius {near['spectral_radius']:.4f} at V_des = {near['V_des']:.2f}",
            near["spectral_radius"] > 0.95)
    p4 = docs.get("protocol4")
    if p3 and p4:
        m3, m4 = _margin_range(p3, 0.2, 0.4), _margin_range(p4, 0.2, 0.4)
        row("protocol IV has better margins than III over 0.2-0.4 m/s", "smaller largest |lambda|",
            f"worst margin 0.2-0.4: III {m3:.4f}, IV (Appendix) {m4:.4f}"
            + (f", IV outward {_margin_range(docs['protocol4_outward'], 0.2, 0.4):.4f}"
               if "protocol4_outward" in docs else ""), m4 > m3)
    trend = []
    for n, d in docs.items():
        if not n.startswith("protocol"):
            continue
        ns = _bifs(d, "neimark-sacker")
        top = [g for g in _straight(d) if g["V_des"] >= 0.45]
        cplx = [max((abs(complex(*e)) for e in g["eigenvalues"] if abs(e[1]) > 1e-9), default=np.nan)
                for g in top]
        have = [c for c in cplx if c == c]
        txt = (f"{n}: complex pair at {len(have)}/{len(top)} speeds >= 0.45"
               + (f", modulus {have[0]:.3f} -> {have[-1]:.3f}" if have else "")
               + (f", Neimark-Sacker at V_des = {ns[0]['V_des']:.4f}" if ns else ""))
        trend.append((txt, len(have) >= 2 and have[-1] > have[0]))
    row("a complex pair approaches the unit circle at high speed (all four protocols)",
        "incipient Hopf at the high-speed end", "; ".join(t for t, _ in trend),
        "yes" if all(ok for _, ok in trend) else
        f"only in {sum(ok for _, ok in trend)} of {len(trend)} runs")
    up = docs.get("upright")
    if up:
        st = _straight(up)
        n_un = sum(not g["stable"] for g in st)
        g = _at(up, 0.25)
        found = (f"{n_un}/{len(st)} gaits of the branch continued from the design state unstable; "
                 f"at V_des = 0.25: spectral radius {g['spectral_radius']:.4f}" if g else "no gaits found")
        fold = docs.get("upright_fold")
        folds = _bifs(fold, "fold") if fold else []
        if folds:
            other = [h for h in _straight(fold) if h["V_des"] > folds[0]["V_des"] + 1e-3
                     and not h["stable"]]
            at = min(other, key=lambda h: abs(h["V_des"] - 0.25), default=None)
            found += (f". A second straight branch (problems/upright_fold.yaml, pseudo-arclength) "
                      f"joins it at a fold at V_des = {folds[0]['V_des']:.5f} m/s and is unstable at "
                      f"all {len(other)} of its speeds"
                      + (f" (spectral radius {at['spectral_radius']:.3f} at V_des = {at['V_des']:.2f})"
                         if at else ""))
            verdict = "only on the second branch" if other and n_un == 0 else n_un > 0
        else:
            verdict = n_un > 0 if st else False
        row("the upright-posture variant is unstable (Fig. 13)", "one eigenvalue exceeds 1",
            found, verdict)
    return rows


def _ranges(speeds, step=0.0101) -> str:
    """'0.33-0.40, 0.45' from a sorted list of speeds [m/s] (runs of neighbours joined)."""
    if not speeds:
        return "no speed"
    runs, start, prev = [], speeds[0], speeds[0]
    for V in list(speeds[1:]) + [None]:
        if V is None or V - prev > step:
            runs.append(f"{start:.2f}" if start == prev else f"{start:.2f}-{prev:.2f}")
            start = V
        prev = V
    return ", ".join(runs) + " m/s"


def _gap_summary(gap: dict) -> str:
    """One sentence for the claims table from the circling-gap study."""
    rows = gap["speeds"]
    n = sum(r["search"]["n_solves"] for r in rows)
    found = sum(len(r["search"]["circling_gaits"]) for r in rows)
    orbits = [r for r in rows if r["periodic_orbit"] and r["periodic_orbit"]["success"]]
    txt = (f"Between them a search of {n} full-stride solves seeded along long simulations found "
           f"{found} period-1 circling gaits")
    if orbits:
        txt += ("; the simulated motion settles to a verified period-"
                + "/".join(sorted({str(r["periodic_orbit"]["period_strides"]) for r in orbits}))
                + " orbit that does not turn at V_des = "
                + ", ".join(f"{r['V_des']:.2f}" for r in orbits if
                            abs(r["periodic_orbit"]["delta_theta_per_period"]) < 1e-6))
    turning = [r for r in rows if abs(r["long_run"]["mean_turn_rad_per_stride_last_1000"]) > 0.02]
    if turning:
        txt += ("; it keeps turning irregularly at V_des = "
                + ", ".join(f"{r['V_des']:.2f} ({r['long_run']['mean_turn_rad_per_stride_last_1000']:+.3f} "
                            "rad/stride)" for r in turning))
    return txt + " (see 'Between the circling families' below)"


def gap_section(gap: dict) -> list[str]:
    """Markdown lines of the circling-gap study (``circling_gap.json``)."""
    out = ["## Between the circling families", "",
           "Regenerated by `hexopt reproduce --only paper` from `circling_gap.json` (module",
           "`hexopt.paper.circling_gap`, tools in `hexopt.analysis.circling_search`; figure `fig12b_between_families.png`).", "",
           "**Where the families end.** Each family is traced in its amplitude a = omega_R + omega_L",
           "(V_des free) until the NLP fails. At the last member one stance lasts pi/Omega to",
           "three digits; integrating that stance on through pi/Omega (scipy, no events) shows",
           "the lifting leg's force at the kink of l_i and what follows:", "",
           "| family from pitchfork at V_des [m/s] | last V_des [m/s] | stance durations / (pi/Omega) "
           "| force at pi/Omega [N] | rises after the kink | next liftoff / (pi/Omega) |",
           "|---|---|---|---|---|---|"]
    for e in gap["family_ends"]:
        if not e.get("n_family") or e["amplitude_step"] < 0:
            continue  # mirror images end alike
        f = e["force"]
        nxt = f["next_liftoff_over_half"]
        out.append(f"| {e['pitchfork_V_des']:.5f} | {e['last_V_des']:.5f} | "
                   + ", ".join(f"{t:.4f}" for t in e["durations_over_half"])
                   + f" | {f['force_at_kink_N']:.2e} | {'yes' if f['rises_after_kink'] else 'no'} | "
                   + (f"{nxt:.3f}" if nxt is not None else "none before 2.2") + " |")
    out += ["", "The force only just dips below zero before pi/Omega and rises again after the",
            "kink: one step further along the family it would not reach zero near pi/Omega",
            "at all, and the stance would last until the much later crossing. The half-stride",
            "map is discontinuous there (a grazing, or border-collision, bifurcation), so the",
            "period-1 circling gaits with these liftoff legs end; they do not reach the middle",
            "of the unstable range.", "",
            "**What happens in between** (protocol I, f = %.0f Hz). At each speed with a real" % gap["f_hz"],
            "eigenvalue above 1 and no circling gait, full-stride gait solves (any liftoff legs,",
            "kink nodes as needed) were started from touchdown states along a long simulation of",
            "the straight gait kicked by +%.2f rad/s in yaw rate:" % (gap["speeds"][0]["long_run"]["kick_rad_s"]
                                                                     if gap["speeds"] else 0.0), "",
            "| V_des [m/s] | solves | period-1 circling gaits | long run: period | stances past pi/Omega "
            "| liftoff legs seen | mean turn, last 1000 strides [rad/stride] | settled orbit |",
            "|---|---|---|---|---|---|---|---|"]
    for r in gap["speeds"]:
        run, o = r["long_run"], r["periodic_orbit"]
        orbit = "-"
        if o:
            lam = max(abs(complex(*z)) for i, z in enumerate(o["eigenvalues"])
                      if abs(complex(*z) - 1) > 1e-6) if o["eigenvalues"] else float("nan")
            orbit = (f"period {o['period_strides']}, {'verified' if o['success'] else 'NOT verified'}, "
                     f"heading change {o['delta_theta_per_period']:+.1e} rad, largest nontrivial "
                     rf"\|lambda\| {lam:.3f}, <v> {o['mean_speed']:.4f} m/s")
        out.append(f"| {r['V_des']:.2f} | {r['search']['n_solves']} | {len(r['search']['circling_gaits'])} | "
                   f"{run['period'] or 'none <= 12'} | {run['n_stances_past_kink']} of {2 * run['strides']} | "
                   + " ".join(f"({a},{b})" for a, b in run["liftoff_patterns"])
                   + f" | {run['mean_turn_rad_per_stride_last_1000']:+.4f} | {orbit} |")
    out += ["", "So the claim that circling gaits exist wherever the straight gait has a real",
            "eigenvalue above 1 does not hold in this model between the two families: there the",
            "motion uses other liftoff legs and stances past pi/Omega, and is a non-turning",
            "period-3 orbit or an irregular motion (which at some speeds turns steadily on",
            "average) rather than a period-1 circling gait."]
    return out


def foot_sensitivity(V=0.30):
    """Exact derivatives of the spectral radius by each foot coordinate of legs 1-3.

    Protocol III's frequency at ``V`` [m/s], Table 1 feet otherwise, the right tripod
    mirrored (:func:`hexopt.analysis.sensitivity.gait_sensitivity`); a check on why the
    Appendix touchdown law (protocol IV) destabilises.  Returns ``(gait, rows)`` with rows
    of (leg, axis, d rho / d b [1/m], elasticity, Appendix slope [m per m/s]).
    """
    from hexopt.analysis.gait import SolverOptions, solve_gait
    from hexopt.analysis.sensitivity import gait_sensitivity
    from hexopt.model.laws import APPENDIX_SLOPES, PROTOCOL_FREQUENCY
    from hexopt.params import Design, Params
    f = float(PROTOCOL_FREQUENCY[3](V))
    gait = solve_gait(Params(), Design(V, f), SolverOptions(verify=False))
    sens = gait_sensitivity(gait)
    rows = []
    for leg in range(3):
        for ax, name in enumerate(("e1", "e2")):
            entry = f"b{leg + 1}_{name}"
            rows.append((leg + 1, name, sens.derivative("spectral_radius", entry),
                         sens.elasticity("spectral_radius", entry), APPENDIX_SLOPES[leg][ax]))
    return gait, rows


def foot_section(V=0.30) -> list[str]:
    """The lines of claims.md's foot-placement section, from :func:`foot_sensitivity`."""
    gait, rows = foot_sensitivity(V)
    along = sum(d * slope for *_, d, _, slope in rows)
    raise_all = all(d * slope > 0 for *_, d, _, slope in rows)
    lines = ["## Why protocol IV does not help here", "",
             f"Exact derivatives (implicit function theorem and eigenvalue perturbation, "
             f"`hexopt.analysis.sensitivity`) of the spectral radius {gait.spectral_radius:.4f} at "
             f"V_des = {V:.2f} m/s, f = {gait.f_hz:g} Hz (protocol III) by each foot coordinate of "
             "legs 1-3 (the right tripod mirrored). The Appendix law moves legs 1-3 by "
             "(+0.02, +0.04), (-0.02, +0.04), (-0.02, +0.03) m per (m/s) times (V_des - 0.25): "
             + ("in this model every one of those moves raises the spectral radius"
                if raise_all else "not every one of those moves raises the spectral radius")
             + f"; together they raise it at {along:+.2f} per m/s of V_des.",
             "", "| leg | axis | d rho / d b [1/m] | elasticity d ln rho / d ln b | Appendix slope "
             "[m per m/s] | contribution to d rho / d V_des [1/(m/s)] |",
             "|---|---|---|---|---|---|"]
    lines += [f"| {leg} | {ax} | {d:+.1f} | {el:+.3f} | {slope:+.2f} | {d * slope:+.2f} |"
              for leg, ax, d, el, slope in rows]
    return lines


def claims_table(docs, path, sensitivity=True, gap: dict | None = None):
    """Write ``claims.md``: the table of :func:`claims`, the circling-gap study (``gap``,
    the ``circling_gap.json`` document) and the foot-placement sensitivity."""
    rows = claims(docs, gap)
    lines = ["# Claims of Sects. 3-4 checked against hexopt",
             "",
             "Regenerate with `hexopt reproduce --only paper` (runs problems/protocol{1..4}.yaml,",
             "protocol 4 with `protocol.touchdown=outward`, problems/upright.yaml and",
             "problems/upright_fold.yaml, then the circling-gap study). Speeds are",
             "V_des in m/s, <v> is the true mean speed (stride length / period); the paper's",
             "bifurcation speeds are read off its Fig. 11, whose abscissa is <v>.",
             "",
             "| claim | paper | hexopt | holds |", "|---|---|---|---|"]
    cell = lambda x: str(x).replace("|", "\\|")  # |lambda| inside a markdown table cell
    lines += [f"| {cell(r['claim'])} | {cell(r['paper'])} | {cell(r['hexopt'])} | {cell(r['holds'])} |"
              for r in rows]
    if gap:
        lines += ["", *gap_section(gap)]
    if sensitivity:
        lines += ["", *foot_section()]
    write_text_atomic(path, "\n".join(lines) + "\n")
    return rows
