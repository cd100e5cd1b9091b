"""``reproduce --workers``: the pieces that run in parallel give the serial results.

The paper's runs go one whole run per process and the circling-gap speeds one speed per
process, so every number must be bitwise the serial one; only wall times and process ids
may differ.
"""

import dataclasses
import math

import numpy as np

from hexopt.analysis.gait import SolverOptions
from hexopt.app.parallel import map_points
from hexopt.paper.circling_gap import _gap_row
from hexopt.paper.runs import run_all
from hexopt.params import Params

#: Keys that record when or where something ran, not what it computed.
INCIDENTAL = ("time", "pid", "_s_", "created", "host", "wall")


def _incidental(key: str) -> bool:
    return any(word in key for word in INCIDENTAL) or key.endswith("_s")


def assert_same(a, b, where="doc"):
    """``a`` and ``b`` equal exactly (NaN equal to NaN), ignoring incidental keys."""
    if dataclasses.is_dataclass(a) and not isinstance(a, type):
        assert type(a) is type(b), where
        assert_same(vars(a), vars(b), f"{where}<{type(a).__name__}>")
    elif isinstance(a, dict):
        assert isinstance(b, dict), where
        keys = {k for k in a if not _incidental(k)}
        assert keys == {k for k in b if not _incidental(k)}, where
        for k in keys:
            assert_same(a[k], b[k], f"{where}.{k}")
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b)):
            assert_same(x, y, f"{where}[{i}]")
    elif isinstance(a, np.ndarray):
        np.testing.assert_array_equal(a, b, err_msg=where)
    elif isinstance(a, float) and math.isnan(a):
        assert isinstance(b, float) and math.isnan(b), where
    else:
        assert a == b, f"{where}: {a!r} != {b!r}"


def test_paper_runs_on_two_workers_give_the_serial_documents(tmp_path):
    names = ["upright", "protocol3"]
    serial = run_all(tmp_path / "serial", progress=False, names=names, workers=1)
    parallel = run_all(tmp_path / "parallel", progress=False, names=names, workers=2)
    assert sorted(serial) == sorted(parallel) == sorted(names)
    for n in names:
        assert any(g["success"] for g in serial[n]["gaits"])
        assert_same(serial[n]["gaits"], parallel[n]["gaits"], n)
        assert_same(serial[n]["bifurcations"], parallel[n]["bifurcations"], n)


def test_circling_gap_speeds_on_two_workers_give_the_serial_rows():
    opts = SolverOptions(formulation="full", max_iter=60)
    items = [(Params(), 10.0, V, 300, 1, opts) for V in (0.17, 0.18)]
    serial = map_points(_gap_row, items, workers=1, progress=False)
    parallel = map_points(_gap_row, items, workers=2, progress=False)
    for s, p in zip(serial, parallel):
        assert s["status"] == p["status"] == "ok", (s.get("message"), p.get("message"))
        assert s["row"]["run"]["strides"] == 300
        assert_same(s["row"], p["row"], f"V_des {s['row']['V_des']}")


def test_basins_on_two_workers_give_the_serial_basins():
    from hexopt.analysis.basin import BasinSpec
    from hexopt.analysis.gait import solve_gait
    from hexopt.app.gait_analysis import _basins
    from hexopt.params import Design
    spec = BasinSpec(strides=30, bisection_steps=4, grid=3, slices=(("delta", "omega"),))
    lives = {0: solve_gait(Params(), Design(0.25, 10.0)), 1: solve_gait(Params(), Design(0.3, 10.0))}
    serial = _basins(lives, spec, False, 1)
    parallel = _basins(lives, spec, False, 2)
    for i in lives:
        assert serial[i].simulations > 6
        assert_same(serial[i].record().__dict__, parallel[i].record().__dict__, f"basin {i}")


def test_reproduce_reports_each_part_in_reproduce_json(tmp_path):
    import json

    from hexopt.paper.reproduce import run_reproduce
    earlier = {"status": "ok", "time_s": 96.0, "message": "", "workers": 2}
    (tmp_path / "reproduce.json").write_text(json.dumps({"parts": {"paper": earlier,
                                                                   "simulation": {}}}))
    doc = run_reproduce(tmp_path, only=["simulation"], workers=1, progress=False)
    written = json.loads((tmp_path / "reproduce.json").read_text())
    assert written["parts"]["paper"] == earlier  # --only keeps the other parts' record
    assert written["ran"] == ["simulation"] and doc["parts"].keys() == {"simulation"}
    assert written["parts"]["simulation"]["status"] == "ok"
    assert 0 < written["parts"]["simulation"]["time_s"] <= written["time_s"] == doc["time_s"]
    assert written["summary"] == {"n_points": 1, "n_failed": 0}
    assert (tmp_path / "fig05_design_path.png").exists()
    assert "`reproduce.json`" in (tmp_path / "README.md").read_text()
