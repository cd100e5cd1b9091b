"""The YAML problem file: schema, loading, ``--set`` overrides and error messages.

A problem file describes one study: the animal (``model``), the speed protocol
(``protocol``), the solver settings, what to analyse, what to optimise, what to simulate and
what to write.  Every key is optional except inside the mappings that need them; unknown keys
are errors at every level.  ``hexopt validate FILE`` checks a file without solving.

Example (every value shown is the default, except ``speeds``)::

    name: protocol1
    model: {mass_kg: 0.0025, posture: sprawled}
    protocol:
      speeds: {start: 0.10, stop: 0.60, num: 51}     # V_des [m/s]
      frequency: {protocol: 1}                       # f(V_des) [Hz]
      touchdown: nominal

Every invalid input raises :class:`hexopt.errors.ProblemError` whose message names the file,
the key path (``model.mass_kg``), the value and what is allowed.
"""

from __future__ import annotations

import difflib
import math
import re
from pathlib import Path
from typing import Annotated, Literal, Optional, Union, get_args

import numpy as np
import yaml
from pydantic import (BaseModel, ConfigDict, Discriminator, Field, PrivateAttr, Strict, Tag,
                      ValidationError, field_validator, model_validator)
from pydantic_core import PydanticCustomError

from hexopt.errors import ParameterError, ProblemError
from hexopt.params import (DEFAULT_JOINTS, F_PREF, TABLE1_AMPLITUDES, TABLE1_FEET,
                                 TABLE1_HARMONICS, V_PREF, Design, Params)
from hexopt.model.laws import (PROTOCOL_FREQUENCY, TOUCHDOWN_LAWS, FrequencyLaw,
                                      touchdown_feet)

__all__ = ["Problem", "load_problem", "apply_overrides", "MIN_FOOT_DISTANCE_M"]
#: Largest actuation ``min_margin``: 1 - RHO_MIN_MAXIMISED^2 of
#: :mod:`hexopt.design.actuation.nlp` (not imported here: validation stays free of CasADi;
#: a test checks they agree).
MAX_MARGIN = 1.0 - 0.1 ** 2

#: A foot closer than this to the COM [m] gives a leg of (nearly) zero length at touchdown.
MIN_FOOT_DISTANCE_M = 1e-4
_DEFAULT = Params()

# ---------------------------------------------------------------------------------------
# Scalar and array types.  Scalars are strict (no "0.1" strings, no booleans as numbers,
# no 4.0 as an int); YAML lists are accepted for tuples.  NaN and infinity are rejected.
Num = Annotated[float, Strict(), Field(allow_inf_nan=False)]
Int = Annotated[int, Strict()]
Bool = Annotated[bool, Strict()]
#: A study or scan name: it names its results folder (letters, digits, '_', '.', '-').
NAME_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9_.-]*$"
Pair = Annotated[tuple[Num, ...], Field(min_length=2, max_length=2)]
Pairs3 = Annotated[tuple[Pair, ...], Field(min_length=3, max_length=3)]
IntPair = Annotated[tuple[Int, ...], Field(min_length=2, max_length=2)]
TouchdownName = Literal[TOUCHDOWN_LAWS]  # type: ignore[valid-type]

#: Tags of the tagged unions below; they appear in pydantic error locations and are hidden.
_TAGS: set[str] = set()


def _tagged_union(tagger, message, **members):
    """A union picked by ``tagger(value) -> tag``; tag None gives the error ``message``."""
    _TAGS.update(members)
    options = tuple(Annotated[t, Tag(name)] for name, t in members.items())
    return Annotated[Union[options], Discriminator(tagger, custom_error_type="hexopt_union",
                                                    custom_error_message=message)]


def _reject(key, value, allowed):
    """Fail a model validator, pointing at ``key`` (relative to the model) and ``value``."""
    raise PydanticCustomError("hexopt_invalid", "{allowed}",
                              {"key": key, "value": value, "allowed": allowed})


class _Section(BaseModel):
    """Base of every mapping in the file: frozen, strict about unknown keys."""

    model_config = ConfigDict(extra="forbid", frozen=True, validate_default=True)

    @model_validator(mode="before")
    @classmethod
    def _known_keys(cls, data):
        # Reported here (not by extra="forbid") to list the allowed keys and suggest one.
        if isinstance(data, dict):
            for key in data:
                if key not in cls.model_fields:
                    allowed = list(cls.model_fields)
                    close = difflib.get_close_matches(str(key), allowed, n=1)
                    hint = f"; did you mean {close[0]!r}?" if close else ""
                    raise PydanticCustomError(
                        "hexopt_unknown_key", "allowed keys here: {allowed}{hint}",
                        {"key": str(key), "value": data[key], "allowed": ", ".join(allowed),
                         "hint": hint})
        return data


# ---------------------------------------------------------------------------------------
# model:
class ModelSection(_Section):
    """Animal and force pattern (Table 1 of the paper by default)."""

    mass_kg: Num = Field(_DEFAULT.m, gt=0, description=f"Body mass m [kg], > 0; default {_DEFAULT.m} (Table 1).")
    inertia_kg_m2: Num = Field(_DEFAULT.I, gt=0, description=f"Yaw moment of inertia I about the COM [kg m^2], > 0; default {_DEFAULT.I} (Table 1).")
    stiffness_N_per_m: Num = Field(_DEFAULT.k, gt=0, description=f"Leg spring stiffness k [N/m], > 0; default {_DEFAULT.k} (the paper prints '1 Nm').")
    feet_body_m: Pairs3 = Field(TABLE1_FEET, description=f"Nominal foot touchdown points of legs 1-3 in body coordinates (e1 lateral, e2 forward) [m]; 3 pairs, no foot on the body axis (e1 = 0) or within {MIN_FOOT_DISTANCE_M} m of the COM; default {[list(b) for b in TABLE1_FEET]} (Table 1).")
    force_amplitudes_N: Pairs3 = Field(TABLE1_AMPLITUDES, description=f"Design force amplitudes (A_x, A_y) of legs 1-3 [N], A_x nonzero, fore-aft impulses cancelling over a stance; default {[list(a) for a in TABLE1_AMPLITUDES]} (Table 1).")
    force_harmonics: Annotated[tuple[IntPair, ...], Field(min_length=3, max_length=3)] = Field(TABLE1_HARMONICS, description=f"Harmonic numbers (C_x, C_y) of F = A sin(C Omega t) for legs 1-3, whole numbers >= 1, C_y a multiple of C_x; default {[list(c) for c in TABLE1_HARMONICS]} (eq. 9).")
    joints_body_m: Pairs3 = Field(DEFAULT_JOINTS, description=f"Coxa-femur joint points of legs 1-3 in body coordinates [m], for joint moments (Sect. 4.3); default {[list(j) for j in DEFAULT_JOINTS]} (a guess: the paper gives none).")
    posture: Literal["sprawled", "upright"] = Field("sprawled", description="'sprawled' (Table 1 forces) or 'upright' (Sect. 4.1: front and hind fore-aft forces take the middle leg's sin 2 Omega t pattern at a third of its peak); default 'sprawled'.")
    feet_convention: Literal["physical", "printed"] = Field("physical", description="'physical': feet fixed in inertial space at touchdown (Table 2); 'printed': eq. (7) as printed, feet turning with the body; default 'physical'.")

    @field_validator("feet_body_m")
    @classmethod
    def _feet_have_length(cls, feet):
        bad = _foot_problem(feet)
        if bad:
            _reject(f"[{bad[0]}]", feet[bad[0]], bad[1])
        return feet

    @model_validator(mode="after")
    def _params_valid(self):
        # The model layer owns the physics checks (e.g. the fore-aft impulse); reuse them.
        try:
            self.params()
        except ParameterError as err:
            name = err.name.split("[")[0].split(".")[0]
            key = _PARAM_KEYS.get(name, name) + err.name[len(name):]
            _reject(key, err.value, err.allowed)
        return self

    def params(self) -> Params:
        """The validated :class:`~hexopt.params.Params` of this section."""
        kwargs = dict(m=self.mass_kg, I=self.inertia_kg_m2, k=self.stiffness_N_per_m,
                      feet=self.feet_body_m, amplitudes=self.force_amplitudes_N,
                      harmonics=self.force_harmonics, joints=self.joints_body_m,
                      feet_convention=self.feet_convention)
        return Params.upright(**kwargs) if self.posture == "upright" else Params(**kwargs)


#: Params field -> key of the model section (to translate ParameterError names).
_PARAM_KEYS = {"m": "mass_kg", "I": "inertia_kg_m2", "k": "stiffness_N_per_m",
               "feet": "feet_body_m", "amplitudes": "force_amplitudes_N",
               "harmonics": "force_harmonics", "joints": "joints_body_m",
               "feet_convention": "feet_convention"}


def _foot_problem(feet):
    """``(leg index, what is wrong)`` for the first unusable foot, or None.

    A foot on the body axis (e1 = 0) lies on the line along which the hip d_i moves, so the
    leg has no lateral component at touchdown, the hip can pass through the foot (zero leg
    length, undefined spring direction) and eq. (10) divides by zero.  A foot within
    ``MIN_FOOT_DISTANCE_M`` of the COM gives a leg of nearly zero length at touchdown.
    """
    for i, (e1, e2) in enumerate(feet):
        if e1 == 0.0:
            return i, (f"leg {i + 1}: a foot off the body axis (e1 != 0); a foot on the axis "
                       "can coincide with the moving hip (zero leg length)")
        if math.hypot(e1, e2) < MIN_FOOT_DISTANCE_M:
            return i, (f"leg {i + 1}: a foot at least {MIN_FOOT_DISTANCE_M} m from the COM "
                       "(else the leg has zero length at touchdown)")
    return None


# ---------------------------------------------------------------------------------------
# protocol.speeds and grids
class Grid(_Section):
    """``num`` evenly spaced values from ``start`` to ``stop`` inclusive (numpy.linspace)."""

    start: Num = Field(gt=0, description="First value (> 0), in the unit of the key [m/s or Hz].")
    stop: Num = Field(gt=0, description="Last value (>= start), in the unit of the key [m/s or Hz].")
    num: Int = Field(ge=1, description="Number of values, >= 1 (with num > 1, stop > start).")

    @model_validator(mode="after")
    def _ordered(self):
        if self.stop < self.start:
            _reject("stop", self.stop, f"stop >= start = {self.start}")
        if self.num > 1 and self.stop == self.start:
            _reject("stop", self.stop, f"stop > start = {self.start} when num = {self.num} "
                    "(else the values repeat)")
        return self

    def values(self) -> np.ndarray:
        return np.linspace(self.start, self.stop, self.num)


def _speeds_tag(v):
    if isinstance(v, (list, tuple)):
        return "<list>"
    if isinstance(v, (dict, Grid)):
        return "<grid>"
    return None


def _check_speed_list(speeds):
    if len(speeds) == 0:
        raise ValueError("at least one speed")
    for i, v in enumerate(speeds):
        if v <= 0:
            raise ValueError(f"speeds > 0 m/s (speeds[{i}] = {v}; the map coordinate delta, "
                             "the angle of the COM velocity, needs a moving body)")
        if i and v <= speeds[i - 1]:
            raise ValueError(f"strictly increasing speeds without repeats (speeds[{i}] = {v} "
                             f"<= speeds[{i - 1}] = {speeds[i - 1]})")
    return speeds


SpeedList = Annotated[tuple[Num, ...], Field()]
Speeds = _tagged_union(
    _speeds_tag, "a list of speeds [m/s] or a mapping {start, stop, num}",
    **{"<list>": SpeedList, "<grid>": Grid})


# ---------------------------------------------------------------------------------------
# protocol.frequency
class _Frequency(_Section):
    def to_law(self, speeds) -> FrequencyLaw:  # pragma: no cover - abstract
        raise NotImplementedError


class ConstantFrequency(_Frequency):
    """f = f_hz at every speed."""

    law: Literal["constant"] = Field("constant", description="'constant'.")
    f_hz: Num = Field(F_PREF, gt=0, description=f"Stride frequency [Hz], > 0; default {F_PREF}.")

    def to_law(self, speeds=None) -> FrequencyLaw:
        return FrequencyLaw.constant(self.f_hz)

    def describe(self) -> str:
        return f"{self.f_hz:g} Hz at every speed"


class LineFrequency(_Frequency):
    """f = f_ref + slope (V_des - v_ref), held constant above ``cap_mps`` if given."""

    law: Literal["line"] = Field("line", description="'line'.")
    f_ref_hz: Num = Field(F_PREF, gt=0, description=f"Frequency at v_ref [Hz], > 0; default {F_PREF}.")
    slope_hz_per_mps: Num = Field(30.0, description="Slope df/dV_des [Hz per m/s]; default 30 (docs/design.md: 13 Hz at 0.35 m/s).")
    v_ref_mps: Num = Field(V_PREF, gt=0, description=f"Reference speed [m/s], > 0; default {V_PREF}.")
    cap_mps: Optional[Num] = Field(None, gt=0, description="Speed [m/s] above which f stays at its value there (0.35 for protocols III/IV); default null (no cap).")

    def f_at(self, V_des: float) -> float:
        """f [Hz] at ``V_des`` [m/s]."""
        v = V_des if self.cap_mps is None else min(V_des, self.cap_mps)
        return self.f_ref_hz + self.slope_hz_per_mps * (v - self.v_ref_mps)

    def to_law(self, speeds) -> FrequencyLaw:
        # Knots at the ends of the speed range (and the cap inside it): exact there, and
        # f > 0 at the knots means f > 0 at every requested speed.
        lo, hi, cap = float(np.min(speeds)), float(np.max(speeds)), self.cap_mps
        knots = sorted({lo, hi} | ({cap} if cap is not None and lo < cap < hi else set()))
        f = [self.f_at(v) for v in knots]
        for v, fv in zip(knots, f):
            if fv <= 0:
                raise ParameterError("protocol.frequency", _plain(self), f"a line with f > 0 Hz "
                                     f"at every speed; it gives {fv:.4g} Hz at V_des = {v:g} m/s")
        return FrequencyLaw(tuple(knots), tuple(f))

    def describe(self) -> str:
        cap = f", held above {self.cap_mps:g} m/s" if self.cap_mps is not None else ""
        return (f"{self.f_ref_hz:g} + {self.slope_hz_per_mps:g} (V_des - {self.v_ref_mps:g}) "
                f"Hz{cap}")


class TableFrequency(_Frequency):
    """Piecewise-linear f through (speeds_mps[i], f_hz[i]), constant beyond the ends."""

    law: Literal["table"] = Field("table", description="'table'.")
    speeds_mps: Annotated[tuple[Num, ...], Field(min_length=1)] = Field(description="Knot speeds [m/s], strictly increasing, at least one.")
    f_hz: Annotated[tuple[Num, ...], Field(min_length=1)] = Field(description="Frequencies at the knots [Hz], each > 0, as many as speeds_mps.")

    @model_validator(mode="after")
    def _consistent(self):
        if len(self.f_hz) != len(self.speeds_mps):
            _reject("f_hz", self.f_hz, f"as many frequencies as speeds_mps ({len(self.speeds_mps)})")
        for i, f in enumerate(self.f_hz):
            if f <= 0:
                _reject(f"f_hz[{i}]", f, "a frequency > 0 Hz")
        for i in range(1, len(self.speeds_mps)):
            if self.speeds_mps[i] <= self.speeds_mps[i - 1]:
                _reject("speeds_mps", self.speeds_mps, "strictly increasing knot speeds")
        return self

    def to_law(self, speeds=None) -> FrequencyLaw:
        return FrequencyLaw(tuple(self.speeds_mps), tuple(self.f_hz))

    def describe(self) -> str:
        return f"piecewise linear through {len(self.f_hz)} (V_des, f) points"


class PaperFrequency(_Frequency):
    """The frequency law of the paper's protocol I-IV (Sect. 3.2, docs/design.md, Conventions)."""

    protocol: Literal[1, 2, 3, 4] = Field(description="1: 10 Hz; 2: 10 + 30 (V_des - 0.25) Hz; 3 and 4: that line up to 0.35 m/s, then 13 Hz.")

    def to_law(self, speeds=None) -> FrequencyLaw:
        return PROTOCOL_FREQUENCY[self.protocol]

    def describe(self) -> str:
        return f"protocol {'I II III IV'.split()[self.protocol - 1]} of the paper"


def _frequency_tag(v):
    if isinstance(v, (int, float)) and not isinstance(v, bool):
        return "<number>"
    if isinstance(v, _Frequency):
        return {ConstantFrequency: "<constant>", LineFrequency: "<line>",
                TableFrequency: "<table>", PaperFrequency: "<protocol>"}[type(v)]
    if isinstance(v, dict):
        law = v.get("law")
        if isinstance(law, str) and law in ("constant", "line", "table"):
            return f"<{law}>"
        if "law" not in v and "protocol" in v:
            return "<protocol>"
    return None


Frequency = _tagged_union(
    _frequency_tag, "a frequency in Hz, {law: constant, f_hz}, {law: line, f_ref_hz, "
    "slope_hz_per_mps, v_ref_mps, cap_mps}, {law: table, speeds_mps, f_hz} or {protocol: 1|2|3|4}",
    **{"<number>": Annotated[Num, Field(gt=0)], "<constant>": ConstantFrequency,
       "<line>": LineFrequency, "<table>": TableFrequency, "<protocol>": PaperFrequency})


# ---------------------------------------------------------------------------------------
# protocol.touchdown
class TouchdownSpec(_Section):
    """A touchdown law with an explicit breakpoint speed."""

    law: TouchdownName = Field(description=f"One of {', '.join(TOUCHDOWN_LAWS)}.")
    breakpoint_mps: Num = Field(V_PREF, gt=0, description=f"Speed [m/s] above which the feet move (Appendix); default {V_PREF}.")


def _touchdown_tag(v):
    if isinstance(v, str):
        return "<name>"
    if isinstance(v, (dict, TouchdownSpec)):
        return "<spec>"
    return None


Touchdown = _tagged_union(
    _touchdown_tag, f"one of {', '.join(TOUCHDOWN_LAWS)} or a mapping {{law, breakpoint_mps}}",
    **{"<name>": TouchdownName, "<spec>": TouchdownSpec})


class ProtocolSection(_Section):
    """Speed protocol: desired speeds, frequency law, touchdown law, hip shifts."""

    speeds: Speeds = Field((V_PREF,), description=f"Desired speeds V_des [m/s]: a list, > 0 and strictly increasing, or {{start, stop, num}}; default [{V_PREF}].")
    frequency: Frequency = Field(F_PREF, description=f"Stride frequency law f(V_des) [Hz]: a number, {{law: constant|line|table, ...}} or {{protocol: 1-4}}; default {F_PREF}.")
    touchdown: Touchdown = Field("nominal", description=f"Foot touchdown law: {', '.join(TOUCHDOWN_LAWS)} (Appendix as printed / the text's 'forward and out'), or {{law, breakpoint_mps}}; default 'nominal'.")
    d_shift_m: Annotated[tuple[Num, ...], Field(min_length=3, max_length=3)] = Field((0.0, 0.0, 0.0), description="Constant hip shifts of legs 1-3 along e2 [m] (Sect. 4.3), mirrored to legs 4-6; default [0, 0, 0].")
    l_follows_shift: Bool = Field(True, description="Recompute l_i(t) with the shifted hips (keeps the design force magnitude); default true.")

    @field_validator("speeds")
    @classmethod
    def _speed_list(cls, speeds):
        return _check_speed_list(speeds) if isinstance(speeds, tuple) else speeds

    def speed_values(self) -> np.ndarray:
        return self.speeds.values() if isinstance(self.speeds, Grid) else np.array(self.speeds)

    def frequency_law(self) -> FrequencyLaw:
        if isinstance(self.frequency, float):
            return FrequencyLaw.constant(self.frequency)
        return self.frequency.to_law(self.speed_values())

    def touchdown_law(self) -> tuple[str, float]:
        """``(law, breakpoint_mps)`` of the touchdown law."""
        if isinstance(self.touchdown, TouchdownSpec):
            return self.touchdown.law, self.touchdown.breakpoint_mps
        return self.touchdown, V_PREF


# ---------------------------------------------------------------------------------------
class SolverSection(_Section):
    """Transcription and NLP solver settings."""

    intervals: Int = Field(40, ge=4, description="Multiple-shooting intervals per stance, integer >= 4; default 40.")
    formulation: Literal["symmetric", "full"] = Field("symmetric", description="'symmetric': half stride with the mirror symmetry (straight gaits); 'full': whole stride (also circling gaits); default 'symmetric'.")
    tol: Num = Field(1e-10, gt=0, description="Ipopt tolerance on the shooting equations [-], > 0; default 1e-10.")
    max_iter: Int = Field(200, ge=1, description="Ipopt iteration budget per NLP solve of a point, integer >= 1; a point that exhausts it fails with status iteration_limit; default 200.")
    max_wall_time: Optional[Num] = Field(60.0, gt=0, description="Wall-time budget of one point's gait solve [s], > 0, or null for none: each Ipopt call stops at it and no further lifting leg is tried once it is spent; the point then fails with status time_limit; default 60.")
    method: Literal["auto", "ipopt"] = Field("auto", description="'auto': Newton on the square shooting equations first, kept only if every force and bound of the NLP holds, else Ipopt; 'ipopt': always Ipopt on the full NLP; default 'auto'.")


class Region(_Section):
    """A (V_des, f) grid on which to map stability (Fig. 14)."""

    speeds_mps: Grid = Field(description="Desired speeds V_des [m/s] as {start, stop, num}.")
    frequencies_hz: Grid = Field(description="Stride frequencies f [Hz] as {start, stop, num}.")
    touchdown: Annotated[tuple[TouchdownName, ...], Field(min_length=1)] = Field(("nominal",), description=f"Touchdown laws to map, a non-empty list of {', '.join(TOUCHDOWN_LAWS)}; default [nominal].")

    @field_validator("touchdown")
    @classmethod
    def _unique(cls, laws):
        if len(set(laws)) != len(laws):
            raise ValueError("each touchdown law at most once")
        return laws


BasinCoordinate = Literal["v", "delta", "omega"]


class BasinSlice(_Section):
    """One 2-D slice of a basin of attraction: kicks of two section coordinates on a grid."""

    x: BasinCoordinate = Field("delta", description="Coordinate on the horizontal axis: v [m/s], delta [rad] or omega [rad/s]; default 'delta'.")
    y: BasinCoordinate = Field("omega", description="Coordinate on the vertical axis (not x); default 'omega'.")

    @model_validator(mode="after")
    def _distinct(self):
        if self.x == self.y:
            _reject("y", self.y, f"a coordinate other than x = {self.x!r}")
        return self


class BasinSection(_Section):
    """Basins of attraction by simulation (``analysis.basin``)."""

    strides: Int = Field(100, ge=1, le=100000, description="N: a kicked gait must come back within this many strides, integer 1-100000; default 100.")
    tolerance: Num = Field(1e-3, gt=0, description="Back means max(|v - v*| / v*, |delta - delta*| / 1 rad, |omega - omega*| / 1 rad/s) at a left touchdown below this [-], > 0; default 1e-3.")
    max_kick_v_mps: Num = Field(0.2, gt=0, description="Largest kick of the touchdown speed v searched, each sign [m/s], > 0; default 0.2.")
    max_kick_delta_rad: Num = Field(1.5, gt=0, description="Largest kick of the velocity heading delta searched, each sign [rad], > 0; default 1.5.")
    max_kick_omega_radps: Num = Field(30.0, gt=0, description="Largest kick of the yaw rate omega searched, each sign [rad/s], > 0; default 30.")
    bisection_steps: Int = Field(30, ge=1, le=60, description="Bisection steps on each ray after a coarse scan of 16 kicks (the boundary is found to max_kick * 2^-steps / 16), integer 1-60; default 30.")
    grid: Int = Field(21, ge=3, le=201, description="Grid points per axis of each slice (odd: the gait itself is a grid point), integer 3-201; default 21.")
    slices: tuple[BasinSlice, ...] = Field((BasinSlice(), BasinSlice(x="v", y="delta")), description="2-D slices, each {x, y}; default [{x: delta, y: omega}, {x: v, y: delta}]; [] for none.")
    speeds_mps: Optional[tuple[Num, ...]] = Field(None, description="V_des [m/s] of the straight gaits to analyse (each must be a requested speed); default null: the requested speed nearest 0.25 m/s.")


class AnalysisSection(_Section):
    """What to compute about the gaits found."""

    verify: Bool = Field(True, description="Check every fixed point with an event-detecting simulation and a finite-difference Jacobian; default true.")
    bifurcations: Bool = Field(True, description="Locate bifurcations along the speed range; default true.")
    circling: Bool = Field(True, description="Follow circling (asymmetric) gaits from symmetry-breaking bifurcations; default true.")
    continuation: Literal["natural", "arclength"] = Field("natural", description="Continuation along the speeds: 'natural' (each speed warm-started from its neighbour, step halved on failure; parallel with --workers, resumable) or 'arclength' (pseudo-arclength trace of the straight branch with steps no larger than the speed spacing, so it passes folds; a verified gait each time the branch passes a requested speed, once per sheet past a fold, in order of arclength; folds reported under bifurcations; one process, no --resume); default 'natural'.")
    region: Optional[Region] = Field(None, description="Optional (V_des, f) stability map {speeds_mps, frequencies_hz, touchdown}; default null (none).")
    sensitivity: Bool = Field(False, description="Exact derivatives of every verified gait's spectral radius, margin, <v>, stride period, fixed point, eigenvalue moduli and moment cost [N^2 m^2 s] with respect to every parameter entry (V_des [m/s], f_hz [Hz], m_kg [kg], I_kg_m2 [kg m^2], k_N_per_m [N/m], b1_e1..b3_e2 [m], A1_x..A3_y [N], d_shift* [m], c* [m]), raw (SI) and as elasticities, written to each gait's `sensitivity` and `sensitivity_details`, with a ranked bar figure of the margin elasticities of the straight gait nearest 0.25 m/s (sensitivity.png); default false.")
    basin: Optional[BasinSection] = Field(None, description="Basins of attraction by simulation {strides, tolerance, max_kick_*, bisection_steps, grid, slices, speeds_mps}: written to each analysed gait's `basin`, with a figure per slice (basin_<V_des>.png for the first, basin_<V_des>_<x>_<y>.png for the others) marking the kicks of Figs. 9-10; default null (none).")


class DesignSection(_Section):
    """Optimal design: what is free, what to optimise, constraints."""

    objective: Literal["none", "min_moment", "min_peak_moment", "max_margin"] = Field("none", description="'none', 'min_moment' (joint moments, Sect. 4.3), 'min_peak_moment' or 'max_margin' (stability margin 1 - spectral radius); default 'none'.")
    feet_lower_m: Optional[Pairs3] = Field(None, description="Lower bounds on the feet of legs 1-3 (e1, e2) [m] when the feet are free; null (default) = feet fixed.")
    feet_upper_m: Optional[Pairs3] = Field(None, description="Upper bounds on the feet of legs 1-3 (e1, e2) [m], >= the lower ones; given together with feet_lower_m.")
    frequency_bounds_hz: Optional[Annotated[tuple[Num, ...], Field(min_length=2, max_length=2)]] = Field(None, description="[lo, hi] bounds on the stride frequency [Hz], 0 < lo <= hi, when f is free at each speed; default null (f from the law).")
    target_speed_mps: Optional[Num] = Field(None, gt=0, description="Constraint on the true mean speed <v> [m/s], > 0; default null (none).")
    min_margin: Optional[Num] = Field(None, le=1, description="Minimum stability margin 1 - spectral radius [-], <= 1; default null (none).")

    @model_validator(mode="after")
    def _bounds(self):
        lo, hi = self.feet_lower_m, self.feet_upper_m
        if (lo is None) != (hi is None):
            key = "feet_upper_m" if hi is None else "feet_lower_m"
            _reject(key, None, "feet_lower_m and feet_upper_m given together (or both null)")
        if lo is not None:
            for i in range(3):
                for j, axis in enumerate(("e1", "e2")):
                    if lo[i][j] > hi[i][j]:
                        _reject(f"feet_lower_m[{i}][{j}]", lo[i][j],
                                f"a lower bound <= the upper bound feet_upper_m[{i}][{j}] = "
                                f"{hi[i][j]} (leg {i + 1}, {axis})")
        fb = self.frequency_bounds_hz
        if fb is not None:
            if fb[0] <= 0:
                _reject("frequency_bounds_hz[0]", fb[0], "a lower frequency bound > 0 Hz")
            if fb[0] > fb[1]:
                _reject("frequency_bounds_hz", fb, "[lo, hi] with lo <= hi")
        return self


Band = Annotated[tuple[Num, ...], Field(min_length=2, max_length=2)]


class ActuationWeights(_Section):
    """Weights of the terms of a weighted actuation objective (each term scaled by its
    value at the paper's inputs)."""

    margin: Num = Field(0.0, ge=0, description="Weight of the eigenvalue-modulus bound (maximises the margin) [-]; default 0.")
    moment: Num = Field(0.0, ge=0, description="Weight of the coxa-femur moment cost [-]; default 0.")
    work: Num = Field(0.0, ge=0, description="Weight of the positive actuator work [-]; default 0.")
    force_deviation: Num = Field(0.0, ge=0, description="Weight of the mean square force deviation [-]; default 0.")

    def items(self):
        return [(k, getattr(self, k)) for k in ("margin", "moment", "work", "force_deviation")
                if getattr(self, k) > 0]


class ActuationSection(_Section):
    """Optimal control of the leg actuation (issue 12; docs/design.md, Optimal control of
    the actuation): l_i(t), d_i(t) of legs 1-3 are the paper's inputs plus cubic B-spline
    corrections whose coefficients are decision variables, with the gait, its liftoff and
    its stability as constraints."""

    objective: Literal["none", "max_margin", "min_moment", "min_work", "min_force_deviation", "weighted"] = Field("none", description="'none' (default), 'max_margin' (stability margin 1 - spectral radius), 'min_moment' (stride integral of the squared coxa-femur moments [N^2 m^2 s]), 'min_work' (positive work of the six actuators over a stride [J]), 'min_force_deviation' (RMS deviation from the measured force pattern [-]) or 'weighted' (the sum of `weights`, each term scaled by its value at the paper's inputs; margin enters as the eigenvalue-modulus bound).")
    weights: Optional[ActuationWeights] = Field(None, description="With objective 'weighted': {margin, moment, work, force_deviation} weights >= 0 [-], one > 0; default null.")
    knots: Int = Field(6, ge=4, le=20, description="Number of cubic B-spline basis functions over the half period pi/Omega (uniform knots), 4..20; the first is fixed at zero (forces start from zero at touchdown); default 6.")
    independent_tripods: Bool = Field(False, description="Give the right tripod its own schedules (full-stride formulation) instead of mirroring the left one (eq. 3); the margin is not available with it yet; default false.")
    feet_lower_m: Optional[Pairs3] = Field(None, description="Lower bounds on the feet of legs 1-3 (e1, e2) [m] when they are free too; null (default) = feet fixed.")
    feet_upper_m: Optional[Pairs3] = Field(None, description="Upper bounds on the feet of legs 1-3 (e1, e2) [m]; given together with feet_lower_m.")
    frequency_bounds_hz: Optional[Band] = Field(None, description="[lo, hi] bounds on a free stride frequency [Hz]; default null (f from the protocol).")
    force_band: Optional[Num] = Field(None, gt=0, description="Each body-frame foot-force component within +-force_band times its Table 1 peak of the measured pattern at the same stance time, at every node [-] (0.25 = 25 %); default null (no band).")
    max_force_deviation: Optional[Num] = Field(None, gt=0, description="L2 tracking bound: RMS force deviation over the stride and the six components <= this [-]; default null.")
    min_margin: Optional[Num] = Field(None, lt=1, description="Minimum stability margin 1 - spectral radius [-]; default null.")
    max_moment_cost: Optional[Num] = Field(None, gt=0, description="Epsilon constraint: moment cost <= this [N^2 m^2 s]; default null.")
    max_work: Optional[Num] = Field(None, gt=0, description="Epsilon constraint: positive actuator work <= this [J]; default null.")
    target_speed_mps: Optional[Union[Num, Literal["initial"]]] = Field(None, description="Constraint on the true mean speed <v> [m/s] (> 0), or 'initial' for the <v> of the paper's gait at the same design; default null (V_des is the target of the design path only).")
    coefficient_bound_m: Num = Field(0.01, gt=0, description="Bound on every |B-spline coefficient| [m]; default 0.01.")
    hip_bounds_m: Band = Field((-0.0225, 0.0225), description="Bounds on every hip position d_i [m], the hip inside the body (about 45 mm long); default [-0.0225, 0.0225].")
    rest_length_bounds_m: Band = Field((0.001, 0.06), description="Bounds on every rest length l_i [m]; default [0.001, 0.06].")
    hip_rate_max_mps: Num = Field(2.0, gt=0, description="Bound on |dd_i/dt| at every node [m/s]; default 2 (the paper's inputs reach 1.07).")
    rest_length_rate_max_mps: Num = Field(2.0, gt=0, description="Bound on |dl_i/dt| at every node [m/s]; default 2 (the paper's inputs reach 0.70).")
    work_smoothing_W: Num = Field(1e-6, gt=0, description="eps of the smooth max(0, P) = (P + sqrt(P^2 + eps^2))/2 in the work [W]; default 1e-6.")
    intervals: Int = Field(20, ge=8, le=80, description="Shooting intervals per stance of the actuation NLP, 8..80; default 20.")
    max_iter: Int = Field(500, ge=1, description="Ipopt iterations, >= 1; default 500.")

    @model_validator(mode="after")
    def _consistent(self):
        if (self.feet_lower_m is None) != (self.feet_upper_m is None):
            key = "feet_upper_m" if self.feet_upper_m is None else "feet_lower_m"
            _reject(key, None, "feet_lower_m and feet_upper_m given together (or both null)")
        if self.feet_lower_m is not None:
            for i in range(3):
                for j in range(2):
                    if self.feet_lower_m[i][j] > self.feet_upper_m[i][j]:
                        _reject(f"feet_lower_m[{i}][{j}]", self.feet_lower_m[i][j],
                                f"a lower bound <= feet_upper_m[{i}][{j}] = {self.feet_upper_m[i][j]}")
        if (self.objective == "weighted") != (self.weights is not None):
            _reject("weights", self.weights, "weights exactly when objective is 'weighted'")
        if self.weights is not None and not self.weights.items():
            _reject("weights", _plain(self.weights.model_dump()), "weights >= 0, at least one > 0")
        uses_margin = self.objective == "max_margin" or self.min_margin is not None or \
            (self.weights is not None and self.weights.margin > 0)
        if self.independent_tripods and uses_margin:
            _reject("independent_tripods", True, "false when the margin enters (not available yet)")
        if self.min_margin is not None and self.min_margin > MAX_MARGIN:
            _reject("min_margin", self.min_margin, f"<= {MAX_MARGIN:.4g} (margins above it "
                    "are not told apart: the modulus bound rho stays >= 0.1)")
        t = self.target_speed_mps
        if isinstance(t, float) and not t > 0:
            _reject("target_speed_mps", t, "a speed > 0 m/s or 'initial'")
        for key in ("hip_bounds_m", "rest_length_bounds_m", "frequency_bounds_hz"):
            b = getattr(self, key)
            if b is not None and not b[0] < b[1]:
                _reject(key, b, "[lo, hi] with lo < hi")
        return self

    def spec(self):
        """The :class:`~hexopt.design.actuation.nlp.ActuationSpec` of this section."""
        from hexopt.design.actuation.nlp import ActuationSpec
        single = {"max_margin": "margin", "min_moment": "moment", "min_work": "work",
                  "min_force_deviation": "force_deviation"}
        weights = tuple(self.weights.items()) if self.objective == "weighted" else \
            ((single[self.objective], 1.0),)
        return ActuationSpec(
            weights=weights, n_basis=self.knots, independent=self.independent_tripods,
            feet_lower_m=self.feet_lower_m, feet_upper_m=self.feet_upper_m,
            frequency_bounds_hz=self.frequency_bounds_hz,
            coefficient_bound_m=self.coefficient_bound_m, hip_bounds_m=self.hip_bounds_m,
            rest_length_bounds_m=self.rest_length_bounds_m,
            hip_rate_max_mps=self.hip_rate_max_mps,
            rest_length_rate_max_mps=self.rest_length_rate_max_mps,
            force_band=self.force_band, max_force_deviation=self.max_force_deviation,
            min_margin=self.min_margin, max_moment_cost=self.max_moment_cost,
            max_work=self.max_work, target_speed_mps=self.target_speed_mps,
            work_eps_W=self.work_smoothing_W, max_iter=self.max_iter)


class Perturbation(_Section):
    """One multiplicative kick to a state variable at the start of a stride."""

    stride: Int = Field(ge=0, description="Stride (0-based) at whose start the state is perturbed, 0 <= stride < simulate.strides.")
    variable: Literal["theta", "xdot", "ydot", "thetadot"] = Field(description="State variable multiplied: theta, xdot, ydot or thetadot.")
    factor: Num = Field(description="Factor applied to the variable [-].")


class SimulateSection(_Section):
    """Forward simulation from the gait found (``hexopt simulate``)."""

    strides: Int = Field(10, ge=1, description="Number of strides to simulate, integer >= 1; default 10.")
    perturbation: Optional[Perturbation] = Field(None, description="Optional {stride, variable, factor}; default null (none).")

    @model_validator(mode="after")
    def _stride_inside(self):
        p = self.perturbation
        if p is not None and p.stride >= self.strides:
            _reject("perturbation.stride", p.stride, f"a stride < simulate.strides = {self.strides}")
        return self


class OutputSection(_Section):
    """What to write besides solution.json and the schedules."""

    figures: Bool = Field(True, description="Write the figures; default true.")


# ---------------------------------------------------------------------------------------
class Problem(_Section):
    """A validated problem file.  Build it with :func:`load_problem`.

    Attributes are the file's sections: ``name``, ``description``, ``model``, ``protocol``,
    ``solver``, ``analysis``, ``design``, ``actuation``, ``simulate``, ``output``.  ``source`` is the file it
    came from (None when built in Python).
    """

    name: str = Field("problem", pattern=NAME_PATTERN, description="Name of the study; results go to results/<name>/. Letters, digits, '_', '.', '-'; default: the file's stem, each run of other characters made one '_' (\"my problem.yaml\" -> my_problem).")
    description: str = Field("", description="Free text; default empty.")
    model: ModelSection = Field(default_factory=ModelSection, description="Animal and force pattern; defaults = Table 1.")
    protocol: ProtocolSection = Field(default_factory=ProtocolSection, description="Speeds, frequency law, touchdown law, hip shifts.")
    solver: SolverSection = Field(default_factory=SolverSection, description="Transcription and solver settings.")
    analysis: AnalysisSection = Field(default_factory=AnalysisSection, description="What to compute about the gaits.")
    design: DesignSection = Field(default_factory=DesignSection, description="Optimal design settings.")
    actuation: ActuationSection = Field(default_factory=ActuationSection, description="Optimal control of the leg actuation (free l_i(t), d_i(t) schedules).")
    simulate: SimulateSection = Field(default_factory=SimulateSection, description="Forward simulation settings.")
    output: OutputSection = Field(default_factory=OutputSection, description="Output settings.")

    _source: Optional[Path] = PrivateAttr(None)

    @model_validator(mode="after")
    def _designs_valid(self):
        # Cross-section checks: f > 0 and usable feet at every requested speed.
        speeds = self.speeds()
        try:
            f = np.asarray(self.frequency_law()(speeds), float)
        except ParameterError as err:
            _reject("protocol.frequency", err.value, err.allowed)
        for v, fi in zip(speeds, f):
            if not fi > 0:
                _reject("protocol.frequency", _plain(self.protocol.frequency),
                        f"a law with f > 0 Hz at every speed (f = {fi:.4g} Hz at V_des = {v:g} m/s)")
        basin = self.analysis.basin
        if basin is not None and basin.speeds_mps is not None:
            for v in basin.speeds_mps:
                if not np.any(np.abs(speeds - v) < 1e-9):
                    _reject("analysis.basin.speeds_mps", list(basin.speeds_mps),
                            f"requested speeds (protocol.speeds); {v:g} m/s is not one")
        if self.actuation.objective != "none":
            if self.design.objective != "none":
                _reject("actuation.objective", self.actuation.objective,
                        "'none' when design.objective is set (one optimisation per problem)")
            if len(speeds) != 1:
                _reject("protocol.speeds", _plain(self.protocol.speeds),
                        "one speed with an actuation objective")
        law, breakpoint = self.protocol.touchdown_law()
        for v in speeds:
            bad = _foot_problem(touchdown_feet(v, self.model.feet_body_m, law, breakpoint))
            if bad:
                _reject("protocol.touchdown", self.protocol.touchdown,
                        f"a law that keeps the feet usable; at V_des = {v:g} m/s it needs {bad[1]}")
        return self

    def __eq__(self, other):
        # Equal content is an equal problem, whichever file it came from.
        return type(other) is type(self) and self.__dict__ == other.__dict__

    def __hash__(self):
        return hash(tuple(self.__dict__.values()))

    @property
    def source(self) -> Optional[Path]:
        """The problem file this was loaded from, or None."""
        return self._source

    def params(self) -> Params:
        """Model parameters (``Params.upright(...)`` for ``posture: upright``)."""
        return self.model.params()

    def speeds(self) -> np.ndarray:
        """Desired speeds V_des [m/s], strictly increasing."""
        return self.protocol.speed_values()

    def frequency_law(self) -> FrequencyLaw:
        """The stride frequency law f(V_des) [Hz]."""
        return self.protocol.frequency_law()

    def designs(self) -> list[Design]:
        """One :class:`~hexopt.params.Design` per speed, in the order of :meth:`speeds`."""
        params, law = self.params(), self.frequency_law()
        touchdown, breakpoint = self.protocol.touchdown_law()
        return [Design(V_des=float(v), f_hz=float(law(v)),
                       feet=touchdown_feet(float(v), params.feet, touchdown, breakpoint),
                       d_shift=tuple(self.protocol.d_shift_m),
                       l_follows_shift=self.protocol.l_follows_shift)
                for v in self.speeds()]

    def default_out_dir(self, root="results") -> Path:
        """``<root>/<name>/``, where results go unless ``--out`` says otherwise."""
        return Path(root) / self.name

    def to_dict(self) -> dict:
        """Plain JSON/YAML-ready dict (``load_problem`` of it gives an equal Problem)."""
        return self.model_dump(mode="json")

    def summary(self) -> str:
        """A few lines saying what the problem asks (``hexopt validate``)."""
        v, f = self.speeds(), np.atleast_1d(self.frequency_law()(self.speeds()))
        freq = self.protocol.frequency
        law = f"{freq:g} Hz at every speed" if isinstance(freq, float) else freq.describe()
        td, bp = self.protocol.touchdown_law()
        m = self.model
        rows = [
            ("name", f"{self.name} -> {self.default_out_dir()}/"),
            ("model", f"{m.posture} posture, {m.feet_convention} feet, m = {m.mass_kg:g} kg, "
                      f"I = {m.inertia_kg_m2:g} kg m^2, k = {m.stiffness_N_per_m:g} N/m"),
            ("speeds", f"{v.size} V_des from {v[0]:g} to {v[-1]:g} m/s" if v.size > 1
                       else f"V_des = {v[0]:g} m/s"),
            ("frequency", law if f.min() == f.max() else
                          f"{law} (f = {f.min():.4g} to {f.max():.4g} Hz here)"),
            ("touchdown", td if td == "nominal" else f"{td}, above {bp:g} m/s"),
            ("solver", f"{self.solver.formulation}, {self.solver.intervals} intervals per stance"),
            ("analysis", ", ".join(k for k in ("verify", "bifurcations", "circling")
                                   if getattr(self.analysis, k)) or "none"),
            ("design", self.design.objective),
            ("actuation", self.actuation.objective),
        ]
        return "\n".join(f"  {k:<10} {val}" for k, val in rows)


# ---------------------------------------------------------------------------------------
# Loading
class _Loader(yaml.SafeLoader):
    """SafeLoader that reads 1e-10 as a float (YAML 1.2) and rejects duplicate keys."""


_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"""^[-+]?(?:[0-9][0-9_]*\.[0-9_]*(?:[eE][-+]?[0-9]+)?|\.[0-9_]+(?:[eE][-+]?[0-9]+)?
               |[0-9][0-9_]*[eE][-+]?[0-9]+|\.(?:inf|Inf|INF)|\.(?:nan|NaN|NAN))$""", re.X),
    list("-+0123456789."))


def _construct_mapping(loader, node, deep=False):
    seen = set()
    for key_node, _ in node.value:
        key = loader.construct_object(key_node, deep=deep)
        if key in seen:
            raise yaml.constructor.ConstructorError(
                None, None, f"duplicate key {key!r}", key_node.start_mark)
        seen.add(key)
    return yaml.SafeLoader.construct_mapping(loader, node, deep)


_Loader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _construct_mapping)


def _parse_yaml(text, where):
    try:
        return yaml.load(text, Loader=_Loader)
    except yaml.YAMLError as err:
        raise ProblemError(f"{where}: not valid YAML: {err}") from None


def apply_overrides(raw: dict, overrides, where="") -> dict:
    """Return a copy of ``raw`` with ``"dotted.key=VALUE"`` overrides applied.

    VALUE is parsed as YAML (``protocol.speeds=[0.2,0.3]``, ``solver.tol=1e-12``).  Missing
    intermediate mappings are created; validation happens afterwards, as for the file.
    """
    import copy
    out = copy.deepcopy(raw)
    for item in overrides:
        key, sep, text = item.partition("=")
        key = key.strip()
        if not sep or not re.fullmatch(r"[A-Za-z_]\w*(\.[A-Za-z_]\w*)*", key):
            raise ProblemError(f"{where}: --set {item!r} is invalid: expected KEY=VALUE with a "
                               "dotted key, e.g. --set protocol.speeds=[0.2,0.3]")
        value = _parse_yaml(text, f"{where}: --set {item}")
        node, parts = out, key.split(".")
        for depth, part in enumerate(parts[:-1]):
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                here = ".".join(parts[:depth + 1])
                raise ProblemError(f"{where}: --set {item} is invalid: {here} = {node!r} is not "
                                   f"a mapping; set it whole, e.g. --set {here}={{...}}")
        node[parts[-1]] = value
    return out


#: What a problem name may hold (the ``name`` key's pattern).
_NAME_CHARS = re.compile(r"[^A-Za-z0-9_.-]+")


def name_from_file(path) -> str:
    """The study name of a problem file without ``name:``: its stem, with every run of
    characters a name may not hold (spaces, ``/``, accents ...) made one ``_``.

    >>> name_from_file("my problem (v2).yaml")
    'my_problem_v2'

    Raises
    ------
    ProblemError
        When the stem has no letter or digit to build a name from.
    """
    name = _NAME_CHARS.sub("_", Path(path).stem).strip("_.-")
    if not name:
        raise ProblemError(f"{path}: the file name gives no study name (it needs a letter or "
                           f"digit); add a line 'name: <letters, digits, _ . ->' to the file")
    return name


def load_problem(path, overrides=()) -> Problem:
    """Read, override and validate a problem file.

    Parameters
    ----------
    path : str or Path
        The YAML file.  An empty file means all defaults.
    overrides : sequence of str
        ``"dotted.key=VALUE"`` strings (``hexopt --set``), applied before validation.

    Raises
    ------
    ProblemError
        Naming the file, the key path, the value and what is allowed.
    """
    path = Path(path)
    raw = read_yaml_mapping(path, overrides)
    raw.setdefault("name", name_from_file(path))
    try:
        problem = Problem.model_validate(raw)
    except ValidationError as err:
        raise ProblemError(_explain(err, path, overrides)) from None
    problem._source = path
    return problem


def is_scan_file(path) -> bool:
    """Whether the YAML file at ``path`` is a scan file (it has a top-level ``parameters``
    mapping) rather than a problem file.  An unreadable file is not (the problem-file
    loader then reports why)."""
    try:
        raw = read_yaml_mapping(path)
    except ProblemError:
        return False
    return isinstance(raw.get("parameters"), dict)


def read_yaml_mapping(path, overrides=()) -> dict:
    """The top-level mapping of a YAML file with ``--set`` overrides applied, unvalidated
    (empty file: ``{}``).  Raises :class:`~hexopt.errors.ProblemError` naming the file."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ProblemError(f"{path}: no such problem file") from None
    except IsADirectoryError:
        raise ProblemError(f"{path}: is a directory, not a problem file") from None
    except UnicodeDecodeError as err:
        raise ProblemError(f"{path}: not valid YAML: not UTF-8 text ({err.reason})") from None
    except OSError as err:
        raise ProblemError(f"{path}: cannot read: {err.strerror}") from None
    raw = _parse_yaml(text, path)
    if raw is None:
        raw = {}
    if not isinstance(raw, dict):
        raise ProblemError(f"{path}: the top level must be a mapping of sections (name, model, "
                           f"protocol, solver, ...), not a {type(raw).__name__}")
    return apply_overrides(raw, overrides, where=str(path))


# ---------------------------------------------------------------------------------------
# Error messages
def _plain(value):
    """Tuples -> lists and models -> dicts, for messages that look like the YAML."""
    if isinstance(value, BaseModel):
        return value.model_dump(mode="json")
    if isinstance(value, (tuple, list)):
        return [_plain(v) for v in value]
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    return value


def _show(value, limit=120):
    text = repr(_plain(value))
    return text if len(text) <= limit else text[:limit - 3] + "..."


def _key_path(loc):
    parts = [p for p in loc if p not in _TAGS]
    out = ""
    for p in parts:
        out += f"[{p}]" if isinstance(p, int) else (f".{p}" if out else str(p))
    return out


def _join(path, key):
    if not key:
        return path
    if key.startswith("["):
        return path + key
    return f"{path}.{key}" if path else key


def _field_description(path, root=None):
    """The description of the field at ``path`` of schema ``root`` (default :class:`Problem`;
    None if there is none)."""
    classes, info = [root or Problem], None
    for part in re.findall(r"[A-Za-z_]\w*", path):
        owner = next((c for c in classes if part in c.model_fields), None)
        if owner is None:
            return None
        info = owner.model_fields[part]
        classes = list(_models_in(info.annotation))
    return info.description if info is not None else None


def _models_in(annotation):
    """Every pydantic model class inside a (possibly nested) type annotation."""
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        yield annotation
    for arg in get_args(annotation):
        yield from _models_in(arg)


def _explain(err: ValidationError, path, overrides, root=None) -> str:
    """One readable message for the first pydantic error (and how many more there are)."""
    errors = err.errors()
    first = errors[0]
    key_path = _key_path(first["loc"])
    value, what = first.get("input"), first["msg"]
    ctx = first.get("ctx") or {}
    kind = first["type"]
    if kind in ("hexopt_invalid", "hexopt_unknown_key"):
        key_path, value = _join(key_path, ctx["key"]), ctx["value"]
    what = what.removeprefix("Value error, ").replace("Tuple should", "List should")
    if kind == "hexopt_unknown_key":
        text = f"unknown key {key_path} (= {_show(value)}): {what}"
    elif kind == "missing":
        text = f"{key_path} is missing: this key is required"
    else:
        text = f"{key_path} = {_show(value)} is invalid: {what}"
    source = str(path)
    for item in overrides:
        key = item.partition("=")[0].strip()
        if key_path == key or key_path.startswith((key + ".", key + "[")):
            source = f"{path} (with --set {item})"
    lines = [f"{source}: {text}"]
    description = _field_description(key_path, root) if kind != "hexopt_unknown_key" else None
    if description:
        lines.append(f"  {key_path}: {description}")
    if len(errors) > 1:
        lines.append(f"  ({len(errors) - 1} more error{'s' if len(errors) > 2 else ''} not "
                     "shown; fix this one and run `hexopt validate` again)")
    return "\n".join(lines)
