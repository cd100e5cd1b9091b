"""``hexopt export``: the l_i(t), d_i(t) schedules of a gait as CSV, JSON metadata and MAT.

The files are written by :func:`hexopt.results.io.write_schedules`: ``schedules.csv`` (one header
row naming each column with its unit), ``schedules.json`` (metadata to replay the gait,
see :func:`hexopt.analysis.schedules.schedules`) and ``schedules.mat`` (the same columns
plus the metadata as JSON text).
"""

from __future__ import annotations

from pathlib import Path

from hexopt.analysis.gait import solve_gait
from hexopt.analysis.schedules import schedules
from hexopt.results.io import point_key, write_json_atomic, write_schedules
from hexopt.params import V_PREF
from hexopt.app.runner import solver_options


def export_gait(gait, out_dir, samples_per_stance: int = 100) -> dict:
    """Write the schedules of ``gait`` to ``out_dir``; returns the paths by kind."""
    table, meta = schedules(gait, samples_per_stance)
    return write_schedules(Path(out_dir), table, meta)


def run_export(problem, out_dir) -> dict:
    """Solve the gaits of ``problem`` and write their schedules.

    The gait at the speed nearest V_pref goes to ``out_dir``; with several speeds every
    gait also goes to ``out_dir/speeds/<V=...>/``.  Speeds are solved in order, each
    warm-started from its neighbour.

    Returns
    -------
    dict
        ``exports`` (per speed: ``V_des``, ``f_hz``, ``success``, ``status`` (a
        :class:`~hexopt.results.records.GaitStatus` value), ``message``, ``dir``) and
        ``summary`` (``n_points``, ``n_failed``, ``failed_points``) and ``files`` (every
        file written, relative to ``out_dir``, ``export.json`` included), also written to
        ``out_dir/export.json``.
    """
    out = Path(out_dir)
    params, opts = problem.params(), solver_options(problem)
    designs = problem.designs()
    ref = min(range(len(designs)), key=lambda k: abs(designs[k].V_des - V_PREF))
    order = list(range(ref, len(designs))) + list(range(ref - 1, -1, -1))
    gaits, prev = {}, None
    for k in order:
        if k == ref - 1:
            prev = gaits[ref]
        g = solve_gait(params, designs[k], opts, guess=prev)
        gaits[k] = g
        prev = g if g.success else prev
    rows, failed, files = [], [], []

    def write(g, directory):
        for path in export_gait(g, directory).values():
            files.append(Path(path).relative_to(out).as_posix())

    for k, d in enumerate(designs):
        g = gaits[k]
        row = {"V_des": d.V_des, "f_hz": d.f_hz, "success": g.success,
               "status": g.status.value, "message": g.message}
        if g.success:
            if k == ref:
                write(g, out)
                row["dir"] = str(out)
            if len(designs) > 1:
                sub = out / "speeds" / point_key(V=d.V_des)
                write(g, sub)
                row.setdefault("dir", str(sub))
        else:
            failed.append({"V_des": d.V_des, "f_hz": d.f_hz, "message": g.message})
        rows.append(row)
    doc = {"problem": problem.name, "exports": rows,
           "summary": {"n_points": len(designs), "n_failed": len(failed), "failed_points": failed},
           "files": sorted(files) + ["export.json"]}
    write_json_atomic(out / "export.json", doc)
    return doc
