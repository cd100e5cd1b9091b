"""Faults a user can run into end in a clear message and an exit status, never a traceback
(issue 14): an unusable compile cache, an unreachable dask scheduler, an unknown
``reproduce`` part.  Each runs the real command in a fresh process, as a user would.
"""

import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def hexopt(*args, env=None, timeout=300):
    full_env = dict(os.environ, MPLBACKEND="Agg", PYTHONPATH=str(ROOT), **(env or {}))
    return subprocess.run([sys.executable, "-m", "hexopt.cli", *args], cwd=ROOT, env=full_env,
                          capture_output=True, text=True, timeout=timeout)


def test_an_unwritable_cache_falls_back_to_uncompiled_code(tmp_path):
    """HEXOPT_CACHE below a regular file cannot be created (even for root): the solve runs
    uncompiled, says so once, and finds the same gait as the golden file."""
    blocker = tmp_path / "a_file"
    blocker.write_text("not a directory")
    out = tmp_path / "out"
    proc = hexopt("solve", "problems/preferred.yaml", "--out", str(out), "-q",
                  env={"HEXOPT_CACHE": str(blocker / "cache")})
    assert proc.returncode == 0, proc.stderr
    assert "Traceback" not in proc.stderr
    assert proc.stderr.count("cannot be written") == 1
    gait = json.loads((out / "solution.json").read_text())["gaits"][0]
    golden = json.loads((ROOT / "tests/golden/preferred.json").read_text())["gaits"][0]
    assert abs(gait["spectral_radius"] - golden["spectral_radius"]) < 1e-9


def test_an_unreachable_scheduler_is_a_clear_error(tmp_path):
    """Port 1 on loopback has no scheduler: exit 2 within the timeout, the address named."""
    proc = hexopt("solve", "problems/protocol1.yaml", "--set", "protocol.speeds=[0.2,0.25,0.3]",
                  "--scheduler", "tcp://127.0.0.1:1", "--out", str(tmp_path / "out"), "-q",
                  env={"HEXOPT_SCHEDULER_TIMEOUT": "1"}, timeout=120)
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr
    assert "tcp://127.0.0.1:1" in proc.stderr and "no dask scheduler" in proc.stderr


def test_an_unknown_reproduce_part_is_a_clear_error(tmp_path):
    proc = hexopt("reproduce", "--only", "bogus", "--out", str(tmp_path))
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    assert "bogus" in proc.stderr and "sect43" in proc.stderr
    assert not any(tmp_path.iterdir())          # nothing was run or written


SLOW_NLP = """
import sys, time
import casadi as ca
from hexopt.interrupt import interruptible
x = ca.MX.sym("x", 3000)
f = ca.sumsqr(ca.sin(3 * x) - 0.3 * ca.cos(x)) + 100 * ca.sumsqr(x[1:] - x[:-1] ** 2)
opts = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes", "ipopt.max_iter": 100000,
        "ipopt.tol": 1e-30, "ipopt.acceptable_iter": 100000, "ipopt.acceptable_tol": 1e-40,
        "ipopt.hessian_approximation": "limited-memory"}
solver = ca.nlpsol("s", "ipopt", {"x": x, "f": f, "g": ca.sumsqr(x) - 1}, opts)
print("solving", flush=True)
t = time.perf_counter()
try:
    with interruptible():
        solver(x0=2, lbg=0, ubg=0)
    print("finished", flush=True)
except KeyboardInterrupt:
    print(f"interrupted {time.perf_counter() - t:.3f}", flush=True)
    sys.exit(130)
"""


def test_ctrl_c_stops_ipopt_within_a_second(tmp_path):
    """CasADi swallows SIGINT inside Ipopt; interruptible() turns it back into an interrupt.
    The NLP would run for minutes (tolerance 1e-30, 100000 iterations)."""
    import signal
    import time
    script = tmp_path / "slow.py"
    script.write_text(SLOW_NLP)
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.Popen([sys.executable, str(script)], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "solving"
    time.sleep(1.0)                       # well inside Ipopt's iterations
    sent = time.perf_counter()
    proc.send_signal(signal.SIGINT)
    out, _ = proc.communicate(timeout=60)
    assert proc.returncode == 130, out
    assert out.startswith("interrupted")
    assert time.perf_counter() - sent < 2.0


def test_ctrl_c_stops_a_solve_with_status_130(tmp_path):
    """``hexopt solve problems/max_margin.yaml`` spends most of its seconds in Ipopt; a SIGINT
    two seconds in ends the process within two seconds, exit 130, with the resume hint."""
    import signal
    import time
    env = dict(os.environ, MPLBACKEND="Agg", PYTHONPATH=str(ROOT))
    proc = subprocess.Popen([sys.executable, "-m", "hexopt.cli", "solve", "problems/max_margin.yaml",
                             "--out", str(tmp_path / "out"), "-q"], cwd=ROOT, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    time.sleep(2.0)
    assert proc.poll() is None, "finished before the interrupt: the test needs a longer solve"
    sent = time.perf_counter()
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert time.perf_counter() - sent < 2.0
    assert proc.returncode == 130, err
    assert "Traceback" not in err and "--resume" in err
