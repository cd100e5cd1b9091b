"""Solve an actuation problem, export its schedules and re-check them from the files.

:func:`solve_actuation` is the pipeline behind a problem file's ``actuation:`` section:
build the NLP at the paper's gait (:func:`~hexopt.design.actuation.nlp.build`), run Ipopt, write the schedules (:mod:`~hexopt.design.actuation.
schedules`) and re-check them with the independent replay
(:func:`~hexopt.design.actuation.recheck.recheck_schedules`).  The result is the
``optimum`` entry of ``solution.json``.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hexopt.design.actuation.nlp import ActuationSpec, build, initial_gait
from hexopt.design.actuation.recheck import recheck_schedules
from hexopt.design.actuation.schedules import export_optimum

#: Largest accepted |spectral radius (replay) - spectral radius (NLP)|.
RADIUS_TOL = 1e-3


@dataclass
class ActuationResult:
    """An optimal actuation, the NLP's numbers and the replay's.

    Attributes
    ----------
    success : bool
        Ipopt converged and the replay found the gait with the NLP's spectral radius
        within :data:`RADIUS_TOL` (when the margin enters; for a multiple top eigenvalue
        the geometric means of the cluster are compared, see
        :func:`~hexopt.design.actuation.recheck.cluster_radius`).
    status, message : str
    objective : str
    value : float
        The objective (margin [-], moment cost [N^2 m^2 s], work [J] or RMS force
        deviation [-]; the weighted sum for several terms).
    variables : list of dict
    nlp, initial, recheck : dict
        The NLP's measures at the optimum and at the paper's inputs; the replay's.
    solver : dict
        ``status``, ``iterations``, ``time_s`` (Ipopt), ``build_s`` (the paper's gait and
        the symbolic NLP), ``nlpsol_s`` (the derivative functions; ``derivatives_build_s``
        of it the interval-by-interval Hessian and Jacobian), ``export_s``, ``recheck_s``,
        ``total_s`` [s]; ``compiled``: whether the per-interval derivative functions
        were compiled (cached libraries) in this solve.
    x : ndarray
    """

    success: bool
    status: str
    message: str
    objective: str
    value: float
    variables: list
    nlp: dict
    initial: dict
    recheck: dict
    solver: dict
    spec: ActuationSpec
    x: np.ndarray = field(repr=False, default=None)
    anlp: object = field(repr=False, default=None)

    def to_dict(self) -> dict:
        """The ``optimum`` entry (OptimumRecord keys, SI units)."""
        unit = {"margin": "-", "moment": "N^2 m^2 s", "work": "J", "force_deviation": "-"}
        feet = None
        names = [v["name"] for v in self.variables]
        if "b1_e1" in names:
            val = {v["name"]: v["value"] for v in self.variables}
            feet = [[val[f"b{i}_e1"], val[f"b{i}_e2"]] for i in range(1, 4)]
        return {
            "success": self.success, "status": self.status, "message": self.message,
            "objective": f"actuation_{self.objective}", "value": self.value,
            "value_unit": unit.get(self.objective, "-"), "variables": self.variables,
            "feet_body_m": feet, "designs": [],
            "margin": self.recheck.get("margin", float("nan")),
            "moment_cost_N2m2s": self.nlp["moment_cost_N2m2s"],
            "work_J": self.nlp["work_J"], "force_deviation": self.nlp["force_deviation"],
            "nlp": [self.nlp], "recheck": [self.recheck], "initial": [self.initial],
            "solver": self.solver,
            "spec": {k: getattr(self.spec, k) for k in self.spec.__dataclass_fields__},
        }


def _replay_disagrees(check: dict) -> str:
    """The replay's failure in words (``check`` from ``recheck_schedules``)."""
    if not check.get("converged"):
        return ("the replay of the exported schedules found no gait: "
                + check.get("message", f"Newton's residual {check.get('residual', math.nan):.2g}"))
    if "cluster_difference" in check:
        what, replay, nlp = ("top eigenvalue cluster's radius", check["cluster_radius"],
                             check["nlp_cluster_radius"])
    else:
        what, replay, nlp = ("spectral radius", check["spectral_radius"],
                             check["nlp_spectral_radius"])
    return (f"the replay of the exported schedules disagrees: {what} {replay:.6g} against "
            f"the NLP's {nlp:.6g} (difference {abs(replay - nlp):.2g} > {RADIUS_TOL:g})")


def solve_actuation(params, design, spec: ActuationSpec, out_dir, options=None) -> ActuationResult:
    """Solve, export to ``out_dir`` (schedules.csv/json/mat) and re-check from the files."""
    t0 = time.perf_counter()
    gait = initial_gait(params, design, options, spec.independent)
    anlp = build(params, design, spec, options, gait)
    t1 = time.perf_counter()
    anlp.stack.solver  # builds the nlpsol (its exact Hessian) before Ipopt's clock starts
    t2 = time.perf_counter()
    res = anlp.solve()
    t3 = time.perf_counter()
    meas = anlp.measures(res.w)
    initial = anlp.measures(anlp.x0)
    export_optimum(anlp, res.w, Path(out_dir))
    t4 = time.perf_counter()
    try:
        check = recheck_schedules(out_dir)
    except RuntimeError as exc:
        check = {"converged": False, "message": str(exc)}
    t5 = time.perf_counter()
    name = spec.objective_name
    value = {"margin": meas.get("margin"), "moment": meas["moment_cost_N2m2s"],
             "work": meas["work_J"], "force_deviation": meas["force_deviation"]}.get(
        name, float(res.f))
    diff = check.get("cluster_difference", check.get("radius_difference"))
    replay_ok = bool(check.get("converged")) and (diff is None or diff <= RADIUS_TOL)
    success = bool(res.success) and replay_ok
    msg = ("optimum found; the exported schedules replay to it" if success else
           f"Ipopt: {res.status}" if not res.success else _replay_disagrees(check))
    solver = {"status": res.status, "success": bool(res.success), "iterations": res.iterations,
              "time_s": res.time_s,
              "derivatives_build_s": anlp.stack.derivatives_build_s,
              "compiled": bool(anlp.stack.compiled),
              "build_s": t1 - t0, "nlpsol_s": t2 - t1,
              "export_s": t4 - t3, "recheck_s": t5 - t4, "total_s": t5 - t0,
              "n_variables": int(anlp.stack.x.shape[0]),
              "n_constraints": int(anlp.stack.g.shape[0])}
    return ActuationResult(success, res.status, msg, name, float(value), anlp.variables(res.w),
                           meas, initial, check, solver, spec, res.w, anlp)
