"""Model parameters (Table 1 of Seipel, Holmes & Full 2004), per-gait design inputs, and
:data:`LAYOUT`, the named layout of the parameter vector ``p`` of every model function.

All quantities are SI.  Legs 1-3 are the left stance tripod (front-left, middle-right,
hind-left); legs 4-6 are their mirror images (``b_{i+3} = (-b_{i,e1}, b_{i,e2})``,
``A_{i+3,x} = -A_{i,x}``, ``A_{i+3,y} = A_{i,y}``), so only legs 1-3 are stored.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from hexopt.errors import ParameterError

#: Table 1 foot touchdown points of legs 1-3 in body coordinates (e1, e2) [m].
TABLE1_FEET = ((-0.011, 0.020), (0.013, 0.007), (-0.013, -0.010))
#: Table 1 force amplitudes (A_x, A_y) of legs 1-3 [N].
TABLE1_AMPLITUDES = ((0.0051, -0.0049), (-0.0051, -0.0040), (0.0032, 0.0049))
#: Harmonics (C_x, C_y) of eq. (1): F = A sin(C Omega t).
TABLE1_HARMONICS = ((1, 1), (1, 2), (1, 1))
#: Coxa-femur joint points of legs 1-3 in body coordinates [m].  The paper gives none; these
#: are guesses near the leg bases of a 3 g Blaberus (body about 45 mm x 20 mm): front coxae
#: just behind the head, middle ones at the mesothorax, hind ones just behind the COM.
DEFAULT_JOINTS = ((-0.004, 0.008), (0.004, 0.002), (-0.004, -0.004))
#: Preferred speed V_pref of Table 1 [m/s] and stride frequency [Hz].
V_PREF = 0.25
F_PREF = 10.0

FEET_CONVENTIONS = ("physical", "printed")
POSTURES = ("sprawled", "upright")


def _positive(name, value):
    if not isinstance(value, (int, float)) or isinstance(value, bool) or not math.isfinite(value) or value <= 0:
        raise ParameterError(name, value, "a finite number > 0")
    return float(value)


def _finite_pairs(name, value, n=3):
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ParameterError(name, value, f"{n} pairs of numbers") from None
    if arr.shape != (n, 2):
        raise ParameterError(name, value, f"{n} pairs of numbers, shape ({n}, 2)")
    if not np.all(np.isfinite(arr)):
        raise ParameterError(name, value, "finite numbers (no NaN or infinity)")
    return tuple(tuple(float(v) for v in row) for row in arr)


def _frozen(value):
    arr = np.asarray(value, dtype=float)
    if not np.all(np.isfinite(arr)):
        raise ParameterError("values", value, "finite numbers")
    return float(arr) if arr.ndim == 0 else tuple(map(_frozen, arr))


def _named_values(values) -> tuple:
    """``{name: value}`` or ``(name, value)`` pairs -> sorted pairs of hashable values."""
    try:
        items = dict(values).items()
    except (TypeError, ValueError):
        raise ParameterError("values", values, "a mapping {parameter name: value}") from None
    for name, _ in items:
        if not isinstance(name, str):
            raise ParameterError("values", values, "parameter names (str) as keys")
    return tuple(sorted((name, _frozen(v)) for name, v in items))


@dataclass(frozen=True)
class Params:
    """Animal and force-pattern parameters, validated on construction.

    Attributes
    ----------
    m : float
        Body mass [kg].
    I : float
        Yaw moment of inertia about the COM [kg m^2].
    k : float
        Leg spring stiffness [N/m] (the paper prints "1 Nm").
    feet : tuple of 3 (e1, e2) pairs
        Nominal foot touchdown points of legs 1-3 in body coordinates [m].
    amplitudes : tuple of 3 (A_x, A_y) pairs
        Design force amplitudes of legs 1-3 in the inertial frame [N], eq. (1).
    harmonics : tuple of 3 (C_x, C_y) pairs of positive integers
        Harmonic numbers of eq. (1); C_y must be a multiple of C_x so that the ratio in
        eq. (10) stays finite.
    joints : tuple of 3 (e1, e2) pairs
        Coxa-femur joint points of legs 1-3 in body coordinates [m] (Sect. 4.3).
    feet_convention : {"physical", "printed"}
        ``"physical"``: feet fixed in inertial space at touchdown (Table 2).
        ``"printed"``: eq. (7) as printed, feet rotating with the body about the touchdown COM.
    values : mapping or tuple of (name, value) pairs
        Values of parameters that a model adds to the layout
        (:meth:`ParamLayout.with_parameter`) and that no field here or of :class:`Design`
        supplies, by parameter name, in the parameter's SI unit and shape, e.g.
        ``{"c_N_s_per_m": 0.01}``.  Stored as sorted ``(name, value)`` pairs (hashable);
        :meth:`ParamLayout.pack` takes them before the parameter's default.
    """

    m: float = 0.0025
    I: float = 2.04e-7
    k: float = 1.0
    feet: tuple = TABLE1_FEET
    amplitudes: tuple = TABLE1_AMPLITUDES
    harmonics: tuple = TABLE1_HARMONICS
    joints: tuple = DEFAULT_JOINTS
    feet_convention: str = "physical"
    values: tuple = ()

    def __post_init__(self):
        object.__setattr__(self, "values", _named_values(self.values))
        for name in ("m", "I", "k"):
            object.__setattr__(self, name, _positive(name, getattr(self, name)))
        object.__setattr__(self, "feet", _finite_pairs("feet", self.feet))
        object.__setattr__(self, "amplitudes", _finite_pairs("amplitudes", self.amplitudes))
        object.__setattr__(self, "joints", _finite_pairs("joints", self.joints))
        harm = np.asarray(self.harmonics)
        if harm.shape != (3, 2) or not np.all(np.equal(np.mod(harm, 1), 0)) or np.any(harm < 1):
            raise ParameterError("harmonics", self.harmonics, "3 pairs of whole numbers >= 1")
        for i, (cx, cy) in enumerate(harm.astype(int)):
            if cy % cx:
                raise ParameterError(f"harmonics[{i}]", (int(cx), int(cy)),
                                     "C_y a multiple of C_x (else eq. (10) has poles in stance)")
        object.__setattr__(self, "harmonics", tuple(tuple(int(c) for c in r) for r in harm))
        for i, (ax, _) in enumerate(self.amplitudes):
            if ax == 0.0:
                raise ParameterError(f"amplitudes[{i}].x", ax, "nonzero (eq. (10) divides by F_x)")
        if self.feet_convention not in FEET_CONVENTIONS:
            raise ParameterError("feet_convention", self.feet_convention, f"one of {FEET_CONVENTIONS}")
        check_fore_aft_impulse(self.amplitudes, self.harmonics)

    def with_(self, **changes) -> "Params":
        """Return a validated copy with some fields replaced."""
        return replace(self, **changes)

    @classmethod
    def upright(cls, **overrides) -> "Params":
        """The upright-posture variant of Sect. 4.1.

        Front and hind fore-aft forces take the middle leg's pattern (sin 2 Omega t) with one
        third of its peak magnitude; lateral forces are unchanged.
        """
        base = cls(**overrides)
        (a1x, _), (a2x, a2y), (a3x, _) = base.amplitudes
        amps = ((a1x, a2y / 3.0), (a2x, a2y), (a3x, a2y / 3.0))
        harm = ((base.harmonics[0][0], 2), base.harmonics[1], (base.harmonics[2][0], 2))
        return replace(base, amplitudes=amps, harmonics=harm)

    def structure_key(self) -> tuple:
        """What fixes the symbolic structure (everything else is a numeric parameter)."""
        return (self.harmonics, self.feet_convention)


def check_fore_aft_impulse(amplitudes, harmonics, rtol=1e-9):
    """Raise if the summed fore-aft impulse of one stance does not cancel.

    Over a design stance 0 <= t <= pi/Omega the impulse of A sin(C Omega t) is
    2A/(C Omega) for odd C and 0 for even C.  A net fore-aft impulse would change the
    forward speed every stance (the mirrored tripod has the same A_y), so no periodic
    design path with a mean speed V_des exists.
    """
    net = sum(ay / cy for (_, ay), (_, cy) in zip(amplitudes, harmonics) if cy % 2)
    scale = sum(abs(ay) for _, ay in amplitudes) or 1.0
    if abs(net) > rtol * scale:
        raise ParameterError(
            "amplitudes", amplitudes,
            f"fore-aft impulses that cancel over a stance: sum of A_y/C_y over odd C_y is "
            f"{net:.3g} N, so the design path has no periodic forward speed")


@dataclass(frozen=True)
class Design:
    """Per-gait inputs: the desired speed, the stride frequency and the foot placements.

    Attributes
    ----------
    V_des : float
        Desired mean forward speed used to build the inputs, eq. (9) [m/s].
    f_hz : float
        Stride frequency f = Omega / 2 pi [Hz].
    feet : tuple of 3 (e1, e2) pairs or None
        Foot touchdown points of legs 1-3 [m]; ``None`` takes ``Params.feet``.
    d_shift : tuple of 3 floats
        Constant shifts of the hip positions d_1..d_3 along e2 [m] (Sect. 4.3 study);
        mirrored to legs 4-6.
    l_follows_shift : bool
        If True, l_i is recomputed from eq. (11) with the shifted hips (keeps the force
        magnitude on the design path); if False, l_i is the unshifted one.
    """

    V_des: float
    f_hz: float = F_PREF
    feet: tuple | None = None
    d_shift: tuple = (0.0, 0.0, 0.0)
    l_follows_shift: bool = True

    def __post_init__(self):
        v = self.V_des
        if not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v):
            raise ParameterError("V_des", v, "a finite number [m/s]")
        object.__setattr__(self, "V_des", float(v))
        object.__setattr__(self, "f_hz", _positive("f_hz", self.f_hz))
        if self.feet is not None:
            object.__setattr__(self, "feet", _finite_pairs("feet", self.feet))
        shift = np.asarray(self.d_shift, dtype=float)
        if shift.shape != (3,) or not np.all(np.isfinite(shift)):
            raise ParameterError("d_shift", self.d_shift, "3 finite numbers [m]")
        object.__setattr__(self, "d_shift", tuple(float(s) for s in shift))

    @property
    def omega(self) -> float:
        """Stride angular frequency Omega = 2 pi f [rad/s]."""
        return 2.0 * math.pi * self.f_hz

    def feet_of(self, params: Params) -> tuple:
        return self.feet if self.feet is not None else params.feet


def mirror_feet(feet):
    """Body-frame feet of legs 4-6 from those of legs 1-3 (reflection about e2)."""
    return tuple((-e1, e2) for e1, e2 in feet)


# --- the parameter layout ------------------------------------------------------------------

@dataclass(frozen=True)
class Parameter:
    """One named model or design parameter: an entry, or an array of entries, of ``p``.

    Attributes
    ----------
    name : str
        Name of the parameter, e.g. ``"m_kg"`` or ``"feet"``.
    unit : str
        SI unit of every entry.
    description : str
        What it is, for people (docs, error messages).
    shape : tuple of int
        ``()`` for a scalar, ``(3, 2)`` for a pair per leg of the left tripod.
    entry : str or None
        Format of the entry names of an array parameter, with the 1-based indices as
        ``{0}``, ``{1}`` (``"b{0}_e{1}"`` gives ``b1_e1`` ... ``b3_e2``); None for a scalar,
        whose one entry is called ``name``.
    labels : tuple of str or None
        Names that replace the 1-based index of the last axis in ``entry`` (``("x", "y")``
        with ``"A{0}_{1}"`` gives ``A1_x``).
    default : float or nested tuple
        Value used when neither :class:`Params` nor :class:`Design` supplies one.
    lower, upper : float
        Physical bounds of every entry (a design variable may be bounded tighter).
    mirror : tuple of float or None
        Signs that map the entries of one leg of the left tripod (legs 1-3) to its mirror
        image in the right tripod (legs 4-6), along the last axis: ``(-1, 1)`` for body-frame
        points (e1 changes sign) and for force amplitudes (A_x changes sign).  None: the
        same for both tripods.
    read : callable or None
        ``read(params, design) -> value`` in SI units, for the parameters that
        :class:`Params` or :class:`Design` has a field for; None for the others, whose value
        is taken from ``Params.values`` by name, else ``default``.
    """

    name: str
    unit: str
    description: str
    shape: tuple = ()
    entry: str | None = None
    labels: tuple | None = None
    default: object = 0.0
    lower: float = -math.inf
    upper: float = math.inf
    mirror: tuple | None = None
    read: object = None

    @property
    def size(self) -> int:
        return int(np.prod(self.shape)) if self.shape else 1

    @property
    def entries(self) -> tuple:
        """Names of the entries, in the order they take in ``p`` (row major)."""
        if not self.shape:
            return (self.name,)
        names = []
        for idx in np.ndindex(*self.shape):
            parts = [str(i + 1) for i in idx]
            if self.labels is not None:
                parts[-1] = self.labels[idx[-1]]
            names.append(self.entry.format(*parts))
        return tuple(names)

    def value(self, params: "Params", design: "Design") -> np.ndarray:
        """This parameter's value for ``params`` and ``design``, flattened, SI units.

        ``read(params, design)`` if the parameter has a reader, else ``params.values``
        by name, else ``default``.
        """
        if self.read is not None:
            raw = self.read(params, design)
        else:
            raw = dict(params.values).get(self.name, self.default)
        arr = np.asarray(raw, dtype=float)
        if arr.shape != tuple(self.shape):
            raise ParameterError(self.name, raw, f"shape {self.shape} [{self.unit}]")
        return arr.ravel()


class ParamView:
    """Named access to a parameter vector (CasADi symbols or numbers) by a layout.

    ``view.m_kg`` is a scalar; ``view.feet`` is a tuple of per-leg tuples, shaped as the
    parameter.  :meth:`tripod` gives the view that legs 4-6 see.
    """

    def __init__(self, layout: "ParamLayout", p, sigma=None):
        self._layout, self._p, self._sigma = layout, p, sigma

    def __getattr__(self, name):
        if name.startswith("_"):
            raise AttributeError(name)
        try:
            par = self._layout.parameter(name)
        except KeyError:
            raise AttributeError(f"no parameter {name!r} in the layout") from None
        sl = self._layout.slice(name)
        vals = [self._p[k] for k in range(sl.start, sl.stop)]
        if self._sigma is not None and par.mirror is not None:
            signs = list(par.mirror) * (par.size // len(par.mirror))
            vals = [v if s == 1 else self._sigma * v for s, v in zip(signs, vals)]
        return vals[0] if not par.shape else _nest(vals, par.shape)

    def tripod(self, sigma) -> "ParamView":
        """The view of the tripod ``sigma`` (+1 left, legs 1-3; -1 right, legs 4-6).

        ``sigma`` may be symbolic: each mirrored entry with sign -1 is multiplied by
        ``sigma``; the others are unchanged.
        """
        if isinstance(sigma, (int, float)) and sigma == 1:
            return self
        return ParamView(self._layout, self._p, sigma)


def _nest(vals, shape):
    if len(shape) == 1:
        return tuple(vals)
    step = int(np.prod(shape[1:]))
    return tuple(_nest(vals[i * step:(i + 1) * step], shape[1:]) for i in range(shape[0]))


class ParamLayout:
    """The named layout of the parameter vector ``p`` of every CasADi model function.

    One object says which parameters there are, their units, shapes, defaults, bounds and
    right-tripod mirroring, and where each entry sits in ``p``.  Code reads ``p`` through
    :meth:`view` (symbolic or numeric) and builds it with :meth:`pack`; no module indexes it
    by number.  A layout is immutable: :meth:`with_parameter` returns an extended copy.

    Parameters
    ----------
    parameters : sequence of Parameter
        In the order they take in ``p``.
    """

    def __init__(self, parameters):
        self.parameters = tuple(parameters)
        names = [q.name for q in self.parameters]
        if len(set(names)) != len(names):
            raise ValueError(f"duplicate parameter names in {names}")
        self._slices, self._entry_index, off = {}, {}, 0
        for q in self.parameters:
            self._slices[q.name] = slice(off, off + q.size)
            for k, e in enumerate(q.entries):
                if e in self._entry_index:
                    raise ValueError(f"duplicate entry name {e!r}")
                self._entry_index[e] = off + k
            off += q.size
        self.size = off

    # -- lookup ------------------------------------------------------------------------------
    def __contains__(self, name) -> bool:
        return name in self._slices or name in self._entry_index

    def __eq__(self, other):
        return isinstance(other, ParamLayout) and self.key() == other.key()

    def __hash__(self):
        return hash(self.key())

    def key(self) -> tuple:
        """What identifies the layout (names, shapes and mirroring, in order)."""
        return tuple((q.name, q.shape, q.mirror) for q in self.parameters)

    def parameter(self, name: str) -> Parameter:
        """The parameter called ``name`` (KeyError if there is none)."""
        for q in self.parameters:
            if q.name == name:
                return q
        raise KeyError(name)

    @property
    def names(self) -> tuple:
        """Names of all entries of ``p``, in order (``V_des``, ..., ``b1_e1``, ...)."""
        return tuple(e for q in self.parameters for e in q.entries)

    def slice(self, name: str) -> slice:
        """Where parameter ``name`` (or the single entry ``name``) sits in ``p``."""
        if name in self._slices:
            return self._slices[name]
        if name in self._entry_index:
            k = self._entry_index[name]
            return slice(k, k + 1)
        raise KeyError(f"no parameter or entry {name!r}; the layout has {list(self._slices)}")

    def indices(self, names) -> list:
        """Positions in ``p`` of the entries named (parameters expand to all their entries)."""
        out = []
        for name in ([names] if isinstance(names, str) else names):
            sl = self.slice(name)
            out.extend(range(sl.start, sl.stop))
        return out

    def unit(self, entry: str) -> str:
        """SI unit of an entry or parameter."""
        for q in self.parameters:
            if entry == q.name or entry in q.entries:
                return q.unit
        raise KeyError(entry)

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Physical lower and upper bounds of every entry, shape (size,) each."""
        lo = np.concatenate([np.full(q.size, q.lower) for q in self.parameters])
        hi = np.concatenate([np.full(q.size, q.upper) for q in self.parameters])
        return lo, hi

    # -- building and reading p --------------------------------------------------------------
    def pack(self, params: "Params", design: "Design", **values) -> np.ndarray:
        """The numeric ``p`` (size,) for ``params`` and ``design``.

        Each parameter takes its value from ``params`` or ``design`` (its ``read``), else
        from ``params.values`` by name, else its ``default`` (:meth:`Parameter.value`).
        ``values`` override parameters or single entries by name, in SI units.

        Raises
        ------
        ParameterError
            If ``params.values`` names a parameter the layout lacks, or one that a field
            of ``Params`` or ``Design`` sets.
        """
        for name, v in params.values:
            if name not in self._slices:
                raise ParameterError(f"values[{name!r}]", v,
                                     f"a parameter of the model's layout {list(self._slices)}")
            if self.parameter(name).read is not None:
                raise ParameterError(f"values[{name!r}]", v,
                                     "not given in values: a field of Params or Design sets it")
        p = np.concatenate([q.value(params, design) for q in self.parameters])
        for name, v in values.items():
            p[self.slice(name)] = np.asarray(v, float).ravel()
        return p

    def unpack(self, p) -> dict:
        """``{parameter name: value}`` with each value shaped as its parameter."""
        p = np.asarray(p, float).ravel()
        if p.size != self.size:
            raise ValueError(f"p has {p.size} entries, the layout {self.size}")
        return {q.name: (p[self._slices[q.name]].reshape(q.shape) if q.shape
                         else float(p[self._slices[q.name]][0])) for q in self.parameters}

    def entry_values(self, p) -> dict:
        """``{entry name: float}`` for every entry of ``p``."""
        return dict(zip(self.names, map(float, np.asarray(p, float).ravel())))

    def view(self, p) -> ParamView:
        """Named access to ``p`` (a CasADi symbol or a numeric vector)."""
        return ParamView(self, p)

    def sym(self, name: str = "p", kind: str = "SX"):
        """A fresh CasADi symbol of the layout's size (``kind`` "SX" or "MX")."""
        import casadi as ca
        return getattr(ca, kind).sym(name, self.size)

    def with_parameter(self, parameter: Parameter) -> "ParamLayout":
        """A copy with ``parameter`` appended (the model that uses it reads it by name)."""
        return ParamLayout(self.parameters + (parameter,))


def _feet_of(params, design):
    return design.feet_of(params)


def _shift_l(params, design):
    return design.d_shift if design.l_follows_shift else (0.0, 0.0, 0.0)


#: The layout of Seipel, Holmes & Full's model: the animal (Table 1), the force pattern,
#: the per-gait design inputs and the Sect. 4.3 joints.  ``LAYOUT.names`` lists the entries.
LAYOUT = ParamLayout((
    Parameter("V_des", "m/s", "desired mean forward speed of the design path, eq. (9)",
              default=V_PREF, read=lambda pr, d: d.V_des),
    Parameter("f_hz", "Hz", "stride frequency f = Omega / (2 pi)", default=F_PREF,
              lower=0.0, read=lambda pr, d: d.f_hz),
    Parameter("m_kg", "kg", "body mass", default=0.0025, lower=0.0, read=lambda pr, d: pr.m),
    Parameter("I_kg_m2", "kg m^2", "yaw moment of inertia about the COM", default=2.04e-7,
              lower=0.0, read=lambda pr, d: pr.I),
    Parameter("k_N_per_m", "N/m", "leg spring stiffness", default=1.0, lower=0.0,
              read=lambda pr, d: pr.k),
    Parameter("feet", "m", "foot touchdown points of legs 1-3 in body coordinates (e1, e2)",
              shape=(3, 2), entry="b{0}_e{1}", default=TABLE1_FEET, mirror=(-1.0, 1.0),
              read=_feet_of),
    Parameter("amplitudes", "N", "force amplitudes (A_x, A_y) of legs 1-3, eq. (1)",
              shape=(3, 2), entry="A{0}_{1}", labels=("x", "y"), default=TABLE1_AMPLITUDES, mirror=(-1.0, 1.0),
              read=lambda pr, d: pr.amplitudes),
    Parameter("d_shift", "m", "constant hip shifts of legs 1-3 along e2 (Sect. 4.3)",
              shape=(3,), entry="d_shift{0}", default=(0.0, 0.0, 0.0),
              read=lambda pr, d: d.d_shift),
    Parameter("d_shift_l", "m", "hip shifts that the rest lengths l_i of eq. (11) follow "
              "(d_shift, or zero when l is kept as designed)", shape=(3,),
              entry="d_shift_l{0}", default=(0.0, 0.0, 0.0), read=_shift_l),
    Parameter("joints", "m", "coxa-femur joint points of legs 1-3 in body coordinates (e1, e2)",
              shape=(3, 2), entry="c{0}_e{1}", default=DEFAULT_JOINTS, mirror=(-1.0, 1.0),
              read=lambda pr, d: pr.joints),
))

