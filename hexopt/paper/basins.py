"""Basins of attraction along protocol I and at the preferred gait: ``results/basins.md``.

Solves ``problems/basins_protocol1.yaml`` (basin extents at stable speeds of protocol I)
and ``problems/basin_preferred.yaml`` (extents, two slices and the sensitivities at
0.25 m/s) with ``hexopt solve``'s pipeline, then writes ``basins.md`` (tables, the
comparison with the eigenvalues) and ``fig_basins_protocol1.png``.

The finite-time basin of docs/design.md ("Basins of attraction") is bounded by the decay
rate: a kick of scaled size e is back within tol after about log(tol/e)/log(rho) strides,
so within N strides no kick larger than about tol / rho^N can return.  The table lists that
bound next to the measured extents.
"""

from __future__ import annotations

from pathlib import Path
from typing import NamedTuple

from hexopt.results.io import read_json, write_text_atomic

ROOT = Path(__file__).resolve().parents[2]
PROBLEMS = ("basins_protocol1", "basin_preferred")
COORDS = (("v", "m/s"), ("delta", "rad"), ("omega", "rad/s"))


class _Speed(NamedTuple):
    """One speed of the study: spectral radius, smallest scaled basin extent, V_des [m/s]."""

    rho: float
    extent: float
    V_des: float


def run_basins(out_dir="results", progress=True, workers=1) -> dict:
    """Solve both basin problems into ``out_dir`` and write ``basins.md`` and the figure.

    ``workers`` processes share the basins' rays and slices; each sweep stays one
    continuation, so the numbers do not depend on ``workers``.
    """
    from hexopt.app.problem import load_problem
    from hexopt.app.runner import run_solve
    out = Path(out_dir)
    docs = {}
    for name in PROBLEMS:
        problem = load_problem(ROOT / "problems" / f"{name}.yaml")
        docs[name] = run_solve(problem, out / name, progress=progress, workers=workers,
                               split_sweep=False)
    write_basins(docs, out)
    return {"speeds": len(_rows(docs["basins_protocol1"]))}


def load_docs(out_dir="results") -> dict:
    return {n: read_json(Path(out_dir) / n / "solution.json") for n in PROBLEMS}


def _rows(doc):
    return [g for g in doc["gaits"] if g.get("basin") is not None]


def _fmt(x, top):
    return f">= {top:.3g}" if x is None else f"{x:+.4g}"


def _scaled_min(g) -> float:
    """Smallest extent over coordinates and signs, scaled as the return criterion."""
    b, vals = g["basin"], []
    for c, _ in COORDS:
        scale = b["scales"][c]
        for sign in ("minus", "plus"):
            x = b["extents"][c][sign]
            vals.append(b["max_kick"][c] / scale if x is None else abs(x) / scale)
    return min(vals)


def _bound(g) -> float:
    """tol / rho^N, the largest scaled kick the linear decay brings back within N strides."""
    b = g["basin"]
    rho = g["spectral_radius"]
    return b["tolerance"] / rho ** b["strides"] if rho < 1 else b["tolerance"]


def basin_lines(docs) -> list[str]:
    """The text of ``basins.md``."""
    rows = _rows(docs["basins_protocol1"])
    pref = _rows(docs["basin_preferred"])
    spec = rows[0]["basin"] if rows else (pref[0]["basin"] if pref else None)
    lines = ["# Basins of attraction", "",
             "Regenerate with `hexopt reproduce --only basins` (problems/basins_protocol1.yaml and "
             "problems/basin_preferred.yaml; method in docs/design.md, \"Basins of attraction\").",
             ""]
    if spec:
        lines += [f"A kick of one touchdown coordinate returns when the gait is back within "
                  f"{spec['tolerance']:g} (max of |v - v*| / v*, |delta - delta*| / 1 rad, "
                  f"|omega - omega*| / 1 rad/s) in at most {spec['strides']} strides. Extents are "
                  "the first boundary along each ray (16 kicks, then bisection); `>= X`: every "
                  "kick up to the largest searched, X, returns. A negative v kick cannot exceed "
                  "v* (the speed must stay positive). A kick fails when it is not back within "
                  "N strides, when a stance finds no liftoff within two half periods pi/Omega "
                  "(the simulator's stance limit: the model has no gait there), or when the "
                  "speed leaves (0, 10 v*).", ""]
    for g in pref:
        b = g["basin"]
        lines += [f"## The preferred gait (V_des = {g['V_des']:g} m/s, f = {g['f_hz']:g} Hz)", "",
                  f"Spectral radius {g['spectral_radius']:.4f}, v* = {g['fixed_point']['v']:.4f} m/s.", "",
                  "| coordinate | largest negative kick | largest positive kick |", "|---|---|---|"]
        for c, unit in COORDS:
            e, top = b["extents"][c], b["max_kick"][c]
            lines.append(f"| {c} [{unit}] | {_fmt(e['minus'], -top)} | {_fmt(e['plus'], top)} |")
        sens = g.get("sensitivity")
        if sens:
            el = g["sensitivity_details"]["elasticity"]["margin"]
            top = sorted((k for k in el if el[k] is not None), key=lambda k: -abs(el[k]))[:8]
            lines += ["", f"Exact sensitivities of its margin {g['stability_margin']:.4f} "
                      "(`sensitivity` in basin_preferred/solution.json; figure "
                      "basin_preferred/sensitivity.png), by |elasticity|:", "",
                      "| parameter | d margin / d p [1/unit] | elasticity d ln margin / d ln p |",
                      "|---|---|---|"]
            lines += [f"| {k} | {sens['margin'][k]:+.4g} | {el[k]:+.3f} |" for k in top]
        for sl in b["slices"]:
            ret = [x for row in sl["returns"] for x in row]
            lines.append("")
            lines.append(f"Slice {sl['x']} x {sl['y']} ({len(sl['x_values'])} x "
                         f"{len(sl['y_values'])} kicks up to the largest searched): "
                         f"{sum(ret)} of {len(ret)} return "
                         f"({100.0 * sum(ret) / len(ret):.0f} %).")
        lines.append("")
    if rows:
        lines += ["## Along protocol I (f = 10 Hz)", "",
                  "| V_des [m/s] | spectral radius | v- [m/s] | v+ [m/s] | delta- [rad] | "
                  "delta+ [rad] | omega- [rad/s] | omega+ [rad/s] | smallest scaled extent | "
                  "tol / rho^N |", "|---|---|---|---|---|---|---|---|---|---|"]
        for g in rows:
            b = g["basin"]
            cells = []
            for c, _ in COORDS:
                e, top = b["extents"][c], b["max_kick"][c]
                cells += [_fmt(e["minus"], -top), _fmt(e["plus"], top)]
            lines.append(f"| {g['V_des']:.2f} | {g['spectral_radius']:.4f} | " + " | ".join(cells)
                         + f" | {_scaled_min(g):.3g} | {_bound(g):.3g} |")
        lines += ["", *_verdict(rows)]
    return lines


def _verdict(rows) -> list[str]:
    """Whether the basins shrink towards the bifurcations, from the numbers."""
    pairs = sorted(_Speed(g["spectral_radius"], _scaled_min(g), g["V_des"]) for g in rows)
    n = len(pairs)
    # rank correlation of the spectral radius with the smallest extent (Spearman)
    ranks = lambda xs: {x: i for i, x in enumerate(sorted(xs))}
    r_rho = ranks([s.rho for s in pairs])
    r_ext = ranks([s.extent for s in pairs])
    d2 = sum((r_rho[s.rho] - r_ext[s.extent]) ** 2 for s in pairs)
    spearman = 1 - 6 * d2 / (n * (n * n - 1)) if n > 1 else float("nan")
    worst, best = pairs[-1], pairs[0]
    top = max(s.extent for s in pairs)
    widest = ", ".join(f"{s.V_des:.2f}" for s in sorted(pairs, key=lambda s: s.V_des)
                       if s.extent >= top * (1 - 1e-6))
    return [f"Over these {n} speeds the rank correlation of the spectral radius with the smallest "
            f"scaled extent is {spearman:+.2f} (Spearman; -1: the basin shrinks whenever the "
            f"spectral radius grows). The largest spectral radius, {worst.rho:.4f} at V_des = "
            f"{worst.V_des:.2f} m/s, has the smallest scaled extent {worst.extent:.3g}; the smallest, "
            f"{best.rho:.4f} at {best.V_des:.2f} m/s, {best.extent:.3g}; the widest basins ({top:.3g}) are at "
            f"V_des = {widest} m/s, so away from the bifurcations the order is not the "
            "eigenvalues'. Close to a bifurcation the "
            "finite-time extent is capped by tol / rho^N (last column): the decay is too slow to "
            "come back within N strides, although the gait still attracts; away from them the "
            "cap is far above the measured extents, which are then set by the nonlinear "
            "dynamics, not by the decay rate."]


def write_basins(docs, out_dir="results"):
    """``basins.md`` and ``fig_basins_protocol1.png`` from the two solution documents."""
    out = Path(out_dir)
    write_text_atomic(out / "basins.md", "\n".join(basin_lines(docs)) + "\n")
    rows = _rows(docs["basins_protocol1"])
    if rows:
        from hexopt.plots.design import save
        from hexopt.plots.sensitivity import basin_extents
        data = [(g["V_des"], g["basin"]["extents"], g["spectral_radius"], g["basin"]["max_kick"])
                for g in rows]
        save(basin_extents(data, "protocol I: largest kicks that return within "
                           f"{rows[0]['basin']['strides']} strides"),
             out / "fig_basins_protocol1.png")
    return out / "basins.md"


