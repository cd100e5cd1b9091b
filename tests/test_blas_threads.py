"""hexopt runs BLAS on one thread per process unless the user says otherwise.

OpenBLAS's idle threads spin; beside hexopt's worker processes they slowed Fig. 14 by a
fifth on two cores, and their count decided MUMPS's last bits (``hexopt/__init__.py``).
The check counts the process's threads (``/proc/self/task``) after an Ipopt solve (CasADi's
OpenBLAS, under MUMPS) and a numpy eigenvalue problem (numpy's).
"""

import os
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.skipif(not Path("/proc/self/task").exists(), reason="needs /proc")

SCRIPT = """
import os
import hexopt
import casadi as ca
import numpy as np
x = ca.MX.sym("x", 40)
S = ca.nlpsol("s", "ipopt", {"x": x, "f": ca.sumsqr(x - 1), "g": ca.sum1(x)},
              {"print_time": 0, "ipopt.print_level": 0, "ipopt.sb": "yes"})
S(x0=np.zeros(40), lbg=0, ubg=1)
np.linalg.eigvals(np.random.default_rng(0).random((300, 300)))
print(os.environ.get("OPENBLAS_NUM_THREADS"), len(os.listdir("/proc/self/task")))
"""


def _run(env_value):
    env = {k: v for k, v in os.environ.items() if k not in ("OPENBLAS_NUM_THREADS",
                                                            "OMP_NUM_THREADS")}
    if env_value is not None:
        env["OPENBLAS_NUM_THREADS"] = env_value
    out = subprocess.run([sys.executable, "-c", SCRIPT], env=env, capture_output=True,
                         text=True, check=True).stdout.split()
    return out[-2], int(out[-1])


def test_blas_runs_on_the_main_thread_only_by_default():
    value, threads = _run(None)
    assert value == "1"
    assert threads == 1  # the main thread alone: no BLAS thread pool was started


@pytest.mark.skipif((os.cpu_count() or 1) < 2, reason="OpenBLAS starts no pool on one core")
def test_a_users_thread_count_is_kept():
    value, threads = _run("2")
    assert value == "2"
    assert threads > 1  # the count above does see BLAS threads when there are some
