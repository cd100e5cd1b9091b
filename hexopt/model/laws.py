"""Speed protocols of Sect. 3.2: frequency laws f(V_des) and touchdown laws b_i(V_des).

docs/design.md (Conventions) fixes the numbers the paper leaves out: the frequency line is
f = 10 + 30 (V_des - 0.25) Hz (13 Hz at 0.35 m/s).  Protocol I: 10 Hz; II: the line;
III: the line up to 0.35 m/s then 13 Hz; IV: III plus the Appendix touchdown shifts.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hexopt.errors import ParameterError

#: Appendix slopes d b_i / d V_des of legs 1-3 in (e1, e2) [m per m/s], as printed.
APPENDIX_SLOPES = ((0.02, 0.04), (-0.02, 0.04), (-0.02, 0.03))
#: The "forward and out" reading of the text: every foot moves outward (away from the
#: body axis), i.e. e1 slope of sign(b_e1) * 0.02, same fore-aft slopes.
OUTWARD_SLOPES = ((-0.02, 0.04), (0.02, 0.04), (-0.02, 0.03))
TOUCHDOWN_LAWS = ("nominal", "appendix", "outward")


@dataclass(frozen=True)
class FrequencyLaw:
    """Piecewise-linear stride frequency law f(V_des) [Hz], clamped beyond the knots.

    Attributes
    ----------
    speeds : tuple of float
        Knot speeds [m/s], strictly increasing (one knot: constant law).
    f_hz : tuple of float
        Frequencies at the knots [Hz], all > 0.
    """

    speeds: tuple
    f_hz: tuple

    def __post_init__(self):
        v, f = np.asarray(self.speeds, float), np.asarray(self.f_hz, float)
        if v.ndim != 1 or v.shape != f.shape or v.size == 0:
            raise ParameterError("frequency.speeds", self.speeds, "as many knots as frequencies")
        if np.any(np.diff(v) <= 0):
            raise ParameterError("frequency.speeds", self.speeds, "strictly increasing knots")
        if not np.all(np.isfinite(f)) or np.any(f <= 0):
            raise ParameterError("frequency.f_hz", self.f_hz, "finite frequencies > 0 Hz")

    def __call__(self, V_des):
        if len(self.speeds) == 1:
            return float(self.f_hz[0]) + 0.0 * np.asarray(V_des, float)
        return np.interp(V_des, self.speeds, self.f_hz)

    @classmethod
    def constant(cls, f_hz=10.0):
        return cls((0.25,), (f_hz,))

    @classmethod
    def line(cls, f_ref=10.0, slope=30.0, v_ref=0.25, cap=None, v_min=0.0, v_max=2.0):
        """f = f_ref + slope (V - v_ref), held constant above ``cap`` [m/s] if given."""
        top = v_max if cap is None else cap
        knots = (v_min, top) if cap is None else (v_min, top, max(v_max, top + 1e-6))
        f = [f_ref + slope * (v - v_ref) for v in knots[:2]]
        if cap is not None:
            f.append(f[-1])
        return cls(tuple(knots), tuple(f))


PROTOCOL_FREQUENCY = {
    1: FrequencyLaw.constant(10.0),
    2: FrequencyLaw.line(),
    3: FrequencyLaw.line(cap=0.35),
    4: FrequencyLaw.line(cap=0.35),
}
PROTOCOL_TOUCHDOWN = {1: "nominal", 2: "nominal", 3: "nominal", 4: "appendix"}


def touchdown_feet(V_des, nominal, law="nominal", breakpoint=0.25):
    """Foot touchdown points of legs 1-3 [m] at desired speed ``V_des`` [m/s].

    ``law`` is ``"nominal"`` (Table 1 at every speed), ``"appendix"`` (the Appendix as
    printed: legs shifted linearly for V_des > breakpoint) or ``"outward"`` (the text's
    "forward and out" reading).  Right-tripod feet follow by reflection.
    """
    if law not in TOUCHDOWN_LAWS:
        raise ParameterError("touchdown", law, f"one of {TOUCHDOWN_LAWS}")
    if law == "nominal" or V_des <= breakpoint:
        return tuple(tuple(float(c) for c in b) for b in nominal)
    slopes = APPENDIX_SLOPES if law == "appendix" else OUTWARD_SLOPES
    dv = V_des - breakpoint
    return tuple((b[0] + s[0] * dv, b[1] + s[1] * dv) for b, s in zip(nominal, slopes))
