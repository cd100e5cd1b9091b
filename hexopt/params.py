"""Model parameters (Table 1 of Seipel, Holmes & Full 2004) and per-gait design inputs.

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
    """

    m: float = 0.0025
    I: float = 2.04e-7
    k: float = 1.0
    feet: tuple = TABLE1_FEET
    amplitudes: tuple = TABLE1_AMPLITUDES
    harmonics: tuple = TABLE1_HARMONICS
    joints: tuple = DEFAULT_JOINTS
    feet_convention: str = "physical"

    def __post_init__(self):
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


def parameter_vector(params: Params, design: Design) -> np.ndarray:
    """Numeric parameter vector ``p`` of the CasADi model functions.

    Layout (length 23): ``[V_des, Omega, m, I, k, b (6: e1,e2 of legs 1-3),
    A (6: x,y of legs 1-3), d_shift (3), d_shift used in l (3)]``.
    """
    feet = np.asarray(design.feet_of(params)).ravel()
    amps = np.asarray(params.amplitudes).ravel()
    shift = np.asarray(design.d_shift)
    shift_l = shift if design.l_follows_shift else np.zeros(3)
    return np.concatenate([[design.V_des, design.omega, params.m, params.I, params.k],
                           feet, amps, shift, shift_l])


N_PARAM = 23
