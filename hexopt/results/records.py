"""Typed, versioned result records: what a solve finds, as frozen data with ``to_dict`` /
``from_dict``.

Every record is a frozen dataclass whose fields are named like the keys of its entry in
``solution.json`` (see :mod:`hexopt.results.schema`), in SI units, and whose field metadata
give each key's unit and meaning (the generated ``docs/solution_reference.md`` is written
from them).  ``record.to_dict()`` gives plain data (lists, dicts, numbers, strings; NaN where
a number is undefined, which the JSON writer turns into ``null``) and
``Record.from_dict(d)`` reads it back: ``Record.from_dict(r.to_dict()).to_dict()`` is
``r.to_dict()``, key for key and bit for bit.

Outcomes are enums (:class:`GaitStatus`, :class:`CurveEnd`, :class:`SearchStatus`),
written to JSON by their value under the key ``status``; the ``message`` next to them is
free text for people, and no code branches on it.

This module imports nothing from hexopt, so every layer may use it (the analysis layer
sets the outcomes, the solve pipeline writes the records).
"""

from __future__ import annotations

import dataclasses
import enum
from dataclasses import dataclass, field
from typing import ClassVar

__all__ = ["GaitStatus", "DerivativeStatus", "SensitivityDetails", "BasinRecord", "SampleReason", "GaitWarning",
           "CurveEnd", "SearchStatus", "BifurcationKind", "Stop", "stop_end",
           "GaitRecord", "Crossing", "FoldSheet", "Fold", "CirclingFamily", "SearchRecord",
           "PeriodicOrbitRecord", "OptimumRecord", "bifurcation_from_dict", "describe"]


# --- outcomes -----------------------------------------------------------------------------
class GaitStatus(enum.Enum):
    """Outcome of one gait solve (:func:`hexopt.analysis.gait.solve_gait`)."""

    #: A periodic gait was found and, if asked, verified by the independent simulation.
    FOUND = "found"
    #: The NLP (Newton or Ipopt) did not converge for any lifting leg tried.
    NO_CONVERGENCE = "no_convergence"
    #: The NLP converged but the event-detecting simulation did not confirm the gait.
    VERIFICATION_FAILED = "verification_failed"
    #: Re-solved from a traced curve point, the gait is not the traced one (arclength).
    OFF_TRACE = "off_trace"
    #: The worker that was to solve the point failed (parallel sweep); no solve result.
    WORKER_FAILED = "worker_failed"
    #: Not solved: the point cannot have a meaningful gait (hexopt.analysis.plausibility).
    IMPLAUSIBLE = "implausible"
    #: The NLP used its iteration budget (``solver.max_iter``) without converging.
    ITERATION_LIMIT = "iteration_limit"
    #: The point used its wall-time budget (``solver.max_wall_time``) without a gait.
    TIME_LIMIT = "time_limit"
    #: Natural continuation: the gait found is not on the branch continued (it lies on
    #: another one); the step was halved and no on-branch gait was reached.
    OFF_BRANCH = "off_branch"


class GaitWarning(enum.Enum):
    """Why a found gait's numbers may be numerically meaningless
    (:mod:`hexopt.analysis.numerical_warnings`)."""

    #: The stride is tiny beside the legs: the body hardly moves while the feet are down.
    SHORT_STRIDE = "short_stride"
    #: A nontrivial eigenvalue is within its own error estimate of 1.
    EIGENVALUE_AT_ONE = "eigenvalue_at_one"


class DerivativeStatus(enum.Enum):
    """Whether the derivative of a gait result exists (:mod:`hexopt.analysis.sensitivity`)."""

    #: A simple eigenvalue, or a smooth result: the derivative is exact.
    EXACT = "exact"
    #: The eigenvalue is repeated (semisimple or defective): it has no derivative.
    REPEATED = "repeated"
    #: Eigenvalues that are not one conjugate pair share the largest modulus: the spectral
    #: radius has only one-sided derivatives.
    TIED = "tied"


class SampleReason(enum.Enum):
    """Outcome of one sample of a parameter scan (``hexopt scan``): the ``reason`` column."""

    #: A verified gait was found at the sample's parameters.
    FOUND = "found"
    #: Newton and Ipopt did not converge, also along the homotopy from the nominal gait.
    NO_CONVERGENCE = "no_convergence"
    #: A gait was found but the event-detecting simulation did not confirm it.
    VERIFICATION_FAILED = "verification_failed"
    #: Not solved: the sample cannot have a meaningful gait (hexopt.analysis.plausibility).
    IMPLAUSIBLE = "implausible"
    #: The parameter values are not a valid model (e.g. fore-aft impulses that do not cancel).
    INVALID_PARAMETERS = "invalid_parameters"
    #: The solve raised an unexpected error (the message says which).
    ERROR = "error"


class CurveEnd(enum.Enum):
    """Why a traced curve ended: a bifurcation curve, an arclength branch, a circling family."""

    #: Back at the seed point (a closed curve).
    CLOSED = "closed"
    #: Left the region (speed range or (V_des, f) box) to be traced.
    LEFT_BOX = "left_box"
    #: The corrector failed at the smallest step (or, for a family, at a halved step).
    CORRECTOR_FAILED = "corrector_failed"
    #: The starting point did not converge onto the curve.
    START_FAILED = "start_failed"
    #: The number of points allowed was reached.
    MAX_POINTS = "max_points"
    #: A stance duration crossed pi/Omega: the point needs another shooting grid (invalid).
    KINK = "kink"
    #: A force of the stance tripod reached zero before liftoff (invalid).
    FORCE_SIGN = "force_sign"
    #: A stance duration left [0.2, 2] pi/Omega (invalid).
    DURATION = "duration"
    #: The design law has no design at the point (outside its domain).
    OUT_OF_DOMAIN = "out_of_domain"
    #: The member moved much further than the previous step: it landed on another family.
    JUMPED = "jumped"
    #: A structure change was needed but no gait of another structure was found there.
    NO_OTHER_STRUCTURE = "no_other_structure"
    #: More structure changes than allowed.
    TOO_MANY_SWITCHES = "too_many_switches"
    #: This direction was not traced (the curve had already closed).
    NOT_TRACED = "not_traced"

    @property
    def invalid(self) -> bool:
        """Whether the point the curve ended on is not a consistent gait of its structure."""
        return self in (CurveEnd.KINK, CurveEnd.FORCE_SIGN, CurveEnd.DURATION)


class SearchStatus(enum.Enum):
    """Outcome of the circling search at one unstable straight gait (a kicked long run)."""

    #: Settled to a period-1 turning orbit; verified circling gait(s) found.
    CIRCLING = "circling"
    #: Settled to a period-1 orbit, but no verified circling gait was solved from it.
    NO_VERIFIED_GAIT = "no_verified_gait"
    #: Settled to a period-k orbit (k > 1), solved as a multi-stride orbit.
    PERIODIC_ORBIT = "periodic_orbit"
    #: No period up to the largest one tried.
    NO_PERIOD = "no_period"
    #: The simulated motion breaks down (no liftoff, or stances shrink to nothing).
    BREAKS_DOWN = "breaks_down"
    #: The search itself did not finish (its worker process died or raised).
    FAILED = "failed"


class BifurcationKind(enum.Enum):
    """Type of a bifurcation of a gait branch (values are the ``type`` strings)."""

    PITCHFORK = "pitchfork"
    FOLD = "fold"
    NEIMARK_SACKER = "neimark-sacker"
    FLIP = "flip"
    #: Bracketed between two gaits but not located.
    UNKNOWN = "unknown"


class Stop(str):
    """A stop reason: the message for people (this string) and its outcome ``end``.

    It is a ``str``, so it prints, formats and serialises as the message; code tests
    ``stop.end`` (a :class:`CurveEnd`), never the text.
    """

    end: CurveEnd

    def __new__(cls, end: CurveEnd, message: str):
        obj = super().__new__(cls, message)
        obj.end = CurveEnd(end)
        return obj

    def __reduce__(self):  # picklable across worker processes
        return (Stop, (self.end, str(self)))


def stop_end(why, n_points: int, max_points: int) -> CurveEnd:
    """The :class:`CurveEnd` of a reason returned by
    :func:`hexopt.analysis.arclength.trace`.

    A :class:`Stop` (returned by the caller's stop function) carries its end; the trace's
    own endings are told apart by the points it kept: none (the start did not converge),
    ``max_points`` of them, or fewer (the corrector failed).
    """
    if isinstance(why, Stop):
        return why.end
    if n_points == 0:
        return CurveEnd.START_FAILED
    return CurveEnd.MAX_POINTS if n_points >= max_points else CurveEnd.CORRECTOR_FAILED


# --- the record machinery -------------------------------------------------------------------
def _meta(unit: str, doc: str, **kw):
    """Field metadata: ``unit`` and ``doc`` for the reference; ``decode`` reads the JSON
    value; ``omit_none`` leaves the key out of ``to_dict`` when the value is None (keys
    that exist only in some entries)."""
    return {"unit": unit, "doc": doc, **kw}


def fld(unit: str, doc: str, *, default=dataclasses.MISSING, decode=None,
        omit_none: bool = False, json_type: str = ""):
    """A record field with its unit, meaning and JSON decoding."""
    md = _meta(unit, doc, decode=decode, omit_none=omit_none, json_type=json_type)
    if default is dataclasses.MISSING:
        return field(metadata=md)
    return field(default=default, metadata=md)


def _encode(v):
    if isinstance(v, enum.Enum):
        return v.value
    if isinstance(v, _Record):
        return v.to_dict()
    if isinstance(v, tuple):
        return [_encode(x) for x in v]
    if isinstance(v, list):
        return [_encode(x) for x in v]
    if isinstance(v, dict):
        return {k: _encode(x) for k, x in v.items()}
    return v


def num(x) -> float:
    """A float from JSON, NaN for ``null`` (NaN and infinities are written as null)."""
    return float("nan") if x is None else float(x)


def opt_num(x):
    """A float or None."""
    return None if x is None else float(x)


def nums(x) -> tuple:
    """A tuple of floats (NaN for null) from a JSON list; None stays None."""
    return None if x is None else tuple(num(v) for v in x)


def pairs(x) -> tuple:
    """A tuple of tuples of floats (eigenvalues [re, im], feet [e1, e2], states) or None."""
    return None if x is None else tuple(nums(v) for v in x)


def ints(x) -> tuple:
    return None if x is None else tuple(int(v) for v in x)


def int_pairs(x) -> tuple:
    return None if x is None else tuple(ints(v) for v in x)


class _Record:
    """Generic ``to_dict`` / ``from_dict`` over the dataclass fields (keys = field names)."""

    #: Constant entries written with every record (e.g. ``units``), not fields.
    CONSTANTS: ClassVar[dict] = {}

    def to_dict(self) -> dict:
        """Plain data, key per field (SI units; NaN where undefined)."""
        out = {}
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if v is None and f.metadata.get("omit_none"):
                continue
            out[f.name] = _encode(v)
        out.update({k: _encode(v) for k, v in self.CONSTANTS.items()})
        return out

    @classmethod
    def from_dict(cls, d: dict):
        """The record of a dict written by :meth:`to_dict` (or read back from JSON)."""
        kw = {}
        for f in dataclasses.fields(cls):
            if f.name not in d:
                if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
                    raise KeyError(f"{cls.__name__}: missing key {f.name!r}")
                continue
            dec, raw = f.metadata.get("decode"), d[f.name]
            if dec is None:
                kw[f.name] = raw
            elif raw is None:
                kw[f.name] = float("nan") if dec is num else None
            else:
                kw[f.name] = dec(raw)
        return cls(**kw)


def describe(cls) -> list[dict]:
    """``name``, ``type``, ``unit``, ``doc`` of every key of a record class (the reference)."""
    rows = []
    for f in dataclasses.fields(cls):
        md = f.metadata
        rows.append({"name": f.name, "type": md.get("json_type") or _type_name(f.type),
                     "unit": md.get("unit", ""), "doc": md.get("doc", ""),
                     "optional": bool(md.get("omit_none"))})
    for k, v in cls.CONSTANTS.items():
        rows.append({"name": k, "type": "object", "unit": "",
                     "doc": "units of the entries, by key (constant)", "optional": False})
    return rows


def _type_name(tp) -> str:
    t = str(tp)
    for a, b in (("float", "number"), ("int", "integer"), ("bool", "boolean"), ("str", "string"),
                 ("dict", "object"), ("tuple", "list"), (" | None", " or null")):
        t = t.replace(a, b)
    return t


# --- gait -----------------------------------------------------------------------------------
GAIT_UNITS = {"V_des": "m/s", "f_hz": "Hz", "v": "m/s", "delta": "rad", "theta": "rad",
              "omega": "rad/s", "mean_speed": "m/s", "stride_period": "s",
              "stance_durations": "s", "delta_theta_per_stride": "rad"}
SECTION = ("v", "delta", "theta", "omega")


def _warning_list(x) -> tuple:
    return tuple(dict(w) for w in x)


def _fixed_point(d):
    return tuple(num(d[k]) for k in SECTION)


@dataclass(frozen=True, eq=True)
class GaitRecord(_Record):
    """A periodic gait and its analysis, as written to ``solution.json`` (``gaits``)."""

    V_des: float = fld("m/s", "desired speed of the design law", decode=num)
    f_hz: float = fld("Hz", "stride frequency f = Omega / 2 pi", decode=num)
    symmetric: bool = fld("", "found with the half-stride formulation (a straight gait); "
                              "false: full stride (a circling gait)")
    success: bool = fld("", "a gait was found (and verified, if verification was asked)")
    status: GaitStatus = fld("", "outcome: " + ", ".join(s.value for s in GaitStatus),
                             decode=GaitStatus, json_type="string (enum)")
    message: str = fld("", "what happened, for people (code reads `status`)")
    fixed_point: tuple = fld("m/s, rad, rad, rad/s", "section state (v, delta, theta, omega) "
                             "at left touchdown; JSON: an object with these four keys",
                             decode=_fixed_point, json_type="object")
    mean_speed: float = fld("m/s", "stride length / stride period", decode=num)
    stride_period: float = fld("s", "sum of the two stance durations", decode=num)
    stance_durations: tuple = fld("s", "left and right stance durations", decode=nums,
                                  json_type="list of 2 numbers")
    liftoff_legs: tuple = fld("", "leg (1-6) whose force reaches zero first, per stance",
                              decode=ints, json_type="list of integers")
    delta_theta_per_stride: float = fld("rad", "heading change per stride", decode=num)
    turning_radius_m: float = fld("m", "radius of the circle the COM follows (null: straight)",
                                  decode=num)
    eigenvalues: tuple = fld("", "the four eigenvalues [re, im] of the Poincare-map Jacobian",
                             decode=pairs, json_type="list of [number, number]")
    trivial_eigenvalue_index: int | None = fld("", "index of the heading eigenvalue (1)",
                                               decode=int)
    invariance_error: float | None = fld("", "max |DP[(v, delta, omega), theta]|, zero by "
                                         "rotation invariance", decode=opt_num)
    spectral_radius: float = fld("", "largest modulus of the three nontrivial eigenvalues",
                                 decode=num)
    stability_margin: float = fld("", "1 - spectral_radius", decode=num)
    stable: bool = fld("", "spectral_radius < 1")
    residual: float = fld("", "max |P(x) - x| over (v, delta, omega) of the exact stride map "
                          "and the scaled liftoff guards", decode=num)
    verification: dict | None = fld("", "the independent simulation check (`passed`, "
                                    "`return_error`, `jacobian_fd_error`, ...)", json_type="object or null")
    solver: dict = fld("", "`status`, `method`, `iterations`, `time_s`, `total_time_s` [s], "
                       "`attempts`; `continuation` where traced", json_type="object")
    feet_body_m: tuple = fld("m", "left-tripod feet [e1, e2] in the body frame (legs 1-3)",
                             decode=pairs, json_type="list of [number, number]")
    sensitivity: dict | None = fld(
        "result unit / parameter unit",
        "exact derivatives (analysis.sensitivity): result (`spectral_radius`, `margin`, "
        "`mean_speed`, `stride_period`, `fixed_point_v` ... `fixed_point_omega`, "
        "`abs_eigenvalue_1..3`, `moment_cost` [N^2 m^2 s]) -> parameter entry (`V_des`, `f_hz`, `m_kg`, `I_kg_m2`, "
        "`k_N_per_m`, `b1_e1` ... `c3_e2`) -> derivative in SI units; null where undefined "
        "(see `sensitivity_details.status`)", default=None, omit_none=True,
        json_type="object of objects")
    sensitivity_details: "SensitivityDetails | None" = fld(
        "", "elasticities, result values, statuses and units of `sensitivity`",
        decode=lambda d: SensitivityDetails.from_dict(d), default=None, omit_none=True,
        json_type="object")
    basin: "BasinRecord | None" = fld(
        "", "basin of attraction (analysis.basin): largest kicks of v, delta, omega at "
        "touchdown from which the gait returns, and 2-D slices", decode=lambda d: BasinRecord.from_dict(d),
        default=None, omit_none=True, json_type="object")
    warnings: tuple = fld("", "why the numbers may be numerically meaningless, each "
                          "{`kind`: " + ", ".join(w.value for w in GaitWarning) +
                          ", `message`}; empty when none", default=(),
                          decode=_warning_list, json_type="list of objects")
    branch: str | None = fld("", "arclength continuation only: the sheet of the straight "
                             "branch the gait lies on, `design` (the sheet continued from the "
                             "design state near V_pref) or `past fold <V_des> m/s` (beyond "
                             "that fold, seen from the design sheet); a speed between two "
                             "folds has one gait per sheet", default=None, omit_none=True)

    CONSTANTS: ClassVar[dict] = {"units": GAIT_UNITS}

    def to_dict(self) -> dict:
        out = super().to_dict()
        out["fixed_point"] = dict(zip(SECTION, self.fixed_point))
        return out

    @property
    def eigenvalues_complex(self) -> tuple:
        """The four eigenvalues as complex numbers."""
        return tuple(complex(re, im) for re, im in self.eigenvalues)


@dataclass(frozen=True)
class SensitivityDetails(_Record):
    """What goes with a gait's ``sensitivity`` (``sensitivity_details``)."""

    elasticity: dict = fld("", "result -> parameter -> d ln result / d ln parameter; null "
                           "where the parameter or the result is 0 or the derivative is "
                           "undefined", json_type="object of objects")
    values: dict = fld("SI", "result -> its value at the gait", json_type="object")
    status: dict = fld("", "result -> whether its derivative exists: "
                       + ", ".join(s.value for s in DerivativeStatus),
                       decode=lambda d: {k: DerivativeStatus(v) for k, v in d.items()},
                       json_type="object of strings (enum)")
    one_sided: dict = fld("result unit / parameter unit", "for a `tied` spectral radius "
                          "and margin: result -> {`decreasing`, `increasing`} -> parameter "
                          "-> one-sided derivative", json_type="object")
    units: dict = fld("", "result -> its unit (a derivative's unit is this over the "
                      "parameter's)", json_type="object")
    message: str = fld("", "method and undefined derivatives, for people")


@dataclass(frozen=True)
class BasinRecord(_Record):
    """Basin of attraction of a gait (``basin``, :mod:`hexopt.analysis.basin`)."""

    strides: int = fld("", "strides N within which the gait must return")
    tolerance: float = fld("", "return criterion: max over (v/v*, delta, omega/omega_ref) "
                           "of the distance to the fixed point after at most N strides "
                           "(see `scales`)", decode=num)
    scales: dict = fld("m/s, rad, rad/s", "scale of each coordinate in the return "
                       "criterion", json_type="object")
    extents: dict = fld("m/s, rad, rad/s", "coordinate (`v`, `delta`, `omega`) -> "
                        "{`minus`, `plus`}: the largest kick of that sign from which the "
                        "gait returns (bisection bracket's inner end; null: none up to "
                        "`max_kick`)", json_type="object")
    brackets: dict = fld("m/s, rad, rad/s", "coordinate -> sign -> [inside, outside] of the "
                         "bisection", json_type="object")
    max_kick: dict = fld("m/s, rad, rad/s", "coordinate -> largest kick searched",
                         json_type="object")
    slices: tuple = fld("", "2-D slices: `x`, `y` (coordinate names), `x_values`, "
                        "`y_values` (kicks), `returns` (rows over y, columns over x; "
                        "true where the gait returns), `strides_to_return`",
                        json_type="list of objects")
    message: str = fld("", "what happened, for people")


# --- bifurcations ----------------------------------------------------------------------------
@dataclass(frozen=True)
class Crossing(_Record):
    """A crossing of the unit circle by the spectral radius between two gaits of a branch,
    located by Brent's method in V_des (a pitchfork, fold, flip or Neimark-Sacker point;
    ``unknown`` where it was only bracketed)."""

    type: BifurcationKind = fld("", "pitchfork, fold, neimark-sacker, flip or unknown",
                                decode=BifurcationKind, json_type="string (enum)")
    V_des: float = fld("m/s", "desired speed at the crossing", decode=num)
    mean_speed: float = fld("m/s", "mean speed of the gait there", decode=num)
    f_hz: float = fld("Hz", "stride frequency there", decode=num)
    eigenvalue: tuple | None = fld("", "the critical eigenvalue [re, im] (null if not located)",
                                   decode=nums, json_type="[number, number] or null")
    symmetric: bool = fld("", "on a branch of straight (symmetric) gaits")
    verified: bool = fld("", "the gait at the crossing passed the simulation check")
    message: str = fld("", "how it was located, for people")


@dataclass(frozen=True)
class FoldSheet(_Record):
    """A verified gait next to a fold, on one of its two sheets."""

    f_hz: float = fld("Hz", "stride frequency", decode=num)
    V_des: float = fld("m/s", "desired speed", decode=num)
    verified: bool = fld("", "the re-solved gait is verified and on the traced curve")
    spectral_radius: float = fld("", "its spectral radius", decode=num)
    message: str = fld("", "the solve's message")


def _sheets(x):
    return tuple(FoldSheet.from_dict(s) for s in x)


@dataclass(frozen=True, kw_only=True)
class Fold(_Record):
    """A fold of the straight branch traced by pseudo-arclength in V_des (dV/ds changes
    sign).  Where it was only bracketed (``located`` false) the entry has no
    ``eigenvalue``, ``half_map_multiplier``, ``state`` or ``sheets``."""

    type: BifurcationKind = fld("", "always fold", decode=BifurcationKind,
                                json_type="string (enum)")
    V_des: float = fld("m/s", "desired speed at the fold", decode=num)
    f_hz: float = fld("Hz", "stride frequency at the fold", decode=num)
    mean_speed: float = fld("m/s", "mean of the two sheets' mean speeds", decode=num)
    symmetric: bool = fld("", "on a branch of straight gaits")
    located: bool = fld("", "located by Brent on dc/ds (false: bracketed only)")
    verified: bool = fld("", "both sheets next to it are verified gaits")
    eigenvalue: tuple | None = fld("", "eigenvalue [re, im] of DP nearest 1 next to the fold "
                                   "(located only)", decode=nums, default=None,
                                   omit_none=True, json_type="[number, number] or null")
    half_map_multiplier: tuple | None = fld("", "multiplier [re, im] of the reflected half map "
                                            "nearest +1, at the fold (located only)",
                                            decode=nums, default=None, omit_none=True,
                                            json_type="[number, number] or null")
    state: tuple | None = fld("rad, m/s, m/s, rad/s, s", "condensed unknowns z at the fold "
                              "(located only)", decode=nums, default=None, omit_none=True,
                              json_type="list of numbers")
    sheets: tuple | None = fld("", "the gaits re-solved on both sides, each `f_hz`, `V_des`, "
                               "`verified`, `spectral_radius`, `message` (located only)",
                               decode=_sheets, default=None, omit_none=True,
                               json_type="list of objects")
    message: str = fld("", "how it was located, for people")

    def to_dict(self) -> dict:
        out = super().to_dict()
        if self.located:  # a located fold has every key, null where undefined
            for k in ("eigenvalue", "half_map_multiplier", "state", "sheets"):
                out.setdefault(k, None)
            out["message"] = out.pop("message")
        return out


def bifurcation_from_dict(d: dict):
    """A :class:`Fold` (arclength, has ``located``) or a :class:`Crossing`."""
    return (Fold if "located" in d else Crossing).from_dict(d)


# --- circling ---------------------------------------------------------------------------------
def _stop_status(x):
    return CurveEnd(x)


@dataclass(frozen=True)
class CirclingFamily(_Record):
    """The circling family grown from a pitchfork in one direction of asymmetry."""

    pitchfork_V_des: float = fld("m/s", "V_des of the pitchfork it starts at", decode=num)
    n_family: int = fld("", "members traced")
    stopped: str = fld("", "why the family ended, for people")
    status: CurveEnd = fld("", "why the family ended: " + ", ".join(e.value for e in CurveEnd),
                           decode=_stop_status, json_type="string (enum)")
    amplitude_range_rad_s: tuple | None = fld("rad/s", "first and last asymmetry amplitude "
                                              "A = omega_R + omega_L", decode=nums,
                                              json_type="[number, number] or null")
    V_des_range: tuple | None = fld("m/s", "smallest and largest V_des of the members",
                                    decode=nums, json_type="[number, number] or null")
    side: str | None = fld("", "above or below the pitchfork speed (sub-/supercritical)")
    gaits_found: int = fld("", "verified circling gaits solved from it (in `gaits`)")


@dataclass(frozen=True)
class SearchRecord(_Record):
    """The circling search at one unstable straight gait: a kicked long run and what it
    settled to."""

    V_des: float = fld("m/s", "desired speed", decode=num)
    f_hz: float = fld("Hz", "stride frequency", decode=num)
    strides: int = fld("", "strides simulated")
    kick_rad_s: float = fld("rad/s", "yaw-rate kick off the straight gait", decode=num)
    period: int | None = fld("strides", "period the motion settled to (null: none)")
    mean_turn_rad_per_stride: float | None = fld("rad", "mean heading change per stride over "
                                                 "the last strides", decode=opt_num)
    liftoff_patterns: tuple = fld("", "distinct (left, right) lifting-leg pairs seen",
                                  decode=int_pairs, json_type="list of [integer, integer]")
    n_stances_past_kink: int | None = fld("", "stances that lasted longer than pi/Omega")
    status: SearchStatus = fld("", "outcome: " + ", ".join(s.value for s in SearchStatus),
                               decode=SearchStatus, json_type="string (enum)")
    message: str = fld("", "what happened, for people")


ORBIT_UNITS = {"section_states": "(m/s, rad, rad, rad/s)", "stance_durations": "s",
               "delta_theta_per_period": "rad", "mean_speed": "m/s"}


@dataclass(frozen=True)
class PeriodicOrbitRecord(_Record):
    """A period-k orbit (k strides, 2k stances) solved by multiple shooting."""

    V_des: float = fld("m/s", "desired speed", decode=num)
    f_hz: float = fld("Hz", "stride frequency", decode=num)
    symmetric: bool = fld("", "always false")
    success: bool = fld("", "found and verified")
    message: str = fld("", "what happened, for people")
    period_strides: int = fld("strides", "k")
    section_states: tuple = fld("m/s, rad, rad, rad/s", "section state at each left touchdown",
                                decode=pairs, json_type="list of 4-lists")
    stance_durations: tuple = fld("s", "the 2k stance durations", decode=nums,
                                  json_type="list of numbers")
    liftoff_legs: tuple = fld("", "lifting leg (1-6) of each stance", decode=ints,
                              json_type="list of integers")
    delta_theta_per_period: float = fld("rad", "heading change over the period", decode=num)
    delta_theta_per_stride: float = fld("rad", "the same per stride", decode=num)
    mean_speed: float = fld("m/s", "path length / period", decode=num)
    eigenvalues: tuple = fld("", "eigenvalues [re, im] of the k-stride map", decode=pairs,
                             json_type="list of [number, number]")
    spectral_radius: float | None = fld("", "largest nontrivial modulus", decode=opt_num)
    stable: bool | None = fld("", "spectral_radius < 1")
    verification: dict | None = fld("", "the simulation check", json_type="object or null")

    CONSTANTS: ClassVar[dict] = {"units": ORBIT_UNITS}


# --- optimum ---------------------------------------------------------------------------------
@dataclass(frozen=True)
class OptimumRecord(_Record):
    """An optimal design, the NLP's view of it and its independent re-check (``optimum``)."""

    success: bool = fld("", "Ipopt converged and every re-checked gait was verified")
    status: str = fld("", "Ipopt's return status (a solver string, not a hexopt enum)")
    message: str = fld("", "what happened, for people")
    objective: str = fld("", "max_margin, min_moment or min_peak_moment; actuation_margin, "
                         "actuation_moment, actuation_work, actuation_force_deviation or "
                         "actuation_weighted for an actuation problem")
    value: float = fld("see value_unit", "the objective in physical units", decode=num)
    value_unit: str = fld("", "unit of `value`")
    variables: list = fld("", "`name`, `unit`, `value`, `lower`, `upper`, `initial` per design "
                          "variable", json_type="list of objects")
    feet_body_m: tuple | None = fld("m", "optimal left-tripod feet [e1, e2] at the first speed",
                                    decode=pairs, json_type="list of [number, number] or null")
    designs: list = fld("", "per speed: `V_des` [m/s], `f_hz` [Hz], `feet_body_m` [m], "
                        "`d_shift_m` [m], `l_follows_shift`", json_type="list of objects")
    margin: float = fld("", "smallest re-checked stability margin over the speeds", decode=num)
    moment_cost_N2m2s: float = fld("N^2 m^2 s", "summed re-checked moment cost", decode=num)
    nlp: list = fld("", "per speed, the NLP's margin, moduli, moment cost, peak moment, mean "
                    "speed", json_type="list of objects")
    recheck: list = fld("", "per speed, the gait re-solved from scratch and verified",
                        json_type="list of objects")
    initial: list = fld("", "the same measures for the starting design",
                        json_type="list of objects")
    solver: dict = fld("s", "`status`, `iterations`, `time_s`, `build_s`, `total_s`",
                       json_type="object")
    spec: dict | None = fld("", "the design specification (objective, bounds, speeds)",
                            json_type="object or null")
    work_J: float | None = fld("J", "positive work of the six actuators over a stride, from "
                               "the NLP (actuation problems only)", decode=opt_num,
                               default=None, omit_none=True, json_type="number or absent")
    force_deviation: float | None = fld("-", "RMS deviation of the foot forces from the "
                                        "measured pattern over the peaks, from the NLP "
                                        "(actuation problems only)", decode=opt_num,
                                        default=None, omit_none=True,
                                        json_type="number or absent")
