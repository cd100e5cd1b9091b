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
    A nontrivial eigenvalue lies within its error estimate of 1.  The estimate is
    first-order perturbation theory: kappa_i ||E||_2, with kappa_i = 1 / |y_i^H x_i| the
    condition number of eigenvalue i (unit left and right eigenvectors y_i, x_i) and E
    the measured error of the Jacobian, bounded by 4 times its largest entry (a 4 x 4
    matrix): the largest of the finite-difference check's difference from the exact
    Jacobian (``verification.jacobian_fd_error``, which also holds the RK4 error of the
    transcription) and the rotation-invariance error.  Stability read from such an
    eigenvalue cannot be told.  At the preferred gait the nearest eigenvalue is 0.11 from 1
    with an estimate of 9e-5; at protocol I's pitchfork (0.2074 m/s, 10 Hz) one is 1.5e-5
    from 1 with an estimate of 0.48 (kappa is large there) and the check warns.  At 1 MHz
    the eigenvalues are 1.3e-10 to 5.8e-8 from 1 with estimates of 8e-11 to 9e-10: told
    apart from 1 (their distances fall smoothly, by 30 to 100 per decade of f), so there
    the warning is short_stride.

>>> import numpy as np
>>> [w["kind"] for w in gait_warnings(stride_m=1e-5, leg_m=0.03, DP=np.diag([0.5, 1.0]),
...                                    trivial=1.0, jacobian_error=1e-12)]
['short_stride']
"""

from __future__ import annotations

import numpy as np

from hexopt.results.records import GaitWarning

#: Stride length over leg scale below which a stride is "short" (module docstring).
MIN_STRIDE_OVER_LEG = 1e-2
#: An eigenvalue closer to 1 than this many error estimates is "at one".
EIGENVALUE_MARGIN = 1.0


def eigenvalue_errors(DP, jacobian_error: float):
    """Eigenvalues of ``DP`` and their first-order error estimates [-].

    Parameters
    ----------
    DP : ndarray, shape (n, n)
        The Jacobian.
    jacobian_error : float
        Largest entry of the Jacobian's error.

    Returns
    -------
    eigenvalues : ndarray of complex, shape (n,)
    errors : ndarray, shape (n,)
        kappa_i * n * jacobian_error per eigenvalue (module docstring).
    """
    DP = np.asarray(DP, float)
    w, vr = np.linalg.eig(DP)
    # The rows of inv(X) are the left eigenvectors scaled so that y_i^H x_i = 1, so
    # kappa_i = ||x_i|| ||y_i|| / |y_i^H x_i| = ||x_i|| ||row i of inv(X)|| (numpy's eig,
    # not scipy.linalg's left=True: scipy.linalg costs 0.2 s of every process's start).
    try:
        yh = np.linalg.inv(vr)
    except np.linalg.LinAlgError:  # a defective matrix: no basis of eigenvectors
        return w, np.full(len(w), np.inf)
    kappa = np.linalg.norm(vr, axis=0) * np.linalg.norm(yh, axis=1)
    floor = np.finfo(float).eps * float(np.max(np.abs(DP)))  # rounding, at the least
    return w, kappa * DP.shape[0] * max(float(jacobian_error), floor)


def gait_warnings(*, stride_m: float, leg_m: float, DP, trivial, jacobian_error) -> list[dict]:
    """The warnings of one found gait (module docstring), each ``{kind, message}``.

    Parameters
    ----------
    stride_m : float
        Stride length [m].
    leg_m : float
        Leg scale [m]: the farthest foot's distance from the COM.
    DP : ndarray, shape (4, 4)
        Jacobian of the stride map.
    trivial : complex or None
        The heading eigenvalue (1; the eigenvalue of DP nearest it is left out of the
        check).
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
        lam, err = eigenvalue_errors(DP, jacobian_error)
        keep = np.ones(len(lam), bool)
        if trivial is not None:
            keep[int(np.argmin(np.abs(lam - trivial)))] = False
        near = [(z, e) for z, e, k in zip(lam, err, keep)
                if k and abs(z - 1.0) <= EIGENVALUE_MARGIN * e]
        if near:
            z, e = min(near, key=lambda ze: abs(ze[0] - 1.0))
            out.append({"kind": GaitWarning.EIGENVALUE_AT_ONE.value,
                        "message": f"eigenvalue {z.real:.12g}{z.imag:+.2g}j is "
                                   f"{abs(z - 1):.2g} from 1, within its error estimate "
                                   f"{e:.2g}: stability cannot be told"})
    return out
