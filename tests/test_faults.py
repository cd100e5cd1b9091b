"""Faults a user can run into end in a clear message and an exit status, never a traceback
(issue 14): an unusable compile cache, an unreachable dask scheduler, an unknown
``reproduce`` part.  Each runs the real command in a fresh process, as a user would.
"""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from faults import hexopt, read_only, read_until, start_hexopt, wait_for

ROOT = Path(__file__).resolve().parents[1]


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
    """``hexopt solve problems/max_margin.yaml`` spends most of its seconds in Ipopt when
    its NLP is not compiled (about 4 s; HEXOPT_COMPILE=0 keeps it so whatever the cache
    holds); a SIGINT half a second into Ipopt's iterations ends the process within two
    seconds, exit 130, with the resume hint.  Ipopt's start is read from the ``-v`` log, so
    neither a slow start-up nor the seconds CasADi takes to build the solver (one C++
    call, which no signal handler interrupts) can move the signal out of the solve."""
    import signal
    import time
    proc = start_hexopt("solve", "problems/max_margin.yaml", "--out", tmp_path / "out", "-v",
                        env={"HEXOPT_COMPILE": "0"})
    read_until(proc.stderr, "Ipopt starts")  # the -v log of GaitStack.solve
    time.sleep(0.5)
    assert proc.poll() is None, "finished before the interrupt: the test needs a longer solve"
    sent = time.perf_counter()
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert time.perf_counter() - sent < 2.0
    assert proc.returncode == 130, err
    assert "Traceback" not in err and "--resume" in err


def test_sigterm_stops_a_parallel_run_and_its_workers(tmp_path):
    """``kill`` (SIGTERM) of ``hexopt reproduce --workers 2`` while both workers compute
    optimal-control solves of a minute or more: the command ends within 10 s with status
    143, and no process of its group (the spawned workers) is left running."""
    import signal
    import time
    proc = start_hexopt("reproduce", "--only", "optimal_control", "--workers", "2", "--out",
                        tmp_path, stderr=subprocess.STDOUT, start_new_session=True)
    read_until(proc.stdout, "[optimal_control")  # a task's first solve is done
    sent = time.perf_counter()
    proc.send_signal(signal.SIGTERM)
    out, _ = proc.communicate(timeout=60)
    assert time.perf_counter() - sent < 10.0
    assert proc.returncode == 143, out
    assert "Traceback" not in out and "interrupted" in out

    def group_gone():  # no process of its group (the spawned workers) is left
        try:
            os.killpg(proc.pid, 0)
        except ProcessLookupError:
            return True
        return False
    wait_for(group_gone, timeout=10.0, every=0.2, what="the workers to end")


def test_moving_old_results_aside_touches_only_hexopt_outputs(tmp_path):
    """``--out`` on a folder with a .git, notes and the problem file: a second run moves
    only what the first one wrote (its manifest) to previous/; nothing else moves."""
    out = tmp_path / "work"
    (out / ".git").mkdir(parents=True)
    (out / ".git" / "HEAD").write_text("ref: refs/heads/main\n")
    (out / "notes.txt").write_text("mine")
    problem = out / "preferred.yaml"
    problem.write_text((ROOT / "problems" / "preferred.yaml").read_text())
    for _ in range(2):
        proc = hexopt("solve", str(problem), "--out", str(out), "-q")
        assert proc.returncode == 0, proc.stderr
    assert (out / ".git" / "HEAD").read_text() == "ref: refs/heads/main\n"
    assert (out / "notes.txt").read_text() == "mine" and problem.exists()
    (moved,) = (out / "previous").iterdir()
    assert sorted(p.name for p in moved.iterdir()) == sorted(
        [".hexopt-manifest.json", "branch.png", "points", "schedules.csv", "schedules.json",
         "schedules.mat", "solution.json"])


def test_overwrite_removes_the_previous_runs_outputs(tmp_path):
    """A design problem leaves optimum/; --overwrite with another problem removes it."""
    out = tmp_path / "out"
    assert hexopt("solve", "problems/max_margin.yaml", "--out", str(out), "-q").returncode == 0
    assert (out / "optimum").is_dir()
    assert hexopt("solve", "problems/preferred.yaml", "--out", str(out), "-q",
                  "--overwrite").returncode == 0
    assert not (out / "optimum").exists() and (out / "solution.json").exists()


def test_a_second_run_on_a_locked_directory_is_refused(tmp_path):
    """Two processes on one --out: the second exits 2 naming the first, and the first run's
    result is complete.  A lock left by a dead process is taken over."""
    import time
    out = tmp_path / "out"
    first = start_hexopt("solve", "problems/max_margin.yaml", "--out", out, "-q")
    for _ in range(100):                     # wait until the first run holds the lock
        if (out / ".hexopt.lock").exists():
            break
        time.sleep(0.05)
    second = hexopt("solve", "problems/preferred.yaml", "--out", str(out), "-q")
    assert second.returncode == 2, second.stderr
    assert f"pid {first.pid}" in second.stderr and "Traceback" not in second.stderr
    first.communicate(timeout=300)
    assert first.returncode == 0
    doc = json.loads((out / "solution.json").read_text())
    assert doc["problem"] == "max_margin" and not (out / ".hexopt.lock").exists()
    (out / ".hexopt.lock").write_text(json.dumps({"pid": 2 ** 22 + 12345, "since": "long ago"}))
    assert hexopt("solve", "problems/preferred.yaml", "--out", str(out), "-q",
                  "--overwrite").returncode == 0



@pytest.mark.parametrize("override, status", [
    ("protocol.speeds=[50]", "implausible"),
    ("model.mass_kg=1000", "implausible"),
    ("solver.intervals=10", "verification_failed"),
])
def test_a_run_whose_every_point_fails_still_writes_its_results(tmp_path, override, status):
    """Issue 14: these crashed in plotting with an IndexError.  Now: exit 1, the reason on
    the console, solution.json and the figure written for what there is."""
    out = tmp_path / "out"
    proc = hexopt("solve", "problems/preferred.yaml", "--set", override, "--out", str(out))
    assert proc.returncode == 1, proc.stderr
    assert "Traceback" not in proc.stderr and "1 of 1 points failed" in proc.stderr
    doc = json.loads((out / "solution.json").read_text())
    assert [g["status"] for g in doc["gaits"]] == [status]
    assert (out / "branch.png").stat().st_size > 0


@pytest.mark.parametrize("flags", [[], ["--resume"], ["--overwrite"]])
def test_a_read_only_out_fails_before_any_solve(tmp_path, flags):
    """Issue 14: a read-only --out with --resume or --overwrite failed in a traceback after
    the whole solve.  Now exit 2 at once, naming the directory; the earlier results stay."""
    import time
    out = tmp_path / "out"
    assert hexopt("solve", "problems/preferred.yaml", "--out", str(out), "-q").returncode == 0
    before = (out / "solution.json").read_text()
    with read_only(out):
        t = time.perf_counter()
        proc = hexopt("solve", "problems/max_margin.yaml", "--out", str(out), "-q", *flags)
        elapsed = time.perf_counter() - t
    assert proc.returncode == 2, proc.stderr
    assert "is not writable" in proc.stderr and str(out) in proc.stderr
    assert "Traceback" not in proc.stderr
    assert elapsed < 4.0      # max_margin alone solves for about 5 s
    assert (out / "solution.json").read_text() == before


def test_a_read_only_points_folder_fails_a_resume_up_front(tmp_path):
    out = tmp_path / "out"
    assert hexopt("solve", "problems/preferred.yaml", "--out", str(out), "-q").returncode == 0
    with read_only(out / "points"):
        proc = hexopt("solve", "problems/preferred.yaml", "--out", str(out), "-q", "--resume")
    assert proc.returncode == 2 and f"{out / 'points'} is not writable" in proc.stderr


def test_an_interrupt_inside_a_casadi_call_is_an_interrupt():
    """A SIGINT that lands while CasADi evaluates a function (outside Ipopt's iterations)
    came back as a RuntimeError and a traceback (1 run in 16 of an interrupted sweep);
    interruptible() turns it into the KeyboardInterrupt it is."""
    import signal
    from hexopt.interrupt import interruptible

    with pytest.raises(KeyboardInterrupt):
        with interruptible():
            signal.raise_signal(signal.SIGINT)   # the handler notes it (and raises) ...
    try:
        with interruptible():
            try:
                signal.raise_signal(signal.SIGINT)
            except KeyboardInterrupt:            # ... CasADi wraps what it caught
                raise RuntimeError("Error in Function::call for 'gait': KeyboardInterrupt")
    except KeyboardInterrupt as exc:
        assert isinstance(exc.__cause__, RuntimeError)
    else:
        pytest.fail("the wrapped interrupt was not raised as KeyboardInterrupt")
    with pytest.raises(RuntimeError):            # other errors pass through unchanged
        with interruptible():
            raise RuntimeError("not an interrupt")


def test_an_interrupt_inside_numpys_conversion_of_a_dm_exits_130(monkeypatch, capsys):
    """A SIGINT inside ``np.asarray(DM)`` (casadi's ``DM.__array__``) comes out of numpy as
    a SystemError caused by the KeyboardInterrupt; it had ended an interrupted sweep with
    a traceback and status 1 (1 CI run of the fault-injection test in 4) instead of the
    interrupt's message and 130."""
    import signal

    import casadi as ca
    import numpy as np

    from hexopt import cli

    elements = ca.DM.elements

    def interrupted_elements(self):
        signal.raise_signal(signal.SIGINT)  # as the signal lands mid-conversion
        return elements(self)

    def convert(args):
        np.asarray(ca.DM([1.0, 2.0]))
        return 0

    monkeypatch.setattr(ca.DM, "elements", interrupted_elements)
    monkeypatch.setattr(cli, "cmd_validate", convert)
    assert cli.main(["validate", "problems/preferred.yaml"]) == 130
    assert "hexopt: interrupted" in capsys.readouterr().err


@pytest.mark.parametrize("problem", ["preferred.yaml", "max_margin.yaml"])
def test_a_figure_that_cannot_be_written_fails_without_a_traceback(tmp_path, problem):
    """A directory where branch.png goes: the figure fails after solution.json, drawn here
    (preferred) or in the figure process (max_margin); exit 1 naming the file, no traceback."""
    out = tmp_path / "out"
    (out / "branch.png").mkdir(parents=True)
    proc = hexopt("solve", f"problems/{problem}", "--out", str(out), "-q")
    assert proc.returncode == 1, proc.stderr
    assert "Traceback" not in proc.stderr
    assert "cannot write" in proc.stderr and str(out / "branch.png") in proc.stderr
    assert json.loads((out / "solution.json").read_text())["summary"]["n_failed"] == 0
