"""The ``solution.json`` document of ``hexopt solve``: its version, its record and the
description of every key, from which ``docs/solution_reference.md`` is generated.

>>> doc = Solution.from_dict(read_json("out/solution.json"))   # doctest: +SKIP
>>> doc.gaits[0].status, doc.schema_version                    # doctest: +SKIP
(<GaitStatus.FOUND: 'found'>, 2)

Versions: 1 is every file written before the version key existed (no ``schema_version``,
no ``status`` keys); 2 adds ``schema_version`` and the ``status`` enums of gaits, circling
families and circling-search records.  :func:`upgrade` reads a version-1 document as
version 2.
"""

from __future__ import annotations

from dataclasses import dataclass

from hexopt.results.records import (BasinRecord, SensitivityDetails, CirclingFamily, CurveEnd, GaitRecord, GaitStatus,
                                    OptimumRecord, PeriodicOrbitRecord, SearchRecord,
                                    SearchStatus, _Record, bifurcation_from_dict, Crossing,
                                    Fold, FoldSheet, describe, fld)

__all__ = ["SCHEMA_VERSION", "Solution", "Summary", "upgrade", "upgrade_gait", "SECTIONS",
           "reference_markdown"]

#: Version of the document this module writes.
SCHEMA_VERSION = 2


@dataclass(frozen=True)
class Summary(_Record):
    """Counts over the run (``summary``)."""

    n_points: int = fld("", "requested sweep points (the straight branch)")
    n_failed: int = fld("", "sweep points without a verified gait")
    n_stable: int = fld("", "verified gaits (straight and circling) that are stable")
    n_circling: int = fld("", "verified circling (full-stride, turning) gaits")
    n_bifurcations: int = fld("", "entries of `bifurcations`")
    failed_points: list = fld("m/s", "`V_des` and `message` of every failed sweep point",
                              json_type="list of objects")
    time_s: float = fld("s", "wall time of the run")


def _tuple_of(cls):
    return lambda xs: tuple(cls.from_dict(x) for x in xs)


def _bifurcations(xs):
    return tuple(bifurcation_from_dict(x) for x in xs)


def _optimum(x):
    return OptimumRecord.from_dict(x)


def _summary(x):
    return Summary.from_dict(x)


@dataclass(frozen=True, kw_only=True)
class Solution(_Record):
    """The whole ``solution.json`` (top level)."""

    schema_version: int = fld("", f"version of this document's layout ({SCHEMA_VERSION}; a file "
                              "without the key is version 1)", default=SCHEMA_VERSION)
    problem: str = fld("", "problem name")
    description: str = fld("", "the problem's description")
    source: str | None = fld("", "path of the problem file (null if built in Python)")
    hexopt_version: str = fld("", "version of hexopt that wrote the file")
    problem_settings: dict = fld("", "the validated problem, every key (see "
                                 "problem_reference.md)", json_type="object")
    gaits: tuple = fld("", "the straight gaits of the sweep, in order of speed (arclength: "
                       "of arclength), then the circling gaits (GaitRecord)",
                       decode=_tuple_of(GaitRecord), json_type="list of gait objects")
    bifurcations: tuple = fld("", "crossings of the unit circle located on the branch, then "
                              "the folds of an arclength trace", decode=_bifurcations,
                              json_type="list of crossing or fold objects")
    circling: tuple = fld("", "one circling family per pitchfork and direction",
                          decode=_tuple_of(CirclingFamily), json_type="list of objects")
    continuation: dict = fld("", "`method` (natural or arclength); arclength: `start_V_des` "
                             "[m/s] and per direction (`legs`) `direction`, `ended` (text), "
                             "`status` (why it ended: a curve end, as for circling families) "
                             "and `events` (structure changes)", json_type="object")
    circling_search: tuple | None = fld("", "kicked long runs at unstable straight gaits "
                                        "without a circling gait (analysis.circling only)",
                                        decode=_tuple_of(SearchRecord), default=None,
                                        omit_none=True, json_type="list of objects")
    periodic_orbits: tuple | None = fld("", "period-k orbits the kicked runs settled to "
                                        "(analysis.circling only)",
                                        decode=_tuple_of(PeriodicOrbitRecord), default=None,
                                        omit_none=True, json_type="list of objects")
    optimum: OptimumRecord | None = fld("", "the optimal design (design.objective set)",
                                        decode=_optimum, default=None, omit_none=True,
                                        json_type="object")
    summary: Summary | None = fld("", "counts over the run", decode=_summary, default=None,
                                  json_type="object")

    @classmethod
    def from_dict(cls, d: dict) -> "Solution":
        """Read a document of any version (older ones through :func:`upgrade`)."""
        return super().from_dict(upgrade(d))


# --- versions ---------------------------------------------------------------------------------
def upgrade(doc: dict) -> dict:
    """A ``solution.json`` document as version :data:`SCHEMA_VERSION` (a new dict).

    Version 1 (files written before the version key) has no ``status`` keys.  They are
    inferred once here, for reading old files only, from what version 1 wrote: a gait's
    ``success`` and the first words of its message, a family's ``stopped`` text and a
    search record's ``period`` and message (the texts of version 1 are fixed).  Nothing
    written by version 2 is read this way.
    """
    version = doc.get("schema_version", 1)
    if version > SCHEMA_VERSION:
        raise ValueError(f"solution.json schema_version {version}: this hexopt reads up to "
                         f"{SCHEMA_VERSION}; upgrade hexopt")
    if version == SCHEMA_VERSION:
        return doc
    out = {"schema_version": SCHEMA_VERSION, **doc}
    out["gaits"] = [_v1_gait(g) for g in doc.get("gaits", [])]
    out["circling"] = [_v1_family(c) for c in doc.get("circling", [])]
    if "circling_search" in doc:
        out["circling_search"] = [_v1_search(r) for r in doc["circling_search"]]
    return out


def v1_gait_status(g: dict) -> GaitStatus:
    """The status of a version-1 gait entry (legacy files only)."""
    if g.get("success"):
        return GaitStatus.FOUND
    msg = g.get("message", "")
    if msg.startswith("verification failed"):
        return GaitStatus.VERIFICATION_FAILED
    if msg.startswith(("re-solved gait is not", "the traced point could not")):
        return GaitStatus.OFF_TRACE
    if msg.startswith("NLP failed"):
        return GaitStatus.NO_CONVERGENCE
    return GaitStatus.WORKER_FAILED


def upgrade_gait(g: dict) -> dict:
    """A gait entry (or a stored sweep point) of any version as version 2."""
    return g if "status" in g else {**g, "status": v1_gait_status(g).value}


_v1_gait = upgrade_gait


def _v1_family(c):
    if "status" in c:
        return c
    s = c.get("stopped", "")
    end = (CurveEnd.LEFT_BOX if s.startswith("left the speed range") else
           CurveEnd.JUMPED if s.startswith("jump") else
           CurveEnd.MAX_POINTS if s.startswith("max_points") else CurveEnd.CORRECTOR_FAILED)
    return {**c, "status": end.value}


def _v1_search(r):
    if "status" in r:
        return r
    msg = r.get("message", "")
    st = (SearchStatus.BREAKS_DOWN if "breaks down" in msg else
          SearchStatus.NO_VERIFIED_GAIT if r.get("period") == 1 and "no verified" in msg else
          SearchStatus.CIRCLING if r.get("period") == 1 else
          SearchStatus.PERIODIC_ORBIT if r.get("period") else SearchStatus.NO_PERIOD)
    return {**r, "status": st.value}


# --- reference --------------------------------------------------------------------------------
#: (heading, record class, path of the entries) of docs/solution_reference.md.
SECTIONS = (
    ("Top level", Solution, ""),
    ("Gait", GaitRecord, "gaits[]"),
    ("Sensitivity details", SensitivityDetails, "gaits[].sensitivity_details"),
    ("Basin of attraction", BasinRecord, "gaits[].basin"),
    ("Crossing (pitchfork, fold, Neimark-Sacker, flip)", Crossing, "bifurcations[]"),
    ("Fold of an arclength trace", Fold, "bifurcations[]"),
    ("Fold sheet", FoldSheet, "bifurcations[].sheets[]"),
    ("Circling family", CirclingFamily, "circling[]"),
    ("Circling search", SearchRecord, "circling_search[]"),
    ("Periodic orbit", PeriodicOrbitRecord, "periodic_orbits[]"),
    ("Optimum", OptimumRecord, "optimum"),
    ("Summary", Summary, "summary"),
)

HEADER = f"""\
# solution.json reference

<!-- Generated by `python docs/make_reference.py` from hexopt/results/schema.py and
hexopt/results/records.py. Do not edit by hand: change the records and run the script again. -->

`hexopt solve` writes `solution.json`, schema version {SCHEMA_VERSION} (key `schema_version`; a file
without it is version 1, read by `hexopt.results.schema.upgrade`).  Read it back in Python with
`hexopt.results.schema.Solution.from_dict(json.load(...))`.  Units are SI.  Numbers that are
undefined (NaN, infinite: e.g. the turning radius of a straight gait) are `null`.  Outcomes are
enums under `status`; `message` is text for people, and no program should parse it.
"""


def _cell(text) -> str:
    return str(text).replace("|", "\\|").replace("\n", " ")


def reference_markdown() -> str:
    """The text of docs/solution_reference.md."""
    out = [HEADER]
    for title, cls, path in SECTIONS:
        out.append(f"\n## {title}" + (f" (`{path}`)" if path else "") + "\n")
        doc = (cls.__doc__ or "").strip().split("\n\n")[0]
        out.append(" ".join(doc.split()).replace("``", "`") + "\n")
        out.append("| key | type | unit | description |\n| --- | --- | --- | --- |")
        for row in describe(cls):
            opt = " (not always present)" if row["optional"] else ""
            out.append(f"| `{row['name']}` | {_cell(row['type'])} | {_cell(row['unit'] or '-')} "
                       f"| {_cell(row['doc'])}{opt} |")
    return "\n".join(out).rstrip() + "\n"
