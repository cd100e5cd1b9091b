"""``hexopt reproduce``: regenerate every figure and table in ``results/``.

Each part is independent; a part that fails is reported and the others still run.
``results/README.md`` is rewritten as the index, each entry with the command that made it.
"""

from __future__ import annotations

import importlib
import json
import time
import traceback
from pathlib import Path

from hexopt.results.io import write_json_atomic, write_text_atomic

#: part -> (module, function, what it makes)
PARTS = {
    "simulation": ("hexopt.paper.simulation_figures", "paper_figures",
                   "Figs. 5, 6, 7, 9, 10 (design path, inputs, steady gait, perturbation recovery), simulation_facts.json"),
    "paper": ("hexopt.paper.runs", None,
              "protocol1-4, protocol4_outward, upright, upright_fold solution folders; Figs. 11, 12, "
              "12b, 13; circling_gap.json; claims.md"),
    "region": ("hexopt.paper.region", "run_region",
               "Fig. 14 stability region in the (V_des, f) plane, region.json"),
    "sect43": ("hexopt.paper.sect43", "run_sect43",
               "Fig. 15 moments and the Sect. 4.3 design study, sect43_report.md"),
    "basins": ("hexopt.paper.basins", "run_basins",
               "basins of attraction along protocol I and at the preferred gait (with its "
               "exact sensitivities): basins.md, fig_basins_protocol1.png, the basins_protocol1 "
               "and basin_preferred solution folders"),
    "optimal_control": ("hexopt.paper.optimal_control", "run_optimal_control",
                        "free l_i, d_i actuation: moment-margin Pareto fronts at 10 % and 25 % "
                        "force bands, feet-only against free, work, gain at 5 %, "
                        "optimal_control.md"),
    "animations": ("hexopt.paper.animations", "paper_animations",
                   "anim_*.gif stride animations (preferred gait, its recovery from a perturbation, "
                   "a circling pair, the period-3 orbit, the max_margin and optimal-control optima beside "
                   "the paper's design), each with a JSON sidecar; needs the paper part's solutions"),
}


def _paper(out, workers, progress):
    from hexopt.paper.circling_gap import run_circling_gap
    from hexopt.paper.runs import claims_table, figures, run_all
    docs = run_all(out, progress=progress, workers=workers)
    figures(docs, out)
    gap = run_circling_gap(out, docs["protocol1"], workers=workers, progress=progress) \
        if "protocol1" in docs else None
    claims_table(docs, Path(out) / "claims.md", gap=gap)


def _previous_parts(out: Path) -> dict:
    """The parts of an earlier ``reproduce.json`` in ``out`` (none if absent or unreadable)."""
    try:
        parts = json.loads((out / "reproduce.json").read_text(encoding="utf-8"))["parts"]
    except (OSError, ValueError, KeyError, TypeError):
        return {}
    return {k: v for k, v in parts.items() if k in PARTS and isinstance(v, dict)}


def run_reproduce(out_dir="results", only=None, workers=1, progress=True) -> dict:
    """Run the parts named in ``only`` (default: all) into ``out_dir``.

    ``workers`` processes share the independent pieces of each part (the paper's runs, the
    circling-gap speeds, the region's columns, the Sect. 4.3 tasks, the basins' rays and
    slices, the optimal-control solves, the animations); each piece runs as it would alone,
    so the results do not depend on ``workers``.

    Returns
    -------
    dict
        ``parts`` (per part run: status, time_s [s], message, workers), ``summary``
        (n_points = parts run, n_failed), ``time_s`` [s] and ``workers``.  Written to
        ``out_dir/reproduce.json`` with the parts of its earlier record that did not run
        now, and ``ran`` (the parts of this run).
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    names = list(only) if only else list(PARTS)
    unknown = [n for n in names if n not in PARTS]
    if unknown:
        raise ValueError(f"unknown part(s) {unknown}; choose from {list(PARTS)}")
    report, t0 = {}, time.perf_counter()
    for name in names:
        module, func, _ = PARTS[name]
        t = time.perf_counter()
        try:
            # each part writes its own files; the report keeps its status and time
            if name == "paper":
                _paper(out, workers, progress)
            else:
                fn = getattr(importlib.import_module(module), func)
                kwargs = {"region": {"workers": workers, "progress": progress},
                          "sect43": {"progress": progress, "workers": workers},
                          "basins": {"progress": progress, "workers": workers},
                          "optimal_control": {"progress": progress, "workers": workers},
                          "animations": {"workers": workers}}.get(name, {})
                fn(out, **kwargs)
            report[name] = {"status": "ok", "time_s": time.perf_counter() - t, "message": ""}
        except Exception as exc:  # report and go on: nothing else is lost
            report[name] = {"status": "failed", "time_s": time.perf_counter() - t,
                            "message": f"{type(exc).__name__}: {exc}",
                            "traceback": traceback.format_exc(limit=5)}
    failed = sum(r["status"] != "ok" for r in report.values())
    for r in report.values():
        r["workers"] = workers
    doc = {"parts": report, "summary": {"n_points": len(report), "n_failed": failed},
           "time_s": time.perf_counter() - t0, "workers": workers,
           "units": {"time_s": "s (wall)"}}
    # the file keeps the last record of every part: --only PART replaces that part's
    write_json_atomic(out / "reproduce.json", {**doc, "parts": {**_previous_parts(out),
                                                                **report}, "ran": names})
    write_index(out)
    return doc


INDEX_HEAD = """# results/

Everything here is regenerated from `problems/` by `hexopt reproduce` (all parts) or
`hexopt reproduce --only PART`. Units are SI (m, s, rad, N, N m, kg). Numbers that differ
from the paper are discussed in `claims.md` and `sect43_report.md`.

| file | what | command |
|---|---|---|
"""


#: file prefix -> (part that makes it, what it is)
FILES = {
    "reproduce": (None, "the last `hexopt reproduce` run: each part's status and wall time [s], "
                        "the number of workers"),
    "fig05": ("simulation", "Fig. 5: design COM path of eq. (9) over one stride"),
    "fig06": ("simulation", "Fig. 6: inputs d_i(t), l_i(t) of legs 1-3 at V_pref, Omega = 20 pi, k = 1 N/m"),
    "fig07": ("simulation", "Fig. 7: steady gait at V_pref (velocities, yaw, COM path, body-frame velocities)"),
    "fig09": ("simulation", "Fig. 9: recovery after doubling theta at a touchdown"),
    "fig10": ("simulation", "Fig. 10: recovery after doubling xdot at a touchdown"),
    "simulation_facts": ("simulation", "first liftoff from the design state, d_i ranges, mean l_i"),
    "fig11": ("paper", "Fig. 11: protocols I-IV (frequency law, delta and |lambda| against <v>)"),
    "fig12": ("paper", "Fig. 12: the two mirror-image circling gaits of protocol I, simulated"),
    "fig12b": ("paper", "Fig. 12b: between the circling families (long-run heading; the liftoff force "
                        "grazing zero at the kink where the families end)"),
    "circling_gap": ("paper", "search for circling gaits between protocol I's families, long runs, "
                              "the period-3 orbit (units inside)"),
    "fig13": ("paper", "Fig. 13: upright-posture variant (both straight branches through the fold; COM moment and yaw over a stride)"),
    "claims": ("paper", "each claim of Sects. 3-4: the paper, hexopt's number, whether it holds"),
    "fig14": ("region", "Fig. 14: stability region in the (V_des, f) plane with the protocols"),
    "region": ("region", "Fig. 14 data: spectral radii, Brent-located boundaries per column, and the "
                         "boundary curves continued in (V_des, f) (continued_curves)"),
    "fig15": ("sect43", "Fig. 15: leg moments about the COM and the coxa-femur joints"),
    "fig_oc": ("optimal_control", "optimal control of the actuation: Pareto fronts, work, "
                                  "optimal schedules (see optimal_control.md)"),
    "optimal_control": ("optimal_control", "free-actuation study (issue 12): report and data"),
    "fig_sect43": ("sect43", "Sect. 4.3 study figure (see sect43_report.md)"),
    "sect43": ("sect43", "Sect. 4.3 study: d-shifts, min-moment and max-margin designs, Pareto front"),
    "basins": ("basins", "basin extents along protocol I and at the preferred gait, against the "
                         "eigenvalues"),
    "fig_basins": ("basins", "largest kicks of v, delta, omega that return, along protocol I"),
    "anim_preferred": ("animations", "animation of the preferred gait (3 strides, real time slowed 20x)"),
    "anim_perturb": ("animations", "recovery of the preferred gait after theta is doubled (Fig. 9)"),
    "anim_circling": ("animations", "the two mirror-image circling gaits at 0.35 m/s, side by side"),
    "anim_orbit3": ("animations", "the period-3 orbit of protocol I at 0.16 m/s"),
    "anim_max_margin": ("animations", "the max_margin optimum beside the paper's design at 0.25 m/s"),
    "anim_max_margin_vs_paper_perturbed": ("animations", "the same two designs after xdot is doubled "
                                                         "at a touchdown (Fig. 10)"),
    "anim_oc_max_margin": ("animations", "the optimal-control optimum (oc_max_margin: free l_i, d_i) "
                                         "beside the paper's design at 0.25 m/s"),
}


def write_index(out):
    """Write ``out/README.md`` listing the files present and the command for each."""
    out = Path(out)
    rows = []
    for f in sorted(out.iterdir()):
        if f.name == "README.md" or f.name.startswith("."):
            continue
        hit = max((k for k in FILES if f.name.startswith(k)), key=len, default=None)
        if f.is_dir() and (f / "solution.json").exists():
            what = f"solution.json, schedules (csv/json/mat) and branch figure of `{f.name}`"
            cmd = f"`hexopt solve problems/{f.name}.yaml`" if f.name != "protocol4_outward" \
                else "`hexopt solve problems/protocol4.yaml --set name=protocol4_outward --set protocol.touchdown=outward`"
        elif hit is None:
            continue
        else:
            part, what = FILES[hit]
            cmd = "`hexopt reproduce`" if part is None else f"`hexopt reproduce --only {part}`"
        rows.append(f"| `{f.name}` | {what} | {cmd} |")
    write_text_atomic(out / "README.md", INDEX_HEAD + "\n".join(rows) + "\n")
