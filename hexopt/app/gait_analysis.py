"""Per-gait analyses of a solve: ``analysis.sensitivity`` and ``analysis.basin``.

:func:`add_gait_analyses` takes the records of a run and returns them with the
``sensitivity`` / ``sensitivity_details`` and ``basin`` entries filled in, and writes the
figures (``sensitivity.png``: ranked margin elasticities of the straight gait nearest
0.25 m/s; ``basin_<V_des>.png``: each basin's slices).  A record read back from disk or
from a worker has no shooting grids, so its gait is re-solved once from itself (Newton,
warm: milliseconds) before it is differentiated or simulated.
"""

from __future__ import annotations

import logging
from dataclasses import replace
from pathlib import Path

from hexopt.analysis.basin import (BasinSpec, assemble, basin_pieces, basin_simulator,
                                   figure_kicks, gait_basin, measure_piece)
from hexopt.analysis.gait import Gait, solve_gait
from hexopt.analysis.sensitivity import gait_sensitivity
from hexopt.app.progress import progress as show_progress
from hexopt.params import V_PREF
from hexopt.results.records import GaitRecord

log = logging.getLogger(__name__)

__all__ = ["add_gait_analyses", "basin_spec"]


def basin_spec(section) -> BasinSpec:
    """The :class:`~hexopt.analysis.basin.BasinSpec` of a problem's ``analysis.basin``."""
    return BasinSpec(strides=section.strides, tolerance=section.tolerance,
                     max_kick={"v": section.max_kick_v_mps, "delta": section.max_kick_delta_rad,
                               "omega": section.max_kick_omega_radps},
                     bisection_steps=section.bisection_steps, grid=section.grid,
                     slices=tuple((s.x, s.y) for s in section.slices))


def _live(g, params, design_at, opts):
    """A Gait with its grids for a Gait or a record (re-solved from itself)."""
    if isinstance(g, Gait) and g.grids:
        return g
    live = solve_gait(params, design_at(g.V_des), replace(opts, verify=False), guess=g,
                      formulation="symmetric" if g.symmetric else "full")
    return live if live.success else None


def _basin_targets(section, records):
    """Indices of the straight gaits whose basin is asked for."""
    straight = [i for i, r in enumerate(records) if r.success and r.symmetric]
    if not straight:
        return []
    if section.speeds_mps is None:
        return [min(straight, key=lambda i: abs(records[i].V_des - V_PREF))]
    out = []
    for V in section.speeds_mps:
        near = [i for i in straight if abs(records[i].V_des - V) < 1e-9]
        out += near[:1]
    return out


def add_gait_analyses(problem, params, design_at, records, gaits, opts, out_dir,
                      progress=True, workers=1) -> tuple[list, list]:
    """``records`` with the analyses the problem asks for, and the figures to draw.

    Parameters
    ----------
    problem : Problem
    params : Params
    design_at : callable
        V_des -> Design of the problem's laws.
    records : list of GaitRecord
        Every gait of the run (straight, then circling).
    gaits : list of Gait or GaitRecord
        The straight gaits as the sweep returned them (Gait objects reuse their grids).
    opts : SolverOptions
    out_dir : Path
    progress : bool
    workers : int
        Processes for the basins: their rays and slices (:func:`~hexopt.analysis.basin.
        basin_pieces`) are independent simulations, so the basins are the same as in one
        process.

    Returns
    -------
    records : list of GaitRecord
    figures : list of callables
        Each writes one figure into ``out_dir`` (called after solution.json is written, so
        that a figure never costs the results); empty with ``output.figures`` false.
    """
    an = problem.analysis
    jobs = []
    if not an.sensitivity and an.basin is None:
        return records, jobs
    records = list(records)
    source = list(gaits) + records[len(gaits):]
    figures = problem.output.figures
    out_dir = Path(out_dir)
    if an.sensitivity:
        todo = [i for i, r in enumerate(records) if r.success]
        sens_of = {}
        for i in show_progress(todo, desc="sensitivities", enabled=progress):
            live = _live(source[i], params, design_at, opts)
            if live is None:
                log.warning("V_des = %g: the gait did not re-solve; no sensitivity", records[i].V_des)
                continue
            try:
                s = gait_sensitivity(live)
            except ValueError as exc:
                log.warning("V_des = %g: %s", records[i].V_des, exc)
                continue
            sens_of[i] = s
            records[i] = replace(records[i], sensitivity=s.contract(),
                                 sensitivity_details=s.details())
        straight = [i for i in sens_of if records[i].symmetric]
        if figures and straight:
            i = min(straight, key=lambda k: abs(records[k].V_des - V_PREF))
            jobs.append(lambda s=sens_of[i], r=records[i]: _sensitivity_figure(s, r, out_dir))
    if an.basin is not None:
        spec = basin_spec(an.basin)
        lives = {i: _live(source[i], params, design_at, opts)
                 for i in _basin_targets(an.basin, records)}
        lives = {i: g for i, g in lives.items() if g is not None}
        for i, basin in _basins(lives, spec, progress, workers).items():
            records[i] = replace(records[i], basin=basin.record())
            if figures:
                jobs.append(lambda b=basin, g=lives[i], r=records[i]: _basin_figure(b, g, r, out_dir))
    return records, jobs


def _basins(lives: dict, spec: BasinSpec, progress: bool, workers: int) -> dict:
    """Index -> :class:`~hexopt.analysis.basin.Basin` of each live gait."""
    if workers <= 1:
        out = {}
        for i, live in lives.items():
            bar = show_progress(total=len(basin_pieces(spec)),
                                desc=f"basin at V_des = {live.design.V_des:g}", enabled=progress)
            out[i] = gait_basin(live, spec, progress=lambda done, total: bar.update(done - bar.n))
            bar.close()
        return out
    from hexopt.app.parallel import map_all
    pieces = basin_pieces(spec)
    items = [(live.params, live.design, [float(v) for v in live.fixed_point], spec, piece)
             for live in lives.values() for piece in pieces]
    keys = [f"gait {k} (V_des {live.design.V_des:g}) {' '.join(map(str, piece))}"
            for k, live in enumerate(lives.values()) for piece in pieces]
    res = map_all(_basin_piece, items, keys=keys, what="basin rays and slices",
                  workers=workers, progress=progress, desc="basin rays and slices")
    out = {}
    for k, (i, live) in enumerate(lives.items()):
        mine = res[k * len(pieces):(k + 1) * len(pieces)]
        out[i] = assemble(spec, live.fixed_point, [r["result"] for r in mine],
                          [r["simulations"] for r in mine])
    return out


#: One simulator per (params, design) in a worker process.
_SIMULATORS: dict = {}


def _basin_piece(item) -> dict:
    """One ray or slice of a basin (a picklable point of :func:`_basins`)."""
    params, design, x_star, spec, piece = item
    key = (repr(params), repr(design))
    if key not in _SIMULATORS:
        _SIMULATORS[key] = basin_simulator(params, design)
    result, n = measure_piece(_SIMULATORS[key], x_star, piece, spec)
    return {"status": "ok", "result": result, "simulations": n}


def _sensitivity_figure(sens, record: GaitRecord, out_dir: Path):
    from hexopt.plots.design import save
    from hexopt.plots.sensitivity import ranked_bars
    save(ranked_bars(sens.ranked("margin"), "margin",
                     f"margin {record.stability_margin:.4f} at V_des = {record.V_des:g} m/s, "
                     f"f = {record.f_hz:g} Hz"), out_dir / "sensitivity.png")


def _basin_figure(basin, gait, record: GaitRecord, out_dir: Path):
    from hexopt.plots.design import save
    from hexopt.plots.sensitivity import basin_slice
    kicks = figure_kicks(gait)
    for k, sl in enumerate(basin.slices):
        marks = []
        for name, kick in kicks.items():
            off = [c for c, v in kick.items() if c not in (sl["x"], sl["y"]) and v != 0.0]
            marks.append((name + (f", {', '.join(off)} projected out" if off else ""),
                          kick[sl["x"]], kick[sl["y"]]))
        name = f"basin_{record.V_des:.4f}" + (f"_{sl['x']}_{sl['y']}" if k else "") + ".png"
        save(basin_slice(sl, marks, f"V_des = {record.V_des:g} m/s: returns within "
                         f"{basin.spec.strides} strides to {basin.spec.tolerance:g}"),
             out_dir / name)

