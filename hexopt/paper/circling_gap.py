"""What the model does between the two circling families of protocol I.

Issue 4 asks for circling gaits at every speed where the straight gait has a real
eigenvalue above 1.  Both families born at protocol I's pitchforks end before they meet
(:func:`hexopt.analysis.bifurcation.circling_family_law`), so this study looks at the speeds in
between in three independent ways (the tools of :mod:`hexopt.analysis.circling_search`)
and writes what it finds:

1. **Family ends.**  At the last member of each family one stance lasts pi/Omega to
   3 digits.  The lifting leg's force is integrated on past pi/Omega (scipy, not the
   transcription): it reaches zero there and rises again after the kink of l_i(t), so the
   liftoff time jumps from pi/Omega to a much later crossing.  The half-stride map is
   discontinuous there (a grazing, or border-collision, bifurcation) and the period-1
   circling orbit cannot be continued.
2. **Seeded search.**  Full-stride gait solves (any liftoff legs, kink nodes as the seed
   needs) started from touchdown states along a long simulation; every verified
   asymmetric gait found is reported.
3. **Long-run simulation.**  The straight gait is kicked (+0.05 rad/s in yaw rate) and run
   for many strides with the event-detecting simulator; the liftoff legs, stances past the
   kink and the heading history say what the motion settles to.  Where it settles to a
   period-k orbit (k <= 12), that orbit is solved exactly by multiple shooting over its 2k
   stances and verified (:mod:`hexopt.analysis.multistride`).

Writes ``circling_gap.json`` and ``fig12b_between_families.png``.
"""

from __future__ import annotations

import time
from pathlib import Path

from hexopt.results.records import BifurcationKind
from hexopt.analysis.circling_search import (KICK, family_end, kicked_run, seeded_search,
                                             settled_orbit, unstable_without_circling)
from hexopt.analysis.gait import SolverOptions, solve_gait
from hexopt.params import Design, Params


def circling_gap(params: Params, f_hz: float, pitchforks, speeds, *, strides: int = 5000,
                 n_seeds: int = 6, options: SolverOptions | None = None, workers: int = 1,
                 progress: bool = False) -> dict:
    """The three checks of the module docstring for protocol I (f fixed at ``f_hz``).

    Parameters
    ----------
    pitchforks : sequence of Gait
        Straight gaits at the two pitchforks (the families start there).
    speeds : sequence of float
        V_des [m/s] between the families to search and simulate.
    strides : int
        Length of each long run.
    n_seeds : int
        Seeds of the search per speed, and as many again from strides with a stance past
        the kink.
    options : SolverOptions, optional
        Settings of the search solves (default: full formulation, at most 60 Ipopt
        iterations: a seed far from any gait is given up early).
    workers : int
        Processes for the speeds (each speed is independent: the same rows as in one
        process).
    progress : bool
        A progress bar over the speeds.
    """
    from hexopt.app.parallel import map_all
    opts = options or SolverOptions(formulation="full", max_iter=60)
    t0 = time.perf_counter()
    lo = min(g.design.V_des for g in pitchforks) - 0.05
    hi = max(g.design.V_des for g in pitchforks) + 0.05
    ends = [dict(family_end(g, (lo, hi), da), pitchfork_V_des=g.design.V_des)
            for g in pitchforks for da in (0.05, -0.05)]
    items = [(params, float(f_hz), float(V), strides, n_seeds, opts) for V in speeds]
    out = map_all(_gap_row, items, keys=[f"V_des {V:.12g}" for V in speeds], what="circling gap",
                  workers=workers, progress=progress, desc="circling gap speeds")
    rows = [o["row"] for o in out]
    return {"f_hz": f_hz, "family_ends": ends, "speeds": rows, "time_s": time.perf_counter() - t0}


def _gap_row(item) -> dict:
    """The checks 2-3 at one speed (a picklable point of :func:`circling_gap`)."""
    params, f_hz, V, strides, n_seeds, opts = item
    design = Design(V, f_hz)
    straight = solve_gait(params, design)
    run = kicked_run(params, design, straight.fixed_point, strides)
    search = seeded_search(params, design, run, n_seeds, opts)
    orbit = settled_orbit(params, design, run, opts) if run["period"] else None
    lam = straight.spectrum.nontrivial
    return {"status": "ok", "row": {"V_des": V, "straight_eigenvalues": [[z.real, z.imag] for z in lam],
                                    "search": search, "run": run, "orbit": orbit}}


def _summary(res: dict) -> dict:
    """JSON-able document: the long-run arrays are reduced to what the figure needs."""
    out = {k: v for k, v in res.items() if k != "speeds"}
    out["units"] = {"V_des": "m/s", "f_hz": "Hz", "force_N": "N", "theta_rad": "rad",
                    "durations_over_half": "stance duration / (pi/Omega)"}
    out["speeds"] = []
    for row in res["speeds"]:
        run = row["run"]
        out["speeds"].append({
            "V_des": row["V_des"], "straight_eigenvalues": row["straight_eigenvalues"],
            "search": row["search"], "periodic_orbit": row["orbit"],
            "long_run": {"strides": run["strides"], "period": run["period"], "kick_rad_s": KICK,
                         "n_stances_past_kink": run["n_past_kink"],
                         "liftoff_patterns": [list(p) for p in run["liftoff_patterns"]],
                         "theta_range_rad": [float(run["theta_rad"].min()), float(run["theta_rad"].max())],
                         "max_abs_turn_rate_rad_per_stride": run["max_abs_turn_rate_rad_per_stride"],
                         "mean_turn_rad_per_stride_last_1000": run["mean_turn_rad_per_stride"],
                         "theta_rad": run["theta_rad"].tolist(),
                         "max_duration_over_half": float(run["durations_over_half"].max())}})
    return out


def speeds_without_circling(doc: dict) -> tuple[list, list]:
    """V_des [m/s] of :func:`unstable_without_circling` for the gaits of ``doc``."""
    return tuple([g["V_des"] for g in gs] for gs in unstable_without_circling(doc["gaits"]))


def run_circling_gap(out_dir, protocol1_doc: dict, params: Params | None = None, *,
                     strides: int = 5000, n_seeds: int = 6, workers: int = 1,
                     progress: bool = False) -> dict:
    """Run :func:`circling_gap` on protocol I's result document and write its outputs.

    The speeds are those of ``protocol1_doc`` where the straight gait has a real
    eigenvalue above 1 and no circling gait was found.
    """
    from hexopt.results.io import write_json_atomic
    from hexopt.plots.bifurcation import fig12b

    params = params or Params()
    f_hz = next(g["f_hz"] for g in protocol1_doc["gaits"] if g.get("success"))
    speeds = speeds_without_circling(protocol1_doc)[1]
    # The families are continued from a Gait (its shooting grid and NLP state, which a
    # record does not hold): the straight gait at each pitchfork is solved here, in this
    # process, from the design state, as the study always has.
    pf = [solve_gait(params, Design(b["V_des"], b["f_hz"]))
          for b in protocol1_doc["bifurcations"] if b["type"] == BifurcationKind.PITCHFORK.value]
    res = circling_gap(params, f_hz, pf, speeds, strides=strides, n_seeds=n_seeds,
                       workers=workers, progress=progress)
    doc = _summary(res)
    out = Path(out_dir)
    write_json_atomic(out / "circling_gap.json", doc)
    fig12b(doc, out / "fig12b_between_families.png")
    return doc
