"""One sample of a parameter scan: the gait at named parameter values, seeded by continuation.

A scan varies entries of the parameter layout (:data:`hexopt.params.LAYOUT`, named as in
the optimum's ``variables``: ``m_kg``, ``b1_e1``, ``V_des``, ...) around a nominal design.
Every sample is solved from an already-known gait, never from a cold start:

1. from the nearest already-solved sample of its batch (distance in the unit cube of the
   ranges), or the nominal gait when it is nearer;
2. if that fails, by a homotopy p(s) = p_seed + s (p_sample - p_seed), 0 <= s <= 1, from
   the seed: a walk in steps of at most ``max_step`` (1/8) in s, halved on failure down to
   ``min_step`` (1/64), each point warm-started from the last one solved;
3. if the seed was a sample and the homotopy failed too, the same homotopy from the
   nominal gait.

The result is a :class:`SampleResult` with a :class:`~hexopt.results.records.SampleReason`.

>>> setup = ScanSetup(Params(), Design(0.25, 10.0), ("m_kg",), lower=(0.002,), upper=(0.003,))
>>> solve_batch(BatchTask(setup, 0, ((0.0027,),)))[0].stable              # doctest: +SKIP
True
"""

from __future__ import annotations

import functools
import time
from dataclasses import dataclass, field, replace

import numpy as np

from hexopt.analysis.gait import Gait, SolverOptions, solve_gait
from hexopt.errors import ParameterError
from hexopt.params import LAYOUT, Design, Params
from hexopt.results.records import GaitStatus, SampleReason

__all__ = ["SCANNABLE", "ScanSetup", "BatchTask", "SampleResult", "apply_values",
           "nominal_values", "solve_sample", "solve_batch", "nominal_gait"]

#: Layout parameters a scan may vary, entry by entry (``d_shift_l`` follows ``d_shift``).
SCANNABLE_PARAMETERS = ("V_des", "f_hz", "m_kg", "I_kg_m2", "k_N_per_m", "feet", "amplitudes",
                        "d_shift", "joints")
#: Entry names a scan may vary (``LAYOUT.names`` without the derived ones).
SCANNABLE = tuple(e for q in LAYOUT.parameters if q.name in SCANNABLE_PARAMETERS
                  for e in q.entries)

_SCALAR_FIELDS = {"V_des": ("design", "V_des"), "f_hz": ("design", "f_hz"),
                  "m_kg": ("params", "m"), "I_kg_m2": ("params", "I"),
                  "k_N_per_m": ("params", "k")}
_ARRAY_FIELDS = {"feet": "feet", "amplitudes": "amplitudes", "joints": "joints",
                 "d_shift": "d_shift"}


def _owner(entry: str):
    """(parameter, flat index) of a layout entry."""
    for q in LAYOUT.parameters:
        if entry in q.entries:
            return q, q.entries.index(entry)
    raise KeyError(entry)


def nominal_values(params: Params, design: Design, names) -> np.ndarray:
    """The nominal values of the entries ``names`` [SI], shape (len(names),)."""
    entries = LAYOUT.entry_values(LAYOUT.pack(params, design))
    return np.array([entries[n] for n in names], float)


def apply_values(params: Params, design: Design, names, values) -> tuple[Params, Design]:
    """``params`` and ``design`` with the layout entries ``names`` set to ``values`` [SI].

    Feet are set on the design when it carries its own (touchdown laws), else on the
    animal.  Raises :class:`~hexopt.errors.ParameterError` when the values do not make a
    valid model (e.g. a zero A_x, or fore-aft impulses that no longer cancel).
    """
    p_changes, d_changes = {}, {}
    arrays = {"feet": np.array(design.feet_of(params), float),
              "amplitudes": np.array(params.amplitudes, float),
              "joints": np.array(params.joints, float),
              "d_shift": np.array(design.d_shift, float)}
    touched = set()
    for name, value in zip(names, values):
        q, k = _owner(name)
        if q.name in _SCALAR_FIELDS:
            where, attr = _SCALAR_FIELDS[q.name]
            (d_changes if where == "design" else p_changes)[attr] = float(value)
        elif q.name in _ARRAY_FIELDS:
            arrays[q.name].reshape(-1)[k] = float(value)
            touched.add(q.name)
        else:
            raise ParameterError(name, value, f"one of the scannable entries {list(SCANNABLE)}")
    for key in touched:
        as_tuple = tuple(map(tuple, arrays[key])) if arrays[key].ndim == 2 else tuple(arrays[key])
        if key == "feet" and design.feet is not None:
            d_changes["feet"] = as_tuple
        elif key == "d_shift":
            d_changes["d_shift"] = as_tuple
        else:
            p_changes[key] = as_tuple
    return replace(params, **p_changes), replace(design, **d_changes)


@dataclass(frozen=True)
class ScanSetup:
    """What every sample of a scan shares.

    Attributes
    ----------
    params, design : Params, Design
        The nominal animal and design.
    names : tuple of str
        Varied layout entries, in column order.
    lower, upper : tuple of float
        Range of each entry [SI]; sets the unit cube in which "nearest" is measured.
    options : SolverOptions
    min_step, max_step : float
        Smallest and largest homotopy step in s (0 < s <= 1): like the speed steps of
        :data:`hexopt.analysis.continuation.MAX_STEP`, a bounded step keeps the walk on
        the branch of the seed.
    """

    params: Params
    design: Design
    names: tuple
    lower: tuple
    upper: tuple
    options: SolverOptions = field(default_factory=SolverOptions)
    min_step: float = 1.0 / 64.0
    max_step: float = 1.0 / 8.0

    def unit(self, values) -> np.ndarray:
        """Values [SI] -> coordinates in the unit cube of the ranges."""
        lo, hi = np.asarray(self.lower, float), np.asarray(self.upper, float)
        return (np.asarray(values, float) - lo) / np.where(hi > lo, hi - lo, 1.0)


@dataclass(frozen=True)
class BatchTask:
    """A batch of consecutive samples: ``values[j]`` is sample ``start + j``."""

    setup: ScanSetup
    start: int
    values: tuple


@dataclass(frozen=True)
class SampleResult:
    """One row of a scan.

    Attributes
    ----------
    sample : int
        Index of the sample in the scan.
    values : tuple of float
        Values of the varied entries [SI], in ``ScanSetup.names`` order.
    reason : SampleReason
    message : str
        What happened, for people.
    spectral_radius : float
        Largest modulus of the three nontrivial eigenvalues [-] (NaN without a gait).
    mean_speed : float
        <v> = stride length / stride period [m/s].
    stride_period : float
        [s].
    fixed_point : tuple of 3 float
        (v [m/s], delta [rad], omega [rad/s]) at left touchdown.
    eigenvalues : tuple of 3 complex
        The nontrivial eigenvalues of the stride map, by decreasing modulus (NaN without a
        gait); the heading eigenvalue 1 is left out.
    seed : int
        Sample whose gait seeded this one; -1: the nominal gait.
    homotopy_steps : int
        Intermediate solves of the homotopy (0: solved directly from the seed).
    time_s : float
        Wall time of this sample [s].
    """

    sample: int
    values: tuple
    reason: SampleReason
    message: str
    spectral_radius: float = float("nan")
    mean_speed: float = float("nan")
    stride_period: float = float("nan")
    fixed_point: tuple = (float("nan"),) * 3
    eigenvalues: tuple = (complex("nan"),) * 3
    seed: int = -1
    homotopy_steps: int = 0
    time_s: float = 0.0

    @property
    def success(self) -> bool:
        return self.reason is SampleReason.FOUND

    @property
    def margin(self) -> float:
        """Stability margin 1 - spectral radius [-]."""
        return 1.0 - self.spectral_radius

    @property
    def stable(self) -> bool:
        return bool(self.success and self.spectral_radius < 1.0)


_REASONS = {GaitStatus.FOUND: SampleReason.FOUND,
            GaitStatus.NO_CONVERGENCE: SampleReason.NO_CONVERGENCE,
            GaitStatus.VERIFICATION_FAILED: SampleReason.VERIFICATION_FAILED,
            GaitStatus.IMPLAUSIBLE: SampleReason.IMPLAUSIBLE}


@functools.lru_cache(maxsize=8)
def nominal_gait(params: Params, design: Design, options: SolverOptions) -> Gait:
    """The nominal gait, solved once per process (the one start from the design path)."""
    return solve_gait(params, design, options)


def _solve(setup: ScanSetup, values, guess: Gait) -> Gait:
    params, design = apply_values(setup.params, setup.design, setup.names, values)
    return solve_gait(params, design, setup.options, guess=guess)


def _homotopy(setup, seed_gait, seed_values, target):
    """Solve at ``target`` from ``seed_gait`` (at ``seed_values``): directly, else by a walk
    along p(s) in steps of at most ``setup.max_step`` in s, each warm-started from the last
    point solved, halved on failure down to ``setup.min_step`` (and doubled again, up to
    ``max_step``, after a success).  Returns (gait, intermediate solves)."""
    g = _solve(setup, target, seed_gait)
    if g.success or g.status is GaitStatus.IMPLAUSIBLE:
        return g, 0
    a, b = np.asarray(seed_values, float), np.asarray(target, float)
    s, step, cur, steps = 0.0, setup.max_step, seed_gait, 0
    while step >= setup.min_step:
        t = min(1.0, s + step)
        try:
            trial = _solve(setup, b if t == 1.0 else a + t * (b - a), cur)
        except ParameterError:  # an intermediate point is not a valid model: go smaller
            trial = None
        steps += 1
        if trial is not None and trial.success:
            if t == 1.0:
                return trial, steps
            cur, s, step = trial, t, min(2.0 * step, setup.max_step)
        else:
            if t == 1.0 and trial is not None:
                g = trial
            step /= 2.0
    return g, steps


def solve_sample(setup: ScanSetup, sample: int, values, seed_gait: Gait, seed_values,
                 seed: int = -1) -> tuple[SampleResult, Gait | None]:
    """Solve one sample from ``seed_gait`` (at ``seed_values``); see the module docstring.

    Returns
    -------
    (SampleResult, Gait or None)
        The row, and the gait when one was found (to seed later samples).
    """
    t0 = time.perf_counter()
    values = tuple(float(v) for v in values)
    try:
        g, steps = _homotopy(setup, seed_gait, seed_values, values)
        if not g.success and seed != -1 and g.status is not GaitStatus.IMPLAUSIBLE:
            nom = nominal_gait(setup.params, setup.design, setup.options)
            g, more = _homotopy(setup, nom, nominal_values(setup.params, setup.design,
                                                           setup.names), values)
            steps, seed = steps + more, -1
    except ParameterError as err:
        return SampleResult(sample, values, SampleReason.INVALID_PARAMETERS, str(err),
                            seed=seed, time_s=time.perf_counter() - t0), None
    except Exception as err:  # a row that says why beats a lost batch
        return SampleResult(sample, values, SampleReason.ERROR, f"{type(err).__name__}: {err}",
                            seed=seed, time_s=time.perf_counter() - t0), None
    reason = _REASONS.get(g.status, SampleReason.NO_CONVERGENCE)
    if not g.success:
        return SampleResult(sample, values, reason, g.message, seed=seed, homotopy_steps=steps,
                            time_s=time.perf_counter() - t0), None
    fp = np.asarray(g.fixed_point, float)
    eig = np.delete(np.asarray(g.spectrum.eigenvalues, complex), g.spectrum.trivial)
    eig = tuple(complex(z) for z in eig[np.argsort(-np.abs(eig), kind="stable")])
    return SampleResult(sample, values, reason, g.message, spectral_radius=g.spectral_radius,
                        mean_speed=float(g.mean_speed), stride_period=g.stride_period,
                        fixed_point=(float(fp[0]), float(fp[1]), float(fp[3])),
                        eigenvalues=eig, seed=seed,
                        homotopy_steps=steps, time_s=time.perf_counter() - t0), g


def solve_batch(task: BatchTask) -> list[SampleResult]:
    """Solve the samples of a batch in order, each seeded from the nearest gait already
    solved in this batch or from the nominal gait (whichever is nearer in the unit cube).

    The answer depends only on the batch (never on which process runs it, or on other
    batches), so a batch that is run again gives the same rows.
    """
    setup = task.setup
    nom = nominal_gait(setup.params, setup.design, setup.options)
    nom_values = nominal_values(setup.params, setup.design, setup.names)
    if not nom.success:
        return [SampleResult(task.start + j, tuple(map(float, v)), SampleReason.NO_CONVERGENCE,
                             f"the nominal design has no gait to continue from: {nom.message}")
                for j, v in enumerate(task.values)]
    seeds_unit, seeds = [setup.unit(nom_values)], [(-1, nom, nom_values)]
    out = []
    for j, values in enumerate(task.values):
        u = setup.unit(values)
        k = int(np.argmin(np.sum((np.asarray(seeds_unit) - u) ** 2, axis=1)))
        index, gait, at = seeds[k]
        row, g = solve_sample(setup, task.start + j, values, gait, at, index)
        out.append(row)
        if g is not None:
            seeds_unit.append(u)
            seeds.append((row.sample, g, np.asarray(row.values)))
    return out
