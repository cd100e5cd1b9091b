"""Typed result records (hexopt.results.records) and the solution.json schema
(hexopt.results.schema): exact round trips, enums on disk, documents of real solves that
read back, the generated reference, and outcomes that do not depend on message wording."""

import copy
import dataclasses
import json
import math
import pickle
import re
from pathlib import Path

import numpy as np
import pytest

from hexopt.analysis.gait import Gait, SolverOptions, solve_gait
from hexopt.params import Design, Params
from hexopt.results.io import read_json, to_jsonable
from hexopt.results.records import (BifurcationKind, CirclingFamily, Crossing, CurveEnd, Fold,
                                    FoldSheet, GaitRecord, GaitStatus, OptimumRecord,
                                    PeriodicOrbitRecord, SearchRecord, SearchStatus, Stop,
                                    bifurcation_from_dict, describe, stop_end)
from hexopt.results.schema import SCHEMA_VERSION, SECTIONS, Solution, Summary, upgrade

ROOT = Path(__file__).resolve().parents[1]


def through_json(d):
    """What a reader of the file gets back: JSON text and parse (NaN/inf -> null)."""
    return json.loads(json.dumps(to_jsonable(d), allow_nan=False))


def _gait_record(**kw):
    base = dict(V_des=0.25, f_hz=10.0, symmetric=True, success=True, status=GaitStatus.FOUND,
                message="gait found", fixed_point=(0.25, 0.1, -0.2, 1.5), mean_speed=0.26,
                stride_period=0.1, stance_durations=(0.05, 0.05), liftoff_legs=(3, 6),
                delta_theta_per_stride=0.0, turning_radius_m=12.5,
                eigenvalues=((1.0, 0.0), (0.5, 0.25), (0.5, -0.25), (0.1, 0.0)),
                trivial_eigenvalue_index=0, invariance_error=1e-15, spectral_radius=0.559,
                stability_margin=0.441, stable=True, residual=1e-13,
                verification={"passed": True, "return_error": 1e-9},
                solver={"status": "newton", "iterations": 4, "attempts": []},
                feet_body_m=((-0.011, 0.02), (0.013, 0.007), (-0.013, -0.01)))
    return GaitRecord(**{**base, **kw})


SAMPLES = [
    _gait_record(),
    _gait_record(success=False, status=GaitStatus.VERIFICATION_FAILED,
                 message="verification failed: legs differ", trivial_eigenvalue_index=None,
                 invariance_error=None, verification=None),
    Crossing(type=BifurcationKind.PITCHFORK, V_des=0.2074, mean_speed=0.224, f_hz=10.0,
             eigenvalue=(1.0000000013, 0.0), symmetric=True, verified=True,
             message="located to 1e-07 m/s"),
    Crossing(type=BifurcationKind.UNKNOWN, V_des=0.2, mean_speed=0.21, f_hz=10.0,
             eigenvalue=None, symmetric=True, verified=False, message="bracketed only"),
    Crossing(type=BifurcationKind.NEIMARK_SACKER, V_des=0.55, mean_speed=0.6, f_hz=17.0,
             eigenvalue=(0.3, 0.95), symmetric=True, verified=True, message="located"),
    Crossing(type=BifurcationKind.FLIP, V_des=0.5, mean_speed=0.52, f_hz=15.0,
             eigenvalue=(-1.0, 0.0), symmetric=False, verified=True, message="located"),
    Fold(type=BifurcationKind.FOLD, V_des=0.095, f_hz=10.0, mean_speed=0.1, symmetric=True,
         located=True, verified=True, eigenvalue=(0.99, 0.0), half_map_multiplier=(1.0, 0.0),
         state=(0.1, 0.2, 0.3, 0.4, 0.05),
         sheets=(FoldSheet(f_hz=10.0, V_des=0.0951, verified=True, spectral_radius=1.01,
                           message="gait found"),
                 FoldSheet(f_hz=10.0, V_des=0.0951, verified=True, spectral_radius=0.99,
                           message="gait found")),
         message="located by Brent"),
    Fold(type=BifurcationKind.FOLD, V_des=0.095, f_hz=10.0, mean_speed=0.1, symmetric=True,
         located=False, verified=False, message="bracketed only"),
    CirclingFamily(pitchfork_V_des=0.1167, n_family=72, stopped="no solution at a = 3.5",
                   status=CurveEnd.CORRECTOR_FAILED, amplitude_range_rad_s=(0.05, 3.53),
                   V_des_range=(0.1168, 0.1518), side="above", gaits_found=5),
    CirclingFamily(pitchfork_V_des=0.1167, n_family=0, stopped="left the speed range",
                   status=CurveEnd.LEFT_BOX, amplitude_range_rad_s=None, V_des_range=None,
                   side=None, gaits_found=0),
    SearchRecord(V_des=0.16, f_hz=10.0, strides=3000, kick_rad_s=0.05, period=3,
                 mean_turn_rad_per_stride=3e-14, liftoff_patterns=((2, 6), (3, 5)),
                 n_stances_past_kink=1887, status=SearchStatus.PERIODIC_ORBIT,
                 message="settled to a period-3 orbit"),
    SearchRecord(V_des=0.3, f_hz=10.0, strides=3000, kick_rad_s=0.05, period=None,
                 mean_turn_rad_per_stride=None, liftoff_patterns=(), n_stances_past_kink=None,
                 status=SearchStatus.BREAKS_DOWN, message="breaks down"),
    PeriodicOrbitRecord(V_des=0.4, f_hz=14.5, symmetric=False, success=True, message="found",
                        period_strides=2, section_states=((0.35, -0.38, 0.0, 0.89),
                                                          (0.38, -0.15, -0.01, -3.8)),
                        stance_durations=(0.027, 0.05, 0.03, 0.033), liftoff_legs=(1, 5, 1, 4),
                        delta_theta_per_period=1.01, delta_theta_per_stride=0.505,
                        mean_speed=0.36, eigenvalues=((1.0, 0.0), (-0.77, 0.0)),
                        spectral_radius=0.77, stable=True, verification={"passed": True}),
    OptimumRecord(success=True, status="Solve_Succeeded", message="optimum found",
                  objective="max_margin", value=0.98, value_unit="-",
                  variables=[{"name": "b1_e1", "unit": "m", "value": -0.0137}],
                  feet_body_m=((-0.0137, 0.017), (0.016, 0.01), (-0.0102, -0.007)),
                  designs=[{"V_des": 0.25, "f_hz": 10.0}], margin=0.98,
                  moment_cost_N2m2s=2.6e-10, nlp=[{"V_des": 0.25}], recheck=[{"V_des": 0.25}],
                  initial=[{"V_des": 0.25}], solver={"status": "Solve_Succeeded"}, spec=None),
    Summary(n_points=3, n_failed=1, n_stable=1, n_circling=0, n_bifurcations=0,
            failed_points=[{"V_des": 0.3, "message": "NLP failed"}], time_s=1.5),
]


@pytest.mark.parametrize("rec", SAMPLES, ids=lambda r: type(r).__name__)
def test_every_record_round_trips_exactly(rec):
    """from_dict(to_dict(r)) == r, also through JSON text, and to_dict is plain data."""
    d = rec.to_dict()
    assert type(rec).from_dict(d) == rec
    again = type(rec).from_dict(through_json(d))
    assert again == rec
    assert through_json(again.to_dict()) == through_json(d)
    json.dumps(d, allow_nan=False)  # nothing but JSON types
    with pytest.raises(dataclasses.FrozenInstanceError):
        rec.message = "changed"  # records are frozen


def test_bifurcation_from_dict_dispatches_on_the_entry():
    for rec in SAMPLES:
        if isinstance(rec, (Crossing, Fold)):
            assert bifurcation_from_dict(through_json(rec.to_dict())) == rec


def test_located_fold_writes_every_key_unlocated_only_the_common_ones():
    located, bracketed = [r for r in SAMPLES if isinstance(r, Fold)]
    assert {"eigenvalue", "half_map_multiplier", "state", "sheets"} <= set(located.to_dict())
    assert not {"eigenvalue", "half_map_multiplier", "state", "sheets"} & set(bracketed.to_dict())
    full = dataclasses.replace(located, eigenvalue=None)
    assert full.to_dict()["eigenvalue"] is None  # located: the key stays, null


def test_enums_are_written_by_value_and_read_back_as_members():
    d = through_json(_gait_record(status=GaitStatus.OFF_TRACE).to_dict())
    assert d["status"] == "off_trace"
    assert GaitRecord.from_dict(d).status is GaitStatus.OFF_TRACE
    fam = [r for r in SAMPLES if isinstance(r, CirclingFamily)][0]
    assert through_json(fam.to_dict())["status"] == "corrector_failed"
    with pytest.raises(ValueError):
        GaitRecord.from_dict({**d, "status": "gait found"})  # a message is not a status


def test_nan_and_infinite_numbers_read_back_as_nan():
    rec = _gait_record(turning_radius_m=math.inf, mean_speed=math.nan)
    back = GaitRecord.from_dict(through_json(rec.to_dict()))
    assert math.isnan(back.turning_radius_m) and math.isnan(back.mean_speed)


def test_stop_is_its_message_and_carries_its_end():
    s = Stop(CurveEnd.JUMPED, "jump at amplitude a = 0.3 rad/s")
    assert s == "jump at amplitude a = 0.3 rad/s" and f"{s}" == str(s)
    assert s.end is CurveEnd.JUMPED
    back = pickle.loads(pickle.dumps(s))
    assert back == s and back.end is CurveEnd.JUMPED
    assert json.loads(json.dumps(to_jsonable({"stopped": s}))) == {"stopped": str(s)}
    assert CurveEnd.KINK.invalid and CurveEnd.FORCE_SIGN.invalid and not CurveEnd.CLOSED.invalid
    # the trace's own reasons are told apart by the points it kept, not by their text
    assert stop_end("anything", 0, 10) is CurveEnd.START_FAILED
    assert stop_end("anything", 10, 10) is CurveEnd.MAX_POINTS
    assert stop_end("anything", 4, 10) is CurveEnd.CORRECTOR_FAILED
    assert stop_end(s, 4, 10) is CurveEnd.JUMPED


# ---------------------------------------------------------------------------------------
# Gait records from real solves
@pytest.fixture(scope="module")
def preferred():
    return solve_gait(Params(), Design(0.25, 10.0))


def test_gait_record_holds_the_gait(preferred):
    g = preferred
    rec = g.record()
    assert g.status is GaitStatus.FOUND and rec.status is GaitStatus.FOUND
    assert rec.to_dict() == g.to_dict()
    np.testing.assert_array_equal(rec.fixed_point, g.fixed_point)
    assert rec.spectral_radius == g.spectral_radius and rec.mean_speed == g.mean_speed
    assert [complex(*e) for e in rec.eigenvalues] == list(g.spectrum.eigenvalues)
    assert through_json(GaitRecord.from_dict(through_json(rec.to_dict())).to_dict()) \
        == through_json(rec.to_dict())
    with pytest.raises(dataclasses.FrozenInstanceError):
        g.success = False  # a Gait is not changed after the fact


def test_a_record_warm_starts_like_its_gait(preferred):
    """solve_gait from a record (read back from disk) converges to the same gait as from
    the Gait object itself, to the solver tolerance."""
    rec = GaitRecord.from_dict(through_json(preferred.to_dict()))
    d = Design(0.26, 10.0)
    a = solve_gait(Params(), d, guess=preferred)
    b = solve_gait(Params(), d, guess=rec)
    assert a.success and b.success
    assert np.max(np.abs(a.fixed_point - b.fixed_point)) < 1e-9
    assert abs(a.spectral_radius - b.spectral_radius) < 1e-9


def test_failed_solve_has_a_status_and_its_record_round_trips():
    opts = SolverOptions(max_iter=1, max_attempts=1, method="ipopt")
    g = solve_gait(Params(), Design(0.25, 10.0), opts)
    assert not g.success and g.status is GaitStatus.ITERATION_LIMIT  # max_iter=1: the named budget
    d = through_json(g.to_dict())
    assert d["status"] == "iteration_limit"
    assert through_json(GaitRecord.from_dict(d).to_dict()) == d


def test_gait_from_record_has_the_fields_schedules_need(preferred):
    from hexopt.analysis.schedules import schedules
    rec = GaitRecord.from_dict(through_json(preferred.to_dict()))
    h = Gait.from_record(rec, preferred.params, preferred.design)
    t1, m1 = schedules(preferred)
    t2, m2 = schedules(h)
    assert m1 == m2
    for k in t1:
        np.testing.assert_array_equal(t1[k], t2[k])


# ---------------------------------------------------------------------------------------
# Documents
def _solve(tmp_path, name, overrides=(), resume=False):
    from hexopt.app.problem import load_problem
    from hexopt.app.runner import run_solve
    problem = load_problem(ROOT / "problems" / f"{name}.yaml", list(overrides))
    return run_solve(problem, tmp_path / name, progress=False, resume=resume)


def _check_document(doc, path):
    on_disk = read_json(path)
    assert on_disk["schema_version"] == SCHEMA_VERSION
    sol = Solution.from_dict(on_disk)
    assert through_json(sol.to_dict()) == on_disk  # reads back key for key
    assert through_json(doc) == on_disk            # what run_solve returned is what it wrote
    for g in on_disk["gaits"]:
        assert GaitStatus(g["status"]) is (GaitStatus.FOUND if g["success"] else GaitStatus(g["status"]))
    return sol


def test_preferred_solution_reads_back(tmp_path):
    doc = _solve(tmp_path, "preferred")
    sol = _check_document(doc, tmp_path / "preferred" / "solution.json")
    assert len(sol.gaits) == 1 and sol.gaits[0].status is GaitStatus.FOUND
    assert sol.summary.n_points == 1


@pytest.mark.slow
def test_protocol1_short_solution_reads_back(tmp_path):
    """Across the first pitchfork of protocol I: a located crossing, its circling families
    and the circling search, all records that read back."""
    doc = _solve(tmp_path, "protocol1", ["protocol.speeds=[0.2,0.21,0.22]"])
    sol = _check_document(doc, tmp_path / "protocol1" / "solution.json")
    kinds = [b.type for b in sol.bifurcations]
    assert BifurcationKind.PITCHFORK in kinds
    assert len(sol.circling) == 2 and all(isinstance(c.status, CurveEnd) for c in sol.circling)
    assert all(isinstance(r.status, SearchStatus) for r in sol.circling_search or ())
    # resumed: the points are read back as records and the crossing is located again from
    # them (warm starts from the records' states): the same pitchfork to Brent's tolerance
    from hexopt.analysis.bifurcation import XTOL
    again = _solve(tmp_path, "protocol1", ["protocol.speeds=[0.2,0.21,0.22]"], resume=True)
    assert through_json(again["gaits"][:3]) == through_json(doc["gaits"][:3])
    (b0,), (b1,) = ([b for b in d["bifurcations"] if b["type"] == "pitchfork"] for d in (doc, again))
    assert abs(b0["V_des"] - b1["V_des"]) < 2 * XTOL


def test_version_1_documents_are_upgraded():
    """A file without schema_version (version 1: the golden files, frozen before the
    records existed) reads as version 2."""
    v1 = read_json(ROOT / "tests" / "golden" / "protocol2.json")
    assert "schema_version" not in v1
    sol = Solution.from_dict(v1)
    assert sol.schema_version == SCHEMA_VERSION
    for g, raw in zip(sol.gaits, v1["gaits"]):
        assert g.success == raw["success"] and (g.status is GaitStatus.FOUND) == raw["success"]
    periods = {r.period for r in sol.circling_search}
    for r in sol.circling_search:
        if r.status is SearchStatus.PERIODIC_ORBIT:
            assert r.period and r.period > 1
        if r.status in (SearchStatus.CIRCLING, SearchStatus.NO_VERIFIED_GAIT):
            assert r.period == 1
    assert periods  # there is something to check
    with pytest.raises(ValueError):
        upgrade({**v1, "schema_version": SCHEMA_VERSION + 1})


def _reword(doc):
    """The same document with every message and stop text replaced by nonsense."""
    out = copy.deepcopy(doc)
    for section in ("gaits", "circling_search", "bifurcations", "periodic_orbits"):
        for i, e in enumerate(out.get(section) or []):
            e["message"] = f"zz {i} (reworded)"
    for c in out.get("circling") or []:
        c["stopped"] = "zz; reworded"
    return out


def test_claims_do_not_depend_on_message_wording():
    """The claims table sorts the circling search by status: rewording every message of
    the documents changes no verdict and no list of speeds."""
    from hexopt.paper.runs import claims, load_docs
    docs = load_docs(ROOT / "results")
    assert "protocol2" in docs
    reworded = {n: _reword(d) for n, d in docs.items()}
    a, b = claims(docs), claims(reworded)
    assert [r["holds"] for r in a] == [r["holds"] for r in b]
    def unquoted(text):  # the stop texts are quoted in parentheses, for people
        return re.sub(r"\([^()]*\)", "()", text)

    rows = [(ra, rb) for ra, rb in zip(a, b) if "protocols II-IV" in ra["claim"]]
    assert rows
    for ra, rb in rows:
        assert unquoted(ra["hexopt"]) == unquoted(rb["hexopt"])
        assert "settle onto circling gaits with other liftoff legs at 0.34" in rb["hexopt"]


def test_rewording_a_stored_point_keeps_its_outcome(tmp_path):
    """A resumed sweep reads each point's status, not its message."""
    from hexopt.app.problem import load_problem
    from hexopt.app.runner import run_fingerprint, sweep
    from hexopt.results.io import PointStore
    problem = load_problem(ROOT / "problems" / "preferred.yaml")
    out = tmp_path / "run"
    first = sweep(problem, out_dir=out, progress=False)
    store = PointStore(out, run_fingerprint(problem))  # rewritten through the store: intact
    (key,) = store.done_keys()
    point = store.load(key)
    store.save(key, {**point, "message": "verification failed: (reworded, but the gait is fine)"})
    again = sweep(problem, out_dir=out, resume=True, progress=False)
    assert isinstance(again[0], GaitRecord)
    assert again[0].status is GaitStatus.FOUND and again[0].success
    assert again[0].fixed_point == tuple(first[0].fixed_point)


def test_a_resumed_run_solves_nothing_again(tmp_path, monkeypatch):
    """Every point of a finished sweep is read back as a record; no gait is solved, and
    the schedules come from the record."""
    import hexopt.app.runner as runner
    from hexopt.app.problem import load_problem
    problem = load_problem(ROOT / "problems" / "preferred.yaml")
    first = runner.run_solve(problem, tmp_path, progress=False)
    schedules = (tmp_path / "schedules.csv").read_text()

    def no_solve(*args, **kwargs):
        raise AssertionError("a finished point was solved again")

    monkeypatch.setattr(runner, "next_point", no_solve)
    monkeypatch.setattr(runner, "solve_gait", no_solve)
    again = runner.run_solve(problem, tmp_path, resume=True, progress=False)
    assert through_json(again["gaits"]) == through_json(first["gaits"])
    assert (tmp_path / "schedules.csv").read_text() == schedules


# ---------------------------------------------------------------------------------------
# The reference
def test_every_key_of_every_record_is_described():
    for _, cls, _ in SECTIONS:
        for row in describe(cls):
            assert row["doc"], f"{cls.__name__}.{row['name']} has no description"
            assert row["type"], f"{cls.__name__}.{row['name']} has no type"
    keys = {r["name"] for r in describe(GaitRecord)}
    required = {r["name"] for r in describe(GaitRecord) if not r["optional"]}
    assert required <= set(_gait_record().to_dict()) <= keys  # optional keys: where they apply
