"""The optimal-control study's front walk (hexopt.paper.optimal_control), with stub NLPs:
which solves it runs and what its rows and report say."""

from types import SimpleNamespace

import numpy as np

from hexopt.paper import optimal_control as oc


class _StubNLP:
    """Records every solve; the maximum-margin problem ends with ``start_status``."""

    def __init__(self, objective, start_status, solves):
        self.objective, self.start_status, self.solves = objective, start_status, solves
        self.x0 = np.zeros(3)
        self.spec = SimpleNamespace(n_basis=2)

    def solve(self, x0=None, bounds=None):
        self.solves.append(self.objective)
        status = self.start_status if self.objective == "margin" else "Solve_Succeeded"
        return SimpleNamespace(w=np.zeros(3), success=status == "Solve_Succeeded",
                               status=status, iterations=7, time_s=0.1)

    def initial_guess(self, w):
        return w

    def w_own(self, w):
        return w

    def margin_bounds(self, m):
        return {"rho": (0.0, (1 - m) ** 0.5)}

    def measures(self, w):
        return {"margin": 0.5, "moment_cost_N2m2s": 1e-11, "work_nodes_J": 3e-4,
                "force_deviation": 0.05, "mean_speed": 0.25}


def _walk(monkeypatch, start_status):
    solves = []
    monkeypatch.setattr(oc, "build", lambda params, design, spec, opts, gait:
                        _StubNLP(spec.weights[0][0], start_status, solves))
    rows = oc._front(None, None, 0.10, "feet only", None, lambda s: None)
    return rows, solves


def test_a_front_whose_maximum_margin_problem_is_infeasible_is_not_walked(monkeypatch):
    rows, solves = _walk(monkeypatch, oc.INFEASIBLE)
    assert solves == ["margin"]  # no front solve after the infeasible relaxation
    assert [r["min_margin"] for r in rows] == list(oc.MARGINS)
    assert all(r["start_infeasible"] and not r["success"] for r in rows)
    assert all(oc.INFEASIBLE in r["status"] for r in rows)
    doc = {"fronts": {"0.10": {"feet only": rows}}}
    assert "feet only at a 10% band: infeasible" in oc._conclusion(doc)


def test_a_front_whose_start_merely_fails_is_still_walked(monkeypatch):
    # an iteration limit says nothing about feasibility: walk from the paper's gait
    rows, solves = _walk(monkeypatch, "Maximum_Iterations_Exceeded")
    assert solves == ["margin"] + ["moment"] * len(oc.MARGINS)
    assert all(r["success"] and not r.get("start_infeasible") for r in rows)
