"""The differentiated gait equations (asymmetry equations of the circling families, the
continuation's equations) are built from the shooting expressions, not from a call of the
Newton function, which differentiated the call as a whole (five times the C code).  They
must give the numbers of the call-based construction: compared here with it, rebuilt
independently from :func:`condensed_function`, and with central differences in p."""

import casadi as ca
import numpy as np
import pytest

from hexopt.analysis.arclength import gait_equations
from hexopt.analysis.bifurcation import _asymmetry_equations
from hexopt.model.dynamics import model
from hexopt.params import Design, Params
from hexopt.transcription.periodic import condensed_function
from hexopt.transcription.shooting import StanceGrid

MDL = model(Params())
P = MDL.layout.pack(Params(), Design(0.35, 13.0))
Z_FULL = np.array([0.30, 0.01, 0.02, 0.036, 0.037])
E_FULL = np.r_[0, 0, 1, 0, 0, 1.0]


def _through_call(grids):
    """The former construction: derivatives of a call of the Newton function."""
    cf = condensed_function(MDL, "full", grids)
    z, p, dp, e = (ca.MX.sym("z", 5), MDL.layout.sym("p", "MX"), MDL.layout.sym("dp", "MX"),
                   ca.MX.sym("e", 6))
    r, J, nodes, _ = cf(z, p, e)
    A = nodes[5, grids[0].n_intervals - 1] + z[2]
    return ca.Function("ref", [z, p, dp, e], [r, J, ca.jtimes(r, p, dp), A,
                                              ca.jacobian(A, z), ca.jtimes(A, p, dp)])


@pytest.mark.parametrize("kinks", [(False, False), (True, False), (False, True)])
def test_asymmetry_equations_match_the_call_based_construction(kinks):
    grids = tuple(StanceGrid(12, k, 1) for k in kinks)
    rng = np.random.default_rng(3)
    z = Z_FULL * (1 + 0.05 * rng.normal(size=5))
    dp = rng.normal(size=P.shape)
    new = [np.asarray(o) for o in _asymmetry_equations(MDL, grids)(z, P, dp, E_FULL)]
    ref = [np.asarray(o) for o in _through_call(grids)(z, P, dp, E_FULL)]
    for a, b in zip(new, ref):  # the same operations: equal to rounding
        assert np.max(np.abs(a - b)) <= 1e-13 * max(np.max(np.abs(b)), 1.0)


def test_continuation_equations_parameter_jacobian_by_central_differences():
    grids = (StanceGrid(12, False, 1),)
    fn = gait_equations(MDL, "symmetric", grids)
    z, e = np.array([0.0, 0.30, 0.01, 0.02, 0.036]), np.r_[0, 0, 1.0]
    r, _, r_p, _ = (np.asarray(o) for o in fn(z, P, e))
    for i in np.flatnonzero(np.abs(P) > 0)[:6]:
        h = 1e-7 * max(abs(P[i]), 1e-3)
        up, dn = P.copy(), P.copy()
        up[i] += h
        dn[i] -= h
        fd = (np.asarray(fn(z, up, e)[0]) - np.asarray(fn(z, dn, e)[0])).ravel() / (2 * h)
        assert np.allclose(r_p[:, i], fd, rtol=1e-5, atol=1e-6 * max(np.abs(r).max(), 1.0))
