"""Physical plausibility of a gait point, checked in microseconds before any solve.

A point far outside what the model can represent does not fail quickly on its own: Ipopt
iterates to its limit, or worse, "succeeds" on a meaningless answer (at f = 1 MHz every
eigenvalue is 1 to rounding).  Two dimensionless numbers of the design stance catch the
cases seen in practice (docs/design.md, "Plausibility checks"):

``stride_over_leg``
    Distance the COM travels in one design stance, |V_des| pi / Omega, over the leg scale,
    the largest distance of a foot touchdown point from the COM, max_i |b_i|.  The feet are
    fixed during a stance, so a ratio far above 1 asks a leg to stretch many times its own
    length.  Table 1 at 0.25 m/s and 10 Hz: 0.55; the paper's protocols stay below 1.32 (0.6 m/s
    at 10 Hz) and the (V_des, f) region of Fig. 14 below 2.2 (0.6 m/s at 6 Hz).  Limit: 10.
``relative_impulse``
    Largest momentum change the design forces can make in one stance,
    (pi / Omega) sum_i |A_i|, over the momentum m |V_des|.  Where it is tiny, the stride map
    is the identity to within rounding and integration error, and so are its eigenvalues.
    Table 1 at 0.25 m/s and 10 Hz: 1.55.  Limit: 1e-4.

>>> from hexopt.params import Params, Design
>>> check_point(Params(), Design(V_des=0.25, f_hz=1e6)).issue
<Implausible.IMPULSE_NEGLIGIBLE: 'impulse_negligible'>
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field

from hexopt.params import Design, Params

#: Limits of the two ratios of the module docstring.
MAX_STRIDE_OVER_LEG = 10.0
MIN_RELATIVE_IMPULSE = 1e-4


class Implausible(enum.Enum):
    """Why a point cannot have a meaningful gait."""

    STRIDE_TOO_LONG = "stride_too_long"
    IMPULSE_NEGLIGIBLE = "impulse_negligible"


@dataclass(frozen=True)
class Plausibility:
    """Outcome of :func:`check_point`.

    Attributes
    ----------
    issue : Implausible or None
        None where the point is plausible.
    message : str
        For people: what is wrong and the numbers, or "plausible".
    figures : dict
        ``stride_over_leg`` and ``relative_impulse`` (dimensionless), ``stance_s`` [s],
        ``stride_m`` [m], ``leg_scale_m`` [m].
    """

    issue: Implausible | None
    message: str
    figures: dict = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return self.issue is None


def check_point(params: Params, design: Design, *, max_stride_over_leg=MAX_STRIDE_OVER_LEG,
                min_relative_impulse=MIN_RELATIVE_IMPULSE) -> Plausibility:
    """Whether a gait can exist at ``design`` for ``params``, by the module's two ratios."""
    stance = math.pi / design.omega
    stride = abs(design.V_des) * stance
    leg = max(math.hypot(e1, e2) for e1, e2 in design.feet_of(params))
    impulse = stance * sum(math.hypot(ax, ay) for ax, ay in params.amplitudes)
    momentum = params.m * abs(design.V_des)
    rel_impulse = impulse / momentum if momentum > 0 else math.inf
    figures = {"stride_over_leg": stride / leg if leg > 0 else math.inf,
               "relative_impulse": rel_impulse, "stance_s": stance, "stride_m": stride,
               "leg_scale_m": leg}
    if figures["stride_over_leg"] > max_stride_over_leg:
        return Plausibility(
            Implausible.STRIDE_TOO_LONG,
            f"the body travels {stride:.3g} m in one stance, "
            f"{figures['stride_over_leg']:.3g} times the farthest foot ({leg:.3g} m); "
            f"a leg cannot reach (limit {max_stride_over_leg:g})", figures)
    if rel_impulse < min_relative_impulse:
        return Plausibility(
            Implausible.IMPULSE_NEGLIGIBLE,
            f"the leg forces can change the momentum by only {rel_impulse:.2g} of "
            f"itself in one stance (limit {min_relative_impulse:g}); the stride map would be "
            f"the identity to rounding", figures)
    return Plausibility(None, "plausible", figures)
