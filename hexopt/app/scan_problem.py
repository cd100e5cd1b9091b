"""The YAML scan file of ``hexopt scan``: schema, loading and error messages.

A scan file names layout parameters (``m_kg``, ``b1_e1``, ``V_des``, ...; see
:data:`hexopt.analysis.scan.SCANNABLE`) with ranges around a nominal design, a sampler and
what to compute.  Unknown keys are errors at every level, as in a problem file.  Example::

    name: scan_variability
    nominal: {V_des_mps: 0.25, f_hz: 10.0}
    parameters:
      m_kg: {plus_minus_percent: 20}        # +-20 % of Table 1
      b1_e1: {lower: -0.013, upper: -0.009} # absolute range [m]
    sampler: {method: sobol, n: 512, seed: 1}
    indices: {sobol: true}

Every invalid input raises :class:`hexopt.errors.ProblemError` naming the file, the key
path, the value and what is allowed.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated, Literal, Optional, Union

import numpy as np
from pydantic import Field, PrivateAttr, ValidationError, field_validator, model_validator

from hexopt import __version__
from hexopt.analysis import sampling
from hexopt.analysis.gait import SolverOptions
from hexopt.analysis.scan import SCANNABLE, ScanSetup, nominal_values
from hexopt.app.problem import (NAME_PATTERN, Bool, Int, ModelSection, Num, SolverSection,
                                _explain, _reject, _Section, read_yaml_mapping)
from hexopt.errors import ProblemError
from hexopt.params import F_PREF, LAYOUT, V_PREF, Design

__all__ = ["ScanProblem", "load_scan", "OUTPUTS"]

#: Outputs of a scan whose Sobol' indices may be asked for (columns of the Parquet file).
OUTPUTS = ("margin", "mean_speed", "spectral_radius", "stride_period", "stable")


class NominalDesign(_Section):
    """The nominal design around which the parameters vary."""

    V_des_mps: Num = Field(V_PREF, description=f"Desired speed V_des [m/s] of the nominal design (also the value of V_des when it is not varied); default {V_PREF}.")
    f_hz: Num = Field(F_PREF, gt=0, description=f"Stride frequency f [Hz] of the nominal design, > 0; default {F_PREF}.")
    d_shift_m: Annotated[tuple[Num, ...], Field(min_length=3, max_length=3)] = Field((0.0, 0.0, 0.0), description="Constant hip shifts of legs 1-3 along e2 [m] (Sect. 4.3), mirrored to legs 4-6; default [0, 0, 0].")


class ParameterRange(_Section):
    """The range of one varied parameter: absolute (`lower`, `upper`) or relative."""

    lower: Optional[Num] = Field(None, description="Lower end of the range, in the parameter's SI unit (the unit of its layout entry: kg, kg m^2, N/m, m, m/s, Hz, N).")
    upper: Optional[Num] = Field(None, description="Upper end of the range [SI], > lower.")
    plus_minus_percent: Optional[Num] = Field(None, gt=0, description="Instead of lower/upper: the range nominal * (1 -+ p/100) [%], > 0 (the nominal value comes from `model` and `nominal`).")

    @model_validator(mode="after")
    def _one_form(self):
        absolute = self.lower is not None or self.upper is not None
        if absolute and self.plus_minus_percent is not None:
            _reject("plus_minus_percent", self.plus_minus_percent,
                    "either lower and upper, or plus_minus_percent, not both")
        if not absolute and self.plus_minus_percent is None:
            _reject("lower", None, "lower and upper [SI], or plus_minus_percent")
        if absolute and (self.lower is None or self.upper is None):
            _reject("upper" if self.upper is None else "lower", None, "both lower and upper")
        if absolute and not self.upper > self.lower:
            _reject("upper", self.upper, f"a number > lower = {self.lower}")
        return self


class Sampler(_Section):
    """How the samples are drawn in the box of the ranges."""

    method: Literal["sobol", "lhs", "grid"] = Field("sobol", description="'sobol': scrambled Sobol' points (scipy.stats.qmc, seeded); 'lhs': Latin hypercube; 'grid': a tensor grid (points_per_axis); default 'sobol'.")
    n: Int = Field(256, ge=1, description="Number of samples (sobol: a power of two; with indices.sobol the number of base points N of Saltelli's design, which has N (d + 2) rows for d parameters); ignored by 'grid'; default 256.")
    seed: Int = Field(0, ge=0, description="Seed of the quasi-random sequence, integer >= 0; default 0.")
    points_per_axis: Union[Int, tuple[Int, ...]] = Field(11, description="grid only: points per parameter (one number for all, or one per parameter in the order of `parameters`), each >= 1; default 11.")


class IndicesSection(_Section):
    """Global sensitivity indices (SALib)."""

    sobol: Bool = Field(False, description="Sobol' first-order and total indices with confidence intervals; needs sampler.method 'sobol', whose samples then form Saltelli's design (N (d + 2) rows); default false.")
    outputs: tuple[Literal[OUTPUTS], ...] = Field(("margin", "mean_speed"), min_length=1, description=f"Outputs whose indices are computed, from {', '.join(OUTPUTS)}; default [margin, mean_speed].")  # type: ignore[valid-type]
    num_resamples: Int = Field(200, ge=10, description="Bootstrap resamples of the confidence intervals, >= 10; default 200.")
    conf_level: Num = Field(0.95, gt=0, lt=1, description="Level of the confidence intervals, 0 < level < 1; default 0.95.")


class FiguresSection(_Section):
    """Figures of the scan."""

    enabled: Bool = Field(True, description="Write the figures (PNG) next to the Parquet file; default true.")
    map: Optional[tuple[str, ...]] = Field(None, min_length=2, max_length=2, description="Two varied parameters [x, y] to map the margin over (a Fig. 14-like map: a grid sampler gives a filled map, the others a scatter); default: the first two parameters when there are exactly two.")


class RunSection(_Section):
    """How the samples are batched (the batch size changes which samples seed which)."""

    batch_size: Int = Field(128, ge=1, description="Samples per task; within a batch each sample starts from the nearest gait already solved in it; default 128.")
    in_flight_per_worker: Int = Field(2, ge=1, description="Tasks submitted per worker at any time (bounds the scheduler's queue for 10^6 samples); default 2.")
    fd_jacobian: Bool = Field(True, description="Verification includes the finite-difference check of the Poincare Jacobian; default true.")
    min_homotopy_step: Num = Field(1.0 / 64.0, gt=0, le=0.5, description="Smallest step in s of the homotopy p(s) = p_seed + s (p - p_seed), 0 <= s <= 1, used when a sample does not converge from its seed directly, 0 < step <= 0.5; default 1/64.")
    max_homotopy_step: Num = Field(1.0 / 8.0, gt=0, le=1, description="Largest step in s of that homotopy (a bounded step keeps it on the seed's branch), min_homotopy_step <= step <= 1; default 1/8.")


class ScanProblem(_Section):
    """A validated scan file.  Build it with :func:`load_scan`."""

    name: str = Field("scan", pattern=NAME_PATTERN, description="Name of the scan; results go to results/<name>/. Default: the file's stem.")
    description: str = Field("", description="Free text; default empty.")
    model: ModelSection = Field(default_factory=ModelSection, description="The nominal animal and force pattern (the keys of a problem file's model); defaults = Table 1.")
    nominal: NominalDesign = Field(default_factory=NominalDesign, description="The nominal design (speed, frequency, hip shifts).")
    parameters: dict[str, ParameterRange] = Field(min_length=1, description=f"Varied parameters: a mapping from a layout entry name ({', '.join(SCANNABLE)}) to its range; the order is the column order.")
    sampler: Sampler = Field(default_factory=Sampler, description="How samples are drawn.")
    indices: IndicesSection = Field(default_factory=IndicesSection, description="Global sensitivity indices.")
    solver: SolverSection = Field(default_factory=SolverSection, description="Transcription and solver settings (as in a problem file).")
    run: RunSection = Field(default_factory=RunSection, description="Batching and verification settings.")
    figures: FiguresSection = Field(default_factory=FiguresSection, description="Figures.")

    _source: Optional[Path] = PrivateAttr(None)

    @field_validator("parameters")
    @classmethod
    def _known_parameters(cls, parameters):
        for name in parameters:
            if name not in SCANNABLE:
                import difflib
                close = difflib.get_close_matches(name, SCANNABLE, n=1)
                hint = f"; did you mean {close[0]!r}?" if close else ""
                _reject(name, name, f"a layout entry name: one of {', '.join(SCANNABLE)}{hint}")
        return parameters

    @model_validator(mode="after")
    def _consistent(self):
        lower, upper = self.bounds()
        for name, lo, hi in zip(self.names, lower, upper):
            q = LAYOUT.parameter(_parameter_of(name))
            if not hi > lo:
                _reject(f"parameters.{name}", _plain_range(self.parameters[name]),
                        f"a range of nonzero width (the nominal value is {lo:g})")
            if q.lower == 0.0 and not lo > 0:
                _reject(f"parameters.{name}", _plain_range(self.parameters[name]),
                        f"a range of values > 0 [{q.unit}] (it reaches {lo:g})")
        if self.run.max_homotopy_step < self.run.min_homotopy_step:
            _reject("run.max_homotopy_step", self.run.max_homotopy_step,
                    f"a step >= run.min_homotopy_step = {self.run.min_homotopy_step}")
        s = self.sampler
        if s.method == "sobol" and not sampling.is_power_of_two(s.n):
            _reject("sampler.n", s.n, "a power of two for Sobol' points (e.g. 256, 512, 4096)")
        if s.method == "grid" and isinstance(s.points_per_axis, tuple) \
                and len(s.points_per_axis) != len(self.names):
            _reject("sampler.points_per_axis", s.points_per_axis,
                    f"one number, or {len(self.names)} (one per parameter)")
        if s.method == "grid" and min(self.points_per_axis()) < 1:
            _reject("sampler.points_per_axis", s.points_per_axis, "numbers >= 1")
        if self.indices.sobol and s.method != "sobol":
            _reject("indices.sobol", True, "sampler.method 'sobol' (Saltelli's design)")
        if self.figures.map is not None:
            for axis in self.figures.map:
                if axis not in self.parameters:
                    _reject("figures.map", list(self.figures.map),
                            f"two of the varied parameters {list(self.names)}")
        return self

    # -- derived ---------------------------------------------------------------------------
    @property
    def source(self) -> Optional[Path]:
        return self._source

    @property
    def names(self) -> tuple:
        """Varied layout entries, in column order."""
        return tuple(self.parameters)

    def nominal_design(self) -> Design:
        n = self.nominal
        return Design(V_des=n.V_des_mps, f_hz=n.f_hz, d_shift=tuple(n.d_shift_m))

    def nominal_values(self) -> np.ndarray:
        """Nominal values of the varied entries [SI]."""
        return nominal_values(self.model.params(), self.nominal_design(), self.names)

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Lower and upper ends of every range [SI], shape (d,) each."""
        nom = self.nominal_values()
        lo, hi = [], []
        for name, x in zip(self.names, nom):
            r = self.parameters[name]
            if r.plus_minus_percent is not None:
                a, b = x * (1 - r.plus_minus_percent / 100), x * (1 + r.plus_minus_percent / 100)
                lo.append(min(a, b))
                hi.append(max(a, b))
            else:
                lo.append(r.lower)
                hi.append(r.upper)
        return np.array(lo, float), np.array(hi, float)

    def points_per_axis(self) -> tuple:
        k = self.sampler.points_per_axis
        return tuple(k) if isinstance(k, tuple) else (k,) * len(self.names)

    def unit_samples(self) -> np.ndarray:
        """The samples in the unit cube of the ranges, shape (n_samples, d)."""
        s, d = self.sampler, len(self.names)
        if s.method == "grid":
            return sampling.grid(self.points_per_axis())
        if s.method == "lhs":
            return sampling.lhs(s.n, d, s.seed)
        if self.indices.sobol:
            return sampling.saltelli(s.n, d, s.seed)
        return sampling.sobol(s.n, d, s.seed)

    def n_samples(self) -> int:
        s, d = self.sampler, len(self.names)
        if s.method == "grid":
            return int(math.prod(self.points_per_axis()))
        return s.n * (d + 2) if self.indices.sobol else s.n

    def samples(self) -> np.ndarray:
        """The samples [SI], shape (n_samples, d), columns in :attr:`names` order."""
        lo, hi = self.bounds()
        return sampling.scale(self.unit_samples(), lo, hi)

    def solver_options(self) -> SolverOptions:
        s = self.solver
        return SolverOptions(intervals=s.intervals, formulation=s.formulation, tol=s.tol,
                             max_iter=s.max_iter, method=s.method,
                             fd_jacobian=self.run.fd_jacobian)

    def setup(self) -> ScanSetup:
        lo, hi = self.bounds()
        return ScanSetup(self.model.params(), self.nominal_design(), self.names,
                         tuple(map(float, lo)), tuple(map(float, hi)), self.solver_options(),
                         self.run.min_homotopy_step, self.run.max_homotopy_step)

    def map_axes(self) -> Optional[tuple]:
        """The two parameters of the margin map, or None."""
        if self.figures.map is not None:
            return tuple(self.figures.map)
        return self.names if len(self.names) == 2 else None

    def fingerprint(self) -> dict:
        """What decides the rows: everything but the name, description, figures, indices
        (computed from the rows) and in-flight count, with the hexopt version.  With
        ``indices.sobol`` the samples are Saltelli's design, so that flag is kept."""
        doc = self.model_dump(mode="json")
        for key in ("name", "description", "figures"):
            doc.pop(key)
        doc["indices"] = {"sobol": self.indices.sobol}
        doc["run"].pop("in_flight_per_worker")
        return {"hexopt_version": __version__, "scan": doc}

    def to_dict(self) -> dict:
        return self.model_dump(mode="json")

    def default_out_dir(self, root="results") -> Path:
        """``<root>/<name>/``, where results go unless ``--out`` says otherwise."""
        return Path(root) / self.name

    def summary(self) -> str:
        lo, hi = self.bounds()
        rows = [f"  name       {self.name} -> results/{self.name}/",
                f"  nominal    V_des = {self.nominal.V_des_mps:g} m/s, f = {self.nominal.f_hz:g} Hz",
                f"  sampler    {self.sampler.method}, {self.n_samples()} samples"]
        rows += [f"  {n:<10} {a:.6g} .. {b:.6g} {LAYOUT.unit(n)}" for n, a, b in zip(self.names, lo, hi)]
        return "\n".join(rows)


def _parameter_of(entry: str) -> str:
    for q in LAYOUT.parameters:
        if entry in q.entries:
            return q.name
    raise KeyError(entry)


def _plain_range(r: ParameterRange) -> dict:
    return {k: v for k, v in r.model_dump().items() if v is not None}


def load_scan(path, overrides=()) -> ScanProblem:
    """Read, override and validate a scan file (``--set dotted.key=VALUE`` overrides).

    Raises
    ------
    ProblemError
        Naming the file, the key path, the value and what is allowed.
    """
    path = Path(path)
    raw = read_yaml_mapping(path, overrides)
    raw.setdefault("name", path.stem)
    try:
        scan = ScanProblem.model_validate(raw)
    except ValidationError as err:
        raise ProblemError(_explain(err, path, overrides, root=ScanProblem)) from None
    scan._source = path
    return scan
