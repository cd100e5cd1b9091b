"""Warnings on found gaits whose numbers are numerically meaningless (issue 14).

A point can pass the plausibility checks (:mod:`hexopt.analysis.plausibility`), converge
and verify, and still say nothing: at a stride frequency of 1 MHz every eigenvalue is 1
to within its error.  Two checks, each a :class:`~hexopt.results.records.GaitWarning`
with a message, run on every found gait (``Gait.warnings``, ``warnings`` in
``solution.json``, and on the console):

``short_stride``
    The stride length (mean speed times stride period) is below ``MIN_STRIDE_OVER_LEG``
    of the leg scale (the farthest foot's distance from the COM).  The body then hardly
    moves while the feet are down and the stride map is nearly the identity.  Table 1 at
    0.25 m/s and 10 Hz: about 1.1 (two stances); at 0.25 m/s the limit 0.01 is reached
    between 1 and 10 kHz.
``eigenvalue_at_one``
    A nontrivial eigenvalue lies within ``EIGENVALUE_MARGIN`` times its error estimate of
    1.  The error estimate is the Bauer-Fike bound kappa(V) * ||E||_2, with V the
    eigenvectors and E the measured error of the Jacobian: the largest of the
    finite-difference check's difference (``verification.jacobian_fd_error``) and the
    rotation-invariance error, times 4 (the 2-norm of a 4 x 4 matrix is at most 4 times
    its largest entry).  Stability read from such an eigenvalue is a coin toss.

>>> [w["kind"] for w in gait_warnings(stride_m=1e-5, leg_m=0.03, eigenvalues=[0.5, 1.0],
...                                    trivial=1, eigenvectors=None, jacobian_error=1e-12)]
['short_stride']
"""

from __future__ import annotations

import numpy as np

from hexopt.results.records import GaitWarning

#: Stride length over leg scale below which a stride is "short" (module docstring).
MIN_STRIDE_OVER_LEG = 1e-2
#: An eigenvalue closer to 1 than this many error estimates is "at one".
EIGENVALUE_MARGIN = 10.0


def eigenvalue_error(eigenvectors, jacobian_error: float) -> float:
    """Bauer-Fike bound on the eigenvalue error from a Jacobian error [-].

    Parameters
    ----------
    eigenvectors : ndarray, shape (4, 4) or None
        Columns: the eigenvectors of the Jacobian (None: kappa taken as 1).
    jacobian_error : float
        Largest entry of the Jacobian's error.
    """
    kappa = 1.0 if eigenvectors is None else float(np.linalg.cond(np.asarray(eigenvectors)))
    return kappa * 4.0 * float(jacobian_error)


def gait_warnings(*, stride_m: float, leg_m: float, eigenvalues, trivial, eigenvectors,
                  jacobian_error) -> list[dict]:
    """The warnings of one found gait (module docstring), each ``{kind, message}``.

    Parameters
    ----------
    stride_m : float
        Stride length [m].
    leg_m : float
        Leg scale [m]: the farthest foot's distance from the COM.
    eigenvalues : sequence of complex, shape (4,)
    trivial : int or None
        Index of the heading eigenvalue (left out of the eigenvalue check).
    eigenvectors : ndarray, shape (4, 4) or None
    jacobian_error : float or None
        Largest entry of the measured Jacobian error (None: no eigenvalue check).
    """
    out = []
    ratio = stride_m / leg_m if leg_m > 0 else np.inf
    if np.isfinite(ratio) and ratio < MIN_STRIDE_OVER_LEG:
        out.append({"kind": GaitWarning.SHORT_STRIDE.value,
                    "message": f"the stride ({stride_m:.3g} m) is {ratio:.2g} of the leg "
                               f"({leg_m:.3g} m), below {MIN_STRIDE_OVER_LEG:g}: the body hardly "
                               f"moves during a stance and the stride map is nearly the "
                               f"identity"})
    if jacobian_error is not None and np.isfinite(jacobian_error):
        err = eigenvalue_error(eigenvectors, jacobian_error)
        lam = [complex(z) for k, z in enumerate(eigenvalues) if k != trivial]
        near = [z for z in lam if abs(z - 1.0) <= EIGENVALUE_MARGIN * err]
        if near:
            worst = min(near, key=lambda z: abs(z - 1.0))
            out.append({"kind": GaitWarning.EIGENVALUE_AT_ONE.value,
                        "message": f"eigenvalue {worst.real:.12g}{worst.imag:+.2g}j is "
                                   f"{abs(worst - 1):.2g} from 1, within {EIGENVALUE_MARGIN:g} "
                                   f"times its error estimate {err:.2g}: stability cannot be "
                                   f"told"})
    return out
